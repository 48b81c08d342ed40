"""Gait metrics of a rollout (issue 5's `metrics.json`), as JAX functions of the `Trajectory`.

Every quantity is first a JAX function of the recorded trajectory, so that it can be
differentiated and used as an objective later (issue 6); where the plain metric is
discontinuous (a fall, a minimum, a maximum, an absolute value) a smooth variant sits
beside it (`soft_fall`, `soft_time_to_fall`, `soft_torso_height_min`, `soft_max`, the `eps`
of `cost_of_transport`...). `gait_metrics` evaluates them all into a plain dict of
numbers for `metrics.json`; the discrete parts (heel strikes, the time of a fall) are
counted there, in numpy.

Conventions (T = n_steps + 1 records, record 0 the initial state; record i the state after
step i, with the forces that step solved for):

- The **walking window** is the time up to the fall (the whole run without one). Gait
  figures (`distance`, `mean_speed`, `steps`, `step_length`, `cadence`,
  `torso_pitch_rms`, `cost_of_transport`) are over that window; what a fall does after it
  is not walking. Physics checks (`max_tensile_contact_force`, `friction_cone_violation`,
  `foot_slip`, `peak_joint_torque`, `max_constraint_error`) and `torso_height_min` are
  over the whole run: a fall must not hide a violation.
- **Fall**: the first record where the torso's centre of mass is less than
  `fall_height` above the terrain under it, or the torso's z axis is more than
  `max_tilt` (60 deg) from the vertical, or a controller machine is in a state named
  `FALLEN`.
- Contact forces are those the terrain exerts on the body at each contact slot, world
  axes; normal and tangent are taken from the contact geometry of the state the step
  started from (where the solver took them), the friction coefficient from the model's
  terrain and contact features (`contact_geometry`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from newtonjax._contact import HOLD, OFF, STICK, contact_geometry
from newtonjax._kinematics import BodyState, kinematics, wrench_bases
from newtonjax._math import quat_to_matrix
from newtonjax._model import FREE_COMPONENTS, Model
from newtonjax._step import Trajectory

MAX_TILT_DEG = 60.0
# Without an explicit fall height: this fraction of the torso's initial height above ground.
FALL_HEIGHT_FRACTION = 0.55
# A foot must have been off the ground this long before a touch-down counts as a heel strike.
MIN_AIR_TIME = 0.05
FALLEN_STATE = "FALLEN"

REQUIRED_KEYS = (
    "fell", "time_to_fall", "distance", "mean_speed", "steps", "step_length", "cadence",
    "torso_height_min", "torso_pitch_rms", "max_tensile_contact_force", "friction_cone_violation",
    "foot_slip", "peak_joint_torque", "cost_of_transport", "max_constraint_error", "wall_time",
    "steps_per_second",
)

UNITS = {
    "time_to_fall": "s", "distance": "m", "mean_speed": "m/s", "steps": "heel strikes",
    "step_length": "m", "cadence": "steps/min", "torso_height_min": "m", "torso_pitch_rms": "deg",
    "torso_tilt_max": "deg", "max_tensile_contact_force": "N", "friction_cone_violation": "N",
    "foot_slip": "m/s", "max_penetration": "m", "peak_joint_torque": "N m", "cost_of_transport": "1",
    "max_constraint_error": "m", "wall_time": "s", "steps_per_second": "1/s", "compile_time": "s",
    "run_time": "s", "sim_time": "s", "height_gained": "m", "max_solver_residual": "1",
}


# --- smooth helpers ---

def soft_max(x, temperature: float, axis=None):
    """`temperature * logsumexp(x / temperature)`: a smooth upper bound of `max(x)`, within
    `temperature * log(n)` of it."""
    return temperature * jax.scipy.special.logsumexp(jnp.asarray(x) / temperature, axis=axis)


def soft_min(x, temperature: float, axis=None):
    """A smooth lower bound of `min(x)` (see `soft_max`)."""
    return -soft_max(-jnp.asarray(x), temperature, axis=axis)


def soft_abs(x, eps: float):
    """`sqrt(x^2 + eps^2) - eps`: |x| with a gradient at 0 (exact as eps -> 0)."""
    return jnp.sqrt(jnp.square(x) + eps * eps) - eps


# --- the trajectory's geometry ---

def _body_states(traj: Trajectory) -> BodyState:
    return BodyState(traj.pos, traj.quat, traj.vel, traj.omega)


def _previous(a):
    """Record i -> the value of record i - 1 (record 0 keeps its own): the step's start."""
    return jnp.concatenate([a[:1], a[:-1]], 0)


