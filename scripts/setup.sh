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

# The MQTT broker (mosquitto >= 2.0): the tests and the demo start their own on
# free ports (simtools/broker.py), so the system's mosquitto service is never
# needed. Installed with apt where it is missing; elsewhere, install it yourself.
if ! command -v mosquitto >/dev/null 2>&1 && [ ! -x /usr/sbin/mosquitto ]; then
    if ! command -v apt-get >/dev/null 2>&1; then
        echo "setup: no apt-get here: install mosquitto and mosquitto-clients (>= 2.0) yourself" >&2
    else
        SUDO=()
        if [ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null 2>&1; then
            # -n: fail rather than wait for a password where nobody can type one (CI).
            if [ -t 0 ]; then SUDO=(sudo); else SUDO=(sudo -n); fi
        fi
        if [ "$(id -u)" -ne 0 ] && [ ${#SUDO[@]} -eq 0 ]; then
            echo "setup: not root and no sudo: install mosquitto and mosquitto-clients yourself" >&2
        else
            APT=("${SUDO[@]}" env DEBIAN_FRONTEND=noninteractive apt-get -q -y)
            echo "setup: installing mosquitto and mosquitto-clients with apt"
            if ! "${APT[@]}" install mosquitto mosquitto-clients; then
                # A fresh machine (or container) may have no package lists yet.
                "${APT[@]}" update
                "${APT[@]}" install mosquitto mosquitto-clients
            fi
        fi
    fi
fi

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
