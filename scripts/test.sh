#!/usr/bin/env bash
# Set up (idempotent), lint, then run the whole default test suite (the slow marker excluded:
# run those with `scripts/test.sh -m slow`). Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
# OpenMP threads sleep instead of spinning while they wait: on a busy machine spinning waiters
# slowed torch CPU steps 10-30x (README, Threads); the CLI sets the same for its commands.
export OMP_WAIT_POLICY=${OMP_WAIT_POLICY:-PASSIVE}
.venv/bin/python -m pytest -q -ra "$@"
