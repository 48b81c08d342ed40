"""Where the walking step's time goes (issue 9): the controller, the assembly, the KKT
solves, the contact passes, the event steps and the recording.

A profiler's per-operation overhead misleads at this size (a 130 x 130 LU looks dominated
by its pivot loop under one), so each stage is timed here as compiled code: the walk is
rolled out once with every step's state kept, then each stage runs over those states in
one jitted `jax.lax.map` (the states in turn, inside one compiled loop), and its time per
state is the run's time over the count, less the same loop doing nothing. The stages are
the library's own functions, called as `Program.step` calls them:

- `step`: `Program.step` (machines, then the simulator step), over every state;
- `controller`: `Program.evaluate`, the machines at the start of the step;
- `core`: `newtonjax.step` with the contact step, on the states the machines left,
  separately for steps without and with a touch-down (the event branch: isolation, the
  impact's solve, the machines at the event time, the rest of the step's solve);
- `assembly`: `pass_inputs` (kinematics, rows, cost, the elimination of the
  accelerations, the contact rows mapped), what every pass of one solve shares;
- `solve`: one pass's KKT solve (`_solve_pass`) under the modes the step settled on;
- `rollout`: `Program.rollout`'s time per step, which adds the recording.

The solves per step are counted by running the core step once more with a callback in
`_solve_pass` (each solve the compiled code really runs, in whichever branch).

    .venv/bin/python benchmarks/profile_step.py [--seconds 20] [--repeats 3] [--json FILE]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _here]  # benchmarks/controllers.py
sys.path.insert(0, os.path.dirname(_here))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import newtonjax._events as events  # noqa: E402
from controllers.biped_run import setup, traced_params  # noqa: E402
from controllers.walking import WalkParams  # noqa: E402
from newtonjax._output import save_json  # noqa: E402
from newtonjax._step import step as core_step  # noqa: E402

DT = 1e-3


def collect(program, params, n):
    """The state before each of `n` steps, and each step's touch-downs (any slot)."""
    def body(st, _):
        new, info = program.step(st, DT, params)
        return new, (st, jnp.any(info.touchdown))

    st0 = program.init_state(params)
    _, (states, touched) = jax.jit(lambda s, p: jax.lax.scan(body, s, None, length=n))(st0, params)
    return states, np.asarray(touched)


def take(tree, idx):
    return jax.tree.map(lambda a: a[idx], tree)


def _total(tree):
    """One number that depends on every output of a stage, so that none of it is left out
    of the compiled code as unused (and the map's output stays small)."""
    return sum(jnp.sum(jnp.asarray(a, float)) for a in jax.tree.leaves(tree))


def timed(fn, xs, repeats):
    """Seconds per element of `lax.map(fn, xs)` (median of `repeats` runs after a first,
    compiling one), and the compile-and-first-run time. Every output of `fn` is used."""
    run = jax.jit(lambda xs: jax.lax.map(lambda x: _total(fn(x)), xs))
    t0 = time.perf_counter()
    jax.block_until_ready(run(xs))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(run(xs))
        times.append(time.perf_counter() - t0)
    n = jax.tree.leaves(xs)[0].shape[0]
    return float(np.median(times)) / n, first


