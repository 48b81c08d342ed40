"""Forward-mode AD against central differences through the walking rollout (issue 6).

The pelvis's final x after `--seconds` of the default walk (with `--launch-time`), its
derivative with respect to `time_in_air`, `balance_kp` and `step_length` (in the
unconstrained coordinates of `tuning.ParamSpace`) by `jax.jvp`, then central differences
at h = 1e-3 ... 1e-6, each with the number of touch-down slot events of its +h and -h
rollouts. Where those counts differ, the two rollouts took different contact decisions and
the quotient measures a jump, not a slope.

    .venv/bin/python benchmarks/gradient_fd.py [--launch-time 2.5] [--seconds 5]

Measured 2026-12-20 (launch 2.5 s, 5 s; README, "Not done yet" in "Tuning"): AD -0.083,
0.0133, 1.018; the quotients of `step_length` agree to 0.5-1% at h = 1e-4 and 1e-5, those of
`time_in_air` never, and the touch-down counts differ even at h = 1e-6.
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

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import newtonjax as nj  # noqa: E402
import tuning  # noqa: E402
from controllers.walking import hand_set_params, walking_program  # noqa: E402

NAMES = ("time_in_air", "balance_kp", "step_length")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--launch-time", type=float, default=2.5)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--steps", default="1e-3,1e-4,1e-5,1e-6", help="difference steps h, comma-separated")
    args = ap.parse_args(argv)

    prog = walking_program(nj.load_model("biped"))
    space = tuning.ParamSpace(hand_set_params(launch_time=args.launch_time), [tuning.Bounded(n) for n in NAMES])
    scenario = tuning.Scenario(prog, int(round(args.seconds / 1e-3)), 1e-3)

    def f(z):
        traj = scenario.run(space.params(z)).traj
        return jnp.stack([traj.pos[-1, 0, 0], jnp.sum(traj.touchdown).astype(float)])

    z0 = space.unconstrained(space.base)  # the base with every leaf a float64 array
    E = jnp.eye(len(NAMES))
    t0 = time.perf_counter()
    values, J = jax.jit(jax.vmap(lambda v, z: jax.jvp(f, (z,), (v,)), in_axes=(0, None)))(E, z0)
    x_end, events = float(values[0, 0]), int(values[0, 1])
    ad = np.asarray(J)[:, 0]
    print(f"launch {args.launch_time} s, {args.seconds} s: pelvis x {x_end:.9f} m, {events} touch-down slot events "
          f"({time.perf_counter() - t0:.0f} s)")
    print("AD  " + "  ".join(f"{n} {d:+.5e}" for n, d in zip(NAMES, ad)))
    fj = jax.jit(f)
    for h in (float(s) for s in args.steps.split(",")):
        parts = []
        for i, name in enumerate(NAMES):
            vp, vm = np.asarray(fj(z0 + h * E[i])), np.asarray(fj(z0 - h * E[i]))
            fd = (vp[0] - vm[0]) / (2 * h)
            rel = abs(fd - ad[i]) / max(abs(ad[i]), 1e-300)
            parts.append(f"{name} {fd:+.5e} (rel. {rel:.1e}; events {vp[1]:.0f}/{vm[1]:.0f})")
        print(f"h {h:g}: " + "  ".join(parts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
