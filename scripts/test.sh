#!/usr/bin/env bash
# Set up (idempotent), lint, then run the whole default test suite (the slow marker excluded:
# run those with `scripts/test.sh -m slow`). Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/python -m pytest -q -ra "$@"
