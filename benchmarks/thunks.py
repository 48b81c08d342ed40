"""What a step executes: XLA:CPU thunks per step of the contact benchmark's tree scenes,
attributed to the newtonjax functions that emitted them.

Timings on this VM scatter by 2x from run to run (README, "Contact"), and the contact step's
cost is mostly per-operation overhead: XLA:CPU runs a compiled step as a sequence of thunks
(a fused kernel, a library call, a loop or a branch each), and a thunk of these small sizes
costs about as much to launch as to run. The number of thunks a step executes does not
scatter: it is a property of the compiled program and of which branches the motion takes.

For each scene (the 9-body tree without contact, with 8 sole points and the floor out of
reach, with the soles on the floor: `benchmarks/contact.py`'s scenes), the rollout of
`--steps` steps (2000: the 2 s of `contact.py --quick`) is compiled as rollouts of `--chunk`
steps, run once, then run chunk after chunk under `jax.profiler`; every
thunk the trace records is counted and charged, through its HLO instruction's `op_name`,
to the innermost `--depth` newtonjax functions it came from. Those names come from
`jax.named_scope`s wrapped around the functions of newtonjax's private modules for this
run only (metadata: the computation is the same). A loop or a branch is charged once for
itself and once per thunk it runs.

Run from the repository root:

    PYTHONPATH=. python benchmarks/thunks.py [--steps 2000] [--depth 3] [--json FILE]
"""

from __future__ import annotations

import argparse
import collections
import functools
import glob
import gzip
import importlib
import json
import os
import pkgutil
import re
import sys
import tempfile
import types

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import numpy as np  # noqa: E402

import newtonjax as nj  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import machine_info, write_json  # noqa: E402
from core import DT  # noqa: E402  (core puts tests/ on the path)
from mujoco_helpers import tree_specs  # noqa: E402

#: Trace events that are not thunks of the program: the executor's own spans, Python
#: frames, thread-pool bookkeeping, and the completion marker every thunk also emits.
NOT_THUNKS = ("ThunkExecutor", "$", "ThreadpoolListener", "end: ")


def scope_functions() -> set[str]:
    """Wrap every function of newtonjax's private modules in a `jax.named_scope` of its
    name (in every module that refers to it), so that the compiled program's `op_name`s
    say which function each operation came from. Returns the names wrapped."""
    mods = [importlib.import_module(f"newtonjax.{m.name}") for m in pkgutil.iter_modules(nj.__path__)
            if m.name.startswith("_")]
    wrapped = {}
    for mod in mods:
        for name, f in vars(mod).items():
            if isinstance(f, types.FunctionType) and f.__module__.startswith("newtonjax") and id(f) not in wrapped:
                def scoped(*a, _f=f, _name=name, **k):
                    with jax.named_scope(_name):
                        return _f(*a, **k)
                wrapped[id(f)] = functools.wraps(f)(scoped)
    for mod in mods:
        for name, f in list(vars(mod).items()):
            if isinstance(f, types.FunctionType) and id(f) in wrapped:
                setattr(mod, name, wrapped[id(f)])
    return {f.__name__ for f in wrapped.values()}


def op_names(hlo_text: str) -> dict[str, str]:
    """HLO instruction name -> its `op_name` metadata, from a compiled module's text."""
    return {m.group(1): m.group(2) for m in
            re.finditer(r"^\s*(?:ROOT )?%([\w.\-]+) = .*?op_name=\"([^\"]*)\"", hlo_text, re.M)}


def count_thunks(model, n_steps, chunk, functions, depth):
    """Thunks per step of `n_steps` of `nj.rollout` from the model's initial state, traced
    in rollouts of `chunk` steps (each from where the last ended): the total, and per path
    of the innermost `depth` newtonjax functions (outermost first)."""
    state = nj.init_state(model)
    compiled = jax.jit(lambda s: nj.rollout(model, s, chunk, DT)).lower(state).compile()
    names = op_names(compiled.as_text())
    jax.block_until_ready(compiled(state))
    n_chunks = -(-n_steps // chunk)
    thunks, touchdowns = [], 0
    for _ in range(n_chunks):
        with tempfile.TemporaryDirectory() as tmp:
            with jax.profiler.trace(tmp):
                state, traj = jax.block_until_ready(compiled(state))
            (path,) = glob.glob(os.path.join(tmp, "plugins", "profile", "*", "*.trace.json.gz"))
            with gzip.open(path) as fh:
                events = json.load(fh)["traceEvents"]
        thunks += [e["name"] for e in events if e.get("ph") == "X" and not e["name"].startswith(NOT_THUNKS)]
        touchdowns += int(np.asarray(traj.touchdown[1:]).sum()) if model.n_contacts else 0
    n = n_chunks * chunk
    by_path = collections.Counter()
    for name in thunks:
        scopes = [p for p in names.get(name, "").split("/") if p in functions]
        by_path[" / ".join(scopes[-depth:]) or "(outside any newtonjax function: the scan, copies)"] += 1
    return dict(steps=n, thunks_per_step=len(thunks) / n, touchdowns=touchdowns,
                by_function={k: v / n for k, v in by_path.most_common()})


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=2000, help="steps per scene (rounded up to whole chunks)")
    parser.add_argument("--chunk", type=int, default=500, help="steps per traced rollout (a trace holds at most "
                        "a million events: about 1400 soles steps)")
    parser.add_argument("--depth", type=int, default=3, help="innermost newtonjax functions named per row")
    parser.add_argument("--rows", type=int, default=25, help="rows of the breakdown printed")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args(argv)
    if min(args.steps, args.chunk, args.depth) < 1:
        parser.error("--steps, --chunk and --depth must be at least 1")
    functions = scope_functions()
    free, on_floor, out_of_reach = tree_specs()
    scenes = {"no contact": free, "8 points, floor out of reach": out_of_reach, "8 points, soles on floor": on_floor}
    res = {}
    for label, spec in scenes.items():
        res[label] = count_thunks(nj.build_model(spec), args.steps, args.chunk, functions, args.depth)
        print(f"  done {label}", file=sys.stderr, flush=True)
    base = res["no contact"]["thunks_per_step"]
    n = res["no contact"]["steps"]
    print(f"\nXLA:CPU thunks per step, 9-body tree, the first {n} steps from rest, dt = {DT * 1e3:g} ms "
          f"(jax {jax.__version__})\n")
    print("| scene | thunks / step | / no contact | touch-downs |")
    print("|---|---|---|---|")
    for label, r in res.items():
        print(f"| {label} | {r['thunks_per_step']:.1f} | {r['thunks_per_step'] / base:.2f}x | {r['touchdowns']} |")
    paths = sorted({p for r in res.values() for p in r["by_function"]},
                   key=lambda p: -max(r["by_function"].get(p, 0.0) for r in res.values()))
    print(f"\nPer step, by the innermost {args.depth} newtonjax functions (the {args.rows} largest rows):\n")
    print("| functions | " + " | ".join(res) + " |")
    print("|---|" + "---|" * len(res))
    for p in paths[:args.rows]:
        print(f"| {p} | " + " | ".join(f"{r['by_function'].get(p, 0.0):.1f}" for r in res.values()) + " |")
    if args.json:
        meta = dict(machine_info(), steps=n, chunk=args.chunk, depth=args.depth, dt=DT)
        write_json(args.json, dict(meta=meta, scenes=res))


if __name__ == "__main__":
    main()
