#!/usr/bin/env bash
# The main job: set up, then run the biped's 20 s walk and write its results into out/walk
# (metrics.json, trajectory.npz, params.json, summary.png, walk.gif; see README "Command line").
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
mkdir -p out
.venv/bin/newtonjax walk --seconds 20 --out out/walk --force