def ground_height(model: Model, points):
    """Height of the terrain top under world points (..., 3): the highest plane or box top
    whose footprint holds the point's (x, y); -inf where there is no terrain below."""
    p = jnp.asarray(points)
    terr = model.terrain
    z = jnp.full(p.shape[:-1], -jnp.inf)
    if terr.n_planes:
        n, c = terr.plane_normal, terr.plane_offset  # n . x = c on the plane
        up = n[:, 2] > 1e-6
        zp = (c - p[..., None, 0] * n[:, 0] - p[..., None, 1] * n[:, 1]) / jnp.where(up, n[:, 2], 1.0)
        z = jnp.maximum(z, jnp.max(jnp.where(up, zp, -jnp.inf), -1))
    if terr.n_boxes:
        lo, hi = terr.box_center - terr.box_half, terr.box_center + terr.box_half
        inside = ((p[..., None, 0] >= lo[:, 0]) & (p[..., None, 0] <= hi[:, 0])
                  & (p[..., None, 1] >= lo[:, 1]) & (p[..., None, 1] <= hi[:, 1]))
        z = jnp.maximum(z, jnp.max(jnp.where(inside, hi[:, 2], -jnp.inf), -1))
    return z


def com_position(model: Model, traj: Trajectory):
    """The whole figure's centre of mass (T, 3)."""
    m = jnp.asarray(model.mass)
    return jnp.einsum("b,tbi->ti", m, traj.pos) / jnp.sum(m)


def torso_height(model: Model, traj: Trajectory, torso: str = "torso"):
    """The torso's COM height above the terrain under it (T,) (on flat ground: its z)."""
    p = traj.pos[:, model.body_index(torso)]
    g = ground_height(model, p)
    return p[:, 2] - jnp.where(jnp.isfinite(g), g, 0.0)


def torso_tilt(model: Model, traj: Trajectory, torso: str = "torso"):
    """Angle (rad) between the torso's z axis and the world vertical (T,)."""
    r = quat_to_matrix(traj.quat[:, model.body_index(torso)])
    # atan2(|horizontal part of z|, vertical part), not arccos(z_z): the same angle, with a
    # finite gradient upright (arccos' is infinite at 1, and an upright start made every
    # loss with a fall term NaN). The double where keeps sqrt's gradient at 0 finite.
    s2 = jnp.square(r[:, 0, 2]) + jnp.square(r[:, 1, 2])
    pos = s2 > 0
    s = jnp.where(pos, jnp.sqrt(jnp.where(pos, s2, 1.0)), 0.0)
    return jnp.arctan2(s, r[:, 2, 2])


def torso_pitch(model: Model, traj: Trajectory, torso: str = "torso"):
    """The torso's pitch (rad), as `plot_gait_summary` draws it: the lean of its z axis in
    the world x-z plane, positive towards +x (T,)."""
    r = quat_to_matrix(traj.quat[:, model.body_index(torso)])
    return jnp.arctan2(r[:, 0, 2], r[:, 2, 2])


def contact_geometries(model: Model, traj: Trajectory):
    """The contact geometry (`newtonjax._contact.ContactGeom`) of every recorded state,
    stacked over the records: what `contact_frames` and `penetration` read."""
    return jax.vmap(lambda b: contact_geometry(model, kinematics(model, b)))(_body_states(traj))


def contact_frames(model: Model, traj: Trajectory, geom=None):
    """Per record, the contact geometry: `(normal, mu, tangential point speed)`.

    `normal` (T, K, 3) and `mu` (T, K) are those of the state each step started from (the
    frame of the force recorded with it); the tangential speed (T, K) of each contact point
    is that of the recorded (end of step) state. `geom`: `contact_geometries(model, traj)`
    if already computed.
    """
    geom = contact_geometries(model, traj) if geom is None else geom
    vn = jnp.sum(geom.vel * geom.normal, -1, keepdims=True)
    vt = geom.vel - vn * geom.normal
    return _previous(geom.normal), _previous(geom.mu), jnp.linalg.norm(vt, axis=-1)


