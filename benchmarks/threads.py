"""XLA's intra-op thread pool and newtonjax's steps: one thread against as many as there
are cores (XLA's default).

XLA's CPU runtime runs the kernels of a compiled step as a dataflow graph on its intra-op
thread pool, sized by `PJRT_NPROC` (else `NPROC`, else the cores this process may use).
Handing small kernels between threads costs time; running independent ones side by side
saves it, so which wins depends on the program. The pool is created with JAX's CPU
client, once per process, so each setting runs in a child process of its own. The
children alternate (one thread, all cores, one thread, ...) so that load from other
processes falls on both alike; they share a compilation cache, so after the first round
they load their programs instead of compiling them.

Each child times, after a warm-up call, `--repeats` calls of each scene and reports the
median microseconds per step and a digest of the motion (every recorded array's bytes):

- `tree9`: the passive 9-body floating tree, `nj.rollout`, 1000 steps (issue 9's scene);
- `biped`: the biped standing on the floor with contact, `nj.rollout`, 1000 steps;
- `controller`: issue 4's program on the tree (20 slots, 11 rows on, a machine switching
  phases; `benchmarks/controllers.py`'s (b)), 1000 steps;
- `walk`: the walking program with the default parameters, 300 steps from its start.

The parent checks that the two settings' digests agree (the thread count must not change
the motion) and prints per scene the median [min, max] over rounds of each setting and
the ratio of all cores to one thread, paired per round.

    .venv/bin/python benchmarks/threads.py [--rounds 3] [--repeats 5] [--scenes tree9,walk] [--json FILE]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
# This folder's controllers.py would shadow the `controllers` package: the root first.
_here = str(ROOT / "benchmarks")
sys.path[:] = [str(ROOT), _here] + [p for p in sys.path if os.path.abspath(p or ".") not in (_here, str(ROOT))]

import _common as common  # noqa: E402  (after the root: it must not shadow the packages)

SCENES = ("tree9", "biped", "controller", "walk")
DT = 1e-3


def _digest(tree) -> str:
    import jax
    import numpy as np
    h = hashlib.sha256()
    for leaf in jax.tree.leaves(tree):
        h.update(np.asarray(leaf).tobytes())
    return h.hexdigest()[:16]


def _scene(name: str):
    """`(call, n_steps)`: `call()` runs the scene once and returns its outputs."""
    import jax.numpy as jnp

    import newtonjax as nj
    if name in ("tree9", "biped"):
        model = nj.load_model(name)
        state = nj.init_state(model)
        return (lambda: nj.rollout(model, state, 1000, DT)), 1000
    if name == "controller":
        import importlib.util
        spec = importlib.util.spec_from_file_location("bench_controllers", ROOT / "benchmarks" / "controllers.py")
        bench = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(bench)
        model = nj.load_model("tree9")
        prog, params = bench.program_for(model, with_q=False), bench.bench_params()
        state = bench.at_rest(prog.init_state())
        return (lambda: prog.rollout(state, 1000, DT, params)), 1000
    if name == "walk":
        import jax
        from controllers.walking import WalkParams, walking_program
        model = nj.load_model("biped")
        prog = walking_program(model)
        params = jax.tree.map(lambda v: jnp.asarray(v, float), WalkParams())
        state = prog.init_state(params)
        return (lambda: prog.rollout(state, 300, DT, params)), 300
    raise ValueError(f"unknown scene {name!r}; scenes: {', '.join(SCENES)}")


def child(scenes: list[str], repeats: int) -> dict:
    """Time the scenes in this process (its thread setting) and return the figures."""
    import jax

    import newtonjax as nj
    nj.enable_compile_cache()
    out = {}
    for name in scenes:
        call, n = _scene(name)
        t0 = time.perf_counter()
        res = jax.block_until_ready(call())
        first = time.perf_counter() - t0
        timed = common.timed_call(call)
        runs = common.summarize([timed() for _ in range(repeats)], n)
        out[name] = {"us_per_step": 1e6 * runs["median_s"] / n, "first_call_s": first, "digest": _digest(res)}
    return out


SETTINGS = ("one thread", "all cores")


def _env(setting: str, cache: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PJRT_NPROC", "NPROC")}
    env["PJRT_NPROC"] = "1" if setting == "one thread" else str(len(os.sched_getaffinity(0)))
    env["NEWTONJAX_CACHE_DIR"] = cache
    env.setdefault("JAX_PLATFORMS", "cpu")
    return env


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3, help="child processes per setting (default 3)")
    ap.add_argument("--repeats", type=int, default=5, help="timed calls per scene in each child (default 5)")
    ap.add_argument("--scenes", default=",".join(SCENES), help=f"comma-separated, of {', '.join(SCENES)}")
    ap.add_argument("--json", help="also write the results here")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    scenes = [s for s in args.scenes.split(",") if s]
    bad = [s for s in scenes if s not in SCENES]
    if bad or not scenes:
        ap.error(f"--scenes: unknown {bad}; scenes: {', '.join(SCENES)}")
    if args.rounds < 1 or args.repeats < 1:
        ap.error("--rounds and --repeats must be at least 1")
    if args.child:
        print(json.dumps(child(scenes, args.repeats)))
        return 0

    cores = len(os.sched_getaffinity(0))
    print(f"threads: {', '.join(scenes)}; one thread against {cores} (all cores), {args.rounds} rounds "
          f"of {args.repeats} timed calls", flush=True)
    rounds = {s: [] for s in SETTINGS}
    with tempfile.TemporaryDirectory() as cache:
        for r in range(args.rounds):
            for setting in SETTINGS:
                cmd = [sys.executable, __file__, "--child", "--scenes", ",".join(scenes), "--repeats", str(args.repeats)]
                p = subprocess.run(cmd, env=_env(setting, cache), capture_output=True, text=True, cwd=ROOT)
                if p.returncode != 0:
                    print(p.stderr[-3000:], file=sys.stderr)
                    print(f"threads: the child for '{setting}' failed (exit {p.returncode})", file=sys.stderr)
                    return 1
                res = json.loads(p.stdout.strip().splitlines()[-1])
                rounds[setting].append(res)
                print(f"  round {r + 1}, {setting}: "
                      + ", ".join(f"{k} {v['us_per_step']:.1f} us" for k, v in res.items()), flush=True)

    same = {s: len({res[s]["digest"] for st in SETTINGS for res in rounds[st]}) == 1 for s in scenes}
    table = {}
    for s in scenes:
        row = {}
        for st in SETTINGS:
            us = [res[s]["us_per_step"] for res in rounds[st]]
            row[st] = {"median_us": statistics.median(us), "min_us": min(us), "max_us": max(us)}
        ratios = [a[s]["us_per_step"] / b[s]["us_per_step"] for a, b in zip(rounds["all cores"], rounds["one thread"])]
        row["all_over_one"] = {"median": statistics.median(ratios), "min": min(ratios), "max": max(ratios)}
        row["same_motion"] = same[s]
        table[s] = row
    print(f"\n| scene | one thread, us/step | all {cores} cores, us/step | all / one (paired) | same motion |")
    print("|---|---|---|---|---|")
    for s, row in table.items():
        one, all_, rat = row["one thread"], row["all cores"], row["all_over_one"]
        print(f"| {s} | {one['median_us']:.1f} [{one['min_us']:.1f}, {one['max_us']:.1f}] "
              f"| {all_['median_us']:.1f} [{all_['min_us']:.1f}, {all_['max_us']:.1f}] "
              f"| {rat['median']:.2f}x [{rat['min']:.2f}, {rat['max']:.2f}] | {'yes' if row['same_motion'] else 'NO'} |")
    if args.json:
        meta = common.machine_info() | {"rounds": args.rounds, "repeats": args.repeats}
        common.write_json(args.json, {"meta": meta, "scenes": table, "rounds": rounds})
        print(f"wrote {args.json}")
    return 0 if all(same.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
