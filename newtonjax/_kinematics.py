"""Kinematics of one instant: world frames, joint rows at the acceleration level, the map
from joint wrench components to body wrenches, joint coordinates, and bias forces.

Everything is vectorised over bodies and over the three families of joint rows (anchor
points coincide, joint-frame axes stay perpendicular, a prismatic anchor stays on its
line), so compile time does not grow with the number of joints.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Float
from ._math import quat_conj, quat_log, quat_mul, quat_to_matrix, skew
from ._model import DOT_ROWS, FORCE_BASIS, LINE_ROWS, POINT_KINDS, TORQUE_BASIS, Model


class BodyState(eqx.Module):
    """Positions (COM), orientations (wxyz, body to world), velocities, world angular velocities."""

    pos: Float[Array, "n_bodies 3"]
    quat: Float[Array, "n_bodies 4"]
    vel: Float[Array, "n_bodies 3"]
    omega: Float[Array, "n_bodies 3"]


def _with_world(x, fill):
    return jnp.concatenate([x, jnp.broadcast_to(jnp.asarray(fill, x.dtype), (1,) + x.shape[1:])], 0)


def _row_tables(model: Model):
    """Static index tables of the three row families (numpy, built at trace time)."""
    kinds = model.joint_kinds
    point = np.array([j for j, k in enumerate(kinds) if k in POINT_KINDS], dtype=int)
    dot = np.array([(j, u, v) for j, k in enumerate(kinds) for u, v in DOT_ROWS[k]], dtype=int).reshape(-1, 3)
    line = np.array([(j, b) for j, k in enumerate(kinds) for b in LINE_ROWS.get(k, ())], dtype=int).reshape(-1, 2)
    return point, dot, line


class Kinematics(eqx.Module):
    """Derived quantities of one instant, computed once per solve and shared by every stage."""

    rot: Float[Array, "n1 3 3"]  # body rotations, world appended (n1 = n_bodies + 1)
    pos: Float[Array, "n1 3"]
    vel: Float[Array, "n1 3"]
    omega: Float[Array, "n1 3"]
    inv_inertia_world: Float[Array, "n_bodies 3 3"]
    frame_p: Float[Array, "n_joints 3 3"]  # joint frame axes from the parent, world
    frame_c: Float[Array, "n_joints 3 3"]
    point_p: Float[Array, "n_joints 3"]  # anchor points, world
    point_c: Float[Array, "n_joints 3"]
    arm_p: Float[Array, "n_joints 3"]  # parent COM -> parent anchor
    arm_c: Float[Array, "n_joints 3"]


def kinematics(model: Model, bs: BodyState) -> Kinematics:
    """World frames of bodies and joints."""
    rot = _with_world(quat_to_matrix(bs.quat), jnp.eye(3))
    pos = _with_world(bs.pos, 0.0)
    vel = _with_world(bs.vel, 0.0)
    omega = _with_world(bs.omega, 0.0)
    r = rot[:-1]
    inv_i = jnp.einsum("bij,bjk,blk->bil", r, jnp.linalg.inv(model.inertia), r)
    p = np.array(model.joint_parent, dtype=int)
    c = np.array(model.joint_child, dtype=int)
    arm_p = jnp.einsum("jab,jb->ja", rot[p], model.anchor_parent)
    arm_c = jnp.einsum("jab,jb->ja", rot[c], model.anchor_child)
    return Kinematics(
        rot=rot, pos=pos, vel=vel, omega=omega, inv_inertia_world=inv_i,
        frame_p=rot[p] @ model.frame_parent, frame_c=rot[c] @ model.frame_child,
        point_p=pos[p] + arm_p, point_c=pos[c] + arm_c, arm_p=arm_p, arm_c=arm_c,
    )


def point_velocity(kin: Kinematics, body, arm):
    return kin.vel[body] + jnp.cross(kin.omega[body], arm)


def joint_rows(model: Model, kin: Kinematics, dt=None, correct_position: bool = True):
    """Joint rows `A acc = b` and position errors.

    With `dt=None` the rows are the second derivative of the constraints with Baumgarte
    terms of time constant `baumgarte_time` (a smooth vector field, for RK4). With a step
    `dt` they are velocity-level rows for semi-implicit Euler: the velocity after the step,
    v + dt acc, must have constraint rate -C / dt, removing the whole position error over
    the step. The curvature term is then left out: an explicit centripetal acceleration
    lengthens each step's velocity by (1 + |w dt|^2), which pumps energy into fast-turning
    links (a 5-link chain blows up within 10 s at 1 ms); the velocity-level row keeps
    energy bounded instead (see tests/test_dynamics.py for the measured figures).

    `correct_position=False` leaves out the position term (impulses keep joints together
    in velocity only).

    **Returns:** `(A, b, err)` with `A` of shape (n_joint_rows, 6 n_bodies) over the body
    accelerations (a_i, alpha_i interleaved per body), and `err` the position-level
    constraint values (m for points, dimensionless for axes).
    """
    point, dot, line = _row_tables(model)
    par = np.array(model.joint_parent, dtype=int)
    chi = np.array(model.joint_child, dtype=int)
    tb = model.baumgarte_time

    def row_rhs(bias, Cd, C):
        if dt is None:
            return -bias - (2.0 / tb) * Cd - C / tb**2
        return -(Cd + (C / dt if correct_position else 0.0)) / dt

    w = kin.omega
    eye = jnp.broadcast_to(jnp.eye(3), (len(point), 3, 3))
    zeros3 = lambda n: jnp.zeros((n, 3))  # noqa: E731

    blocks = []  # (rows, parent coeff (r,6), child coeff (r,6), rhs (r,), err (r,), joint of row)
    if len(point):
        j = point
        wp, wc = w[par[j]], w[chi[j]]
        cp, cc = kin.arm_p[j], kin.arm_c[j]
        C = kin.point_p[j] - kin.point_c[j]
        Cd = point_velocity(kin, par[j], cp) - point_velocity(kin, chi[j], cc)
        bias = jnp.cross(wp, jnp.cross(wp, cp)) - jnp.cross(wc, jnp.cross(wc, cc))
        rhs = row_rhs(bias, Cd, C)
        cpar = jnp.concatenate([eye, -skew(cp)], -1)  # (n, 3, 6)
        cchi = jnp.concatenate([-eye, skew(cc)], -1)
        blocks.append((cpar.reshape(-1, 6), cchi.reshape(-1, 6), rhs.reshape(-1), C.reshape(-1), np.repeat(j, 3)))
    if len(dot):
        j, ui, vi = dot[:, 0], dot[:, 1], dot[:, 2]
        u = kin.frame_p[j, :, ui]
        v = kin.frame_c[j, :, vi]
        wp, wc = w[par[j]], w[chi[j]]
        n = jnp.cross(u, v)
        C = jnp.sum(u * v, -1)
        Cd = jnp.sum((wp - wc) * n, -1)
        bias = jnp.sum((wp - wc) * (jnp.cross(jnp.cross(wp, u), v) + jnp.cross(u, jnp.cross(wc, v))), -1)
        rhs = row_rhs(bias, Cd, C)
        z = zeros3(len(j))
        blocks.append((jnp.concatenate([z, n], -1), jnp.concatenate([z, -n], -1), rhs, C, j))
    if len(line):
        j, bi = line[:, 0], line[:, 1]
        b = kin.frame_p[j, :, bi]
        wp, wc = w[par[j]], w[chi[j]]
        cp, cc = kin.arm_p[j], kin.arm_c[j]
        d = kin.point_c[j] - kin.point_p[j]
        dd = point_velocity(kin, chi[j], cc) - point_velocity(kin, par[j], cp)
        wb = jnp.cross(wp, b)
        C = jnp.sum(b * d, -1)
        Cd = jnp.sum(wb * d, -1) + jnp.sum(b * dd, -1)
        bias = (
            jnp.sum(jnp.cross(wp, wb) * d, -1)
            + 2 * jnp.sum(wb * dd, -1)
            + jnp.sum(b * (jnp.cross(wc, jnp.cross(wc, cc)) - jnp.cross(wp, jnp.cross(wp, cp))), -1)
        )
        rhs = row_rhs(bias, Cd, C)
        blocks.append((
            jnp.concatenate([-b, jnp.cross(b, d + cp)], -1),
            jnp.concatenate([b, jnp.cross(cc, b)], -1),
            rhs, C, j,
        ))

    nb = model.n_bodies
    if not blocks:
        return jnp.zeros((0, 6 * nb)), jnp.zeros((0,)), jnp.zeros((0,))
    cpar = jnp.concatenate([blk[0] for blk in blocks])
    cchi = jnp.concatenate([blk[1] for blk in blocks])
    rhs = jnp.concatenate([blk[2] for blk in blocks])
    err = jnp.concatenate([blk[3] for blk in blocks])
    rj = np.concatenate([blk[4] for blk in blocks])
    rows = np.arange(len(rj))
    A = jnp.zeros((len(rj), nb + 1, 6))
    A = A.at[rows, par[rj]].add(cpar).at[rows, chi[rj]].add(cchi)
    return A[:, :nb].reshape(len(rj), 6 * nb), rhs, err


def wrench_bases(model: Model, kin: Kinematics):
    """World force and torque bases of every joint's six wrench components, (J, 3, 3) each."""
    xp, yp, zp = kin.frame_p[..., 0], kin.frame_p[..., 1], kin.frame_p[..., 2]
    yc = kin.frame_c[..., 1]
    k = jnp.cross(xp, yc)
    kn = jnp.linalg.norm(k, axis=-1, keepdims=True)
    k = jnp.where(kn > 1e-12, k / jnp.where(kn > 1e-12, kn, 1.0), zp)
    cand = jnp.stack([xp, yp, zp, k, yc], -1)  # (J, 3, 5)
    fidx = np.array([FORCE_BASIS[kd] for kd in model.joint_kinds], dtype=int).reshape(-1, 3)
    tidx = np.array([TORQUE_BASIS[kd] for kd in model.joint_kinds], dtype=int).reshape(-1, 3)
    jj = np.arange(model.n_joints)[:, None]
    fb = jnp.transpose(cand[jj, :, fidx], (0, 2, 1))
    tb = jnp.transpose(cand[jj, :, tidx], (0, 2, 1))
    return fb, tb


