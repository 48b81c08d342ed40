"""Contact as temporary hinges (DESIGN.md section 5): geometry, rows by mode, mode updates.

Each contact slot is a feature fixed in a body (a point, or a sphere's centre and radius)
against the terrain, or a pair of spheres on two bodies. Its three rows depend on its mode:

- OFF:   f = 0.
- STICK: the contact point's velocity after the step is zero along the tangents and, along
         the normal, what pushes a penetration out over a few steps (velocity-level rows,
         as the joints' under semi-implicit Euler).
- SLIDE: the normal row of STICK, and Coulomb friction f_t = -mu f_n s (s the sliding
         direction) as two rows on the force itself.
- HOLD:  the rows of STICK with the force fixed at f = 0: the point stays where it is with
         no force from the terrain, so the figure's own joint torques must keep it there.
         Only where a controller allows it (`State.contact_hold`: a support foot), for a
         point that would pull while another point still pushes: the
         controller's torques are then chosen so that the centre of pressure stays inside
         the support (the contact-aware QP of issue 5). A HOLD that the torques cannot
         satisfy (the residual shows it) releases, and every HOLD is retried as STICK at
         the start of the next step. Physics is unchanged: the force is zero, never tensile.

A controller may also mark contacts it wants to leave the ground (`State.contact_lift`, a
swing foot): each step tries them OFF first, and they engage again if the point would then
move into the terrain. Both are ways of picking, among the complementary solutions that
free torques allow, the one the controller means; every one of them is physical.

`f` is the force the terrain (or the second body) exerts on the body at the contact point,
in world axes; the other side takes -f. A
fixed number of active-set passes per step releases tensile contacts and switches
stick <-> slide (`update_modes`); contacts never pull and never leave the friction cone.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Float
from ._kinematics import Kinematics, point_velocity
from ._math import skew
from ._terrain import body_pair_distance, combine_surface, terrain_distance

OFF, STICK, SLIDE, HOLD = 0, 1, 2, 3
MODE_NAMES = ("off", "stick", "slide", "hold")
# A penetration is pushed out at depth / PUSH_OUT_TIME (never faster than one step).
PUSH_OUT_TIME = 0.01
# Tolerances of the active-set tests (forces in N, speeds in m/s, distances in m).
FORCE_TOL = 1e-9
SPEED_TOL = 1e-6
TOUCH_TOL = 1e-6
# A sliding point moving back against its direction slower than this is taken for the
# constraints' drift (`update_modes`), not for a reversal.
DRIFT_SPEED = 1e-4


class ContactGeom(eqx.Module):
    """Contact slots at one instant. Slot k acts on body a[k] with force f and on body b[k]
    (the world for terrain slots) with -f."""

    point: Float[Array, "k 3"]  # contact point on body a (world)
    arm: Float[Array, "k 3"]  # body a's COM -> its contact point
    arm_b: Float[Array, "k 3"]  # body b's COM -> its contact point
    dist: Float[Array, " k"]  # signed gap (negative: penetration)
    normal: Float[Array, "k 3"]  # from b towards a
    t1: Float[Array, "k 3"]
    t2: Float[Array, "k 3"]
    vel: Float[Array, "k 3"]  # velocity of a's contact point relative to b's
    mu: Float[Array, " k"]
    e: Float[Array, " k"]


def _tangents(n):
    helper = jnp.where(jnp.abs(n[:, :1]) < 0.9, jnp.array([[1.0, 0, 0]]), jnp.array([[0, 1.0, 0]]))
    t1 = jnp.cross(n, helper)
    t1 = t1 / jnp.linalg.norm(t1, axis=-1, keepdims=True)
    return t1, jnp.cross(n, t1)


def slot_centres(model, pos, rot):
    """Each slot's feature centre (a point, or a sphere's centre) in the world, from its
    body's position (k, 3) and rotation (k, 3, 3), one per slot."""
    return pos + jnp.einsum("kij,kj->ki", rot, model.contact_local)


