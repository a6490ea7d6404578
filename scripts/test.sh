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
# Two workers: most integration tests wait on real-time mock vehicles rather than
# compute. The whole-pipeline flights share one xdist group (tests/conftest.py), so
# that no two of them compete for the cores and their setpoint deadlines.
.venv/bin/python -m pytest -n "${PYTEST_WORKERS:-2}" --dist loadgroup --durations=15 "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
    echo "pytest collected no tests" >&2
    exit 1
fi
exit "$rc"
