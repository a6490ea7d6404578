#!/usr/bin/env bash
# Idempotent set-up on a fresh machine: a virtual environment installed from
# the locked install (requirements/dev.txt: every package at its locked version,
# with hashes), then the project itself. Usage: bash scripts/setup.sh [--gcs] [--product]
#   --gcs      also create .venv-gcs with MAVProxy from requirements/gcs.txt (a
#              real ground station, kept out of the project's environment because
#              it pulls GUI packages).
#   --product  the product's packages only (requirements/product.txt), no dev
#              tools: what a companion board needs.
# The lock is for CPython 3.11 on x86_64 Linux; `bash scripts/lock.sh` refreshes
# it (after any change to the dependencies in pyproject.toml).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
gcs=0
lock=requirements/dev.txt
for arg in "$@"; do
    case "$arg" in
        --gcs) gcs=1 ;;
        --product) lock=requirements/product.txt ;;
        *) echo "setup: unknown argument $arg (--gcs, --product)" >&2; exit 2 ;;
    esac
done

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

# The lock must have been made from today's pyproject.toml (a dependency added
# there without `bash scripts/lock.sh` would silently be missing).
"$PY" scripts/check_lock.py

if ! "$PY" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
    echo "setup: the lock is for CPython 3.11; $PY is $("$PY" -V 2>&1): set PYTHON=python3.11" >&2
    exit 1
fi
case "$(uname -m)" in
    x86_64) ;;
    *) echo "setup: the lock is for x86_64 Linux; on $(uname -m) re-resolve it first" \
            "(scripts/lock.sh's --python-platform, and torch's build in requirements/torch.in)" >&2
       exit 1 ;;
esac

# torch's CPU build comes from the machine's wheel folder where there is one
# (pip's find-links), else from TORCH_INDEX_URL (default: PyTorch's CPU index).
# Both serve the same file, whose hash the lock checks.
torch_index=()
if ! compgen -G "/opt/wheels/torch-*+cpu-*.whl" >/dev/null; then
    torch_index=(--extra-index-url "${TORCH_INDEX_URL:-https://download.pytorch.org/whl/cpu}")
fi

# install_locked VENV LOCK: VENV holds exactly what LOCK names. A venv made
# from another lock (or before there was one) is made again from nothing, so
# that nothing left over from an earlier install survives.
install_locked() {
    local venv="$1" lock_file="$2" stamp want
    stamp="$venv/.locked-from"
    want="$lock_file $(sha256sum "$lock_file" | cut -d' ' -f1)"
    if [ -x "$venv/bin/python" ] && [ "$(cat "$stamp" 2>/dev/null)" = "$want" ]; then
        return 0
    fi
    echo "setup: installing $venv from $lock_file"
    rm -rf "$venv"
    "$PY" -m venv "$venv"
    "$venv/bin/python" -m pip install -q --require-hashes --no-deps "${torch_index[@]}" -r "$lock_file"
    echo "$want" >"$stamp"
}

install_locked .venv "$lock"
# The project itself, editable, built with the locked setuptools (no download).
.venv/bin/python -m pip install -q --no-deps --no-build-isolation -e .
.venv/bin/python -m pip check

if [ "$gcs" -eq 1 ]; then
    install_locked .venv-gcs requirements/gcs.txt
fi
echo "setup: done ($lock; $(.venv/bin/python -c 'import torch; print("torch", torch.__version__)'))"
