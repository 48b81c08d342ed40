"""Does the motion after a heel strike depend on where inside its step the strike falls?
(issue 6: why forward-mode AD and central differences disagree through the walk.)

The default walk with `--launch-time` (2.5 s: its first swing strikes near 3.0 s) is rolled
out `--points` times with `time_in_air` moved in even steps of `--spacing` (unconstrained
coordinates of `tuning.ParamSpace`, there one to one with seconds of strike time). For each
run it reports the first swing's strike time (isolated inside its step), the fraction of
the step before it, the contact modes the strike step ends with, and the pelvis a while
after (`--after` seconds). The strike time is a smooth function of the parameter; if the
simulated motion were too, the pelvis columns would be as well. Where they jump between
neighbouring runs whose strikes fall at different fractions of a step, the outcome of a
strike depends on that fraction, with the period of the step: a difference quotient taken
across such a jump measures the jump, while AD differentiates within one piece.

    .venv/bin/python benchmarks/strike_phase.py [--points 21] [--spacing 1e-4] [--json FILE]

Measured 2026-12-20 (README, "Not done yet" in "Tuning"); the figures are in
`benchmarks/strike_phase.json`.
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

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import newtonjax as nj  # noqa: E402
import tuning  # noqa: E402
from _common import machine_info, write_json  # noqa: E402
from controllers.walking import hand_set_params, walking_program  # noqa: E402

MODE_LETTER = "OTSH"  # off, stick, slide, hold (newtonjax._contact)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--launch-time", type=float, default=2.5)
    ap.add_argument("--points", type=int, default=21)
    ap.add_argument("--spacing", type=float, default=1e-4, help="step of time_in_air (unconstrained)")
    ap.add_argument("--after", type=float, default=0.3, help="seconds after the strike to compare the pelvis at")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = ap.parse_args(argv)
    if args.points < 3:
        ap.error(f"--points must be at least 3, got {args.points}")

    dt = 1e-3
    base = hand_set_params(launch_time=args.launch_time)
    prog = walking_program(nj.load_model("biped"))
    space = tuning.ParamSpace(base, [tuning.Bounded("time_in_air")])
    # Up to the first swing's strike (launch + time_in_air, a few steps' slack) and then `after`.
    n_steps = int(round((args.launch_time + base.time_in_air + 0.05 + args.after) / dt))
    scenario = tuning.Scenario(prog, n_steps, dt)
    z0 = space.unconstrained(space.base)
    t_launch = args.launch_time

    def run(dz):
        traj = scenario.run(space.params(z0 + dz)).traj
        strikes = jnp.any(traj.touchdown, -1) & (traj.t > t_launch + 0.1)
        k = jnp.argmax(strikes)  # the first swing's strike step
        t_strike = jnp.min(jnp.where(traj.touchdown[k], traj.touchdown_time[k], jnp.inf))
        j = jnp.minimum(k + int(round(args.after / dt)), n_steps)
        return dict(found=jnp.any(strikes), t_strike=t_strike, modes=traj.contact_mode[k],
                    pelvis=traj.pos[j, 0], t_after=traj.t[j])

    f = jax.jit(run)
    t0 = time.perf_counter()
    offsets = args.spacing * (np.arange(args.points) - args.points // 2)
    rows = []
    for dz in offsets:
        o = jax.tree.map(np.asarray, f(jnp.array([dz])))
        if not bool(o["found"]):
            print(f"time_in_air {dz:+.2e}: no strike after the launch in {n_steps} steps", file=sys.stderr)
            return 1
        frac = (float(o["t_strike"]) - float(t_launch)) / dt % 1.0
        rows.append(dict(offset=float(dz), t_strike=float(o["t_strike"]), fraction=frac,
                         modes="".join(MODE_LETTER[m] for m in o["modes"]), pelvis=o["pelvis"].tolist()))
    wall = time.perf_counter() - t0

    print(f"launch {args.launch_time} s, time_in_air {base.time_in_air} s moved by {args.spacing:g} per run; "
          f"pelvis {args.after} s after the strike; {len(rows)} runs in {wall:.0f} s (compile included)\n")
    print("| time_in_air offset | strike time (s) | fraction of its step | modes after the strike step "
          "| pelvis x (m) | pelvis z (m) | jump in z from the run before (m) |")
    print("|---|---|---|---|---|---|---|")
    for i, r in enumerate(rows):
        dzj = "" if i == 0 else f"{r['pelvis'][2] - rows[i - 1]['pelvis'][2]:+.2e}"
        print(f"| {r['offset']:+.1e} | {r['t_strike']:.6f} | {r['fraction']:.3f} | {r['modes']} "
              f"| {r['pelvis'][0]:.7f} | {r['pelvis'][2]:.6f} | {dzj} |")
    # The strike time is linear in the parameter; the motion after is not when it jumps.
    ts = np.array([r["t_strike"] for r in rows])
    slope = np.polyfit(offsets, ts, 1)[0]
    lin_err = float(np.max(np.abs(ts - np.polyval(np.polyfit(offsets, ts, 1), offsets))))
    z = np.array([r["pelvis"][2] for r in rows])
    dz_steps = np.abs(np.diff(z))
    typical = float(np.median(dz_steps))
    summary = dict(strike_time_slope=float(slope), strike_time_fit_error_s=lin_err,
                   pelvis_z_step_median_m=typical, pelvis_z_step_max_m=float(dz_steps.max()),
                   pelvis_z_range_m=float(z.max() - z.min()))
    print(f"\nstrike time: d t/d time_in_air = {slope:.6f}, largest deviation from a line {lin_err:.1e} s")
    print(f"pelvis z {args.after} s later: neighbours differ by {typical:.1e} m (median) and up to "
          f"{dz_steps.max():.1e} m; range {z.max() - z.min():.1e} m over the sweep")
    if args.json:
        write_json(args.json, dict(args=vars(args), machine=machine_info(), runs=rows, summary=summary, wall_s=wall))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
