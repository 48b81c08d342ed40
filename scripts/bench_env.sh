#!/usr/bin/env bash
# Set up MJX for benchmarks/run.py, outside newtonjax's dependencies.
#
# mujoco-mjx (3.17.0, the newest on PyPI) declares mujoco>=3.17 and an unpinned jax, so it
# runs on the project's mujoco 4.0.1 and jax 0.10.2; but it is not a dependency of
# newtonjax, so it is not installed into the project's venv. Its wheel (pure Python) and
# the two small packages it needs that the venv lacks (absl-py, etils) go into
# benchmarks/.mjx (git-ignored by its own .gitignore); benchmarks/_common.py:load_mjx adds
# that folder to `mujoco`'s package path for the benchmark process only.
#
#   bash scripts/bench_env.sh            # install (idempotent)
#   MJX_VERSION=3.16.0 bash scripts/bench_env.sh
#   NEWTONJAX_MJX_PATH=/elsewhere bash scripts/bench_env.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
DEST=${NEWTONJAX_MJX_PATH:-benchmarks/.mjx}
VERSION=${MJX_VERSION:-3.17.0}
if [ -d "$DEST/mujoco/mjx" ] && ls "$DEST"/mujoco_mjx-"$VERSION".dist-info >/dev/null 2>&1; then
  echo "MJX $VERSION already in $DEST"
else
  rm -rf "$DEST"
  mkdir -p "$DEST"
  # --no-deps: jax, jaxlib, mujoco, scipy and trimesh come from the venv, never replaced.
  "$PY" -m pip install --quiet --no-deps --target "$DEST" "mujoco-mjx==$VERSION" \
    absl-py "etils[epath]" importlib_resources zipp fsspec
fi
printf '*\n' > "$DEST/.gitignore"
JAX_PLATFORMS=cpu PYTHONPATH=. "$PY" - <<'PYEOF'
import importlib.util, pathlib, sys
spec = importlib.util.spec_from_file_location("c", pathlib.Path("benchmarks/_common.py"))
c = importlib.util.module_from_spec(spec); sys.modules["c"] = c; spec.loader.exec_module(c)
mjx, version, why = c.load_mjx()
if mjx is None:
    sys.exit(f"MJX does not import: {why}")
import jax, mujoco
print(f"MJX {version} imports with mujoco {mujoco.__version__}, jax {jax.__version__}")
PYEOF
