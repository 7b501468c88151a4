#!/usr/bin/env bash
# Set everything up (test extras, chromium for the browser tests), then lint, type-check
# and run every test.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh --test
.venv/bin/ruff check sortsketch drivers tests benchmarks
scripts/typecheck.sh
exec .venv/bin/python -m pytest -q "$@"
