"""Control-algorithm benchmark (issue 4): what carrying the slot table costs per step.

On the `tree9` model (9 bodies, the biped's size, floating, no contact), released at rest
(falling freely), dt = 1 ms:

- (a) no controller: `newtonjax.rollout` with no equations (physics alone);
- (b) a `controllers.Program` with 20 equation slots, 7 of them on (11 control rows, as
  many as the paper's SWING phase): orientation PD of the torso (3), joint-angle PDs on
  both knees (1 + 1), both ankles (2 + 2) and both toes (1 + 1). Off (13 slots): hips
  (3 + 3), thighs', shanks' and feet's orientations (6 x 3), both heels' quintics (3 + 3),
  torso position (3), COM acceleration (3), torso acceleration (6). A machine toggles between two phases
  every `phase` seconds, re-targeting the knees (so predicates and actions run each step);
- (a1), (a2), (a3): where (b)'s cost goes: (b)'s equations in the core step without the
  machines, only the 7 that are on (a1), the whole table with 13 slots off (a2), and that
  table capped at the 11 rows the machine can have on at once (a3, `Program.step_equations`,
  what (b) solves with: the 13 off slots are still evaluated, but only 11 slot rows are
  factorised);
- (b0) (b)'s program built without the 13 slots that stay off (its machine and its 7
  equations alone): what (b) would cost if carrying the 13 off slots cost nothing, so
  (b0) / (a) is the floor the table's handling can approach with these equations and
  this machine;
- (c) as (b) plus Figure 8's quadratic (sum of |a_i|^2 + |alpha_i|^2 over all bodies),
  which takes the solve from the range-space Cholesky to the KKT LU.

Both rollouts record a trajectory every step (`Program.rollout` also records the machine
states). Compile time is the first call minus the median of the later ones; run time is
the median of `--repeats` calls, the three variants timed in turn so drifting machine
load hits them alike. The issue's target: (b) / (a) <= 1.5.

Run from the repository root:

    .venv/bin/python benchmarks/controllers.py [--quick] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import platform
import statistics
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# This file is named like the package it measures: put the repository root, not this
# folder, first on the path so `import controllers` finds the package.
sys.path[0] = str(pathlib.Path(__file__).resolve().parent.parent)

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import controllers as C
import newtonjax as nj
from newtonjax import COM, BodyAccelerations, Point

DT = 1e-3


class BenchParams(eqx.Module):
    knee: jax.Array  # rad, from the t = 0 pose
    knee_alt: jax.Array
    horizon: jax.Array  # s, every PD's delta_time
    torso_quat: jax.Array  # wxyz
    phase: jax.Array  # s between re-targetings


def bench_params() -> BenchParams:
    a = np.deg2rad(-5.0) / 2  # torso pitched 5 degrees about y
    return BenchParams(*(jnp.asarray(v, float) for v in (0.3, 0.1, 0.2, (np.cos(a), 0.0, np.sin(a), 0.0), 0.1)))


def program_for(model: nj.Model, with_q: bool, off_slots: bool = True) -> C.Program:
    """The (b) / (c) algorithm: 20 slots, 11 rows on (without the 13 off slots: (b0))."""
    ctl = C.Controller(model)
    sides = ("left", "right")
    off = [C.set_angle_with_pd(f"{s}-hip", f"{s}_hip") for s in sides]
    off += [C.orient_with_pd(f"{s}-{b}-orient", f"{s}_{b}") for s in sides for b in ("thigh", "shank", "foot")]
    off += [C.move_to_target(f"{s}-heel", Point(f"{s}_foot", (-0.1, 0.0, -0.03))) for s in sides]
    off += [C.position_with_pd("torso-pos", Point("torso")), C.accelerate("com-accel", COM()),
            C.accelerate("torso-accel", BodyAccelerations(("torso",)))]
    for eq in off if off_slots else ():
        ctl.equation(eq)
    knees = [C.set_angle_with_pd(f"{s}-knee", f"{s}_knee") for s in sides]
    others = ([C.orient_with_pd("torso-orient", "torso")]
              + [C.set_angle_with_pd(f"{s}-{j}", f"{s}_{j}") for s in sides for j in ("ankle", "toe")])
    if with_q:
        ctl.quadratic("Q", BodyAccelerations(), 1.0)
    machine = ctl.machine("phases", initial="START")
    horizon = {"horizon": lambda c: c.params.horizon}
    machine.transition("START", "A", C.TRUE, [
        *[C.add_equation(k, target=lambda c: c.params.knee, **horizon) for k in knees],
        C.add_equation(others[0], target=lambda c: c.params.torso_quat, **horizon),
        *[C.add_equation(e, **horizon) for e in others[1:]],  # hold the t = 0 angles
    ])
    after = C.after(lambda c: c.params.phase)
    machine.transition("A", "B", after, [C.set_data(k.name, target=lambda c: c.params.knee_alt) for k in knees])
    machine.transition("B", "A", after, [C.set_data(k.name, target=lambda c: c.params.knee) for k in knees])
    program = ctl.build()
    assert len(program.equations.slots) == (20 if off_slots else 7), len(program.equations.slots)
    return program


def at_rest(state):
    """The state with every body at rest (the model starts spinning: holding the torso's
    orientation would then wind the legs up, and the rows would drift toward infeasible)."""
    b = state.bodies
    return eqx.tree_at(lambda s: (s.bodies.vel, s.bodies.omega), state, (0 * b.vel, 0 * b.omega))


def _timer(fn):
    def call():
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        return time.perf_counter() - t0, out
    return call


def _summary(runs, first, n_steps):
    med = statistics.median(runs)
    return {"compile_s": first - med, "run_s": med, "run_min_s": min(runs), "run_max_s": max(runs),
                "us_per_step": 1e6 * med / n_steps}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="1 s simulated, 3 repeats")
    parser.add_argument("--repeats", type=int, default=None, help="timed runs after compilation (>= 3)")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args(argv)
    repeats = max(3, args.repeats or (3 if args.quick else 7))
    seconds = 1.0 if args.quick else 5.0
    n_steps = round(seconds / DT)

    model = nj.load_model("tree9")
    params = bench_params()
    base_state = at_rest(nj.init_state(model))
    progs = {"b": program_for(model, with_q=False), "b0": program_for(model, with_q=False, off_slots=False),
             "c": program_for(model, with_q=True)}
    calls = {"a": _timer(lambda: nj.rollout(model, base_state, n_steps, DT))}
    # Where (b)'s cost goes: the same equations in the core without the machines, first
    # only the 7 that are on, then the whole 20-slot table (13 off); data as (b) sets it.
    prog_b = progs["b"]
    s1 = prog_b.evaluate(at_rest(prog_b.init_state()), params)
    on = [i for i, a in enumerate(np.asarray(s1.slot_active)) if a]
    es = nj.EquationSystem(model)
    for i in on:
        es.add_slot(prog_b.equations.slots[i])
    eqs_on = es.build()
    s_on = nj.init_state(model, eqs_on, active=[prog_b.equations.slots[i].name for i in on],
                         actuated=list(model.joint_names))
    s_on = at_rest(dataclasses.replace(s_on, slot_data=tuple(s1.slot_data[i] for i in on)))
    calls["a1"] = _timer(lambda: nj.rollout(model, s_on, n_steps, DT, equations=eqs_on, params=params))
    calls["a2"] = _timer(lambda: nj.rollout(model, s1, n_steps, DT, equations=prog_b.equations, params=params))
    calls["a3"] = _timer(lambda: nj.rollout(model, s1, n_steps, DT, equations=prog_b.step_equations, params=params))
    for k, prog in progs.items():
        st = at_rest(prog.init_state())
        calls[k] = _timer(lambda prog=prog, st=st: prog.rollout(st, n_steps, DT, params))

    first, checks = {}, {}
    for k, call in calls.items():
        first[k], out = call()
        traj = out[1]
        checks[k] = {"finite": bool(np.isfinite(np.asarray(traj.pos)).all()),
                         "max_residual": float(np.max(traj.residual)),
                         "max_constraint_error": float(np.max(traj.constraint_error))}
        if k in progs:
            eqs = progs[k].equations
            on = np.asarray(out[0].slot_active)
            checks[k]["rows_on"] = sum(eq.n_rows(model, eqs.layout) for eq, a in zip(eqs.slots, on) if a)
            checks[k]["transitions"] = int(out[0].control.transitions)
    runs = {k: [] for k in calls}
    for _ in range(repeats):
        for k, call in calls.items():
            runs[k].append(call()[0])
    res = {k: {**_summary(runs[k], first[k], n_steps), **checks[k]} for k in calls}
    ratio_b = res["b"]["us_per_step"] / res["a"]["us_per_step"]
    ratio_c = res["c"]["us_per_step"] / res["a"]["us_per_step"]
    ratio_b_min = res["b"]["run_min_s"] / res["a"]["run_min_s"]
    ratio_b0 = res["b0"]["us_per_step"] / res["a"]["us_per_step"]

    meta = {"jax": jax.__version__, "device": str(jax.devices()[0]), "cpu_count": os.cpu_count(),
                "python": platform.python_version(), "machine": platform.machine(), "quick": args.quick,
                "repeats": repeats, "n_steps": n_steps, "dt": DT}
    labels = {"a": "(a) no controller (nj.rollout)",
              "a1": "(a1) core, the 7 equations that are on, no machines",
              "a2": "(a2) core, the 20-slot table (7 on), no machines",
              "a3": f"(a3) as (a2), capped at {prog_b.max_active_rows} rows",
              "b": "(b) Program: 20 slots, 11 rows on",
              "b0": "(b0) (b) without its 13 off slots: 7 slots, 11 rows on",
              "c": "(c) (b) + Figure 8's Q (KKT solve)"}
    print(f"\ncontrollers benchmark, tree9 (9 bodies, no contact), CPU ({meta['cpu_count']} cores), "
          f"jax {meta['jax']}, dt = {DT * 1e3:g} ms, {n_steps} steps, median of {repeats} runs\n")
    print("| variant | compile (s) | run (s) median [min, max] | us/step | / (a) | max residual | notes |")
    print("|---|---|---|---|---|---|---|")
    for k, r in res.items():
        rat = r["us_per_step"] / res["a"]["us_per_step"]
        notes = f"{r['rows_on']} rows on, {r['transitions']} transitions" if k in progs else ""
        if not r["finite"]:
            notes += " NON-FINITE"
        print(f"| {labels[k]} | {r['compile_s']:.2f} | {r['run_s']:.4f} [{r['run_min_s']:.4f}, {r['run_max_s']:.4f}] "
              f"| {r['us_per_step']:.1f} | {rat:.2f}x | {r['max_residual']:.1e} | {notes} |")
    print(f"\n(b) / (a) = {ratio_b:.2f}x of the medians, {ratio_b_min:.2f}x of the fastest runs "
          f"(target <= 1.5x: {'met' if ratio_b <= 1.5 else 'NOT met'}); (b0) / (a) = {ratio_b0:.2f}x "
          f"(the 13 off slots cost nothing); (c) / (a) = {ratio_c:.2f}x")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"meta": meta, "results": res, "ratio_b": ratio_b, "ratio_b_min": ratio_b_min,
                       "ratio_b0": ratio_b0, "ratio_c": ratio_c}, f,
                      indent=2)
        print(f"wrote {args.json}")
    return ratio_b


if __name__ == "__main__":
    main()
