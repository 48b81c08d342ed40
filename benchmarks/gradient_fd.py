"""Forward-mode AD against central differences through the walking rollout (issue 6).

The loss of `tests/test_tuning_slow.py`'s gait-gradient test (speed against 0.1 m/s, RMS
torso pitch, the soft fall penalty) over `--seconds` of the walk with the default (tuned)
parameters, or `--params FILE.json`. Its derivative with respect to each of `--names` (in
the unconstrained coordinates of `tuning.ParamSpace`, unbounded here, so each in its own
units) by anchored forward mode (`Scenario.anchors`: the derivatives of the plain run's
motion), then central differences of the plain loss at each `--steps` h. Each quotient is
printed with how many entries of the contact modes and machine states its +h and -h
rollouts differ in: where they differ, the two took other decisions somewhere, and a
quotient across a consequential one measures its jump, not the slope.

    .venv/bin/python benchmarks/gradient_fd.py [--seconds 8.5] [--names time_in_air,step_length]
        [--steps 1e-3,3e-4,1e-4,1e-5,1e-6] [--params FILE.json] [--json FILE]
        [--grid M [--grid-step 1.5e-6] [--grid-tol 1e-7]]

`--grid M` also samples the plain loss at 2M+1 points along each name and reads the slope
between its jumps with `tuning.piece_slope` (the test's central-difference check).

Measured 2026-12-21 (default parameters, 8.5 s, heel strikes at 3.15, 5.67 and 8.18 s; README,
"Tuning"): at h = 1e-5 the quotients of time_in_air, step_length and support_x agree with AD
to 0.37%, 0.26% and 0.42%, at h = 1e-6 to 2.5%, 2.4% and 0.64%, at 1e-4 and above not; the
+h and -h rollouts differ in 10-45 decision entries even at 1e-6. About 7 min for 7 names
and two step sizes here.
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

import _common as common  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import newtonjax as nj  # noqa: E402
import tuning  # noqa: E402
from controllers.biped_run import params_from_json  # noqa: E402
from controllers.walking import WalkParams, walking_program  # noqa: E402

NAMES = "time_in_air,step_length,support_x,balance_kp,balance_kv,torso_pitch,w_balance"
TERMS = [tuning.Term("speed", target=0.1, scale=0.1), tuning.Term("torso_pitch", scale=0.05),
         tuning.Term("fall", kind="max", scale=0.1)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=8.5)
    ap.add_argument("--names", default=NAMES, help=f"parameters, comma-separated (default {NAMES})")
    ap.add_argument("--steps", default="1e-3,3e-4,1e-4,1e-5,1e-6", help="difference steps h, comma-separated")
    ap.add_argument("--params", help="a params JSON (default: the walk's defaults)")
    ap.add_argument("--grid", type=int, default=0, metavar="M",
                    help="also sample the plain loss at 2M+1 points --grid-step apart along each name and "
                         "fit the slope between its jumps (tuning.piece_slope)")
    ap.add_argument("--grid-step", type=float, default=1.5e-6)
    ap.add_argument("--grid-tol", type=float, default=1e-7, help="piece_slope's tol (loss units)")
    ap.add_argument("--json", help="also write the figures here")
    args = ap.parse_args(argv)
    names = [n for n in args.names.split(",") if n]
    steps = [float(s) for s in args.steps.split(",") if s]

    nj.enable_compile_cache()
    model = nj.load_model("biped")
    prog = walking_program(model)
    base = jax.tree.map(lambda v: jnp.asarray(v, float), WalkParams() if args.params is None else params_from_json(args.params))
    space = tuning.ParamSpace(base, [tuning.Bounded(n) for n in names])
    n = int(round(args.seconds / 1e-3))
    plain = tuning.Objective(tuning.Scenario(prog, n, 1e-3), TERMS)
    anchored = tuning.Objective(tuning.Scenario(prog, n, 1e-3, checkpoint=1), TERMS)
    z0 = space.unconstrained(space.base)

    def loss_and_decisions(z):  # the test's function, so its rounding is the test's
        r = plain.scenario.run(space.params(z))
        res = plain.score(r)[0]
        return jnp.sum(res * res), r.traj, r.machine

    t0 = time.perf_counter()
    f = jax.jit(loss_and_decisions)
    value, traj, _ = f(z0)
    strikes = [round(t, 3) for _, t, _ in tuning.metrics.heel_strikes(model, traj)]
    A = jax.jit(lambda z: anchored.scenario.anchors(space.params(z)))(z0)

    def loss(z, A):
        res = anchored.evaluate(space.params(z), anchors=A)[0]
        return jnp.sum(res * res)

    E = jnp.eye(len(names))
    _, J = jax.jit(jax.vmap(lambda e, z, A: jax.jvp(lambda y: loss(y, A), (z,), (e,)), in_axes=(0, None, None)))(E, z0, A)
    ad = np.asarray(J)
    print(f"{args.seconds} s, heel strikes at {strikes} s: loss {float(value):.12g} ({time.perf_counter() - t0:.0f} s)")
    print("AD  " + "  ".join(f"{nm} {d:+.5e}" for nm, d in zip(names, ad)), flush=True)
    rows = {nm: {"ad": float(d), "fd": {}} for nm, d in zip(names, ad)}
    for h in steps:
        for i, nm in enumerate(names):
            vp, tp, mp = f(z0 + h * E[i])
            vm, tm, mm = f(z0 - h * E[i])
            fd = (float(vp) - float(vm)) / (2 * h)
            rel = abs(fd - ad[i]) / max(abs(ad[i]), 1e-300)
            differ = int(jnp.sum(tp.contact_mode != tm.contact_mode)) + int(jnp.sum(mp != mm))
            rows[nm]["fd"][f"{h:g}"] = {"quotient": fd, "rel_error": rel, "decisions_differ": differ}
            print(f"h {h:g}  {nm}: {fd:+.5e}  (rel. {rel:.2e}; +h/-h decisions differ in {differ} entries)", flush=True)
    if args.grid > 0:
        t = args.grid_step * np.arange(-args.grid, args.grid + 1)
        for i, nm in enumerate(names):
            vals = np.array([float(f(z0 + tj * E[i])[0]) for tj in t])
            slope, inl = tuning.piece_slope(t, vals, args.grid_tol)
            rel = abs(slope - ad[i]) / max(abs(ad[i]), 1e-300)
            rows[nm]["grid"] = {"step": args.grid_step, "tol": args.grid_tol, "values": vals.tolist(),
                                "piece_slope": slope, "rel_error": rel, "on_the_line": int(inl.sum())}
            print(f"grid {len(t)} x {args.grid_step:g}  {nm}: piece slope {slope:+.5e} (rel. {rel:.2e}) on "
                  f"{int(inl.sum())} of {len(t)} samples; quotients {np.array2string(np.diff(vals) / args.grid_step, precision=3)}",
                  flush=True)
    if args.json:
        meta = common.machine_info() | {"seconds": args.seconds, "params": args.params, "heel_strikes": strikes,
                                        "loss": float(value)}
        common.write_json(args.json, {"meta": meta, "names": rows})
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