def contact_geometry(model, kin: Kinematics) -> ContactGeom:
    """Where every contact slot is: features against the terrain, then sphere pairs."""
    fb = np.array(model.contact_body, dtype=int)
    centre = slot_centres(model, kin.pos[fb], kin.rot[fb])
    r = model.contact_radius
    d_t, n_t, mu_s, e_s, _ = terrain_distance(model.terrain, centre)
    mu_t, e_t = combine_surface(model.contact_friction, model.contact_restitution, mu_s, e_s)
    dist, normal, mu, e = [d_t - r], [n_t], [mu_t], [e_t]
    point_a, point_b = [centre - r[:, None] * n_t], [centre - r[:, None] * n_t]
    if model.contact_pairs:
        i = np.array([p[0] for p in model.contact_pairs], dtype=int)
        j = np.array([p[1] for p in model.contact_pairs], dtype=int)
        d_p, n_p = body_pair_distance(centre[i], r[i], centre[j], r[j])
        dist.append(d_p)
        normal.append(n_p)
        point_a.append(centre[i] - r[i, None] * n_p)
        point_b.append(centre[j] + r[j, None] * n_p)
        # Between two bodies: the smaller friction, the smaller restitution (unset: 0).
        own = lambda v: jnp.where(jnp.isnan(v), 0.0, v)  # noqa: E731
        mu.append(jnp.minimum(own(model.contact_friction[i]), own(model.contact_friction[j])))
        e.append(jnp.minimum(own(model.contact_restitution[i]), own(model.contact_restitution[j])))
    if model.edge_body:
        d_e, n_e, pa_e, pb_e = _edge_geometry(model, kin)
        dist.append(d_e)
        normal.append(n_e)
        point_a.append(pa_e)
        point_b.append(pb_e)
        mu.append(model.edge_friction)
        e.append(model.edge_restitution)
    cat = jnp.concatenate
    dist, normal, mu, e, pa, pb = cat(dist), cat(normal), cat(mu), cat(e), cat(point_a), cat(point_b)
    a, b = (np.array(x, dtype=int) for x in model.contact_bodies)
    arm, arm_b = pa - kin.pos[a], pb - kin.pos[b]
    vel = point_velocity(kin, a, arm) - point_velocity(kin, b, arm_b)
    t1, t2 = _tangents(normal)
    return ContactGeom(pa, arm, arm_b, dist, normal, t1, t2, vel, mu, e)


EDGE_INSET = 1e-3  # edge slots sit this fraction of the box's span inside its ends
EDGE_FAR = 1e3  # the gap of an edge slot that is not under a face (m): never touching
EDGE_MARGIN = 1e-5  # m


def _edge_geometry(model, kin):
    """Terrain edges against body box faces. Each slot sits at one end of the part of the
    edge the box spans (the box's corners projected onto the edge, clipped to the edge).
    Where that point is under one of the box's faces, the gap is its distance to the face
    and the push is along the face's inward normal; elsewhere the box's own corners and
    edges are nearest, which the corner features and the terrain's box distance handle,
    and the slot reads EDGE_FAR."""
    b = np.array(model.edge_body, dtype=int)
    R, r = kin.rot[b], kin.pos[b]
    half = model.edge_half
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    corners = r[:, None] + jnp.einsum("eij,ecj->eci", R, signs[None] * half[:, None])  # (E, 8, 3)
    d = model.edge_p1 - model.edge_p0
    proj = jnp.einsum("eci,ei->ec", corners - model.edge_p0[:, None], d) / jnp.sum(d * d, -1)[:, None]
    lo, hi = jnp.min(proj, -1), jnp.max(proj, -1)
    inset = EDGE_INSET * (hi - lo)
    end = np.array(model.edge_end, dtype=bool)
    s = jnp.clip(jnp.where(end, hi - inset, lo + inset), 0.0, 1.0)
    p = model.edge_p0 + s[:, None] * d
    q = jnp.einsum("eji,ej->ei", R, p - r)  # body frame
    out = jnp.abs(q) - half
    axis = jnp.argmax(out, -1)  # the face: beyond it (outside) or nearest to it (inside)
    pick = (jnp.arange(3) == axis[:, None]).astype(q.dtype)
    # Under the face means strictly within its extent along the other two axes: an edge
    # flush with the face's border (a table edge level with a sliding box's bottom, seen
    # from the box's front face) is not a contact with that face.
    on_face = jnp.all((pick > 0) | (out < -EDGE_MARGIN), -1)
    sign = jnp.where(q >= 0, 1.0, -1.0)
    n_body = pick * sign
    gap = jnp.where(on_face, jnp.sum(pick * out, -1), EDGE_FAR)
    outward = jnp.einsum("eij,ej->ei", R, n_body)
    return gap, -outward, p - jnp.where(on_face, gap, 0.0)[:, None] * outward, p


def contact_wrench_map(model, geom: ContactGeom):
    """(6 n_bodies, 3 K): body wrenches (force, moment about the COM) from contact forces."""
    nb, k = model.n_bodies, model.n_contacts
    a, b = (np.array(x, dtype=int) for x in model.contact_bodies)
    eye = jnp.broadcast_to(jnp.eye(3), (k, 3, 3))
    B = jnp.zeros((nb + 1, 6, k, 3))
    B = B.at[a, :, np.arange(k), :].add(jnp.concatenate([eye, skew(geom.arm)], 1))
    B = B.at[b, :, np.arange(k), :].add(-jnp.concatenate([eye, skew(geom.arm_b)], 1))
    return B[:nb].reshape(6 * nb, 3 * k)


