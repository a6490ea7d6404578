#!/usr/bin/env bash
# Issue 19's whole reliability run in one command: the fault matrix against the mock
# and the real ArduCopter (docs/faults.md, about 35 min here), then the full fuzz
# (scripts/fuzz.sh, about 8 min). Both rows and fuzz tests are also in CI, smaller.
#   bash scripts/reliability.sh
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/companion faults run --autopilot both --out docs/faults.md
exec bash scripts/fuzz.sh
