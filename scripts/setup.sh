#!/usr/bin/env bash
# Set up everything on a fresh Debian 12 machine (idempotent): Debian packages, a virtual
# environment in .venv, the CPU build of torch pinned to 2.13.0, and this project with every
# backend (warp, drjit + mitsuba) and the dev tools.
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
[ -e /usr/lib/x86_64-linux-gnu/libLLVM-19.so ] || [ -e /usr/lib/aarch64-linux-gnu/libLLVM-19.so ] || need_apt+=(libllvm19)
if [ ${#need_apt[@]} -gt 0 ]; then
    if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
        echo "setup: installing Debian packages: ${need_apt[*]}"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}" >/dev/null
    else
        echo "setup: WARNING: ${need_apt[*]} missing and apt-get unavailable (or not root);" \
             "the drjit backend will report itself unavailable" >&2
    fi
fi

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# The CPU build of torch comes first, pinned, so nothing pulls a CUDA build.
.venv/bin/python -m pip install -q "torch==2.13.0"
.venv/bin/python -m pip install -q -e ".[cpu,warp,drjit,dev]"
.venv/bin/python -c "import renderers; print('setup: renderers', renderers.available())"
