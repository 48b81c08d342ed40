"""Benchmark of the tuning package on the biped's walk (issue 6).

    .venv/bin/python benchmarks/tuning.py [--seconds 5] [--params 4] [--batch 16 64] [--only fwd,rev,...]

Each measurement runs in its own process (so that its peak memory, `ru_maxrss`, is its
own) and reports compile time and run time apart (the second call of the compiled
function):

- `forward`: the loss over the horizon (one rollout);
- `rev`: loss + gradient, reverse mode through the checkpointed rollout (chunks of
  `--checkpoint` steps, each step checkpointed inside);
- `fwd`: loss + gradient, forward mode (`jax.jacfwd`: one tangent per parameter);
- `iteration`: one BFGS iteration of `tuning.tune` (reverse mode);
- `vmap16`, `vmap64`...: the loss of a batch of parameter sets in one vmapped rollout
  (rollouts per second).

Prints one JSON line per measurement and a table; `--json FILE` writes them all.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
PARAMS = ("balance_kp", "balance_kv", "time_in_air", "step_length", "swing_height", "torso_horizon")


def _setup(seconds, n_params, checkpoint):
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    import tuning
    from controllers.biped_run import setup
    from controllers.walking import WalkParams

    _, prog = setup()
    base = jax.tree.map(lambda x: jnp.asarray(x, float), WalkParams())
    space = tuning.ParamSpace(base, [tuning.Bounded(n) for n in PARAMS[:n_params]])
    terms = [tuning.Term("fall", kind="max", scale=0.05, weight=10.0), tuning.Term("speed", target=0.2, scale=0.1),
             tuning.Term("torso_pitch", scale=0.1)]
    n = round(seconds / 1e-3)
    obj = tuning.Objective(tuning.Scenario(prog, n, 1e-3, checkpoint=checkpoint), terms)
    return jax, jnp, tuning, space, obj


def _timed(fn, *args):
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    run = time.perf_counter() - t0
    return first - run, run


def measure(kind: str, seconds: float, n_params: int, checkpoint: int) -> dict:
    """One measurement, in this process."""
    import resource

    jax, _, tuning, space, obj = _setup(seconds, n_params, checkpoint)
    z = space.unconstrained(space.base)
    loss = (lambda zz: obj.loss(space.params(zz))[0])
    out = {"kind": kind, "seconds": seconds, "n_params": n_params, "checkpoint": checkpoint}
    if kind == "forward":
        plain = tuning.Objective(tuning.Scenario(obj.scenario.program, obj.scenario.n_steps, 1e-3), obj.terms)
        compile_s, run_s = _timed(jax.jit(lambda zz: plain.loss(space.params(zz))[0]), z)
    elif kind == "rev":
        compile_s, run_s = _timed(jax.jit(jax.value_and_grad(loss)), z)
    elif kind == "fwd":
        plain = tuning.Objective(tuning.Scenario(obj.scenario.program, obj.scenario.n_steps, 1e-3), obj.terms)
        compile_s, run_s = _timed(jax.jit(jax.jacfwd(lambda zz: plain.loss(space.params(zz))[0])), z)
    elif kind == "iteration":
        t0 = time.perf_counter()
        res = tuning.tune(obj, space, max_steps=2, progress=False)
        total = time.perf_counter() - t0
        walls = [e["wall_time"] for e in res.history]
        run_s = (walls[-1] - walls[-2])  # the last iteration: compiled, one loss+gradient
        compile_s = walls[0]
        out["iterations"] = len(walls) - 1
        out["total"] = total
    elif kind.startswith("vmap"):
        b = int(kind[4:])
        zb = z + 0.05 * jax.random.normal(jax.random.PRNGKey(0), (b, space.size))  # near the hand-set gains
        plain = tuning.Objective(tuning.Scenario(obj.scenario.program, obj.scenario.n_steps, 1e-3), obj.terms)
        compile_s, run_s = _timed(jax.jit(jax.vmap(lambda zz: plain.loss(space.params(zz))[0])), zb)
        out["batch"] = b
        out["rollouts_per_second"] = b / run_s
    else:
        raise ValueError(f"unknown measurement {kind!r}")
    out.update(compile_time=compile_s, run_time=run_s,
               peak_rss_gib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20)
    return out


def main(argv=None) -> int:
    """Run the measurements, each in a fresh process."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=5.0, help="rollout horizon (s), default 5")
    p.add_argument("--params", type=int, default=4, help=f"tuned parameters (of {', '.join(PARAMS)})")
    p.add_argument("--checkpoint", type=int, default=50)
    p.add_argument("--batch", type=int, nargs="*", default=[16, 64])
    p.add_argument("--only", default="forward,rev,fwd,iteration,vmap")
    p.add_argument("--json", metavar="FILE")
    p.add_argument("--one", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.one:
        print(json.dumps(measure(args.one, args.seconds, args.params, args.checkpoint)), flush=True)
        return 0
    kinds = []
    for k in args.only.split(","):
        kinds += [f"vmap{b}" for b in args.batch] if k == "vmap" else [k]
    rows = []
    for k in kinds:
        cmd = [sys.executable, __file__, "--one", k, "--seconds", str(args.seconds), "--params", str(args.params),
               "--checkpoint", str(args.checkpoint)]
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=dict(os.environ), check=False)
        line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("{")), None)
        if proc.returncode or line is None:
            row = {"kind": k, "error": (proc.stderr.strip().splitlines() or ["?"])[-1]}
        else:
            row = json.loads(line)
        print(json.dumps(row), flush=True)
        rows.append(row)
    print(f"\ntuning benchmark: biped walk, {args.seconds:g} s horizon, {args.params} parameters, dt 1e-3")
    print(f"  {'measurement':<12} {'compile s':>10} {'run s':>10} {'peak GiB':>9}  notes")
    for r in rows:
        if "error" in r:
            print(f"  {r['kind']:<12} error: {r['error']}")
            continue
        note = f"{r['rollouts_per_second']:.2f} rollouts/s" if "rollouts_per_second" in r else ""
        print(f"  {r['kind']:<12} {r['compile_time']:10.1f} {r['run_time']:10.2f} {r['peak_rss_gib']:9.2f}  {note}")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
