"""Small pushes and the stride map (issue 6): does a gait come back to its cycle after a
real disturbance?

`newtonjax stability` perturbs a touch-down section along random tangent directions (every
joint angle and velocity at once). This script disturbs the walk the way the world would:
a short push on one body's COM, `(time, fx, fy, fz, duration, body)`, in a rollout of
`--seconds` from the start. For each gait and push it records the right foot's touch-down
sections (`tuning.touchdown_sections`, the section `BipedStrideMap` uses) and their
distance from the unpushed walk's, touch-down by touch-down: a gait that contracts
disturbances brings the distance down by a large factor within a stride. A push that makes
the foot land a step earlier or later shows as distances of order 1 (the k-th touch-down
of one walk compared with a different step of the other), and a fall as `fell`.

The gaits: the walk's defaults (the tuned gait, `configs/walk_tuned_time_in_air.json`)
and the hand-set step with the same 2.5 s launch (`time_in_air` 0.5 s, `step_length`
0.25 m), whose map `newtonjax stability` shows stable. A push's numbers are static here,
so every push compiles its own rollout (about 30-60 s each on 2 cores); the gaits'
parameters are inputs.

    .venv/bin/python benchmarks/push_return.py [--seconds 15 --json benchmarks/push_return.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _here]  # benchmarks/controllers.py
sys.path.insert(0, os.path.dirname(_here))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

from newtonjax._output import check_writable, save_json  # noqa: E402
from tuning import metrics as M  # noqa: E402
from tuning._config import problem  # noqa: E402
from tuning._rollout import Scenario  # noqa: E402
from tuning._stability import touchdown_sections  # noqa: E402

GAITS = {
    "tuned (defaults)": {},
    "hand-set step, launch 2.5 s": {"time_in_air": 0.5, "step_length": 0.25, "launch_time": 2.5},
}
# (label, (time, fx, fy, fz, duration, body)); forces in N, times in s.
PUSHES = [
    ("torso 50 N forward at 4.0 s, 0.1 s", (4.0, 50.0, 0.0, 0.0, 0.1, "torso")),
    ("torso 50 N forward at 5.0 s, 0.1 s", (5.0, 50.0, 0.0, 0.0, 0.1, "torso")),
    ("torso 20 N sideways at 4.0 s, 0.1 s", (4.0, 0.0, 20.0, 0.0, 0.1, "torso")),
    ("right foot 5 N sideways at 5.0 s, 0.05 s", (5.0, 0.0, 5.0, 0.0, 0.05, "right_foot")),
    ("left shank 5 N forward at 4.5 s, 0.05 s", (4.5, 5.0, 0.0, 0.0, 0.05, "left_shank")),
]
N_SECTIONS = 4


def sections_fn(program, seconds: float, dt: float, pushes):
    """A jitted `params -> (sections (N_SECTIONS, n), found, fell)` of one rollout."""
    sc = Scenario(program, round(seconds / dt), dt, tuple(pushes))

    @jax.jit
    def run(params):
        r = sc.run(params)
        x, found = touchdown_sections(r.model, r.traj, "right", N_SECTIONS)
        height = M.torso_height(r.model, r.traj)
        fell = (jnp.min(height) < params.fall_height) | ~jnp.all(jnp.isfinite(height))
        return x, found, fell
    return run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=15.0, help="rollout length (s; default 15)")
    ap.add_argument("--dt", type=float, default=0.001)
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args(argv)
    if args.json:
        check_writable(args.json, True)
    program, base, _ = problem("walk")
    gaits = {name: dataclasses.replace(base, **{k: float(v) for k, v in kw.items()}) for name, kw in GAITS.items()}
    t_start = time.perf_counter()
    unpushed, rows = {}, []
    for label, push in [("no push", None)] + PUSHES:
        run = sections_fn(program, args.seconds, args.dt, [] if push is None else [push])
        for gname, params in gaits.items():
            t0 = time.perf_counter()
            x, found, fell = jax.block_until_ready(run(params))
            x, found, fell = np.asarray(x), int(found), bool(fell)
            row = dict(gait=gname, push=label, push_tuple=list(push) if push else None, touchdowns=found, fell=fell,
                       wall_s=time.perf_counter() - t0)
            n = min(found, N_SECTIONS)
            if push is None:
                unpushed[gname] = x
                row["stride_to_stride"] = [float(np.linalg.norm(x[i + 1] - x[i])) for i in range(n - 1)]
            else:
                row["distance_from_unpushed"] = [float(v) for v in np.linalg.norm(x - unpushed[gname], axis=1)[:n]]
            rows.append(row)
            shown = row.get("distance_from_unpushed", row.get("stride_to_stride"))
            print(f"{gname:28s} {label:42s} touch-downs {found}  fell {fell}  "
                  + " -> ".join(f"{d:.1e}" for d in shown) + f"  [{row['wall_s']:.0f} s]", flush=True)
    print(f"\n| push | {' | '.join(gaits)} |\n|---|" + "---|" * len(gaits))
    for label, _ in PUSHES:
        cells = []
        for gname in gaits:
            r = next(r for r in rows if r["gait"] == gname and r["push"] == label)
            d = " → ".join(f"{v:.1e}" for v in r["distance_from_unpushed"][1:])
            cells.append(("fell; " if r["fell"] else "") + d)
        print(f"| {label} | {' | '.join(cells)} |")
    if args.json:
        save_json(args.json, dict(seconds=args.seconds, dt=args.dt, gaits=GAITS, rows=rows,
                                  wall_s=time.perf_counter() - t_start, jax=jax.__version__), force=True)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
