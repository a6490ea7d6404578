#!/usr/bin/env bash
# Set up, then run the main job against the bundled mock vehicle.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/companion demo "$@"
