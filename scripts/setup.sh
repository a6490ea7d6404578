#!/usr/bin/env bash
# Idempotent set-up on a fresh machine: a virtual environment with torch
# (installed first, so that nothing pulls a different build), the project,
# and its development tools. Usage: bash scripts/setup.sh [--gcs]
#   --gcs  also create .venv-gcs with MAVProxy (a real ground station, kept
#          out of the project's environment because it pulls GUI packages).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
TORCH_VERSION=${TORCH_VERSION:-2.13.0}

if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
    # TORCH_INDEX_URL lets machines without a local CPU wheel pick the CPU build.
    .venv/bin/python -m pip install -q "torch==${TORCH_VERSION}" ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"}
fi
.venv/bin/python -m pip install -q -e ".[dev]"

if [ "${1:-}" = "--gcs" ] && [ ! -x .venv-gcs/bin/mavproxy.py ]; then
    "$PY" -m venv .venv-gcs
    .venv-gcs/bin/python -m pip install -q --upgrade pip
    .venv-gcs/bin/python -m pip install -q MAVProxy
fi
echo "setup: done ($(.venv/bin/python -c 'import torch; print("torch", torch.__version__)'))"