def penetration(model: Model, traj: Trajectory, geom=None):
    """Per record and contact slot, how deep the contact point is inside the terrain (or
    the other body) in the recorded state: max(-gap, 0), m, (T, K). Hard contact keeps it
    at the touch tolerance; a step that let a touching point move into the surface with no
    force (a contact left off while it closes) shows here. `geom`:
    `contact_geometries(model, traj)` if already computed."""
    geom = contact_geometries(model, traj) if geom is None else geom
    return jnp.maximum(-geom.dist, 0.0)


def normal_forces(model: Model, traj: Trajectory, frames=None):
    """Normal (T, K) and tangential (T, K, 3) parts of the contact forces; mu (T, K).
    `frames`: `contact_frames(model, traj)` if already computed."""
    n, mu, _ = contact_frames(model, traj) if frames is None else frames
    f = traj.contact_force
    fn = jnp.sum(f * n, -1)
    return fn, f - fn[..., None] * n, mu


def tensile_contact_force(model: Model, traj: Trajectory, temperature: float | None = None):
    """max over records and slots of -f_n (N): > 0 would be a pull. Contacts that only push
    give <= 0 up to solver precision (0 for a slot that is off). With `temperature`, the
    smooth `soft_max`."""
    fn, _, _ = normal_forces(model, traj)
    return jnp.max(-fn) if temperature is None else soft_max(-fn, temperature)


def friction_cone_violation(model: Model, traj: Trajectory, temperature: float | None = None, eps: float = 0.0):
    """max over records and slots of |f_t| - mu f_n (N): > 0 is a force outside the friction
    cone (0 for a slot that is off, mu f_n - |f_t| of margin inside). `eps` smooths |f_t| at
    0 and `temperature` the max."""
    fn, ft, mu = normal_forces(model, traj)
    ftn = jnp.sqrt(jnp.sum(ft * ft, -1) + eps * eps) - eps
    v = ftn - mu * fn
    return jnp.max(v) if temperature is None else soft_max(v, temperature)


def foot_slip(model: Model, traj: Trajectory):
    """max tangential speed (m/s) of a contact point that the step left sticking (STICK or
    HOLD): a stuck foot must not slide. 0 when no point sticks."""
    _, _, vt = contact_frames(model, traj)
    stuck = (traj.contact_mode == STICK) | (traj.contact_mode == HOLD)
    return jnp.max(jnp.where(stuck, vt, 0.0), initial=0.0)


def _free_columns(model: Model):
    """For each joint, its (up to 3) actuation components as (wrench index, valid)."""
    idx = np.zeros((model.n_joints, 3), int)
    valid = np.zeros((model.n_joints, 3), bool)
    for j, kind in enumerate(model.joint_kinds):
        for d, c in enumerate(FREE_COMPONENTS[kind]):
            idx[j, d], valid[j, d] = c, True
    return idx, valid


def joint_torques(model: Model, traj: Trajectory):
    """The actuation components of each joint's wrench (T, J, 3), zero-padded in the order
    of `joint_q` (revolute: about its axis; universal: its two axes; spherical: three;
    prismatic: the force along its axis). Parent on child, N m (N)."""
    idx, valid = _free_columns(model)
    w = traj.joint_wrench[:, np.arange(model.n_joints)[:, None], idx]
    return jnp.where(valid, w, 0.0)


def _joint_motion(model: Model, traj: Trajectory):
    """World torque (T, J, 3) and force (T, J, 3) of the actuation components, bases of each
    step's start state, and the relative angular and anchor velocities of the recorded one."""
    bodies = _body_states(traj)
    kin = jax.vmap(lambda b: kinematics(model, b))(bodies)
    fb, tb = jax.vmap(lambda k: wrench_bases(model, k))(kin)
    fb, tb = _previous(fb), _previous(tb)
    idx, valid = _free_columns(model)
    comp = jnp.where(valid, traj.joint_wrench[:, np.arange(model.n_joints)[:, None], idx], 0.0)  # (T, J, 3)
    is_torque = idx >= 3
    col = np.where(is_torque, idx - 3, idx)
    jj = np.arange(model.n_joints)[:, None]
    tcols = jnp.swapaxes(tb, -1, -2)[:, jj, col]  # (T, J, 3 comps, 3 xyz)
    fcols = jnp.swapaxes(fb, -1, -2)[:, jj, col]
    torque = jnp.einsum("tjc,tjci->tji", jnp.where(is_torque, comp, 0.0), tcols)
    force = jnp.einsum("tjc,tjci->tji", jnp.where(~is_torque & valid, comp, 0.0), fcols)
    par = np.array(model.joint_parent, int)
    chi = np.array(model.joint_child, int)
    w_rel = kin.omega[:, chi] - kin.omega[:, par]
    v_c = kin.vel[:, chi] + jnp.cross(kin.omega[:, chi], kin.arm_c)
    v_p = kin.vel[:, par] + jnp.cross(kin.omega[:, par], kin.arm_p)
    return torque, force, w_rel, v_c - v_p


