"""Walking-step timing for comparing two checkouts of newtonjax (old and new solver code).

Runs the walking program's rollout for 300 steps (compile + run), then 300 more steps
from there (run only), and prints the run's microseconds per step, the final pelvis x and
the contact modes, so two versions can be checked for both speed and agreement. Run it
alternately against each checkout, on the same machine, so that drifting load hits both:

    for d in ../old ../new ../old ../new; do
        OPENBLAS_NUM_THREADS=1 PYTHONPATH=$d .venv/bin/python benchmarks/walk_step.py $d
    done

With `--vmap B` it times instead one `jax.vmap` of the rollout over B parameter sets
(`step_length` from 0.2 to 0.3 m) for 100 steps from the start, and prints member-steps
per second and one member's final pelvis x.
"""

import os
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# benchmarks/controllers.py would shadow the `controllers` package: drop this folder.
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _here]

import dataclasses  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import newtonjax as nj  # noqa: E402
from controllers.walking import WalkParams, walking_program  # noqa: E402


def main(label: str = "") -> None:
    """Time the walking step and print the figures (see the module docstring)."""
    model = nj.load_model("biped")
    prog = walking_program(model)
    p = WalkParams()
    st = prog.init_state(p)
    t0 = time.perf_counter()
    st, _, _ = prog.rollout(st, 300, 1e-3, p)
    jax.block_until_ready(st.t)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    st2, _, _ = prog.rollout(st, 300, 1e-3, p)
    jax.block_until_ready(st2.t)
    run = time.perf_counter() - t0
    print(f"{label} compile+run {first:.1f} s; run {run / 300 * 1e6:.0f} us/step; "
          f"pelvis x {float(st2.bodies.pos[0, 0]):.12f}; modes {st2.contact_mode.tolist()}")


def batched(label: str, b: int, n: int = 100) -> None:
    """Time a vmapped rollout of `b` members (see the module docstring)."""
    model = nj.load_model("biped")
    prog = walking_program(model)
    p = WalkParams()
    st = prog.init_state(p)
    batch = jax.tree.map(lambda v: jnp.broadcast_to(v, (b,)), p)
    batch = dataclasses.replace(batch, step_length=jnp.linspace(0.2, 0.3, b))
    fn = jax.jit(jax.vmap(lambda q: prog.rollout(st, n, 1e-3, q)[0].bodies.pos))
    t0 = time.perf_counter()
    jax.block_until_ready(fn(batch))
    first = time.perf_counter() - t0
    runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(batch))
        runs.append(time.perf_counter() - t0)
    print(f"{label} vmap x{b}, {n} steps: compile+run {first:.1f} s; run {min(runs):.2f} s "
          f"({n * b / min(runs):.0f} member-steps/s); member 3 pelvis x {float(out[3, 0, 0]):.15f}")


if __name__ == "__main__":
    args = sys.argv[1:]
    if "--vmap" in args:
        i = args.index("--vmap")
        size = int(args[i + 1])
        del args[i: i + 2]
        batched(args[0] if args else "", size)
    else:
        main(args[0] if args else "")
