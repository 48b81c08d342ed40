#!/usr/bin/env bash
# Build the notebooks (notebooks/*.ipynb, no outputs) from their sources notebooks/src/*.py,
# then execute every one with nbmake (a failing cell fails the run).
#
#   bash scripts/notebooks.sh                   build, then run the short versions (what CI runs)
#   NEWTONJAX_NB_FULL=1 bash scripts/notebooks.sh   the full versions (minutes each)
#   bash scripts/notebooks.sh --build           only rebuild the .ipynb files from the sources
#   bash scripts/notebooks.sh --keep DIR        also keep executed copies (with outputs) in DIR
#   bash scripts/notebooks.sh notebooks/03_biped_walk.ipynb   run only the ones named
#
# The committed notebooks carry no outputs; executed copies go to DIR, never over them.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
KEEP=""
ONLY_BUILD=0
ARGS=()
while [ $# -gt 0 ]; do
  case "$1" in
    --build) ONLY_BUILD=1 ;;
    --keep) KEEP="$2"; shift ;;
    *) ARGS+=("$1") ;;
  esac
  shift
done
# The notebooks keep their compiles in the checkout's .cache/jax (nj.enable_compile_cache).
export NEWTONJAX_CACHE_DIR="${NEWTONJAX_CACHE_DIR:-$PWD/.cache/jax}"
"$PY" notebooks/build.py
if [ "$ONLY_BUILD" = 1 ]; then
  exit 0
fi
if [ ${#ARGS[@]} -eq 0 ]; then
  ARGS=(notebooks/)
fi
# The kernels draw figures inline (matplotlib-inline); a backend forced from outside
# (MPLBACKEND=Agg) would drop them from the outputs.
unset MPLBACKEND
if [ -n "$KEEP" ]; then
  "$PY" notebooks/build.py --execute "$KEEP" "${ARGS[@]}"
else
  # Two notebooks at a time (pytest-xdist): a notebook mostly waits on one core for XLA's
  # compile. NB_WORKERS=1 runs them one after the other. One cell may compile a biped
  # rollout for minutes on a busy machine, hence the long cell timeout.
  WORKERS=${NB_WORKERS:-2}
  PAR=()
  if [ "$WORKERS" -gt 1 ] && "$PY" -c "import xdist" 2>/dev/null; then
    PAR=(-n "$WORKERS" --dist loadfile)
  fi
  "$PY" -m pytest --nbmake --nbmake-timeout=1800 -p no:cacheprovider -q "${PAR[@]}" "${ARGS[@]}"
fi
