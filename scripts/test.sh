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
.venv/bin/python -m pytest "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
    echo "pytest collected no tests" >&2
    exit 1
fi
exit "$rc"
