"""The biped's walking benchmark (issue 5), with MuJoCo stepping the same biped passively
in the same process as the reference.

- newtonjax walking: the walking program's rollout (`controllers.walking`), 1000-step
  chunks as `newtonjax walk` runs them; compile = first call minus the median of the
  later ones; run = median (min, max) per chunk, scaled to 20 s.
- newtonjax passive: the same biped, no terrain and no controller (`nj.rollout`).
- MuJoCo: the same biped (bodies, joints, inertias; no terrain, no contact) passive, as a
  Python loop of `mj_step` and as `mujoco.rollout` (C loop), semi-implicit Euler, dt 1 ms.

Run from the repository root:

    PYTHONPATH=.:tests python benchmarks/biped.py [--quick] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# benchmarks/controllers.py would shadow the `controllers` package: drop this folder.
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _here]

import jax  # noqa: E402
import mujoco  # noqa: E402

import newtonjax as nj  # noqa: E402
from controllers.walking import WalkParams, walking_program  # noqa: E402
from newtonjax.models._biped import biped_spec  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from mujoco_helpers import MujocoOracle  # noqa: E402

DT = 1e-3


def _timed(fn, repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t0)
    med = statistics.median(runs)
    return {"compile_s": first - med, "median_s": med, "min_s": min(runs), "max_s": max(runs)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args(argv)
    repeats = 2 if args.quick else 4
    chunk = 1000

    model = nj.load_model("biped")
    prog = walking_program(model)
    p = WalkParams()
    state = prog.init_state(p)
    walk = _timed(lambda: prog.rollout(state, chunk, DT, p)[0].t, repeats)

    spec = biped_spec()
    passive_spec = dataclasses.replace(spec, terrain=(), bodies=tuple(
        dataclasses.replace(b, contact=None, contact_points=None) for b in spec.bodies))
    passive = nj.build_model(passive_spec)
    st = nj.init_state(passive)
    free = _timed(lambda: nj.rollout(passive, st, chunk, DT)[0].t, repeats)

    oracle = MujocoOracle(passive_spec, DT, "Euler")
    mj_loop = []
    for _ in range(repeats):
        oracle.reset()
        t0 = time.perf_counter()
        for _ in range(chunk):
            mujoco.mj_step(oracle.model, oracle.data)
        mj_loop.append(time.perf_counter() - t0)
    mj = statistics.median(mj_loop)

    us = lambda s: 1e6 * s / chunk  # noqa: E731
    res = {
        "date": time.strftime("%Y-%m-%d"), "cpu_count": os.cpu_count(), "jax": jax.__version__,
        "mujoco": mujoco.__version__, "dt": DT, "chunk_steps": chunk,
        "walking_us_per_step": us(walk["median_s"]), "walking_compile_s": walk["compile_s"],
        "walking_20s_wall_s": walk["median_s"] * 20.0 / (chunk * DT),
        "walking_min_max_us": [us(walk["min_s"]), us(walk["max_s"])],
        "passive_us_per_step": us(free["median_s"]), "passive_compile_s": free["compile_s"],
        "mujoco_passive_us_per_step": us(mj),
        "walking_over_mujoco": walk["median_s"] / mj, "passive_over_mujoco": free["median_s"] / mj,
    }
    print(f"walking biped (newtonjax, contact + 22 loose slots): {res['walking_us_per_step']:8.1f} us/step "
          f"(min {res['walking_min_max_us'][0]:.1f}, max {res['walking_min_max_us'][1]:.1f}); "
          f"compile {res['walking_compile_s']:.1f} s; 20 s of walking in {res['walking_20s_wall_s']:.1f} s")
    print(f"passive biped (newtonjax, no contact):               {res['passive_us_per_step']:8.1f} us/step; "
          f"compile {res['passive_compile_s']:.1f} s")
    print(f"passive biped (MuJoCo mj_step loop):                 {res['mujoco_passive_us_per_step']:8.1f} us/step")
    print(f"ratios: walking / MuJoCo passive = {res['walking_over_mujoco']:.0f}x, "
          f"passive / MuJoCo passive = {res['passive_over_mujoco']:.1f}x")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)
    return res


if __name__ == "__main__":
    main()