def joint_wrench_map(model: Model, kin: Kinematics):
    """Matrix B (6 n_bodies, 6 n_joints): body wrenches (force, moment about COM) from the
    joint wrench components. The child gets (F, T) at its anchor, the parent the opposite."""
    nb, nj = model.n_bodies, model.n_joints
    fb, tb = wrench_bases(model, kin)
    par = np.array(model.joint_parent, dtype=int)
    chi = np.array(model.joint_child, dtype=int)
    at = kin.point_c  # both bodies take the wrench at the child's anchor
    z = jnp.zeros((nj, 3, 3))

    def block(arm):
        top = jnp.concatenate([fb, z], -1)
        bottom = jnp.concatenate([skew(arm) @ fb, tb], -1)
        return jnp.concatenate([top, bottom], -2)  # (J, 6, 6)

    Bc = block(at - kin.pos[chi])
    Bp = -block(at - kin.pos[par])
    B = jnp.zeros((nb + 1, 6, nj, 6))
    jj = np.arange(nj)
    B = B.at[chi, :, jj, :].add(Bc).at[par, :, jj, :].add(Bp)
    return B[:nb].reshape(6 * nb, 6 * nj)


def joint_coordinates(model: Model, bs: BodyState, kin: Kinematics):
    """Joint coordinates and rates per degree of freedom, padded to (n_joints, 3).

    Revolute: angle about the axis; universal: the two angles (R_rel = Rx(q1) Ry(q2));
    spherical: rotation vector of the child frame in the parent frame, with the relative
    angular velocity in the parent frame as its rate; prismatic: displacement along the axis.
    """
    nj = model.n_joints
    if nj == 0:
        return jnp.zeros((0, 3)), jnp.zeros((0, 3))
    par = np.array(model.joint_parent, dtype=int)
    chi = np.array(model.joint_child, dtype=int)
    quat_w = jnp.concatenate([bs.quat, jnp.array([[1.0, 0.0, 0.0, 0.0]])], 0)
    qp = quat_mul(quat_w[par], model.frame_parent_quat)
    qc = quat_mul(quat_w[chi], model.frame_child_quat)
    rotvec = quat_log(quat_mul(quat_conj(qp), qc))
    R = jnp.einsum("jai,jak->jik", kin.frame_p, kin.frame_c)
    w_rel = kin.omega[chi] - kin.omega[par]
    xp, yc = kin.frame_p[..., 0], kin.frame_c[..., 1]
    a0 = jnp.arctan2(R[:, 2, 1], R[:, 1, 1])
    a1 = jnp.arctan2(R[:, 0, 2], R[:, 0, 0])
    r0 = jnp.sum(xp * w_rel, -1)
    r1 = jnp.sum(yc * w_rel, -1)
    w_rel_p = jnp.einsum("jai,ja->ji", kin.frame_p, w_rel)
    d = kin.point_c - kin.point_p
    dd = point_velocity(kin, chi, kin.arm_c) - point_velocity(kin, par, kin.arm_p)
    s = jnp.sum(xp * d, -1)
    sd = jnp.sum(jnp.cross(kin.omega[par], xp) * d, -1) + jnp.sum(xp * dd, -1)
    zero = jnp.zeros(nj)
    by_kind = {
        "revolute": (jnp.stack([a0, zero, zero], -1), jnp.stack([r0, zero, zero], -1)),
        "universal": (jnp.stack([a0, a1, zero], -1), jnp.stack([r0, r1, zero], -1)),
        "spherical": (rotvec, w_rel_p),
        "prismatic": (jnp.stack([s, zero, zero], -1), jnp.stack([sd, zero, zero], -1)),
        "fixed": (jnp.zeros((nj, 3)), jnp.zeros((nj, 3))),
    }
    q, qd = jnp.zeros((nj, 3)), jnp.zeros((nj, 3))
    for kind, (kq, kqd) in by_kind.items():
        mask = np.array([k == kind for k in model.joint_kinds])[:, None]
        if mask.any():
            q, qd = jnp.where(mask, kq, q), jnp.where(mask, kqd, qd)
    return q, qd


