"""Walking-step timing for comparing two checkouts of newtonjax (old and new solver code).

Runs the walking program's rollout for 300 steps (compile + run), then 300 more steps
from there (run only), and prints the run's microseconds per step, the final pelvis x and
the contact modes, so two versions can be checked for both speed and agreement. Run it
alternately against each checkout, on the same machine, so that drifting load hits both:

    for d in ../old ../new ../old ../new; do
        OPENBLAS_NUM_THREADS=1 PYTHONPATH=$d .venv/bin/python benchmarks/walk_step.py $d
    done
"""

import os
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# benchmarks/controllers.py would shadow the `controllers` package: drop this folder.
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _here]

import jax  # noqa: E402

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


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "")
