#!/usr/bin/env bash
# Set up, then run the test suite, then execute every notebook (short versions; see
# scripts/notebooks.sh). Arguments go to the test suite's pytest, and then only it runs;
# NB_SKIP=1 skips the notebooks.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python -m pytest -q "$@"
if [ $# -eq 0 ] && [ "${NB_SKIP:-0}" != 1 ]; then
  bash scripts/notebooks.sh
fi
