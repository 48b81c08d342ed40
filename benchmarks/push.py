"""Push robustness (issue 5): the largest 0.2 s push on the torso the walking gait survives.

Each trial is `newtonjax walk` (`controllers.biped_run.run_walk`, default parameters) with
one push `--push TIME,FX,FY,0,DURATION` on the torso's COM: forward is +x (the walking
direction), sideways +y. A trial survives when the biped has not fallen (torso below its
fall height) and the simulation has not diverged by `--seconds`. The largest surviving
force is found by bisection between a force that survives (0 N, checked) and one that does
not (`--high`, checked; doubled until it fails). Survival need not be monotonic in the
force, and the gait is sensitive to rounding (README, "The biped"), so the result is a
bracket `[survived, fell]` from these trials, not a guarantee for every smaller push.

A push's time, force and duration are inputs of the compiled rollout (the body is
static), so the trials after the first pushed one load the same compiled chunk instead
of compiling their own (about 30-45 s each on 2 cores). SIMBICON's bar, for comparison,
is 350 N for 0.2 s on a lighter figure.

    .venv/bin/python benchmarks/push.py --direction forward [--time 5 --seconds 12 --iterations 5 --json FILE]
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

from controllers.biped_run import run_walk  # noqa: E402
from newtonjax._output import check_writable, save_json  # noqa: E402
from newtonjax._run import DivergenceError  # noqa: E402

AXES = {"forward": (1.0, 0.0), "backward": (-1.0, 0.0), "sideways": (0.0, 1.0)}


def trial(force: float, direction: str, at: float, duration: float, seconds: float, log=print) -> dict:
    """One walk with a push of `force` N; whether it survived and what happened."""
    ux, uy = AXES[direction]
    push = (at, force * ux, force * uy, 0.0, duration)
    t0 = time.perf_counter()
    try:
        _, _, m = run_walk(seconds=seconds, pushes=[push] if force > 0 else [], progress=False, animate=False,
                           report=False)
        fell, diverged, why = bool(m["fell"]), False, m.get("fall_reason")
        t_fall, div_at = m.get("time_to_fall"), None
    except DivergenceError as e:
        # A figure that fell first, then blew up lying there (only its feet have contact
        # points, so the rest sinks through the floor), is reported as the fall it was.
        m = getattr(e, "metrics", None) or {}
        fell, diverged, div_at = True, True, e.time
        if m.get("fell") and m.get("time_to_fall") is not None and m["time_to_fall"] <= e.time:
            t_fall = m["time_to_fall"]
            why = f"{m.get('fall_reason') or 'fell'}; later, on the ground: {e}"
        else:
            t_fall, why = e.time, str(e)
    row = dict(force=force, survived=not fell, fell=fell, diverged=diverged, time_to_fall=t_fall, reason=why,
               diverged_at=div_at, wall_s=time.perf_counter() - t0)
    log(f"  {direction} {force:7.1f} N: {'survived' if not fell else 'FELL'}"
        + (f" at t = {t_fall:.2f} s ({why})" if fell else "") + f"  [{row['wall_s']:.0f} s]")
    return row


def search(direction: str, at: float, duration: float, seconds: float, high: float, iterations: int,
           log=print) -> dict:
    """Bisection for the largest surviving push (see the module docstring)."""
    rows = [trial(0.0, direction, at, duration, seconds, log)]
    if not rows[0]["survived"]:
        return dict(direction=direction, survived=None, fell=0.0, trials=rows,
                    note="the unpushed walk itself falls within the horizon")
    lo, hi = 0.0, None
    while hi is None:
        r = trial(high, direction, at, duration, seconds, log)
        rows.append(r)
        if r["survived"]:
            lo, high = high, 2 * high
        else:
            hi = high
        if high > 1e5:
            return dict(direction=direction, survived=lo, fell=None, trials=rows, note="no failure up to 1e5 N")
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        r = trial(mid, direction, at, duration, seconds, log)
        rows.append(r)
        lo, hi = (mid, hi) if r["survived"] else (lo, mid)
    return dict(direction=direction, survived=lo, fell=hi, trials=rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--direction", choices=sorted(AXES), default="forward")
    ap.add_argument("--time", type=float, default=5.0, help="when the push starts (s; default 5)")
    ap.add_argument("--duration", type=float, default=0.2, help="push duration (s; default 0.2)")
    ap.add_argument("--seconds", type=float, default=12.0, help="walk length (s; default 12)")
    ap.add_argument("--high", type=float, default=400.0, help="first force tried above 0 (N; default 400)")
    ap.add_argument("--iterations", type=int, default=5, help="bisection steps (default 5)")
    ap.add_argument("--json", help="write the result here")
    ap.add_argument("--force", action="store_true", help="overwrite --json")
    args = ap.parse_args(argv)
    if args.json:
        check_writable(args.json, args.force)
    print(f"push: {args.direction}, {args.duration:g} s from t = {args.time:g} s, walk of {args.seconds:g} s")
    res = search(args.direction, args.time, args.duration, args.seconds, args.high, args.iterations)
    res.update(time=args.time, duration=args.duration, seconds=args.seconds)
    print(f"push: {args.direction}: survived {res['survived']} N, fell at {res['fell']} N")
    if args.json:
        save_json(args.json, res, force=args.force)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
