"""Quantities: what equations and costs talk about (DESIGN.md section 3).

A quantity gives its value and rate at an instant, and its second derivative as an affine
function of the step's unknowns x: `quantity'' = J x + b`. The unknowns are laid out as
`[body accelerations (a_i, alpha_i per body) | joint wrench components | contact forces |
user unknowns]` (see `Layout`).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Float
from ._kinematics import BodyState, Kinematics, point_velocity
from ._math import quat_conj, quat_log, quat_mul, skew
from ._model import FREE_COMPONENTS, Model
from ._spec import JOINT_DOF


@dataclasses.dataclass(frozen=True)
class Layout:
    """Static layout of the unknown vector x of one step."""

    n_bodies: int
    n_joints: int
    n_contacts: int = 0
    unknowns: tuple[tuple[str, int], ...] = ()  # user unknowns: (name, dim)

    @property
    def joint_offset(self) -> int:
        return 6 * self.n_bodies

    @property
    def contact_offset(self) -> int:
        return self.joint_offset + 6 * self.n_joints

    @property
    def user_offset(self) -> int:
        return self.contact_offset + 3 * self.n_contacts

    @property
    def n_x(self) -> int:
        return self.user_offset + sum(d for _, d in self.unknowns)

    def unknown_slice(self, name: str) -> slice:
        off = self.user_offset
        for n, d in self.unknowns:
            if n == name:
                return slice(off, off + d)
            off += d
        raise ValueError(f"no unknown named '{name}'; declared unknowns: {[n for n, _ in self.unknowns]}")


class Instant(eqx.Module):
    """Everything known at one instant of a step: what quantities and callbacks read."""

    model: Model
    layout: Layout = eqx.field(static=True)
    t: Float[Array, ""]
    bodies: BodyState
    kin: Kinematics
    joint_q: Float[Array, "n_joints 3"]
    joint_qd: Float[Array, "n_joints 3"]
    params: object = None


def _select(layout: Layout, columns, coeff):
    """Rows of J with the given (dim, len(columns)) coefficients at static columns."""
    J = jnp.zeros((coeff.shape[0], layout.n_x))
    return J.at[:, np.asarray(columns)].set(coeff)


def _body_columns(body: int) -> np.ndarray:
    return 6 * body + np.arange(6)


class Quantity(eqx.Module):
    """Base of all quantities. Subclasses define `dim`, `value`, `rate`, `accel`."""

    def value(self, inst: Instant):
        raise TypeError(f"{type(self).__name__} has no value (it is not a state quantity)")

    def rate(self, inst: Instant):
        raise TypeError(f"{type(self).__name__} has no rate (it is not a state quantity)")

    def error(self, inst: Instant, target):
        """Value minus target (orientations use the quaternion log map)."""
        return self.value(inst) - target

    def accel(self, inst: Instant):
        raise NotImplementedError

    def check(self, model: Model, layout: Layout) -> None:
        """Raise ValueError if the quantity refers to something the model lacks."""

    def target_shape(self) -> tuple[int, ...]:
        return (self.dim,)


class Point(Quantity):
    """A point fixed on a body (body coordinates, relative to its COM), in world coordinates."""

    body: str = eqx.field(static=True)
    local: tuple[float, float, float] = eqx.field(static=True, default=(0.0, 0.0, 0.0))
    dim = 3

    def _arm(self, inst):
        b = inst.model.body_index(self.body)
        return b, inst.kin.rot[b] @ jnp.asarray(self.local, float)

    def value(self, inst):
        b, arm = self._arm(inst)
        return inst.kin.pos[b] + arm

    def rate(self, inst):
        b, arm = self._arm(inst)
        return point_velocity(inst.kin, b, arm)

    def accel(self, inst):
        b, arm = self._arm(inst)
        w = inst.kin.omega[b]
        coeff = jnp.concatenate([jnp.eye(3), -skew(arm)], -1)
        return _select(inst.layout, _body_columns(b), coeff), jnp.cross(w, jnp.cross(w, arm))

    def check(self, model, layout):
        model.body_index(self.body)


class Orientation(Quantity):
    """A body's orientation: value is its rotation vector, rate its angular velocity.

    As an error against a target quaternion it is log(q q_target^-1), the short way round.
    """

    body: str = eqx.field(static=True)
    dim = 3

    def value(self, inst):
        return quat_log(inst.bodies.quat[inst.model.body_index(self.body)])

    def rate(self, inst):
        return inst.kin.omega[inst.model.body_index(self.body)]

    def error(self, inst, target):
        q = inst.bodies.quat[inst.model.body_index(self.body)]
        return quat_log(quat_mul(q, quat_conj(target)))

    def accel(self, inst):
        b = inst.model.body_index(self.body)
        return _select(inst.layout, _body_columns(b)[3:], jnp.eye(3)), jnp.zeros(3)

    def check(self, model, layout):
        model.body_index(self.body)

    def target_shape(self):
        return (4,)


class JointAngle(Quantity):
    """The coordinates of a joint (all its degrees of freedom, or one of them)."""

    joint: str = eqx.field(static=True)
    dof: int | None = eqx.field(static=True, default=None)

    def _dofs(self, model):
        j = model.joint_index(self.joint)
        d = JOINT_DOF[model.joint_kinds[j]]
        return j, (np.arange(d) if self.dof is None else np.array([self.dof]))

    def dim_for(self, model) -> int:
        return len(self._dofs(model)[1])

    def value(self, inst):
        j, dofs = self._dofs(inst.model)
        return inst.joint_q[j, dofs]

    def rate(self, inst):
        j, dofs = self._dofs(inst.model)
        return inst.joint_qd[j, dofs]

    def accel(self, inst):
        model, kin = inst.model, inst.kin
        j, dofs = self._dofs(model)
        kind = model.joint_kinds[j]
        p, c = model.joint_parent[j], model.joint_child[j]
        wp, wc = kin.omega[p], kin.omega[c]
        w_rel = wc - wp
        xp, yc = kin.frame_p[j, :, 0], kin.frame_c[j, :, 1]
        z3 = jnp.zeros(3)
        if kind == "spherical":
            Rt = kin.frame_p[j].T
            cp_rows, cc_rows = jnp.concatenate([jnp.zeros((3, 3)), -Rt], -1), jnp.concatenate([jnp.zeros((3, 3)), Rt], -1)
            bias = -Rt @ jnp.cross(wp, w_rel)
        elif kind in ("revolute", "universal"):
            axes = [xp, yc]
            body_w = [wp, wc]
            cp_rows = jnp.stack([jnp.concatenate([z3, -axes[k]]) for k in range(JOINT_DOF[kind])])
            cc_rows = -cp_rows
            bias = jnp.stack([jnp.cross(body_w[k], axes[k]) @ w_rel for k in range(JOINT_DOF[kind])])
        elif kind == "prismatic":
            cp, cc = kin.arm_p[j], kin.arm_c[j]
            d = kin.point_c[j] - kin.point_p[j]
            dd = point_velocity(kin, c, cc) - point_velocity(kin, p, cp)
            wx = jnp.cross(wp, xp)
            cp_rows = jnp.concatenate([-xp, jnp.cross(xp, d + cp)])[None]
            cc_rows = jnp.concatenate([xp, jnp.cross(cc, xp)])[None]
            bias = (jnp.cross(wp, wx) @ d + 2 * wx @ dd
                    + xp @ (jnp.cross(wc, jnp.cross(wc, cc)) - jnp.cross(wp, jnp.cross(wp, cp))))[None]
        else:
            raise ValueError(f"joint '{self.joint}' is fixed: it has no angle")
        nb = model.n_bodies
        J = jnp.zeros((cp_rows.shape[0], inst.layout.n_x))
        if c < nb:
            J = J.at[:, _body_columns(c)].add(cc_rows)
        if p < nb:
            J = J.at[:, _body_columns(p)].add(cp_rows)
        return J[dofs], bias[dofs]

    def check(self, model, layout):
        j, dofs = self._dofs(model)
        d = JOINT_DOF[model.joint_kinds[j]]
        if d == 0 or (self.dof is not None and not 0 <= self.dof < d):
            raise ValueError(f"joint '{self.joint}' ({model.joint_kinds[j]}) has {d} degrees of freedom; dof={self.dof} is not one of them")


class COM(Quantity):
    """The centre of mass of all bodies (or of the named ones)."""

    bodies: tuple[str, ...] | None = eqx.field(static=True, default=None)
    dim = 3

    def _idx(self, model):
        if self.bodies is None:
            return np.arange(model.n_bodies)
        return np.array([model.body_index(b) for b in self.bodies])

    def _w(self, model):
        i = self._idx(model)
        return i, model.mass[i] / jnp.sum(model.mass[i])

    def value(self, inst):
        i, w = self._w(inst.model)
        return w @ inst.bodies.pos[i]

    def rate(self, inst):
        i, w = self._w(inst.model)
        return w @ inst.bodies.vel[i]

    def accel(self, inst):
        i, w = self._w(inst.model)
        cols = (6 * i[:, None] + np.arange(3)).reshape(-1)
        coeff = jnp.kron(w[None, :], jnp.eye(3))  # (3, 3 n)
        return _select(inst.layout, cols, coeff), jnp.zeros(3)

    def check(self, model, layout):
        self._idx(model)


class Unknown(Quantity):
    """A user unknown declared with `new_unknown` (the paper's Figure 1)."""

    name: str = eqx.field(static=True)

    def dim_for(self, model, layout) -> int:
        s = layout.unknown_slice(self.name)
        return s.stop - s.start

    def accel(self, inst):
        s = inst.layout.unknown_slice(self.name)
        d = s.stop - s.start
        return _select(inst.layout, np.arange(s.start, s.stop), jnp.eye(d)), jnp.zeros(d)

    def check(self, model, layout):
        layout.unknown_slice(self.name)


class BodyAccelerations(Quantity):
    """Translational and angular accelerations (a_i, alpha_i) of all or the named bodies."""

    bodies: tuple[str, ...] | None = eqx.field(static=True, default=None)
    linear: bool = eqx.field(static=True, default=True)
    angular: bool = eqx.field(static=True, default=True)

    def _cols(self, model):
        idx = range(model.n_bodies) if self.bodies is None else [model.body_index(b) for b in self.bodies]
        part = ([0, 1, 2] if self.linear else []) + ([3, 4, 5] if self.angular else [])
        return np.array([6 * b + k for b in idx for k in part], dtype=int)

    def accel(self, inst):
        cols = self._cols(inst.model)
        return _select(inst.layout, cols, jnp.eye(len(cols))), jnp.zeros(len(cols))

    def check(self, model, layout):
        self._cols(model)


class JointTorque(Quantity):
    """The actuation components of a joint's wrench (torques about its axes; force for prismatic)."""

    joint: str = eqx.field(static=True)

    def _cols(self, model, layout):
        j = model.joint_index(self.joint)
        return layout.joint_offset + 6 * j + np.array(FREE_COMPONENTS[model.joint_kinds[j]], dtype=int)

    def accel(self, inst):
        cols = self._cols(inst.model, inst.layout)
        return _select(inst.layout, cols, jnp.eye(len(cols))), jnp.zeros(len(cols))

    def check(self, model, layout):
        self._cols(model, layout)


def quantity_dim(q: Quantity, model: Model, layout: Layout) -> int:
    """Number of scalar components of a quantity in this model."""
    if isinstance(q, JointAngle):
        return q.dim_for(model)
    if isinstance(q, Unknown):
        return q.dim_for(model, layout)
    if isinstance(q, BodyAccelerations):
        return len(q._cols(model))
    if isinstance(q, JointTorque):
        return len(q._cols(model, layout))
    if hasattr(q, "dim_for"):
        return q.dim_for(model, layout)
    return q.dim
