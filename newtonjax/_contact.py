"""Contact as temporary hinges (DESIGN.md section 5): geometry, rows by mode, mode updates.

Each contact slot is a feature fixed in a body (a point, or a sphere's centre and radius)
against the terrain. Its three rows depend on its mode:

- OFF:   f = 0.
- STICK: the contact point's velocity after the step is zero along the tangents and, along
         the normal, what pushes a penetration out over a few steps (velocity-level rows,
         as the joints' under semi-implicit Euler).
- SLIDE: the normal row of STICK, and Coulomb friction f_t = -mu f_n s (s the sliding
         direction) as two rows on the force itself.

`f` is the force the terrain exerts on the body at the contact point, in world axes. A
fixed number of active-set passes per step releases tensile contacts and switches
stick <-> slide (`update_modes`); contacts never pull and never leave the friction cone.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Float
from ._kinematics import Kinematics
from ._math import skew
from ._terrain import combine_surface, terrain_distance

OFF, STICK, SLIDE = 0, 1, 2
MODE_NAMES = ("off", "stick", "slide")
# A penetration is pushed out at depth / PUSH_OUT_TIME (never faster than one step).
PUSH_OUT_TIME = 0.01
# Tolerances of the active-set tests (forces in N, speeds in m/s, distances in m).
FORCE_TOL = 1e-9
SPEED_TOL = 1e-6
TOUCH_TOL = 1e-6


class ContactGeom(eqx.Module):
    """Contact slots at one instant."""

    point: Float[Array, "k 3"]  # the body's contact point (world)
    arm: Float[Array, "k 3"]  # COM -> contact point
    dist: Float[Array, " k"]  # signed gap to the terrain (negative: penetration)
    normal: Float[Array, "k 3"]  # terrain's outward normal
    t1: Float[Array, "k 3"]
    t2: Float[Array, "k 3"]
    vel: Float[Array, "k 3"]  # velocity of the contact point
    mu: Float[Array, " k"]
    e: Float[Array, " k"]


def _tangents(n):
    helper = jnp.where(jnp.abs(n[:, :1]) < 0.9, jnp.array([[1.0, 0, 0]]), jnp.array([[0, 1.0, 0]]))
    t1 = jnp.cross(n, helper)
    t1 = t1 / jnp.linalg.norm(t1, axis=-1, keepdims=True)
    return t1, jnp.cross(n, t1)


def contact_geometry(model, kin: Kinematics) -> ContactGeom:
    """Where every contact slot is relative to the terrain."""
    b = np.array(model.contact_body, dtype=int)
    centre = kin.pos[b] + jnp.einsum("kij,kj->ki", kin.rot[b], model.contact_local)
    d_centre, n, mu_s, e_s, _ = terrain_distance(model.terrain, centre)
    mu, e = combine_surface(model.contact_friction, model.contact_restitution, mu_s, e_s)
    point = centre - model.contact_radius[:, None] * n
    arm = point - kin.pos[b]
    t1, t2 = _tangents(n)
    vel = kin.vel[b] + jnp.cross(kin.omega[b], arm)
    return ContactGeom(point, arm, d_centre - model.contact_radius, n, t1, t2, vel, mu, e)


def contact_wrench_map(model, geom: ContactGeom):
    """(6 n_bodies, 3 K): body wrenches (force, moment about the COM) from contact forces."""
    nb, k = model.n_bodies, len(model.contact_body)
    b = np.array(model.contact_body, dtype=int)
    block = jnp.concatenate([jnp.broadcast_to(jnp.eye(3), (k, 3, 3)), skew(geom.arm)], 1)  # (K, 6, 3)
    B = jnp.zeros((nb, 6, k, 3))
    B = B.at[b, :, np.arange(k), :].set(block)
    return B.reshape(6 * nb, 3 * k)


def contact_rows(model, layout, geom: ContactGeom, mode, sdir, dt, vn_target=None):
    """The 3 K contact rows `A x = b` for the modes (velocity-level over a step of `dt`).

    `vn_target`: normal velocity wanted after the step (default: push penetration out).
    """
    k = len(model.contact_body)
    nb = model.n_bodies
    b = np.array(model.contact_body, dtype=int)
    frame = jnp.stack([geom.normal, geom.t1, geom.t2], 1)  # (K, 3, 3) rows n, t1, t2
    if vn_target is None:
        vn_target = jnp.maximum(-geom.dist, 0.0) / jnp.maximum(PUSH_OUT_TIME, dt)
    v_want = jnp.stack([vn_target, jnp.zeros(k), jnp.zeros(k)], -1)  # in (n, t1, t2)
    v_now = jnp.einsum("kij,kj->ki", frame, geom.vel)
    # Point velocity after the step: v + dt (a + alpha x arm) (no curvature term).
    jp = jnp.concatenate([jnp.broadcast_to(jnp.eye(3), (k, 3, 3)), -skew(geom.arm)], -1)  # (K, 3, 6)
    kin_rows = jnp.einsum("kij,kjl->kil", frame, jp)  # (K, 3, 6) over the body's acc columns
    kin_rhs = (v_want - v_now) / dt

    # Force rows on the slot's own 3 force columns.
    off_rows = jnp.broadcast_to(jnp.eye(3), (k, 3, 3))
    s = sdir
    slide_t = jnp.stack([geom.t1 + geom.mu[:, None] * jnp.sum(geom.t1 * s, -1, keepdims=True) * geom.normal,
                         geom.t2 + geom.mu[:, None] * jnp.sum(geom.t2 * s, -1, keepdims=True) * geom.normal], 1)  # (K, 2, 3)

    stick = (mode == STICK)[:, None, None]
    slide = (mode == SLIDE)[:, None, None]
    use_kin = jnp.concatenate([stick | slide, jnp.broadcast_to(stick, (k, 2, 1))], 1)  # (K, 3, 1)
    force_rows = jnp.where(slide, jnp.concatenate([jnp.zeros((k, 1, 3)), slide_t], 1), off_rows)
    force_rows = jnp.where(use_kin, 0.0, force_rows)
    kin_rows = jnp.where(use_kin, kin_rows, 0.0)
    rhs = jnp.where(use_kin[..., 0], kin_rhs, 0.0)

    A = jnp.zeros((k, 3, layout.n_x))
    rows = np.arange(k)
    A = A.at[rows[:, None, None], np.arange(3)[None, :, None], (6 * b)[:, None, None] + np.arange(6)[None, None, :]].set(kin_rows)
    fcols = layout.contact_offset + 3 * rows[:, None, None] + np.arange(3)[None, None, :]
    A = A.at[rows[:, None, None], np.arange(3)[None, :, None], fcols].set(force_rows)
    del nb
    return A.reshape(3 * k, layout.n_x), rhs.reshape(3 * k)


def point_velocity_after(geom: ContactGeom, acc, dt, model):
    """Contact point velocities after a step of dt with body accelerations acc (n_bodies, 6)."""
    b = np.array(model.contact_body, dtype=int)
    return geom.vel + dt * (acc[b, :3] + jnp.cross(acc[b, 3:], geom.arm))


def _norm(v):
    # |v| with a finite gradient at v = 0 (the plain norm's is NaN there, even when unused).
    sq = jnp.sum(v * v, -1)
    return jnp.where(sq > 0, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), 0.0)


def update_modes(geom: ContactGeom, mode, sdir, force, v_after):
    """One active-set pass: release tensile contacts, stick <-> slide by the friction cone
    and the sliding velocity, and catch resting touch-downs. Returns (mode, sdir)."""
    n = geom.normal
    fn = jnp.sum(force * n, -1)
    ft = force - fn[:, None] * n
    ft_norm = _norm(ft)
    vn = jnp.sum(v_after * n, -1)
    vt = v_after - vn[:, None] * n
    vt_norm = _norm(vt)
    active = mode != OFF
    tensile = active & (fn < -FORCE_TOL)
    breaks = (mode == STICK) & ~tensile & (ft_norm > geom.mu * fn + FORCE_TOL)
    reverses = (mode == SLIDE) & ~tensile & (jnp.sum(vt * sdir, -1) < -SPEED_TOL)
    touches = (mode == OFF) & (geom.dist < TOUCH_TOL) & (vn < -SPEED_TOL)
    new = jnp.where(tensile, OFF, mode)
    new = jnp.where(breaks, SLIDE, new)
    new = jnp.where(reverses, STICK, new)
    new = jnp.where(touches, STICK, new)
    slip = -ft / jnp.where(ft_norm > 0, ft_norm, 1.0)[:, None]
    sdir = jnp.where(breaks[:, None], slip, sdir)
    moving = (new == SLIDE) & (vt_norm > SPEED_TOL) & ~reverses
    sdir = jnp.where(moving[:, None], vt / jnp.where(vt_norm > 0, vt_norm, 1.0)[:, None], sdir)
    return new, sdir
