"""How much of a walk's survival is luck: the same walk rerun with one parameter moved by
rounding-level amounts (issues 5 and 6: the gait's fragility).

A chaotic gait amplifies a difference of 1e-12 to centimetres within a few heel strikes,
so one run that walks says little about the next change of rounding (a solver change, a
compiler upgrade, another machine). This script reruns the walk `--runs` times, run k
with `--param` (default `time_in_air`) multiplied by (1 + k `--eps`), k = 0 the
unperturbed run, every run in one process with one compilation (parameters are inputs,
`controllers.biped_run.traced_params`). It reports, per run, whether the figure fell or
blew up and when, its distance and heel strikes, and the fraction of runs that walked the
whole time. A change to the simulator that keeps that fraction has not made the gait more
fragile, even where its one default run falls; one that lowers it has.

    .venv/bin/python benchmarks/fragility.py [--seconds 20] [--runs 8] [--eps 1e-12]
        [--param time_in_air] [--params FILE.json] [--set NAME=VALUE ...] [--json FILE]

Measured 2026-12-20 (README, "The gait is sensitive"); the figures are in
`benchmarks/fragility.json`.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _here]  # benchmarks/controllers.py
sys.path.insert(0, os.path.dirname(_here))
sys.path.insert(1, _here)

from _common import machine_info, write_json  # noqa: E402
from controllers.biped_run import (DivergenceError, ParamsError, apply_overrides, params_from_json,  # noqa: E402
                                 params_to_dict, run_walk)
from controllers.walking import WalkParams  # noqa: E402


def one_run(seconds: float, params: dict) -> dict:
    """One walk: whether it fell (and when), blew up (and when), its distance and strikes."""
    t0 = time.perf_counter()
    try:
        _, _, m = run_walk(seconds=seconds, params=params, progress=False, animate=False)
        diverged_at = None
    except DivergenceError as e:
        m, diverged_at = e.metrics, e.time
    return dict(fell=bool(m["fell"]), time_to_fall=m["time_to_fall"], diverged=diverged_at is not None,
                diverged_at=diverged_at, distance=float(m["distance"]), heel_strikes=int(m["steps"]),
                peak_joint_torque=float(m["peak_joint_torque"]), wall_s=time.perf_counter() - t0)


def outcome(r: dict) -> str:
    if r["fell"]:
        return f"fell at {r['time_to_fall']:.3f} s" + (f" (blew up at {r['diverged_at']:.3f} s)" if r["diverged"] else "")
    if r["diverged"]:
        return f"blew up standing at {r['diverged_at']:.3f} s"
    return "walked"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--runs", type=int, default=8, help="runs, the first unperturbed (>= 2)")
    ap.add_argument("--eps", type=float, default=1e-12, help="relative change of the parameter per run")
    ap.add_argument("--param", default="time_in_air", help="the WalkParams field moved")
    ap.add_argument("--params", default=None, help="a params JSON to start from (default: the defaults)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a WalkParams field set for every run (repeatable), after --params")
    ap.add_argument("--json", default=os.path.join(_here, "fragility.json"))
    args = ap.parse_args(argv)
    if args.runs < 2:
        ap.error("--runs must be at least 2")
    sets = {}
    for item in args.set:
        name, eq, value = item.partition("=")
        try:
            sets[name] = float(value) if eq else None
        except ValueError:
            ap.error(f"--set {item!r}: {value!r} is not a number")
        if not eq:
            ap.error(f"--set {item!r}: expected NAME=VALUE")
    try:  # the walk command's own checks: the file, the field names, finite numbers
        params = params_from_json(args.params) if args.params else WalkParams()
        base = params_to_dict(apply_overrides(sets, params, source="--set"))
    except ParamsError as e:
        ap.error(str(e))
    if args.param not in base:
        ap.error(f"--param {args.param!r} is not a WalkParams field")
    runs = []
    for k in range(args.runs):
        p = dict(base, **{args.param: base[args.param] * (1.0 + k * args.eps)})
        r = one_run(args.seconds, p) | dict(k=k, value=p[args.param])
        runs.append(r)
        print(f"run {k}: {args.param} = {p[args.param]!r}: {outcome(r)}, {r['distance']:.3f} m, "
              f"{r['heel_strikes']} strikes, peak torque {r['peak_joint_torque']:.1f} N m ({r['wall_s']:.0f} s)",
              flush=True)
    walked = sum(not (r["fell"] or r["diverged"]) for r in runs)
    print(f"{walked} of {len(runs)} runs walked the {args.seconds:g} s")
    write_json(args.json, dict(meta=machine_info() | dict(seconds=args.seconds, eps=args.eps, param=args.param,
                                                           params=args.params, set=args.set),
                               walked=walked, runs=runs))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
