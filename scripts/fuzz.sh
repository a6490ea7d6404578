#!/usr/bin/env bash
# The whole fuzzing run (issue 19): 10,000 generated mission documents per test
# (hypothesis; 30,000 in all), a million fuzzed MAVLink bytes into the mock while it
# flies, a million into the companion's link while it flies a mission, and malformed
# and oversized MQTT payloads on every topic the bridge subscribes to. CI runs the
# same tests with fewer documents (FUZZ_EXAMPLES=400, tests/mission). The per-test
# timeout is raised: 10,000 documents take about 2 min a test on two loaded cores.
#   bash scripts/fuzz.sh [pytest args]
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export FUZZ_EXAMPLES="${FUZZ_EXAMPLES:-10000}"
exec .venv/bin/python -m pytest --durations=0 --timeout=900 \
    tests/mission/test_fuzz_documents.py \
    tests/sitl_mock/test_fuzz_link.py \
    tests/companion/runtime/test_link_fuzz_flight.py \
    tests/companion/mqtt/test_bridge_fuzz.py "$@"