def passive_forces(model: Model, bs: BodyState, kin: Kinematics):
    """Body wrenches (n_bodies, 6) that do not depend on the unknowns: gravity, gyroscopic
    terms -w x J w, and spring-damper force elements between body points."""
    nb = model.n_bodies
    r = kin.rot[:-1]
    J = jnp.einsum("bij,bjk,blk->bil", r, model.inertia, r)
    gyro = -jnp.cross(bs.omega, jnp.einsum("bij,bj->bi", J, bs.omega))
    f = jnp.concatenate([model.mass[:, None] * model.gravity, gyro], -1)
    if model.spring_names:
        ia = np.array([s[0] for s in model.spring_bodies], dtype=int)
        ib = np.array([s[1] for s in model.spring_bodies], dtype=int)
        arm_a = jnp.einsum("sij,sj->si", kin.rot[ia], model.spring_point_a)
        arm_b = jnp.einsum("sij,sj->si", kin.rot[ib], model.spring_point_b)
        delta = (kin.pos[ib] + arm_b) - (kin.pos[ia] + arm_a)
        length = jnp.linalg.norm(delta, axis=-1)
        n = delta / jnp.maximum(length, 1e-12)[:, None]
        rate = jnp.sum(n * (point_velocity(kin, ib, arm_b) - point_velocity(kin, ia, arm_a)), -1)
        tension = model.spring_stiffness * (length - model.spring_rest) + model.spring_damping * rate
        fa = tension[:, None] * n  # pulls a towards b
        wa = jnp.concatenate([fa, jnp.cross(arm_a, fa)], -1)
        wb = jnp.concatenate([-fa, jnp.cross(arm_b, -fa)], -1)
        f = _with_world(f, 0.0).at[ia].add(wa).at[ib].add(wb)[:nb]
    return f
