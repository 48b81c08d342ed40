"""Core simulator benchmark: newtonjax rollouts against MuJoCo (C) on the same models.

Everything runs on the CPU, in one process, so the ratios compare like with like:

- newtonjax: `nj.rollout` (one jitted `lax.scan`, recording the trajectory). Compile time
  is the first call minus the median of the later ones; run time is the median (with min
  and max) of `--repeats` calls after compilation.
- MuJoCo: a Python loop of `mujoco.mj_step`, and `mujoco.rollout` (the C loop, which also
  records the state every step), with the matching integrator (semi-implicit Euler or
  RK4). "compile" for MuJoCo is `MjModel.from_xml_string`.

Models (dt = 1 ms, gravity on, no contact): the double pendulum, a 5-link chain on ball
joints, and a 9-body floating tree of the biped's size (torso 57.6 kg; legs thigh 8.5 kg,
shank 3.95 kg, foot 1.0 kg, toe 0.23 kg; spherical hips, revolute knees, universal
ankles, revolute toes) moving as one rigid motion at t = 0.

Run from the repository root:

    PYTHONPATH=. python benchmarks/core.py [--quick] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import newtonjax as nj  # noqa: E402
from newtonjax import ModelSpec  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "tests"))
from mujoco_helpers import (  # noqa: E402
    MujocoOracle,
    axis_angle_quat,
    biped_tree_spec,
    box_inertia,
    double_pendulum_spec,
    quat_mul,
    rod_chain_spec,
)

DT = 1e-3
MJ_INTEGRATOR = {"euler": "Euler", "rk4": "RK4"}


# --- models ---------------------------------------------------------------------------

def chain5_spec() -> ModelSpec:
    """Five 0.36 m, 0.9 kg links on ball joints from the origin, released from rest laid
    out horizontally and fanned a little about the vertical (so the motion is 3D)."""
    down_to_x = axis_angle_quat([0, 1, 0], -np.pi / 2)  # body z (up the link) -> world -x
    rots = [quat_mul(axis_angle_quat([0, 0, 1], 0.15 * i), down_to_x) for i in range(5)]
    inertia = box_inertia(0.9, (0.06, 0.06, 0.36))
    return rod_chain_spec("chain5", "spherical", rots, masses=[0.9] * 5, lengths=[0.36] * 5,
                          inertias=[inertia] * 5)


# --- timing ---------------------------------------------------------------------------

def _summary(runs, n_steps):
    med = statistics.median(runs)
    return dict(run_s=med, run_min_s=min(runs), run_max_s=max(runs), steps_per_s=n_steps / med,
                us_per_step=1e6 * med / n_steps)


def time_newtonjax(spec, n_steps, integrator, repeats):
    model = nj.build_model(spec)
    state = nj.init_state(model)

    def call():
        t0 = time.perf_counter()
        final, traj = jax.block_until_ready(nj.rollout(model, state, n_steps, DT, integrator=integrator))
        return time.perf_counter() - t0, traj

    first, traj = call()
    runs = [call()[0] for _ in range(repeats)]
    out = _summary(runs, n_steps)
    out["compile_s"] = first - out["run_s"]
    # A rollout that blew up would time NaN arithmetic: say so next to the numbers.
    out["finite"] = bool(np.isfinite(np.asarray(traj.pos)).all())
    out["max_constraint_error"] = float(np.max(traj.constraint_error))
    return out


def mujoco_step_overhead(n_steps=20000):
    """Seconds per `mj_step` of an empty model from Python: MuJoCo's floor on these sizes."""
    m = mujoco.MjModel.from_xml_string("<mujoco/>")
    d = mujoco.MjData(m)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        mujoco.mj_step(m, d)
    return (time.perf_counter() - t0) / n_steps


