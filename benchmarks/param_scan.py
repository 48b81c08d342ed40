"""The walk along one parameter (issue 6): for each value, a walk of `--seconds` from the
start, and what a tuning loss sees of it beside what the gait does on its cycle.

Each row: the 5 s objective's `late_speed` (the COM's mean forward speed from 2.5 s to
5 s, read off the same walk), the right foot's touch-downs (the rule `BipedStrideMap`
uses: the foot off the ground 50 ms before), the speed of each stride between them (the
foot's x at a touch-down, which stands still there, over the isolated touch-down times),
the torso COM's lowest height, and whether the walk blew up (the blow-up guard). The
parameters are `--params` over the walk's defaults, with `--param` set to each of
`--values` and the others passed in as jit inputs (one compile for all values).

    .venv/bin/python benchmarks/param_scan.py --params configs/walk_tuned_crouch.json \\
        --param time_in_air --values 0.7087:0.7447:0.002 [--set height_drop=0.17] [--seconds 20] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _here]
sys.path.insert(0, os.path.dirname(_here))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

import newtonjax as nj  # noqa: E402
from controllers.biped_run import params_from_json, setup  # noqa: E402
from newtonjax._output import save_json  # noqa: E402
from tuning import metrics as M  # noqa: E402
from tuning._stability import MIN_AIR, _foot_slots, touchdown_mask  # noqa: E402


def values_arg(text: str) -> list[float]:
    """`a,b,c` or `start:stop:step` (stop included)."""
    if ":" in text:
        a, b, s = (float(x) for x in text.split(":"))
        n = int(round((b - a) / s))
        return [round(a + i * s, 12) for i in range(n + 1)]
    return [float(x) for x in text.split(",")]


def touchdowns(t, foot_x, mode, td, td_time):
    """`(record, isolated time, foot x)` of each touch-down of the foot (its slots all off
    for MIN_AIR before: `tuning._stability.touchdown_mask`, the rule `BipedStrideMap` uses)."""
    strike = np.asarray(touchdown_mask(np.any(mode != 0, axis=1), t, MIN_AIR))
    return [(int(i), float(np.min(np.where(td[i], td_time[i], np.inf))), float(foot_x[i]))
            for i in np.flatnonzero(strike)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", required=True, help="a params JSON over the walk's defaults")
    ap.add_argument("--param", required=True, help="the parameter to scan")
    ap.add_argument("--values", required=True, type=values_arg, help="a,b,c or start:stop:step")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a parameter of --params (repeatable)")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    nj.enable_compile_cache()
    dt = 1e-3
    base = params_from_json(args.params)
    for item in args.set:
        name, _, value = item.partition("=")
        if not hasattr(base, name) or not value:
            ap.error(f"--set {item!r}: give NAME=VALUE with a parameter of the walk")
        base = dataclasses.replace(base, **{name: float(value)})
    base = jax.tree.map(lambda x: jnp.asarray(x, float), base)
    if not hasattr(base, args.param):
        ap.error(f"--param: the walk has no parameter {args.param!r}")
    _, program = setup()
    model = program.model
    slots, foot, torso = _foot_slots(model, "right"), model.body_index("right_foot"), model.body_index("torso")
    n = int(round(args.seconds / dt))

    @jax.jit
    def walk(value, params):
        p = dataclasses.replace(params, **{args.param: value})
        _, tr, _ = program.rollout(program.init_state(p), n, dt, p)
        c = M.com_position(model, tr)[:, 0]
        bad = ~(tr.constraint_error < jnp.inf)
        return (tr.t, tr.pos[:, foot, 0], tr.contact_mode[:, slots], tr.touchdown[:, slots],
                tr.touchdown_time[:, slots], c, tr.pos[:, torso, 2], jnp.any(bad))

    rows = []
    for v in args.values:
        t0 = time.perf_counter()
        t, fx, mode, td, tdt, c, tz, blown = (np.asarray(a) for a in walk(jnp.asarray(v, float), base))
        s = touchdowns(t, fx, mode, td, tdt)
        i5, h = min(5000, n), min(5000, n) // 2
        late5 = float((c[i5] - c[h]) / (t[i5] - t[h]))
        speeds = [(b[2] - a[2]) / (b[1] - a[1]) for a, b in zip(s, s[1:])]
        row = {args.param: v, "late_speed_5s": late5, "touchdowns": [x[1] for x in s],
               "stride_speeds": speeds, "torso_height_min": float(tz.min()), "blew_up": bool(blown),
               "wall_s": time.perf_counter() - t0}
        rows.append(row)
        print(f"{args.param} {v:.6g}: 5 s late speed {late5:.5f} m/s, touch-downs "
              f"{', '.join(f'{x:.4f}' for x in row['touchdowns'])} s, stride speeds "
              f"{', '.join(f'{x:.5f}' for x in speeds)} m/s, torso min {tz.min():.3f} m"
              + (", BLEW UP" if blown else ""), flush=True)
    if args.json:  # written whole or not at all
        save_json(args.json, {"params": args.params, "set": args.set, "param": args.param, "seconds": args.seconds,
                              "rows": rows}, force=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
