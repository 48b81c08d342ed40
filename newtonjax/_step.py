"""The step: assemble, solve, integrate (DESIGN.md section 6), and rollouts as one `lax.scan`."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._assembly import assemble, make_instant
from ._custom_types import Array, Bool, Float, Int
from ._equations import Equations, empty_equations
from ._kinematics import BodyState, joint_rows
from ._math import quat_derivative, quat_normalize
from ._model import Model
from ._events import contact_step, user_events
from ._integrate import advance
from ._solve import solve
from ._state import State

INTEGRATORS = ("euler", "rk4")


class StepInfo(eqx.Module):
    """Per-step diagnostics and outputs (recorded by `rollout`)."""

    constraint_error: Float[Array, ""]  # max joint constraint violation before the step
    residual: Float[Array, ""]  # KKT residual: max |A x - b| over the active rows
    joint_wrench: Float[Array, "n_joints 6"]  # wrench components applied by parent on child
    user: Float[Array, " n_user"]  # values of the user unknowns
    contact_force: Float[Array, "n_contacts 3"]  # terrain on body, world axes (end of step)
    contact_mode: Int[Array, " n_contacts"]  # after the step: 0 off, 1 stick, 2 slide
    touchdown: Bool[Array, " n_contacts"]  # an impact resolved in this step
    touchdown_time: Float[Array, " n_contacts"]
    release: Bool[Array, " n_contacts"]  # a contact that went off in this step
    settled: Bool[Array, ""]  # the active-set passes settled
    event_fired: Bool[Array, " n_events"]  # user events (`EquationSystem.add_event`)
    event_time: Float[Array, " n_events"]


def accelerations(model: Model, equations: Equations, state: State, params=None, dt=None):
    """Solve the instant of `state`: returns `(Solution, System)`.

    With `dt`, joint rows are velocity-level for a semi-implicit Euler step of `dt`.
    """
    system = assemble(model, equations, state, params, dt=dt)
    return solve(model, equations, system), system


def _with_bodies(state: State, bodies: BodyState) -> State:
    return eqx.tree_at(lambda s: s.bodies, state, bodies)


def _euler(model, equations, state, params, dt):
    sol, system = accelerations(model, equations, state, params, dt)
    return advance(model, state.bodies, sol.acc, dt), sol, system


def _rk4(model, equations, state, params, dt):
    b0 = state.bodies

    def deriv(bodies, t):
        st = eqx.tree_at(lambda s: (s.bodies, s.t), state, (bodies, t))
        sol, system = accelerations(model, equations, st, params)
        return (bodies.vel, quat_derivative(bodies.quat, bodies.omega), sol.acc[:, :3], sol.acc[:, 3:]), sol, system

    def shift(k, h):
        return BodyState(b0.pos + h * k[0], quat_normalize(b0.quat + h * k[1]), b0.vel + h * k[2], b0.omega + h * k[3])

    k1, sol, system = deriv(b0, state.t)
    k2, _, _ = deriv(shift(k1, dt / 2), state.t + dt / 2)
    k3, _, _ = deriv(shift(k2, dt / 2), state.t + dt / 2)
    k4, _, _ = deriv(shift(k3, dt), state.t + dt)
    k = jax.tree.map(lambda a, b_, c, d: (a + 2 * b_ + 2 * c + d) / 6, k1, k2, k3, k4)
    return shift(k, dt), sol, system


def step(model: Model, state: State, dt, *, equations: Equations | None = None, params=None,
         integrator: str = "euler", on_impact: Callable | None = None) -> tuple[State, StepInfo]:
    """Advance the state by one step of `dt`.

    **Arguments:**
    - `model`, `state`: what is simulated and where it is.
    - `dt`: step size (s). With contact and the model's `touchdown = "end"`, a step in which a
      contact touches down ends at the touch-down (`new_state.t` short of `state.t + dt`),
      and the next step is longer by what it left (`State.t_gap`), so that it ends on the
      time grid.
    - `equations`: the equation table (default: none, physics alone).
    - `params`: a pytree handed to equation callbacks (`inst.params`).
    - `integrator`: "euler" (semi-implicit, default) or "rk4".
    - `on_impact`: optional `on_impact(state, hits) -> state` run at the isolated time of a
      touch-down, after the impact, before the motion goes on (how a control algorithm acts
      at the event time); it must keep the state's structure.

    **Returns:** `(new_state, StepInfo)`. Jit it with `equinox.filter_jit`, or use `rollout`.
    """
    equations = equations if equations is not None else empty_equations(model)
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, not {integrator!r}")
    dt = jnp.asarray(dt, float)
    lay = equations.layout
    k = model.n_contacts
    ends = bool(k) and model.touchdown == "end"
    span = dt  # the time the step covers
    if k:
        if integrator != "euler":
            raise ValueError(f"model '{model.name}' has contact: it needs the 'euler' integrator "
                             f"(contacts are velocity-level hinges), not {integrator!r}")
        # With touchdown "end", a step after one that ended at a touch-down (`contact_step`)
        # is longer by what that one left, so that it ends on the time grid.
        h = (state.t_gap if state.t_gap is not None else jnp.zeros(())) + dt if ends else dt
        bodies, mode, sdir, sol, inst, ev, ctrl, covered = contact_step(model, equations, state, params, h, on_impact,
                                                                        dt)
        if ends:
            span = covered
        joint_error = joint_rows(model, inst.kin)[2]
        act, active, data, cw, sw, control, hold, lift = ctrl
        state = dataclasses.replace(state, contact_mode=mode, contact_dir=sdir, actuated=act, slot_active=active,
                                    slot_data=data, cost_weight=cw, slot_weight=sw, control=control,
                                    contact_hold=hold, contact_lift=lift)
    else:
        advance = _euler if integrator == "euler" else _rk4
        bodies, sol, system = advance(model, equations, state, params, dt)
        joint_error = system.joint_error
        mode = state.contact_mode
        ev = dict(touchdown=jnp.zeros(0, bool), touchdown_time=jnp.zeros(0), release=jnp.zeros(0, bool),
                  settled=jnp.asarray(True))
    new = eqx.tree_at(lambda s: (s.bodies, s.t, s.n_steps), state, (bodies, state.t + span, state.n_steps + 1))
    if ends:
        new = dataclasses.replace(new, t_gap=h - span)
    if equations.events:
        fired, times = user_events(model, equations, state, new, sol.acc, span, params)
    else:
        fired, times = jnp.zeros(0, bool), jnp.zeros(0)
    info = StepInfo(
        constraint_error=jnp.max(jnp.abs(joint_error), initial=0.0),
        residual=sol.residual,
        joint_wrench=sol.x[lay.joint_offset: lay.contact_offset].reshape(model.n_joints, 6),
        user=sol.x[lay.user_offset:],
        contact_force=sol.x[lay.contact_offset: lay.user_offset].reshape(k, 3),
        contact_mode=mode,
        event_fired=fired,
        event_time=times,
        **ev,
    )
    return new, info


def energy(model: Model, state: State, inst=None) -> Float[Array, ""]:
    """Kinetic + gravitational + spring energy (conserved by a passive model without damping).

    `inst` (from `make_instant`) may be passed to reuse its kinematics.
    """
    b = state.bodies
    if inst is None:
        inst = make_instant(model, empty_equations(model), state)
    kin = inst.kin
    r = kin.rot[:-1]
    J = jnp.einsum("bij,bjk,blk->bil", r, model.inertia, r)
    ke = 0.5 * jnp.sum(model.mass * jnp.sum(b.vel**2, -1)) + 0.5 * jnp.sum(b.omega * jnp.einsum("bij,bj->bi", J, b.omega))
    pe = -jnp.sum(model.mass * (b.pos @ model.gravity))
    if model.n_joints:
        pe = pe + 0.5 * jnp.sum(model.joint_stiffness * (inst.joint_q - model.joint_rest) ** 2)
    if model.spring_names:
        ia = np.array([s[0] for s in model.spring_bodies], dtype=int)
        ib = np.array([s[1] for s in model.spring_bodies], dtype=int)
        pa = kin.pos[ia] + jnp.einsum("sij,sj->si", kin.rot[ia], model.spring_point_a)
        pb = kin.pos[ib] + jnp.einsum("sij,sj->si", kin.rot[ib], model.spring_point_b)
        length = jnp.linalg.norm(pb - pa, axis=-1)
        pe = pe + 0.5 * jnp.sum(model.spring_stiffness * (length - model.spring_rest) ** 2)
    return ke + pe


class Trajectory(eqx.Module):
    """A recorded rollout: the initial state plus one record per step (T = n_steps + 1)."""

    t: Float[Array, " T"]
    pos: Float[Array, "T n_bodies 3"]
    quat: Float[Array, "T n_bodies 4"]
    vel: Float[Array, "T n_bodies 3"]
    omega: Float[Array, "T n_bodies 3"]
    energy: Float[Array, " T"]
    constraint_error: Float[Array, " T"]
    residual: Float[Array, " T"]
    joint_q: Float[Array, "T n_joints 3"]
    joint_wrench: Float[Array, "T n_joints 6"]
    contact_force: Float[Array, "T n_contacts 3"]
    contact_mode: Int[Array, "T n_contacts"]
    touchdown: Bool[Array, "T n_contacts"]
    touchdown_time: Float[Array, "T n_contacts"]
    release: Bool[Array, "T n_contacts"]
    settled: Bool[Array, " T"]
    event_fired: Bool[Array, "T n_events"]
    event_time: Float[Array, "T n_events"]


def _record(model, equations, state, info: StepInfo | None):
    inst = make_instant(model, equations, state)
    err = jnp.max(jnp.abs(joint_rows(model, inst.kin)[2]), initial=0.0)
    nj, k, ne = model.n_joints, model.n_contacts, len(equations.events)
    rec = dict(
        t=state.t, pos=state.bodies.pos, quat=state.bodies.quat, vel=state.bodies.vel,
        omega=state.bodies.omega, energy=energy(model, state, inst), constraint_error=err,
    )
    if info is None:
        return rec | dict(
            residual=jnp.asarray(0.0), joint_q=inst.joint_q, joint_wrench=jnp.zeros((nj, 6)),
            contact_force=jnp.zeros((k, 3)), contact_mode=state.contact_mode, touchdown=jnp.zeros(k, bool),
            touchdown_time=jnp.zeros(k), release=jnp.zeros(k, bool), settled=jnp.asarray(True),
            event_fired=jnp.zeros(ne, bool), event_time=jnp.zeros(ne))
    return rec | dict(
        residual=info.residual, joint_q=inst.joint_q, joint_wrench=info.joint_wrench,
        contact_force=info.contact_force, contact_mode=info.contact_mode, touchdown=info.touchdown,
        touchdown_time=info.touchdown_time, release=info.release, settled=info.settled,
        event_fired=info.event_fired, event_time=info.event_time)


@eqx.filter_jit
def rollout(model: Model, state: State, n_steps: int, dt, *, equations: Equations | None = None,
            params=None, integrator: str = "euler", control: Callable | None = None):
    """Simulate `n_steps` steps of `dt` as one jitted `lax.scan`.

    **Arguments:**
    - `model`, `state`, `dt`, `equations`, `params`, `integrator`: as for `step`.
    - `n_steps`: number of steps (static).
    - `control`: optional `control(state, params) -> state`, run before each step (how a
      control algorithm switches equations); must keep the state's structure.

    **Returns:** `(final_state, Trajectory)`. `traj.t` is the time of each record: a
    multiple of `dt`, except for a step that a touch-down ended (touchdown "end", `step`).
    """
    equations = equations if equations is not None else empty_equations(model)

    def body(st, _):
        if control is not None:
            st = control(st, params)
        new, info = step(model, st, dt, equations=equations, params=params, integrator=integrator)
        return new, _record(model, equations, new, info)

    final, recs = jax.lax.scan(body, state, None, length=n_steps)
    first = _record(model, equations, state, None)
    traj = Trajectory(**{k: jnp.concatenate([jnp.asarray(first[k])[None], recs[k]]) for k in first})
    return final, traj