def time_mujoco(spec, n_steps, integrator, repeats):
    oracle = MujocoOracle(spec, DT, MJ_INTEGRATOR[integrator])
    qvel = oracle.qvel_from_spec()
    t0 = time.perf_counter()
    m = mujoco.MjModel.from_xml_string(oracle.xml)
    compile_s = time.perf_counter() - t0
    d = mujoco.MjData(m)

    def reset():
        mujoco.mj_resetData(m, d)
        d.qvel[:] = qvel
        mujoco.mj_forward(m, d)

    loop_runs = []
    for _ in range(repeats):
        reset()
        t0 = time.perf_counter()
        for _ in range(n_steps):
            mujoco.mj_step(m, d)
        loop_runs.append(time.perf_counter() - t0)
    loop = {**_summary(loop_runs, n_steps), "compile_s": compile_s}

    roll = None
    try:
        from mujoco import rollout
    except ImportError:
        return loop, roll
    reset()
    spec_full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    x0 = np.zeros(mujoco.mj_stateSize(m, spec_full))
    mujoco.mj_getState(m, d, x0, spec_full)
    rollout.rollout(m, d, x0[None], nstep=n_steps)  # warm-up (allocations, thread pool)
    roll_runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        rollout.rollout(m, d, x0[None], nstep=n_steps)
        roll_runs.append(time.perf_counter() - t0)
    roll = {**_summary(roll_runs, n_steps), "compile_s": compile_s}
    return loop, roll


# --- main -----------------------------------------------------------------------------

def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true",
                        help="short horizons, semi-implicit Euler only, 3 repeats (under a minute)")
    parser.add_argument("--repeats", type=int, default=None, help="timed runs after compilation (>= 3)")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args(argv)
    repeats = max(3, args.repeats or (3 if args.quick else 5))
    integrators = ("euler",) if args.quick else ("euler", "rk4")
    # (name, spec, simulated seconds): 20 s for the tree in the full run.
    cases = [("double_pendulum", double_pendulum_spec(np.pi / 2, 0.0), 2.0 if args.quick else 10.0),
             ("chain5", chain5_spec(), 2.0 if args.quick else 10.0),
             ("tree9", biped_tree_spec(), 5.0 if args.quick else 20.0)]

    rows = []
    for name, spec, seconds in cases:
        n_steps = int(round(seconds / DT))
        for integ in integrators:
            ours = time_newtonjax(spec, n_steps, integ, repeats)
            loop, roll = time_mujoco(spec, n_steps, integ, repeats)
            base = dict(model=name, n_bodies=len(spec.bodies), integrator=integ, dt=DT, n_steps=n_steps,
                        sim_seconds=seconds)
            rows.append({**base, "engine": "newtonjax", **ours,
                         "ratio_vs_mj_step": ours["us_per_step"] / loop["us_per_step"],
                         "ratio_vs_mj_rollout": None if roll is None else ours["us_per_step"] / roll["us_per_step"]})
            rows.append({**base, "engine": "mujoco mj_step loop", **loop})
            if roll is not None:
                rows.append({**base, "engine": "mujoco.rollout", **roll})
            print(f"  done {name} {integ}", file=sys.stderr, flush=True)

    meta = dict(jax=jax.__version__, mujoco=mujoco.__version__, device=str(jax.devices()[0]),
                cpu_count=os.cpu_count(), python=platform.python_version(), machine=platform.machine(),
                quick=args.quick, repeats=repeats, mj_step_empty_model_us=1e6 * mujoco_step_overhead())
    print(f"\nnewtonjax benchmark, CPU ({meta['cpu_count']} cores), jax {meta['jax']}, mujoco {meta['mujoco']}, "
          f"dt = {DT * 1e3:g} ms, median of {repeats} runs after compilation; mj_step of an empty model: "
          f"{meta['mj_step_empty_model_us']:.2f} us\n")
    print("| model | bodies | integrator | steps | engine | compile (s) | run (s) median [min, max] "
          "| steps/s | us/step | newtonjax / mj_step | newtonjax / mujoco.rollout |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if r.get("finite") is False:
            print(f"WARNING: newtonjax {r['model']} {r['integrator']} produced non-finite positions", file=sys.stderr)
        ratio = lambda k: "" if r.get(k) is None else f"{r[k]:.0f}x"  # noqa: E731
        print(f"| {r['model']} | {r['n_bodies']} | {r['integrator']} | {r['n_steps']} | {r['engine']} "
              f"| {r['compile_s']:.3f} | {r['run_s']:.4f} [{r['run_min_s']:.4f}, {r['run_max_s']:.4f}] "
              f"| {r['steps_per_s']:,.0f} | {r['us_per_step']:.2f} | {ratio('ratio_vs_mj_step')} "
              f"| {ratio('ratio_vs_mj_rollout')} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dict(meta=meta, results=rows), f, indent=2)
        print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()
