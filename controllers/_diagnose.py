"""What went wrong in a control algorithm's rollout, with the algorithm's own names.

`newtonjax._diagnose` finds a rollout's first fault from its record (non-finite numbers,
exploding energy, a joint coming apart, a KKT residual the active equations cannot all
meet). For a `Program` the equations switched on at the faulty instant depend on what its
machines did before it, which the record does not keep, so `explain_rollout` replays the
program from its initial state to the step before the fault (one compiled step, outside
jit) and splits the residual of that instant over its joints, contacts and named
equations. A conflict between two hard equations is then reported with both names and
the time, instead of being least-squared away.
"""

from __future__ import annotations

import jax
import numpy as np

from newtonjax import _diagnose as core
from newtonjax._diagnose import RESIDUAL, Fault, RolloutStatus


def replay(program, state, n_steps: int, dt, params=None, pushes=()):
    """The program's state after `n_steps` steps from `state`, stepped one compiled step at
    a time (the same step `Program.rollout` scans)."""
    step = jax.jit(lambda s: program.step(s, dt, params, pushes)[0])
    for _ in range(int(n_steps)):
        state = step(state)
    return state


def instant_state(program, state, params=None):
    """The state the step from `state` solves: the machines evaluated on it first, as
    `Program.step` does (transitions that fire switch their equations on or off here)."""
    return program.evaluate(state, params, released=state.control.released, fired=state.control.fired)


def explain_rollout(program, state, traj, params=None, *, dt=None, pushes=(), status: RolloutStatus | None = None,
                    start_step: int = 0, **limits) -> Fault | None:
    """Explain the first fault of a program's rollout with names (outside jit).

    **Arguments:**
    - `program`: the built algorithm (`Controller.build()`).
    - `state`: the state the recorded trajectory starts from (its record 0), e.g.
      `program.init_state(params)` or the carried state of a chunk.
    - `traj`: the `Trajectory` from `program.rollout` (or a chunk of one).
    - `params`, `pushes`: as passed to the rollout.
    - `dt`: the step (s); by default from the record times.
    - `status`: a `newtonjax.rollout_status` of `traj` (computed here when None).
    - `start_step`: the step number of record 0, for the message when `traj` is a chunk.
    - `limits`: `energy_growth`, `constraint_limit`, `residual_limit` as for
      `newtonjax.rollout_status`.

    **Returns:** a `Fault` (`newtonjax.Fault`), or None when the rollout is healthy. A
    `residual` fault's `equations` names the algorithm's equations that take part in the
    conflict (a role equation as `name[k]`, k the role binding).
    """
    model = program.model
    if status is None:
        status = core.rollout_status(model, traj, **limits)
    code, k = int(status.code), int(status.record)
    if code == core.OK:
        return None
    t = np.asarray(traj.t)
    if dt is None:
        dt = float(t[1] - t[0]) if len(t) > 1 else None
    template = None
    if code == RESIDUAL and k > 0:
        template = instant_state(program, replay(program, state, k - 1, dt, params, pushes), params)
    return core.explain(model, traj, status, equations=program.equations, state=template, params=params,
                        dt=dt, first_step=start_step, **limits)
