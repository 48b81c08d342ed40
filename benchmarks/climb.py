"""Stair climbing (issue 5): `newtonjax climb` up a staircase, or with `--route` the combined
walk-climb-walk of `newtonjax walk --stairs-at`, the figures the README quotes.

One run of `controllers.biped_run.run_walk(algorithm="climb")` (what `newtonjax climb`
runs, default `ClimbParams`) on a staircase of `--steps` steps of `--rise` x `--run` from
x = `--stairs-at`. It records whether the figure fell, when each foot reached the top and
when both stood there, the COM's height gained (the stairs less the climber's crouch), the
heel strikes, the honest-contact figures and the compile and run times, with the machine.
With `--route` it runs `run_walk(algorithm="route")` instead (walk to the stairs, climb,
walk on along the landing) and also records the hand-overs (when the `route` machine
passed control, and the torso's x then) and how far the figure walked on the landing.

    .venv/bin/python benchmarks/climb.py [--steps 8 --rise 0.15 --run 0.30 --stairs-at 1.0
                                          --seconds 60 --json benchmarks/climb_results.json]
    .venv/bin/python benchmarks/climb.py --route --steps 3 --stairs-at 1.0 --seconds 40 \
                                          --json benchmarks/route_results.json
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _here]  # benchmarks/controllers.py
sys.path.insert(0, os.path.dirname(_here))

import importlib.util  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(1, os.path.join(os.path.dirname(_here), "tests"))
_spec = importlib.util.spec_from_file_location("_bench_common", os.path.join(_here, "_common.py"))
_common = importlib.util.module_from_spec(_spec)
sys.modules["_bench_common"] = _common
_spec.loader.exec_module(_common)
from controllers.biped_run import run_walk, setup  # noqa: E402
from newtonjax._output import check_writable, save_json  # noqa: E402

KEYS = ("fell", "time_to_fall", "fall_reason", "diverged", "height_gained", "distance", "steps", "heel_strike_times",
        "step_length", "cadence", "mean_speed", "max_tensile_contact_force", "friction_cone_violation", "foot_slip",
        "peak_joint_torque", "max_constraint_error", "compile_time", "run_time", "wall_time")


def climb(stairs: dict, seconds: float, algorithm: str = "climb") -> dict:
    """One climb (or route); its metrics and when the feet reached the top tread."""
    traj, machine, metrics = run_walk(seconds=seconds, stairs=stairs, algorithm=algorithm, progress=True,
                                      report=False, animate=False)
    model, program = setup(stairs, algorithm)
    feet = [model.body_index(f"{s}_foot") for s in ("left", "right")]
    pos, t = np.asarray(traj.pos), np.asarray(traj.t)
    # A foot is on the top when its body is within half a rise of the top tread's height
    # above where it started.
    top = pos[0, feet, 2] + stairs["steps"] * stairs["rise"] - 0.5 * stairs["rise"]
    on_top = pos[:, feet, 2] > top
    first = [float(t[np.argmax(on_top[:, i])]) if on_top[:, i].any() else None for i in range(2)]
    both = np.flatnonzero(on_top.all(1))
    out = {"stairs": stairs, "seconds": seconds, "algorithm": algorithm, **{k: metrics[k] for k in KEYS},
           "foot_on_top_at": dict(zip(("left", "right"), first)),
           "both_feet_on_top_at": float(t[both[0]]) if len(both) else None}
    if algorithm == "route":  # the hand-overs of the higher-level machine, and the walk on the landing
        col = [m.name for m in program.machines].index("route")
        states = program.machines[col].states
        m = np.asarray(machine)[:, col]
        torso = pos[:, model.body_index("torso"), 0]
        out["hand_overs"] = [{"time": float(t[k]), "to": states[m[k]], "torso_x": float(torso[k])}
                             for k in np.flatnonzero(np.diff(m)) + 1]
        back = [h for h in out["hand_overs"] if h["to"] == "WALK"]
        end = len(t) - 1 if not metrics["fell"] else int(np.searchsorted(t, metrics["time_to_fall"]))
        out["walked_on_landing"] = float(torso[end] - back[0]["torso_x"]) if back else None
        landed = [s for s in metrics["heel_strike_times"] if back and s > back[0]["time"]]
        out["strikes_on_landing"] = len(landed)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--rise", type=float, default=0.15)
    ap.add_argument("--run", type=float, default=0.30)
    ap.add_argument("--stairs-at", type=float, default=1.0)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--route", action="store_true", help="walk to the stairs, climb, walk on (one rollout)")
    ap.add_argument("--json", default=None, help="default benchmarks/climb_results.json (route_results.json)")
    args = ap.parse_args(argv)
    args.json = args.json or f"benchmarks/{'route' if args.route else 'climb'}_results.json"
    check_writable(args.json, force=True)  # the results file is regenerated
    stairs = {"start": args.stairs_at, "steps": args.steps, "rise": args.rise, "run": args.run}
    res = {"machine": _common.machine_info(), **climb(stairs, args.seconds, "route" if args.route else "climb")}
    save_json(args.json, res, force=True)
    print(f"{res['algorithm']}: {'fell' if res['fell'] else 'no fall'}; both feet on top at {res['both_feet_on_top_at']} s; "
          f"COM up {res['height_gained']:.3f} m; {res['steps']} heel strikes; wrote {args.json}")
    if args.route:
        print(f"hand-overs: {res['hand_overs']}; walked {res['walked_on_landing']} m on the landing "
              f"({res['strikes_on_landing']} strikes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
