#!/usr/bin/env bash
# Set up, then run the test suite, then execute every notebook (short versions; see
# scripts/notebooks.sh). Arguments go to the test suite's pytest (in one process), and then
# only it runs; NB_SKIP=1 skips the notebooks.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
if [ $# -eq 0 ]; then
  # Two workers, one test file each at a time (a file's module fixtures are built once),
  # the files handed out in collection order, which tests/conftest.py starts with the
  # longest (xdist's default order, most tests first, left the two-test slow file last):
  # from a fresh clone, 27 min on 2 cores (2026-12-21; half of its CPU time is XLA
  # compiling), 12.5 min with the checkout's compile cache warm. TEST_WORKERS=0 runs in one
  # process.
  .venv/bin/python -m pytest -q -n "${TEST_WORKERS:-2}" --dist loadfile --no-loadscope-reorder
else
  .venv/bin/python -m pytest -q "$@"
fi
if [ $# -eq 0 ] && [ "${NB_SKIP:-0}" != 1 ]; then
  bash scripts/notebooks.sh
fi