def joint_power(model: Model, traj: Trajectory):
    """Mechanical power (W) each joint's actuation delivers, (T, J): tau . (omega_child -
    omega_parent) + F . (relative anchor velocity), with tau and F the actuation part of the
    joint wrench (constraint components do no work). Record 0 is 0."""
    torque, force, w_rel, v_rel = _joint_motion(model, traj)
    p = jnp.sum(torque * w_rel, -1) + jnp.sum(force * v_rel, -1)
    return p.at[0].set(0.0)


def joint_torque_magnitudes(model: Model, traj: Trajectory):
    """|actuation torque| of each joint in world axes (T, J) (prismatic: |force|)."""
    torque, force, _, _ = _joint_motion(model, traj)
    return jnp.linalg.norm(torque + force, axis=-1)


def peak_joint_torque(model: Model, traj: Trajectory, temperature: float | None = None):
    """max over records and joints of the joint actuation torque's magnitude (N m)."""
    m = joint_torque_magnitudes(model, traj)[1:]
    return jnp.max(m, initial=0.0) if temperature is None else soft_max(m, temperature)


def distance(model: Model, traj: Trajectory):
    """Forward (+x) displacement of the whole figure's centre of mass (m), first to last record."""
    c = com_position(model, traj)
    return c[-1, 0] - c[0, 0]


def mean_speed(model: Model, traj: Trajectory):
    """`distance` over the elapsed time (m/s)."""
    return distance(model, traj) / jnp.maximum(traj.t[-1] - traj.t[0], 1e-12)


def cost_of_transport(model: Model, traj: Trajectory, eps: float = 0.0):
    """Dimensionless mechanical cost of transport:

        CoT = sum_steps sum_joints |P_j| dt / (m g d),

    `P_j` the joint's actuation power (`joint_power`; positive and negative work both
    cost, as for muscles), `m` the figure's mass, `g` gravity, `d` the `distance`.
    NaN when `d <= 0`. `eps` > 0 smooths |P| at 0 (`soft_abs`). Human walking's
    mechanical CoT is about 0.05-0.1 (metabolic: 0.2-0.4)."""
    p = joint_power(model, traj)[1:]
    dt = jnp.diff(traj.t)
    work = jnp.sum((soft_abs(p, eps) if eps else jnp.abs(p)) * dt[:, None])
    m = jnp.sum(jnp.asarray(model.mass))
    g = jnp.linalg.norm(jnp.asarray(model.gravity))
    d = distance(model, traj)
    return jnp.where(d > 0, work / (m * g * jnp.where(d > 0, d, 1.0)), jnp.nan)


def torso_pitch_rms(model: Model, traj: Trajectory, torso: str = "torso"):
    """Root mean square of the torso pitch over the records (rad)."""
    return jnp.sqrt(jnp.mean(jnp.square(torso_pitch(model, traj, torso))))


def torso_height_min(model: Model, traj: Trajectory, torso: str = "torso"):
    """Lowest torso COM height above the terrain (m)."""
    return jnp.min(torso_height(model, traj, torso))


def soft_torso_height_min(model: Model, traj: Trajectory, temperature: float = 0.01, torso: str = "torso"):
    """Smooth `torso_height_min` (`soft_min`; within `temperature log T` below it)."""
    return soft_min(torso_height(model, traj, torso), temperature)


def default_fall_height(model: Model, traj: Trajectory, torso: str = "torso") -> float:
    """`FALL_HEIGHT_FRACTION` of the torso's initial height above the terrain."""
    return FALL_HEIGHT_FRACTION * float(torso_height(model, jax.tree.map(lambda a: a[:1], traj), torso)[0])


def fall_height_of(model: Model, params, traj: Trajectory, torso: str = "torso"):
    """The fall height a loss scores with (jittable, no gradient through it): the
    parameters' `fall_height` when they have one, else `FALL_HEIGHT_FRACTION` of the
    torso's height above the terrain in `traj`'s first record."""
    fh = getattr(params, "fall_height", None)
    if fh is None:
        fh = FALL_HEIGHT_FRACTION * torso_height(model, traj, torso)[0]
    return jax.lax.stop_gradient(fh)


