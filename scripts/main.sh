#!/usr/bin/env bash
# The main job: set up, then simulate and write results into out/.
# (Until the biped lands this runs the bundled passive examples; the command stays.)
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
mkdir -p out
.venv/bin/newtonjax simulate double_pendulum --seconds 10 --out out/double_pendulum.npz --plot out/double_pendulum.png --force
.venv/bin/newtonjax simulate tree9 --seconds 20 --out out/tree9.npz --plot out/tree9.png --force