def count_solves(program, params, states):
    """Solves run by the core step on each state (`_solve_pass` calls that executed)."""
    model, eqs = program.model, program.step_equations
    counts = []
    orig = events._solve_pass

    def counting(model_, fixed, mode, sdir):
        jax.debug.callback(lambda: counts.append(1))
        return orig(model_, fixed, mode, sdir)

    events._solve_pass = counting
    try:
        per = []
        fn = jax.jit(lambda st: core_step(model, st, DT, equations=eqs, params=params,
                                          on_impact=lambda s, hits: program.evaluate(s, params, touchdown=hits))[0].t)
        n = jax.tree.leaves(states)[0].shape[0]
        for i in range(n):
            counts.clear()
            jax.block_until_ready(fn(take(states, i)))
            jax.effects_barrier()
            per.append(len(counts))
    finally:
        events._solve_pass = orig
    return np.array(per)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="walk length whose steps are timed (default 20)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--count-sample", type=int, default=400,
                    help="states (evenly spaced, plus every touch-down step) whose solves are counted")
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args(argv)

    model, program = setup()
    params = traced_params(WalkParams())
    eqs = program.step_equations
    n = int(round(args.seconds / DT))
    t0 = time.perf_counter()
    states, touched = collect(program, params, n)
    print(f"walk of {args.seconds:g} s collected ({n} states, {int(touched.sum())} touch-down steps) "
          f"in {time.perf_counter() - t0:.1f} s")

    def after_machines(st):
        return program.evaluate(st, params, released=st.control.released, fired=st.control.fired)

    evaluated = jax.jit(lambda xs: jax.lax.map(after_machines, xs))(states)
    ev_idx = np.nonzero(touched)[0]
    ne_idx = np.nonzero(~touched)[0]

    def core(st):
        return core_step(model, st, DT, equations=eqs, params=params,
                         on_impact=lambda s, hits: program.evaluate(s, params, touchdown=hits))

    def assembly(st):
        return events.pass_inputs(model, eqs, events._retry(model, st), params, DT)[1]

    def solve(st):
        st = events._retry(model, st)
        _, fixed = events.pass_inputs(model, eqs, st, params, DT)
        return fixed, events._solve_pass(model, fixed, st.contact_mode, st.contact_dir)

    def nothing(st):
        return st.t + 1.0

    r = args.repeats
    rows = {}
    rows["loop"], _ = timed(nothing, states, r)
    rows["step"], c_step = timed(lambda st: program.step(st, DT, params), states, r)
    rows["controller"], _ = timed(after_machines, states, r)
    rows["core, no touch-down"], c_core = timed(core, take(evaluated, ne_idx), r)
    rows["core, touch-down"], _ = (timed(core, take(evaluated, ev_idx), r) if len(ev_idx) else (float("nan"), 0.0))
    rows["assembly"], _ = timed(assembly, take(evaluated, ne_idx), r)
    rows["assembly + 1 solve"], _ = timed(solve, take(evaluated, ne_idx), r)
    loop = rows["loop"]
    us = {k: (v - loop) * 1e6 if k != "loop" else v * 1e6 for k, v in rows.items()}
    us["solve"] = us["assembly + 1 solve"] - us["assembly"]

    # The rollout as `newtonjax walk` runs it (chunks of 1000 steps, recording every step).
    chunk = min(1000, n)
    fn = jax.jit(lambda s, p: program.rollout(s, chunk, DT, p))
    st0 = program.init_state(params)
    jax.block_until_ready(fn(st0, params)[0].t)
    t_roll = []
    for _ in range(r):
        st = st0
        t0 = time.perf_counter()
        for _ in range(max(1, n // chunk)):
            st = fn(st, params)[0]
        jax.block_until_ready(st.t)
        t_roll.append((time.perf_counter() - t0) / (max(1, n // chunk) * chunk))
    us["rollout"] = float(np.median(t_roll)) * 1e6

    # Solves per step, on a sample of the no-touch-down steps and on every touch-down step.
    sample = ne_idx[np.linspace(0, len(ne_idx) - 1, min(args.count_sample, len(ne_idx))).astype(int)]
    solves_ne = count_solves(program, params, take(evaluated, sample))
    solves_ev = count_solves(program, params, take(evaluated, ev_idx)) if len(ev_idx) else np.zeros(0)
    f_ev = len(ev_idx) / n
    mean_solves = (1 - f_ev) * solves_ne.mean() + f_ev * (solves_ev.mean() if len(ev_idx) else 0.0)

    core_mean = (1 - f_ev) * us["core, no touch-down"] + f_ev * (us["core, touch-down"] if len(ev_idx) else 0.0)
    share = {
        "controller (machines at the step's start)": us["controller"],
        "assembly (once per solve set; 3 sets on a touch-down step)": us["assembly"] * (1 + 2 * f_ev),
        "KKT solves (each pass's)": us["solve"] * mean_solves,
        "rest of the core step (mode updates, gaps, isolation, machines at the event)":
            core_mean - us["assembly"] * (1 + 2 * f_ev) - us["solve"] * mean_solves,
        "recording and the scan": us["rollout"] - us["step"],
    }
    print(f"\nper step, µs (lax.map over the walk's states, loop overhead {us['loop']:.1f} µs taken off):")
    for k in ("rollout", "step", "controller", "core, no touch-down", "core, touch-down", "assembly", "solve"):
        print(f"  {k:32s} {us[k]:9.1f}")
    print(f"  solves per step: {solves_ne.mean():.2f} without a touch-down (sample of {len(sample)}, "
          f"max {solves_ne.max()}), {solves_ev.mean() if len(ev_idx) else float('nan'):.2f} with one "
          f"({len(ev_idx)} steps, max {solves_ev.max() if len(ev_idx) else 0}); {mean_solves:.2f} on average")
    print("\nwhere an average step's time goes:")
    total = us["rollout"]
    for k, v in share.items():
        print(f"  {k:78s} {v:8.1f} µs  {100 * v / total:5.1f}%")
    print(f"  {'sum (the rollout per step)':78s} {sum(share.values()):8.1f} µs  (measured {total:.1f})")
    print(f"compile + first run: step {c_step:.1f} s, core {c_core:.1f} s")
    if args.json:
        save_json(args.json, {
            "seconds": args.seconds, "n_steps": n, "touchdown_steps": int(len(ev_idx)),
            "us_per_step": us, "solves_per_step": {"no_touchdown": float(solves_ne.mean()),
                                                   "touchdown": float(solves_ev.mean()) if len(ev_idx) else None,
                                                   "mean": float(mean_solves)},
            "share_us": share, "machine": {"cpu": platform.processor() or platform.machine(),
                                          "cores": os.cpu_count()},
            "versions": {"jax": jax.__version__}, "date": time.strftime("%Y-%m-%d"),
        }, force=args.force)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