BLOWN_MARGIN = 10.0  # `fall_margin` of a record after a blow-up: well past a fall


def fall_margin(model: Model, traj: Trajectory, fall_height: float, max_tilt: float = math.radians(MAX_TILT_DEG),
                height_scale: float = 0.05, tilt_scale: float = 0.1, torso: str = "torso",
                smooth: float = 0.0, blown=None):
    """Per record, how far past a fall (T,): the larger of (fall_height - torso height) /
    height_scale and (tilt - max_tilt) / tilt_scale; > 0 is fallen (by the torso), < 0
    upright. `smooth` > 0 takes the larger by `soft_max` at that temperature.

    `blown` (T, bool): records after the simulation blew up. `Program.step` then keeps the
    bodies where they were, often upright, so without it a blow-up would read as a figure
    standing still; with it those records count as fallen (`BLOWN_MARGIN`)."""
    h = (fall_height - torso_height(model, traj, torso)) / height_scale
    a = (torso_tilt(model, traj, torso) - max_tilt) / tilt_scale
    m = soft_max(jnp.stack([h, a]), smooth, axis=0) if smooth > 0 else jnp.maximum(h, a)
    return m if blown is None else jnp.where(blown, BLOWN_MARGIN, m)


def blown_up(traj: Trajectory):
    """Per record, whether the simulation had blown up by then (T, bool): the rollouts
    record a constraint error of inf from the step that did (`Program.step`)."""
    return ~jnp.isfinite(traj.constraint_error)


def fallen(model: Model, traj: Trajectory, fall_height: float, max_tilt: float = math.radians(MAX_TILT_DEG),
           torso: str = "torso"):
    """Per record, whether the torso is down (T, bool) (the machines' FALLEN aside)."""
    return fall_margin(model, traj, fall_height, max_tilt, torso=torso) > 0


def soft_fall(model: Model, traj: Trajectory, fall_height: float, max_tilt: float = math.radians(MAX_TILT_DEG),
              *, height_scale: float = 0.05, tilt_scale: float = 0.1, temperature: float = 0.05,
              torso: str = "torso", blown=None):
    """Smooth "did it fall" in (0, 1): the sigmoid of a soft maximum over time of
    `fall_margin` (which mixes both criteria smoothly). About 1 for a fall, about 0 for a
    figure that stayed upright with margin; differentiable in the trajectory. `blown`: as
    for `fall_margin` (a blow-up is a fall)."""
    m = fall_margin(model, traj, fall_height, max_tilt, height_scale, tilt_scale, torso, smooth=temperature,
                    blown=blown)
    return jax.nn.sigmoid(soft_max(m, temperature))


def soft_time_to_fall(model: Model, traj: Trajectory, fall_height: float,
                      max_tilt: float = math.radians(MAX_TILT_DEG), *, height_scale: float = 0.05,
                      tilt_scale: float = 0.1, torso: str = "torso", blown=None):
    """Smooth time upright (s): the time integral of sigmoid(-running max of `fall_margin`).
    About the time to fall for a fall, the whole duration without one; continuous where
    `time_to_fall` jumps (and is undefined without a fall). `blown`: as for `fall_margin`
    (the time upright ends at a blow-up)."""
    m = fall_margin(model, traj, fall_height, max_tilt, height_scale, tilt_scale, torso, smooth=0.05, blown=blown)
    up = jax.nn.sigmoid(-jax.lax.cummax(m))
    return jnp.sum(up[1:] * jnp.diff(traj.t))


# --- discrete parts: feet, strikes ---

def _side_slots(model: Model) -> dict[str, np.ndarray]:
    """Contact slots per side ("left", "right"), from the names of the bodies they act on."""
    on = np.asarray(model.contact_bodies[0])
    names = [model.body_names[b] if b < model.n_bodies else "" for b in on]
    out = {}
    for side in ("left", "right"):
        mask = np.array([n.startswith(side) for n in names], bool)
        if mask.any():
            out[side] = mask
    return out


