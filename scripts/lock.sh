#!/usr/bin/env bash
# Refresh the locked install: every package and version, with hashes, that
# scripts/setup.sh installs. Run it after any change to the dependencies in
# pyproject.toml (or to requirements/*.in); commit the files it writes.
#
#   bash scripts/lock.sh            re-resolve, keeping the pins that still fit
#   bash scripts/lock.sh --upgrade  re-resolve to the newest versions allowed
#
# It resolves with uv (pinned in the dev lock) for CPython 3.11 on x86_64 Linux
# (manylinux_2_28), the platform of the CI machines; torch is the CPU build
# (requirements/torch.in). Writes requirements/{product,dev,gcs}.txt and
# requirements/inputs.sha256, the fingerprint scripts/check_lock.py compares.
set -euo pipefail
cd "$(dirname "$0")/.."
upgrade=()
case "${1:-}" in
    "") ;;
    --upgrade) upgrade=(--upgrade) ;;
    *) echo "lock.sh: unknown argument $1 (only --upgrade)" >&2; exit 2 ;;
esac

UV=${UV:-.venv/bin/uv}
if [ ! -x "$UV" ]; then
    echo "lock.sh: $UV not found: run bash scripts/setup.sh first (uv is a dev tool in the lock)" >&2
    exit 1
fi
# Where the CPU build of torch comes from: the machine's wheel folder, else
# PyTorch's CPU index (both give the same file, whose hash the lock records).
torch_source=(--extra-index-url https://download.pytorch.org/whl/cpu)
if [ -d /opt/wheels ] && compgen -G "/opt/wheels/torch-*+cpu-*.whl" >/dev/null; then
    torch_source=(--find-links /opt/wheels)
fi
common=(
    --quiet --generate-hashes --python-version 3.11
    --python-platform x86_64-manylinux_2_28
    --index-strategy unsafe-best-match
    --custom-compile-command "bash scripts/lock.sh"
    "${torch_source[@]}" "${upgrade[@]}"
)
"$UV" pip compile "${common[@]}" pyproject.toml requirements/build.in \
    -c requirements/torch.in -o requirements/product.txt
"$UV" pip compile "${common[@]}" pyproject.toml requirements/build.in --extra dev \
    -c requirements/torch.in -c requirements/product.txt -o requirements/dev.txt
"$UV" pip compile "${common[@]}" requirements/gcs.in -o requirements/gcs.txt
python3 scripts/check_lock.py --write
echo "lock.sh: wrote requirements/{product,dev,gcs}.txt and requirements/inputs.sha256"
