"""Long rollouts from Python: in chunks, with progress, and a clear stop on divergence."""

from __future__ import annotations

import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._equations import Equations
from ._model import Model
from ._state import State
from ._step import Trajectory, rollout


class DivergenceError(RuntimeError):
    """A rollout produced non-finite numbers (or a controller's blow-up guard stopped it);
    says at which step, time and where.

    `state` holds the last finite state (for inspection), `step` the first bad step. The
    biped's `run_walk` adds `metrics` (the gait metrics of the steps before it: did the
    figure fall first?).
    """

    def __init__(self, message, *, step: int, time: float, state: State | None = None):
        super().__init__(message)
        self.step, self.time, self.state = step, time, state


def _chunk_size(n: int, target: int) -> int:
    if n <= target:
        return n
    for c in range(target, target // 4, -1):
        if n % c == 0:
            return c
    return target


def _diagnose(model: Model, rec: Trajectory, k: int) -> str:
    """Which bodies and which quantities went non-finite at record k."""
    fields = {"position": rec.pos, "orientation": rec.quat, "velocity": rec.vel, "angular velocity": rec.omega}
    bad = []
    for what, arr in fields.items():
        a = np.asarray(arr[k])
        for b in np.nonzero(~np.isfinite(a).all(axis=-1))[0]:
            bad.append(f"{model.body_names[b]} {what}")
    res = float(np.asarray(rec.residual[k - 1])) if k > 0 else float("nan")
    return ", ".join(bad[:8]) + (f" (solver residual the step before: {res:.3g})" if np.isfinite(res) else "")


def simulate(model: Model, state: State, seconds: float, dt: float, *, equations: Equations | None = None,
             params=None, integrator: str = "euler", control: Callable | None = None,
             progress: Callable[[float, float], None] | None = None, chunk: int = 2000):
    """Simulate `seconds` of time in jitted chunks (one compile), checking for divergence.

    **Arguments:**
    - `model`, `state`, `dt`, `equations`, `params`, `integrator`, `control`: as for `rollout`.
    - `seconds`: simulated time; rounded to a whole number of steps.
    - `progress`: called as `progress(t_done, t_total)` after each chunk.
    - `chunk`: steps per compiled chunk (a divisor of the step count is picked when one is near).

    **Returns:** `(final_state, Trajectory, stats)` with stats `compile_time`, `run_time`,
    `n_steps`. Raises `DivergenceError` at the first step with non-finite numbers.
    """
    n = int(round(seconds / dt))
    if n < 1:
        raise ValueError(f"seconds={seconds} is less than one step of dt={dt}")
    c = _chunk_size(n, chunk)
    parts, done, st = [], 0, state
    compile_time = run_time = 0.0
    kw = dict(equations=equations, params=params, integrator=integrator, control=control)
    while done < n:
        m = min(c, n - done)
        t0 = time.perf_counter()
        if not parts or m != c:
            # First call of a chunk size: time the compile separately.
            lowered = jax.jit(lambda s: rollout(model, s, m, dt, **kw)).lower(st)
            compiled = lowered.compile()
            compile_time += time.perf_counter() - t0
            t0 = time.perf_counter()
            fn = compiled
        new, rec = fn(st)
        jax.block_until_ready(rec.t)
        run_time += time.perf_counter() - t0
        finite = np.isfinite(np.asarray(rec.pos)).all(axis=(1, 2)) & np.isfinite(np.asarray(rec.vel)).all(axis=(1, 2))
        if not finite.all():
            k = int(np.argmin(finite))
            step = done + k
            raise DivergenceError(
                f"the simulation diverged at step {step} (t = {step * dt:.4f} s): non-finite {_diagnose(model, rec, k)}",
                step=step, time=step * dt, state=st)
        parts.append(rec if not parts else jax.tree.map(lambda a: a[1:], rec))
        st = new
        done += m
        if progress is not None:
            progress(done * dt, n * dt)
    traj = jax.tree.map(lambda *a: jnp.concatenate(a), *parts)
    return st, traj, {"compile_time": compile_time, "run_time": run_time, "n_steps": n}
