"""Where the walking step's time goes (issue 9): the controller, the assembly, the KKT
solves of the contact passes, the touch-down steps and the recording.

A profiler's per-operation overhead misleads at this size (a 130 x 130 LU looks dominated
by its pivot loop under one), so everything is timed here as compiled code: the walk is
rolled out once with every step's state kept, then a stage runs over those states in one
jitted `jax.lax.map` (the states in turn, inside one compiled loop, every output used),
and its time per state is the run's time over the count, less the same loop doing
nothing. The stages are the library's own functions, called as `Program.step` calls them:
`Program.evaluate` (the machines at the step's start), `pass_inputs` (kinematics, rows,
cost, the elimination of the accelerations, the contact rows mapped: what every pass of a
step shares), and `newtonjax.step` with the contact step, on the states the machines left.

Stages timed apart do not add up (the compiler shares work between them inside a step),
so the solves' cost is measured inside the step: the steps without a touch-down are
grouped by how many KKT solves their passes ran (counted by running the step once more
with a callback in `_solve_pass`: each solve the compiled code really runs), each group's
step is timed, and a line through the groups gives the cost of one more solve and the
step's fixed part. (The groups' weighted mean came out 15-19% above the core step timed
over the walk's states in their own order, and the increments are uneven: the later
solves run inside the `while_loop` of the later passes. The fit is a guide, not a split
that adds up; the summary's remainders say by how much it does not.) Touch-down steps
(isolation, the impact's solves, the machines at the event, the rest of the step's solves)
are timed on their own. The rollout as `newtonjax
walk` runs it (1000-step chunks, every step recorded) gives the total.

    .venv/bin/python benchmarks/profile_step.py [--seconds 20] [--repeats 5] [--json FILE]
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

import importlib.util  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import newtonjax._events as events  # noqa: E402
from controllers.biped_run import setup, traced_params  # noqa: E402
from controllers.walking import WalkParams  # noqa: E402
from newtonjax._output import save_json  # noqa: E402
from newtonjax._step import step as core_step  # noqa: E402

# benchmarks/ is off the path (its controllers.py): reach _common by its path, as run.py does.
_spec = importlib.util.spec_from_file_location("_bench_common", os.path.join(_here, "_common.py"))
common = importlib.util.module_from_spec(_spec)
sys.modules["_bench_common"] = common
_spec.loader.exec_module(common)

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


def _mapped(fn):
    """`fn` over a stack of inputs in one compiled loop, every output used."""
    return jax.jit(lambda xs: jax.lax.map(lambda x: _total(fn(x)), xs))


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
    ap.add_argument("--repeats", type=int, default=5, help="rounds (every stage once a round)")
    ap.add_argument("--count-sample", type=int, default=2000,
                    help="steps without a touch-down (evenly spaced) whose solves are counted")
    ap.add_argument("--per-bucket", type=int, default=2000,
                    help="states timed per group (drawn with repetition; each call has a fixed cost, so "
                    "small groups read slow)")
    ap.add_argument("--stride", type=int, default=4, help="time every stride-th state of the walk")
    ap.add_argument("--min-group", type=int, default=20, help="smallest group of steps timed")
    ap.add_argument("--kkt-size", type=int, default=130, help="size of the LU solve timed for scale")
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

    def nothing(st):
        return st.t + 1.0

    r, m = args.repeats, args.per_bucket
    rng = np.random.default_rng(0)
    every = take(states, np.arange(0, n, args.stride))  # an even sample of the walk's steps
    every_ev = take(evaluated, np.arange(0, n, args.stride))
    ne_sample = take(evaluated, ne_idx[:: args.stride])

    # The steps without a touch-down grouped by how many KKT solves their passes ran,
    # counted by running the step once more with a callback in `_solve_pass`.
    sample = ne_idx[np.linspace(0, len(ne_idx) - 1, min(args.count_sample, len(ne_idx))).astype(int)]
    t0 = time.perf_counter()
    solves_ne = count_solves(program, params, take(evaluated, sample))
    solves_ev = count_solves(program, params, take(evaluated, ev_idx)) if len(ev_idx) else np.zeros(0, int)
    print(f"solves counted in {time.perf_counter() - t0:.1f} s")
    groups = {int(c): sample[solves_ne == c] for c in sorted(set(solves_ne.tolist()))
              if np.sum(solves_ne == c) >= args.min_group}

    def draw(idx):
        return take(evaluated, rng.choice(idx, m, replace=len(idx) < m))

    def case(fn, xs):  # `fn` (a `_mapped` stage) over the stack `xs`, timed per element
        return common.Case(common.timed_call(lambda: fn(xs)), jax.tree.leaves(xs)[0].shape[0])

    core_map = _mapped(core)  # one compile per input shape
    n_kkt = int(args.kkt_size)
    K = jnp.asarray(rng.normal(size=(m, n_kkt, n_kkt)) + n_kkt * np.eye(n_kkt))
    chunk = min(1000, n)
    n_chunks = max(1, n // chunk)
    roll = jax.jit(lambda s, p: program.rollout(s, chunk, DT, p))
    st0 = program.init_state(params)

    def walk():
        st = st0
        for _ in range(n_chunks):
            st = roll(st, params)[0]
        return st.t

    cases = {
        "rollout (as `newtonjax walk`)": common.Case(common.timed_call(walk), n_chunks * chunk),
        "loop": case(_mapped(nothing), every),
        "Program.step": case(_mapped(lambda st: program.step(st, DT, params)), every),
        "controller": case(_mapped(after_machines), every),
        "core step": case(core_map, every_ev),
        "assembly": case(_mapped(assembly), ne_sample),
        f"one {n_kkt} x {n_kkt} LU solve alone": case(_mapped(lambda a: jnp.linalg.solve(a[0], a[1])),
                                                     (K, jnp.ones((m, n_kkt)))),
    }
    for c, idx in groups.items():
        cases[f"core step, {c} solves"] = case(core_map, draw(idx))
    if len(ev_idx):
        cases["core step, touch-down"] = case(core_map, draw(ev_idx))
    # Every stage once (compile), then rounds of all of them in turn, so that the machine's
    # drifting speed (this VM's runs scatter by up to 2x) falls on all of them alike.
    print(f"timing {len(cases)} stages: a compile each, then {r} rounds")
    timed = common.interleave(cases, r)
    loop = timed["loop"]["median_s"] / timed["loop"]["work"] * 1e6
    net = {k: (0.0 if k in ("loop", "rollout (as `newtonjax walk`)") else loop) for k in timed}
    us = {k: v["median_s"] / v["work"] * 1e6 - net[k] for k, v in timed.items()}
    spread = {k: [v["min_s"] / v["work"] * 1e6 - net[k], v["max_s"] / v["work"] * 1e6 - net[k]]
              for k, v in timed.items()}
    cs = np.array(list(groups), float)
    ts = np.array([us[f"core step, {c} solves"] for c in groups])
    per_solve, fixed = np.polyfit(cs, ts, 1) if len(cs) > 1 else (float("nan"), float(ts[0]))
    core_ev = us.get("core step, touch-down", float("nan"))
    print(f"\nper step, µs, median [min, max] of {r} rounds (compiled maps over the walk's states, "
          f"loop overhead {us['loop']:.1f} µs taken off):")
    for k in cases:
        extra = f"  ({len(groups[int(k.split()[2])])} of {len(sample)} counted steps)" if k.endswith("solves") else ""
        print(f"  {k:36s} {us[k]:8.1f}  [{spread[k][0]:.1f}, {spread[k][1]:.1f}]{extra}")
    print(f"  fit through the groups: {fixed:.0f} + {per_solve:.0f} x solves; touch-down steps "
          f"{solves_ev.mean() if len(ev_idx) else float('nan'):.1f} solves")
    f_ev = len(ev_idx) / n
    n_ne = float(solves_ne.mean())
    core_ne = fixed + per_solve * n_ne
    extra_ev = f_ev * (core_ev - core_ne) if len(ev_idx) else 0.0
    solves = (1 - f_ev) * per_solve * n_ne
    share = {
        "controller (the machines at the step's start)": us["controller"],
        "assembly (kinematics, rows, cost, elimination; once per step)": us["assembly"],
        f"KKT solves of the contact passes ({n_ne:.2f} a step, {per_solve:.0f} µs each)": solves,
        "remainder of the core step (mode updates, end gaps, event test; < 0: the parts overlap)":
            us["core step"] - us["assembly"] - solves - extra_ev,
        f"touch-down steps, beyond an ordinary step ({len(ev_idx)} of {n} steps)": extra_ev,
        "remainder: Program.step's blow-up guard, the recording, the scan":
            us["rollout (as `newtonjax walk`)"] - us["controller"] - us["core step"],
    }
    print("\nwhere an average step's time goes:")
    total = us["rollout (as `newtonjax walk`)"]
    for k, v in share.items():
        print(f"  {k:80s} {v:8.1f} µs  {100 * v / total:5.1f}%")
    if args.json:
        save_json(args.json, {
            "seconds": args.seconds, "n_steps": n, "touchdown_steps": int(len(ev_idx)),
            "us_per_step": us, "us_min_max": spread, "solves_per_step": {"no_touchdown": n_ne,
                                                   "touchdown": float(solves_ev.mean()) if len(ev_idx) else None},
            "core_by_solves_us": {str(c): us[f"core step, {c} solves"] for c in groups},
            "counted_steps_by_solves": {str(c): int(len(idx)) for c, idx in groups.items()},
            "core_fit_us": {"fixed": float(fixed), "per_solve": float(per_solve)},
            "core_touchdown_us": core_ev,
            "share_us": share, "machine": common.machine_info(),
        }, force=args.force)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