def _point_rows(model, layout, geom):
    """(K, 3, n_x): the relative contact-point velocity change per unit dt, over acc."""
    k, nb = model.n_contacts, model.n_bodies
    a, b = (np.array(x, dtype=int) for x in model.contact_bodies)
    eye = jnp.broadcast_to(jnp.eye(3), (k, 3, 3))
    J = jnp.zeros((k, 3, nb + 1, 6))
    J = J.at[np.arange(k), :, a, :].add(jnp.concatenate([eye, -skew(geom.arm)], -1))
    J = J.at[np.arange(k), :, b, :].add(-jnp.concatenate([eye, -skew(geom.arm_b)], -1))
    J = J[:, :, :nb].reshape(k, 3, 6 * nb)
    return jnp.concatenate([J, jnp.zeros((k, 3, layout.n_x - 6 * nb))], -1)


def contact_kinematic_rows(model, layout, geom: ContactGeom, dt, vn_target=None):
    """The rows of a contact that sticks, (K, 3, n_x), and their right-hand sides (K, 3):
    the relative point velocity after a step of `dt` along the normal and the two tangents
    (velocity level, as the joints' rows). These do not depend on the modes.

    `vn_target`: normal velocity wanted after the step (default: push penetration out).
    """
    k = model.n_contacts
    frame = jnp.stack([geom.normal, geom.t1, geom.t2], 1)  # (K, 3, 3) rows n, t1, t2
    if vn_target is None:
        vn_target = jnp.maximum(-geom.dist, 0.0) / jnp.maximum(PUSH_OUT_TIME, dt)
    v_want = jnp.stack([vn_target, jnp.zeros(k), jnp.zeros(k)], -1)  # in (n, t1, t2)
    v_now = jnp.einsum("kij,kj->ki", frame, geom.vel)
    # Relative point velocity after the step: v + dt (a + alpha x arm) (no curvature term).
    return jnp.einsum("kij,kjx->kix", frame, _point_rows(model, layout, geom)), (v_want - v_now) / dt


def force_selector(model, n_cols, offset):
    """(K, 3, n_cols): picks each slot's three force components, which start at column `offset`."""
    k = model.n_contacts
    sel = np.zeros((k, 3, n_cols))
    for i in range(k):
        sel[i, np.arange(3), offset + 3 * i + np.arange(3)] = 1.0
    return jnp.asarray(sel)


def mode_rows(geom: ContactGeom, mode, sdir, kin_rows, kin_rhs, fsel):
    """The 3 rows per slot that the modes switch on, over any columns (`kin_rows`, `kin_rhs`
    from `contact_kinematic_rows`, possibly mapped; `fsel` from `force_selector`): the stick
    rows (STICK, HOLD), the normal stick row and Coulomb's two force rows (SLIDE), or
    f = 0 (OFF). A HOLD slot's force is also fixed at zero, by the solver (`_solve`).
    **Returns:** `(A (K, 3, n), b (K, 3))`.
    """
    k = mode.shape[0]
    s = sdir
    slide_t = jnp.stack([geom.t1 + geom.mu[:, None] * jnp.sum(geom.t1 * s, -1, keepdims=True) * geom.normal,
                         geom.t2 + geom.mu[:, None] * jnp.sum(geom.t2 * s, -1, keepdims=True) * geom.normal], 1)
    stick = ((mode == STICK) | (mode == HOLD))[:, None, None]
    slide = (mode == SLIDE)[:, None, None]
    use_kin = jnp.concatenate([stick | slide, jnp.broadcast_to(stick, (k, 2, 1))], 1)  # (K, 3, 1)
    force_rows = jnp.where(slide, jnp.concatenate([jnp.zeros((k, 1, 3)), slide_t], 1), jnp.eye(3))
    F = jnp.einsum("kij,kjx->kix", force_rows, fsel)
    return jnp.where(use_kin, kin_rows, F), jnp.where(use_kin[..., 0], kin_rhs, 0.0)


def contact_rows(model, layout, geom: ContactGeom, mode, sdir, dt, vn_target=None):
    """The 3 K contact rows `A x = b` for the modes (`mode_rows`)."""
    kin, rhs = contact_kinematic_rows(model, layout, geom, dt, vn_target)
    A, b = mode_rows(geom, mode, sdir, kin, rhs, force_selector(model, layout.n_x, layout.contact_offset))
    k = model.n_contacts
    return A.reshape(3 * k, layout.n_x), b.reshape(3 * k)


