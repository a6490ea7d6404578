#!/usr/bin/env bash
# Set up everything the tests need, then lint, type-check and run the tests.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --gcs
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy
.venv/bin/lint-imports
if command -v systemd-analyze >/dev/null; then
    # The service unit's exposure (tests/systemd asserts <= 2.5); printed for the record.
    systemd-analyze security --offline=yes systemd/companion.service | tail -n 1
fi
set +e
# Most tests wait on real-time mock vehicles rather than compute: two workers.
# The whole-pipeline flights and CPU-bound simulations (marker `serial`, see
# tests/conftest.py) then run alone, so that their 100 ms setpoint deadlines are
# measured on a machine nothing else is competing for.
# worksteal: a worker that runs out takes tests queued on the other (the flights are
# minutes long, most tests are not).
.venv/bin/python -m pytest -n "${PYTEST_WORKERS:-2}" --dist worksteal -m "not serial" \
    --durations=10 "$@"
rc_parallel=$?
.venv/bin/python -m pytest -m serial --durations=10 "$@"
rc_serial=$?
set -e
# 5 is "collected nothing": fine for one phase (a path given to only one), not both.
if [ "$rc_parallel" -eq 5 ] && [ "$rc_serial" -eq 5 ]; then
    echo "pytest collected no tests" >&2
    exit 1
fi
for rc in "$rc_parallel" "$rc_serial"; do
    if [ "$rc" -ne 0 ] && [ "$rc" -ne 5 ]; then
        exit "$rc"
    fi
done
exit 0
