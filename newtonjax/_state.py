"""The simulation state: fixed shapes, preallocated once, never restructured."""

from __future__ import annotations

from collections.abc import Iterable

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Bool, Float, Int
from ._equations import Equations, empty_equations
from ._kinematics import BodyState
from ._model import Model


class State(eqx.Module):
    """Bodies, time, and the switchable parts of the equation system.

    - `actuated`: per actuation component of the joints (`Model.free_components`), whether
      it is left to the equations (True) or follows the passive spring-damper law (False).
    - `slot_active`, `slot_data`: which named equations are on, and their data.
    - `cost_weight`: the weight of each cost term of Q (0 switches a term off).
    - `slot_weight`: the weight of each loose equation slot (ignored for hard ones).
    - `control`: the state of a control algorithm (machine states, role binding...), a
      pytree the simulator carries without reading (`controllers`); `()` when none.
    - `contact_mode`, `contact_dir`: each contact slot's mode and sliding direction.
    """

    t: Float[Array, ""]
    bodies: BodyState
    actuated: Bool[Array, " n_free"]
    slot_active: Bool[Array, " n_slots"]
    slot_data: tuple
    cost_weight: Float[Array, " n_costs"]
    n_steps: Int[Array, ""]
    contact_mode: Int[Array, " n_contacts"]  # OFF 0, STICK 1, SLIDE 2 (see `_contact`)
    contact_dir: Float[Array, "n_contacts 3"]  # sliding direction of SLIDE contacts
    slot_weight: Float[Array, " n_slots"] = None
    control: object = ()
    contact_hold: Bool[Array, " n_contacts"] = None  # a controller may HOLD these (`_contact`)
    contact_lift: Bool[Array, " n_contacts"] = None  # a controller tries these OFF first (`_contact`)
    # A deliberate disturbance (a push): force on each body's COM, world axes, N. Zero
    # unless a caller sets it; recorded so it is never hidden (issue 5's --push).
    external_force: Float[Array, "n_bodies 3"] = None
    # Time from `t` to the end of the step that a touch-down cut short (0 on the time grid):
    # the next step covers it (`step`).
    t_gap: Float[Array, ""] = None


def init_state(model: Model, equations: Equations | None = None, *, active: Iterable[str] = (),
               actuated: Iterable[str] | None = None) -> State:
    """The state at t = 0, from the model's initial positions and velocities.

    **Arguments:**
    - `model`, `equations`: what is simulated (no equations: physics alone).
    - `active`: names of the equations switched on at t = 0.
    - `actuated`: names of joints whose actuation is left to the equations; by default
      the joints the model marks `actuated = true`, plus every joint when `active` is
      not empty and no joint is marked (a controller needs something to act with).

    **Returns:** a `State`.
    """
    eqs = equations if equations is not None else empty_equations(model)
    active = tuple(active)
    for name in active:
        eqs.slot_index(name)
    if actuated is None:
        marked = model.joint_actuated
        act_joints = {j for j, a in enumerate(marked) if a}
        if not act_joints and active:
            act_joints = set(range(model.n_joints))
    else:
        act_joints = {model.joint_index(n) for n in actuated}
    act = np.array([j in act_joints for j in model.free_component_joint], dtype=bool)
    layout = eqs.layout
    return State(
        t=jnp.zeros(()),  # strongly typed, so t + dt keeps its type (no retrace)
        bodies=BodyState(model.init_pos, model.init_quat, model.init_vel, model.init_omega),
        actuated=jnp.asarray(act),
        slot_active=jnp.asarray(np.array([s.name in active for s in eqs.slots], dtype=bool)),
        slot_data=tuple(s.init_data(model, layout) for s in eqs.slots),
        cost_weight=jnp.asarray(np.array([c.weight for c in eqs.costs], float)),
        n_steps=jnp.zeros((), jnp.int32),
        contact_mode=jnp.zeros(model.n_contacts, jnp.int32),
        contact_dir=jnp.zeros((model.n_contacts, 3)),
        contact_hold=jnp.zeros(model.n_contacts, bool),
        contact_lift=jnp.zeros(model.n_contacts, bool),
        external_force=jnp.zeros((model.n_bodies, 3)),
        t_gap=jnp.zeros(()),
        slot_weight=jnp.asarray(np.array([0.0 if w is None else w for w in
                                          (eqs.loose or (None,) * len(eqs.slots))], float)),
    )


def set_active(state: State, equations: Equations, name: str, on=True) -> State:
    """Switch a named equation on or off (jittable; `on` may be traced)."""
    i = equations.slot_index(name)
    return eqx.tree_at(lambda s: s.slot_active, state, state.slot_active.at[i].set(on))


def set_data(state: State, equations: Equations, name: str, **data) -> State:
    """Replace entries of a named equation's data (targets, horizons, values)."""
    i = equations.slot_index(name)
    old = state.slot_data[i]
    for k in data:
        if k not in old:
            raise ValueError(f"equation '{name}' has no data '{k}'; it has {list(old)}")
    new = {**old, **{k: jnp.broadcast_to(jnp.asarray(v, float), jnp.shape(old[k])) for k, v in data.items()}}
    slot_data = state.slot_data[:i] + (new,) + state.slot_data[i + 1:]
    return eqx.tree_at(lambda s: s.slot_data, state, slot_data)


def set_cost_weight(state: State, equations: Equations, name: str, weight) -> State:
    """Change the weight of a cost term of Q (0 removes it)."""
    i = equations.cost_index(name)
    return eqx.tree_at(lambda s: s.cost_weight, state, state.cost_weight.at[i].set(weight))