def heel_strikes(model: Model, traj: Trajectory, min_air_time: float = MIN_AIR_TIME):
    """Heel strikes: the records where a foot (every contact slot on a body whose name starts
    with its side) touches the terrain after at least `min_air_time` with none of its slots
    in contact. Contact at t = 0 is standing, not a strike.

    **Returns:** list of `(record index, time, side)`, in time order.
    """
    mode = np.asarray(traj.contact_mode)
    t = np.asarray(traj.t)
    strikes = []
    for side, mask in _side_slots(model).items():
        down = (mode[:, mask] != OFF).any(1)
        down_at = np.flatnonzero(down)
        for i in np.flatnonzero(down[1:] & ~down[:-1]) + 1:
            k = np.searchsorted(down_at, i) - 1  # the last record before i with a point down
            air = t[i] - t[down_at[k]] if k >= 0 else np.inf
            if air >= min_air_time - 1e-9:
                strikes.append((int(i), float(t[i]), side))
    strikes.sort()
    return strikes


def _as_names(machine: np.ndarray, state_names) -> dict[str, tuple[str, ...]]:
    """`{machine name: state names}` in column order, from what `gait_metrics` accepts."""
    n_m = machine.shape[1]
    if isinstance(state_names, Mapping):
        names = {str(k): tuple(v) for k, v in state_names.items()}
    elif len(state_names) and not isinstance(state_names[0], str):  # one name list per column
        names = {f"machine{i}": tuple(v) for i, v in enumerate(state_names)}
    else:  # the names of the first machine's states
        names = {"machine" if n_m == 1 else "machine0": tuple(state_names)}
        names |= {f"machine{i}": () for i in range(1, n_m)}
    if len(names) != n_m:
        raise ValueError(f"state_names names {len(names)} machines; the machine array has {n_m} columns")
    return names


def _f(x):
    """A JSON number (NaN and inf become None)."""
    x = float(x)
    return x if math.isfinite(x) else None


@eqx.filter_jit
def metric_arrays(model: Model, traj: Trajectory, torso: str = "torso") -> dict:
    """The per-record arrays `gait_metrics` reduces, in one compiled function: `torso_height`,
    `torso_tilt`, `torso_pitch`, `com` (T, 3), `normal_force`, `tangential_force` (|f_t|),
    `mu`, `slip_speed`, `penetration` (T, K), `joint_torque` (|tau|), `joint_power` (T, J)."""
    geom = contact_geometries(model, traj)
    frames = contact_frames(model, traj, geom)
    fn, ft, mu = normal_forces(model, traj, frames)
    torque, force, w_rel, v_rel = _joint_motion(model, traj)
    power = (jnp.sum(torque * w_rel, -1) + jnp.sum(force * v_rel, -1)).at[0].set(0.0)
    return {
        "torso_height": torso_height(model, traj, torso), "torso_tilt": torso_tilt(model, traj, torso),
        "torso_pitch": torso_pitch(model, traj, torso), "com": com_position(model, traj),
        "normal_force": fn, "tangential_force": jnp.linalg.norm(ft, axis=-1), "mu": mu,
        "slip_speed": frames[2], "penetration": penetration(model, traj, geom),
        "joint_torque": jnp.linalg.norm(torque + force, axis=-1), "joint_power": power,
    }


