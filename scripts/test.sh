#!/usr/bin/env bash
# Set up (scripts/setup.sh), build the docs with warnings as errors (scripts/docs.sh) and
# run the whole test suite, the Basilisk cross-check included.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
bash scripts/docs.sh
# pytest exits 5 when it collects no tests; set -e turns that (like any failure) into a failure.
.venv/bin/python -m pytest -q "$@"
