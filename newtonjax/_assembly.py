"""Assembly of one instant's equation system (DESIGN.md section 2).

Produces, over the unknowns x = [acc | joint wrench | contact forces | user unknowns]:
- the Newton-Euler blocks as the affine map acc = M^-1 (f + B z), with z = x[6 n_bodies:];
- the masked rows A x = b (joint kinematics always on, equation slots as the state says);
- the passive joint components pinned to their spring-damper law;
- the cost Q = 1/2 sum w |L x - t|^2.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._contact import HOLD, ContactGeom, contact_geometry, contact_rows, contact_wrench_map
from ._custom_types import Array, Bool, Float
from ._equations import Equations
from ._kinematics import joint_coordinates, joint_rows, joint_wrench_map, kinematics, passive_forces
from ._model import Model
from ._quantities import Instant
from ._state import State


class System(eqx.Module):
    """One instant's assembled equations, ready for the solver."""

    inst: Instant
    bias: Float[Array, " n_acc"]  # f: gravity, gyroscopic, force elements, per body (force, moment)
    wrench_map: Float[Array, "n_acc n_z"]  # B: body wrenches from z
    A: Float[Array, "n_rows n_x"]
    b: Float[Array, " n_rows"]
    active: Bool[Array, " n_rows"]
    pinned: Bool[Array, " n_z"]
    pinned_value: Float[Array, " n_z"]
    L: Float[Array, "n_cost n_x"]
    t: Float[Array, " n_cost"]
    w: Float[Array, " n_cost"]
    joint_error: Float[Array, " n_joint_rows"]
    geom: ContactGeom | None
    n_joint_rows: int = eqx.field(static=True)
    # With the slot rows cut to `Equations.max_active_rows` (else None): whether more were
    # on than that, so that the solution is not valid (its residual reads inf).
    overflow: Bool[Array, ""] | None = None


def make_instant(model: Model, equations: Equations, state: State, params=None) -> Instant:
    """World frames and joint coordinates of the state (what quantities read)."""
    kin = kinematics(model, state.bodies)
    q, qd = joint_coordinates(model, state.bodies, kin)
    return Instant(model, equations.layout, state.t, state.bodies, kin, q, qd, params)


def _passive_law(model: Model, inst: Instant):
    """Generalised force of each actuation component under the joint's spring-damper law."""
    j = np.array(model.free_component_joint, dtype=int)
    d = np.array(model.free_component_dof, dtype=int)
    q, qd = inst.joint_q[j, d], inst.joint_qd[j, d]
    return -model.joint_stiffness[j, d] * (q - model.joint_rest[j, d]) - model.joint_damping[j, d] * qd