def gait_metrics(model: Model, traj: Trajectory, machine, state_names, wall_time: float, *,
                 run_time: float | None = None, compile_time: float | None = None,
                 fall_height: float | None = None, max_tilt_deg: float = MAX_TILT_DEG,
                 pushes: Sequence = (), torso: str = "torso", min_air_time: float = MIN_AIR_TIME) -> dict:
    """The metrics of a biped rollout, as a JSON-ready dict (the keys of `REQUIRED_KEYS`
    and extras).

    **Arguments:**
    - `model`, `traj`: what was simulated and its record (T records).
    - `machine`: the machines' states per record, (T,) or (T, n_machines) ints.
    - `state_names`: the state names of the machine (a sequence), or `{machine name: names}`
        in column order. A state named `FALLEN` counts as a fall.
    - `wall_time`: seconds the rollout took (compile included).
    - `run_time`: seconds of it after compile (`steps_per_second` is over it; default:
        `wall_time`); `compile_time`: reported as is.
    - `fall_height`: torso COM height above the terrain below which the figure has fallen
        (default `FALL_HEIGHT_FRACTION` of its initial height); `max_tilt_deg`: torso tilt
        past which it has.
    - `pushes`: the disturbances applied, `(time, fx, fy, fz, duration[, body])`, recorded.

    **Returns:** a dict. `fell`, `time_to_fall` (None without a fall), `fall_reason`;
    over the walking window (see the module docstring): `distance` (COM, m), `mean_speed`,
    `steps` (heel strikes, `heel_strikes`), `step_length` (mean, over strikes, of the
    striking foot's x minus the other foot's, m), `cadence` (60 (steps - 1) / (time from
    the first strike to the last), steps/min; 0 with fewer than two strikes),
    `torso_pitch_rms` (deg), `cost_of_transport` (see `cost_of_transport`; None when the
    figure did not move forward); over the whole run: `torso_height_min` (m above the
    terrain), `max_tensile_contact_force`, `friction_cone_violation` (N, <= 0 within
    solver precision for honest contact), `foot_slip` (m/s), `max_penetration` (m, see
    `penetration`), `peak_joint_torque` (N m),
    `max_constraint_error`; `wall_time`, `steps_per_second`; extras `heel_strike_times`,
    `heel_strike_sides`, `final_machine_state`, `time_in_state`, `pushes`, `units`, `worst`
    (when, and at which contact body or joint, each physics check had its worst value)...
    """
    machine = np.asarray(machine)
    if machine.ndim == 1:
        machine = machine[:, None]
    t = np.asarray(traj.t)
    T = len(t)
    if machine.shape[0] != T:
        raise ValueError(f"machine has {machine.shape[0]} records; the trajectory has {T}")
    names = _as_names(machine, state_names)
    n_steps = T - 1
    dt = float(t[1] - t[0]) if T > 1 else 0.0
    a = {k: np.asarray(v) for k, v in metric_arrays(model, traj, torso).items()}
    height, tilt = a["torso_height"], a["torso_tilt"]
    fh = float(fall_height) if fall_height is not None else FALL_HEIGHT_FRACTION * float(height[0])
    max_tilt = math.radians(max_tilt_deg)

    # The fall: the first record down by height, tilt or machine.
    reasons = {
        f"torso COM below {fh:.3g} m above the terrain": height < fh,
        f"torso tilted more than {max_tilt_deg:g} deg": tilt > max_tilt,
    }
    for col, (mname, snames) in enumerate(names.items()):
        if FALLEN_STATE in snames:
            reasons[f"machine '{mname}' entered {FALLEN_STATE}"] = machine[:, col] == snames.index(FALLEN_STATE)
    first = {r: int(np.argmax(m)) for r, m in reasons.items() if m.any()}
    fell = bool(first)
    k_end = min(first.values()) if fell else T - 1
    reason = "; ".join(r for r, k in first.items() if k == k_end) if fell else None

    strikes = [s for s in heel_strikes(model, traj, min_air_time) if s[0] <= k_end]
    feet = {s: model.body_index(f"{s}_foot") for s in ("left", "right") if f"{s}_foot" in model.body_names}
    pos = np.asarray(traj.pos)
    lengths = [pos[i, feet[side], 0] - pos[i, feet[other], 0] for i, _, side in strikes
               if side in feet and (other := "right" if side == "left" else "left") in feet]
    n_strikes = len(strikes)
    if n_strikes >= 2 and strikes[-1][1] > strikes[0][1]:
        cadence = 60.0 * (n_strikes - 1) / (strikes[-1][1] - strikes[0][1])
    else:
        cadence = 0.0

    mode = np.asarray(traj.contact_mode)
    stuck = (mode == STICK) | (mode == HOLD)
    torque_mag = a["joint_torque"][1:]
    peak_by_joint = {n: _f(torque_mag[:, j].max(initial=0.0)) for j, n in enumerate(model.joint_names)}
    com = a["com"]
    d = float(com[k_end, 0] - com[0, 0])
    duration = float(t[k_end] - t[0])
    work = float(np.sum(np.abs(a["joint_power"][1:k_end + 1]) * np.diff(t[:k_end + 1])[:, None]))
    weight = float(np.sum(np.asarray(model.mass)) * np.linalg.norm(np.asarray(model.gravity)))
    run = run_time if run_time is not None else wall_time
    slot_bodies = [model.body_names[b] for b in model.contact_bodies[0]]

    def worst(values, names):
        """(max, where: {time, name}) of a (T, n) array."""
        if values.size == 0:
            return 0.0, None
        i, j = np.unravel_index(np.argmax(values), values.shape)
        return float(values[i, j]) + 0.0, {"time": round(float(t[i]), 6), "at": names[j]}  # + 0.0: no "-0.0"

    tensile, tensile_at = worst(-a["normal_force"], slot_bodies)
    cone, cone_at = worst(a["tangential_force"] - a["mu"] * a["normal_force"], slot_bodies)
    slip, slip_at = worst(np.where(stuck, a["slip_speed"], 0.0), slot_bodies)
    pen, pen_at = worst(a["penetration"], slot_bodies)
    peak, peak_at = worst(torque_mag, list(model.joint_names))
    if peak_at is not None:
        peak_at["time"] = round(float(t[1:][np.argmax(torque_mag.max(1))]), 6)

    # Record k > 0 ends the step from t[k-1] to t[k], which ended in machine state
    # machine[k]; steps are not all dt long where touch-downs end them (touchdown "end").
    time_in_state = {}
    span = np.diff(t) if T > 1 else np.zeros(1)
    for col, (mname, snames) in enumerate(names.items()):
        after = machine[1:, col] if T > 1 else machine[:, col]
        time_in_state[mname] = {(snames[v] if 0 <= v < len(snames) else str(int(v))): round(float(span[after == v].sum()), 6)
                                for v in np.unique(after)}
    final_states = {m: (s[machine[-1, c]] if 0 <= machine[-1, c] < len(s) else str(int(machine[-1, c])))
                    for c, (m, s) in enumerate(names.items())}

    metrics = {
        "fell": fell,
        "time_to_fall": round(float(t[k_end]), 6) if fell else None,
        "fall_reason": reason,
        "distance": _f(d),
        "mean_speed": _f(d / duration) if duration > 0 else 0.0,
        "steps": n_strikes,
        "step_length": _f(np.mean(lengths)) if lengths else 0.0,
        "cadence": _f(cadence),
        "torso_height_min": _f(height.min()),
        "torso_pitch_rms": _f(np.degrees(np.sqrt(np.mean(np.square(a["torso_pitch"][: k_end + 1]))))),
        "torso_tilt_max": _f(np.degrees(tilt.max())),
        "max_tensile_contact_force": _f(tensile),
        "friction_cone_violation": _f(cone),
        "foot_slip": _f(slip),
        "max_penetration": _f(pen),
        "peak_joint_torque": _f(peak),
        "worst": {"max_tensile_contact_force": tensile_at, "friction_cone_violation": cone_at, "foot_slip": slip_at,
                  "max_penetration": pen_at, "peak_joint_torque": peak_at},
        "peak_joint_torque_by_joint": peak_by_joint,
        "cost_of_transport": _f(work / (weight * d)) if d > 0 and weight > 0 else None,
        "max_constraint_error": _f(np.max(np.asarray(traj.constraint_error))),
        "max_solver_residual": _f(np.max(np.asarray(traj.residual))),
        "unsettled_steps": int(np.sum(~np.asarray(traj.settled))),
        "wall_time": _f(wall_time),
        "run_time": _f(run),
        "compile_time": _f(compile_time) if compile_time is not None else None,
        "steps_per_second": _f(n_steps / run) if run and run > 0 else None,
        "n_steps": n_steps,
        "dt": dt,
        "sim_time": _f(t[-1] - t[0]),
        "fall_height": fh,
        "height_gained": _f(com[k_end, 2] - com[0, 2]),
        "final_com": [_f(v) for v in com[-1]],
        "heel_strike_times": [round(s[1], 6) for s in strikes],
        "heel_strike_sides": [s[2] for s in strikes],
        "final_machine_state": next(iter(final_states.values())),
        "final_machine_states": final_states,
        "time_in_state": time_in_state,
        "pushes": [{"time": float(p[0]), "force": [float(p[1]), float(p[2]), float(p[3])], "duration": float(p[4]),
                    "body": str(p[5]) if len(p) > 5 else torso} for p in pushes],
        "units": dict(UNITS),
    }
    return metrics


__all__ = [
    "REQUIRED_KEYS", "com_position", "contact_frames", "contact_geometries", "cost_of_transport", "distance", "fall_margin",
    "fallen", "foot_slip", "friction_cone_violation", "gait_metrics", "ground_height", "heel_strikes",
    "joint_power", "joint_torque_magnitudes", "joint_torques", "mean_speed", "normal_forces",
    "peak_joint_torque", "penetration", "soft_abs", "soft_fall", "soft_max", "soft_min", "soft_time_to_fall",
    "soft_torso_height_min", "tensile_contact_force", "torso_height", "torso_height_min", "torso_pitch",
    "torso_pitch_rms", "torso_tilt",
]