def point_velocity_after(geom: ContactGeom, acc, dt, model):
    """Relative contact point velocities after a step of dt with body accelerations acc."""
    a, b = (np.array(x, dtype=int) for x in model.contact_bodies)
    acc_w = jnp.concatenate([acc, jnp.zeros((1, 6))])  # the world does not accelerate
    dv = (acc_w[a, :3] + jnp.cross(acc_w[a, 3:], geom.arm)) - (acc_w[b, :3] + jnp.cross(acc_w[b, 3:], geom.arm_b))
    return geom.vel + dt * dv


def _norm(v):
    # |v| with a finite gradient at v = 0 (the plain norm's is NaN there, even when unused).
    sq = jnp.sum(v * v, -1)
    return jnp.where(sq > 0, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), 0.0)


def update_modes(geom: ContactGeom, mode, sdir, force, v_after, engage=True, hold=None):
    """One active-set pass: release tensile contacts, stick <-> slide by the friction cone
    and the sliding velocity, and catch resting touch-downs. Returns (mode, sdir).

    `engage=False` allows only the changes that take constraint away (release, stick ->
    slide): the last passes use it so that the passes cannot cycle, and a step never
    ends on a solution whose contacts pull.

    `hold` (per slot, bool): a tensile slot that may hold goes to HOLD instead of OFF while
    another slot pushes; a HOLD when nothing pushes any more releases.

    A sliding slot's direction follows its velocity, except where that velocity points
    back against the direction, slower than DRIFT_SPEED: the direction then stays. An
    engaging pass tries such a point as sticking first (`reverses`); after a pass that may
    not stick it again (`engage=False`), the next step's engaging passes decide (stick, or
    break along the sticking force). A corner held still by the rest of its body (a toe
    corner of a foot whose heel sticks) drifts by about SPEED_TOL, and following that
    drift in the release-only passes turned its friction round from one step to the next.
    A faster reversal is followed, so friction never keeps pushing a point along its
    motion.
    """
    n = geom.normal
    fn = jnp.sum(force * n, -1)
    ft = force - fn[:, None] * n
    ft_norm = _norm(ft)
    vn = jnp.sum(v_after * n, -1)
    vt = v_after - vn[:, None] * n
    vt_norm = _norm(vt)
    active = (mode == STICK) | (mode == SLIDE)
    tensile = active & (fn < -FORCE_TOL)
    breaks = (mode == STICK) & ~tensile & (ft_norm > geom.mu * fn + FORCE_TOL)
    # A sliding point that would stop (or turn back) sticks; if it cannot, it slides again.
    reverses = (mode == SLIDE) & ~tensile & ((jnp.sum(vt * sdir, -1) < -SPEED_TOL) | (vt_norm < SPEED_TOL)) & engage
    touches = (mode == OFF) & (geom.dist < TOUCH_TOL) & (vn < -SPEED_TOL) & engage
    if hold is not None:
        # While anything else pushes, a held point can stay down with zero force (if the
        # torques cannot manage that, the residual shows it and the point releases).
        pushes = active & ~tensile & (fn > FORCE_TOL)
        others = ~jnp.eye(mode.shape[0], dtype=bool)
        support = jnp.any(others & pushes[None, :], -1)
        new = jnp.where(tensile, jnp.where(hold & support, HOLD, OFF), mode)
        new = jnp.where((mode == HOLD) & ~support, OFF, new)
    else:
        new = jnp.where(tensile, OFF, mode)
    new = jnp.where(breaks, SLIDE, new)
    new = jnp.where(reverses, STICK, new)
    # A touch-down while the point moves along the surface starts sliding that way.
    v_now_t = geom.vel - jnp.sum(geom.vel * n, -1)[:, None] * n
    v_now_tn = _norm(v_now_t)
    lands_sliding = touches & (v_now_tn > SPEED_TOL)
    new = jnp.where(touches, jnp.where(lands_sliding, SLIDE, STICK), new)
    slip = -ft / jnp.where(ft_norm > 0, ft_norm, 1.0)[:, None]
    sdir = jnp.where(breaks[:, None], slip, sdir)
    sdir = jnp.where(lands_sliding[:, None], v_now_t / jnp.where(v_now_tn > 0, v_now_tn, 1.0)[:, None], sdir)
    # A drift back against the direction, slower than DRIFT_SPEED, leaves it as it is (see above).
    drifts_back = (jnp.sum(vt * sdir, -1) < 0.0) & (vt_norm < DRIFT_SPEED)
    moving = (new == SLIDE) & (vt_norm > SPEED_TOL) & ~reverses & ~drifts_back
    sdir = jnp.where(moving[:, None], vt / jnp.where(vt_norm > 0, vt_norm, 1.0)[:, None], sdir)
    return new, sdir