def assemble(model: Model, equations: Equations, state: State, params=None, inst: Instant | None = None,
             dt=None, impulse: bool = False, vn_target=None, contacts: bool = True) -> System:
    """Build the instant's equation system.

    - `dt`: velocity-level joint and contact rows for a semi-implicit step of `dt`.
    - `impulse`: the impact problem instead (DESIGN.md section 5): the same rows with
      velocity jumps for accelerations (dt = 1) and impulses for forces; no gravity or
      other smooth forces, actuators and springs give no impulse, control equations and
      Q are off, joints stay together in velocity, and contacts reach `vn_target`.
    - `contacts=False`: leave the contact rows out (the active-set passes add them,
      `_events.solve_contacts`); the contact geometry is still computed.
    """
    layout = equations.layout
    if inst is None:
        inst = make_instant(model, equations, state, params)
    kin = inst.kin
    nb, n_x = model.n_bodies, layout.n_x
    n_z = n_x - 6 * nb
    if impulse:
        dt = 1.0

    bias = jnp.zeros(6 * nb) if impulse else passive_forces(model, state.bodies, kin).reshape(-1)
    if not impulse and state.external_force is not None:
        bias = bias + jnp.concatenate([state.external_force, jnp.zeros((nb, 3))], 1).reshape(-1)
    B = jnp.zeros((6 * nb, n_z))
    if model.n_joints:
        B = B.at[:, : 6 * model.n_joints].set(joint_wrench_map(model, kin))
    geom = None
    if model.n_contacts:
        geom = contact_geometry(model, kin)
        c0 = layout.contact_offset - 6 * nb
        B = B.at[:, c0: c0 + 3 * model.n_contacts].set(contact_wrench_map(model, geom))

    # Rows: joint kinematics (always on), contacts (rows set by their modes), equation slots.
    Aj, bj, err = joint_rows(model, kin, dt, correct_position=not impulse)
    A_parts = [jnp.concatenate([Aj, jnp.zeros((Aj.shape[0], n_z))], 1)]
    b_parts, act_parts = [bj], [jnp.ones(Aj.shape[0], bool)]
    if geom is not None:
        if contacts:
            Ac, bc = contact_rows(model, layout, geom, state.contact_mode, state.contact_dir, dt, vn_target)
            A_parts.append(Ac)
            b_parts.append(bc)
            act_parts.append(jnp.ones(bc.shape[0], bool))
    loose_parts, hard = [], ([], [], [])
    for i, slot in enumerate(equations.slots):
        J, rhs = slot.build(inst, state.slot_data[i])
        if equations.is_loose(i):
            loose_parts.append((J, rhs, jnp.where(state.slot_active[i], state.slot_weight[i], 0.0)))
            continue
        hard[0].append(J)
        hard[1].append(rhs)
        hard[2].append(jnp.broadcast_to(state.slot_active[i] & (not impulse), rhs.shape))
    overflow = None
    if hard[0]:
        Ah, bh, acth = (jnp.concatenate(p) for p in hard)
        cap = equations.max_active_rows
        if cap is not None and cap < bh.shape[0]:
            Ah, bh, acth, overflow = _compact_rows(Ah, bh, acth, cap)
        A_parts.append(Ah)
        b_parts.append(bh)
        act_parts.append(acth)

    # Passive actuation components are pinned to the spring-damper law (to zero in impacts).
    free = np.array(model.free_components, dtype=int)
    pinned = jnp.zeros(n_z, bool)
    pinned_value = jnp.zeros(n_z)
    if len(free):
        if impulse:
            pinned = pinned.at[free].set(True)
        else:
            pinned = pinned.at[free].set(~state.actuated)
            pinned_value = pinned_value.at[free].set(jnp.where(state.actuated, 0.0, _passive_law(model, inst)))

    if (equations.costs or loose_parts) and not impulse:
        Ls, ts, ws = [], [], []
        for i, c in enumerate(equations.costs):
            L, t = c.build(inst)
            Ls.append(L)
            ts.append(t)
            ws.append(jnp.broadcast_to(state.cost_weight[i], t.shape))
        for L, t, w in loose_parts:
            Ls.append(L)
            ts.append(t)
            ws.append(jnp.broadcast_to(w, t.shape))
        L, t, w = jnp.concatenate(Ls), jnp.concatenate(ts), jnp.concatenate(ws)
    else:
        L, t, w = jnp.zeros((0, n_x)), jnp.zeros((0,)), jnp.zeros((0,))

    if geom is not None and contacts:
        # HOLD contacts: rows on, force fixed at zero (see `_contact`).
        c0 = layout.contact_offset - 6 * nb
        pinned = pinned.at[c0: c0 + 3 * model.n_contacts].set(jnp.repeat(state.contact_mode == HOLD, 3))

    return System(
        inst=inst, bias=bias, wrench_map=B,
        A=jnp.concatenate(A_parts), b=jnp.concatenate(b_parts), active=jnp.concatenate(act_parts),
        pinned=pinned, pinned_value=pinned_value, L=L, t=t, w=w,
        joint_error=err, geom=geom, n_joint_rows=Aj.shape[0], overflow=overflow,
    )


def _compact_rows(A, b, active, cap: int):
    """The active rows first (in their order), then inactive ones, cut to `cap` rows: the
    solve then factorises `cap` slot rows rather than the whole table. `overflow` is True
    when more than `cap` rows are active (some were cut: the step reports it)."""
    order = jnp.argsort(~active, stable=True)[:cap]
    return A[order], b[order], active[order], jnp.sum(active) > cap
