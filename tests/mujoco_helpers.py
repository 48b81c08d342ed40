"""MuJoCo as an independent oracle: the same physical model as a newtonjax spec, in MJCF.

newtonjax works in maximal coordinates (every body its own pose, joints as constraint
rows); MuJoCo in generalised coordinates (joint angles, the tree's kinematics gives the
poses). `spec_to_mjcf` writes a spec as a MuJoCo body tree whose *reference* pose is the
spec's t = 0 pose:

- each MuJoCo body frame is our body frame at t = 0 (origin at the COM, axes the body
  axes), given relative to its parent body; the inertia sits at the frame origin
  (`<inertial pos="0 0 0" fullinertia=...>`), so `data.xipos` is our COM and `data.xquat`
  our body orientation;
- revolute -> one hinge, universal -> two hinges in the child (MuJoCo composes a body's
  joints in order, so the first axis stays fixed in the parent and the second turns with
  the child, as ours do), spherical -> ball, prismatic -> slide, fixed -> no joint, and a
  body without a parent joint -> free joint;
- joint anchors and axes in child body coordinates; damping, armature, friction loss 0;
  no contact.

Joint coordinates at t = 0 are then the reference `qpos0`, matching newtonjax, which
measures joint angles from the t = 0 configuration.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from newtonjax import BodySpec, JointSpec, ModelSpec
from newtonjax._spec import TerrainSpec


# --- small rotation helpers (numpy, wxyz) -------------------------------------------

def quat_to_matrix(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quat_mul(p, q) -> np.ndarray:
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ])


def quat_conj(q) -> np.ndarray:
    return np.asarray(q, float) * np.array([1.0, -1.0, -1.0, -1.0])


def axis_angle_quat(axis, angle) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def quat_angle(q1, q2) -> np.ndarray:
    """Angle (rad) of the rotation between two (batches of) quaternions, sign-blind.

    From the relative quaternion's vector part with atan2: 2 arccos|q1 . q2| would lose
    half the digits near zero (resolution ~1e-8 rad).
    """
    q1 = np.asarray(q1, float) / np.linalg.norm(q1, axis=-1, keepdims=True)
    q2 = np.asarray(q2, float) / np.linalg.norm(q2, axis=-1, keepdims=True)
    w1, v1 = q1[..., :1], q1[..., 1:]
    w2, v2 = q2[..., :1], q2[..., 1:]
    # conj(q1) * q2
    w = np.sum(q1 * q2, -1)
    v = w1 * v2 - w2 * v1 - np.cross(v1, v2)
    return 2 * np.arctan2(np.linalg.norm(v, axis=-1), np.abs(w))


# --- model builders shared by the oracle tests and benchmarks/core.py ---------------

def box_inertia(mass, size) -> np.ndarray:
    a, b, c = size
    return mass / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])


def rod_chain_spec(name, kind, rotations, *, masses, lengths, inertias, gravity=(0, 0, -9.81)) -> ModelSpec:
    """A chain of rods hanging from the world at the origin, tip to tip.

    Link i is rotated by `rotations[i]` (wxyz, body -> world, absolute) from hanging
    straight down along -z (its body z axis points up the rod, from COM to its top
    anchor). `kind` is "revolute" (all axes world +y at t = 0) or "spherical".
    """
    bodies, joints = [], []
    top = np.zeros(3)
    for i, (q, m, length, inertia) in enumerate(zip(rotations, masses, lengths, inertias)):
        R = quat_to_matrix(q)
        com = top + R @ np.array([0.0, 0.0, -length / 2])
        bodies.append(BodySpec(name=f"link{i}", mass=float(m), inertia=np.asarray(inertia, float),
                               position=com, orientation=np.asarray(q, float) / np.linalg.norm(q)))
        axes = (np.array([0.0, 1.0, 0.0]),) if kind == "revolute" else ()
        joints.append(JointSpec(name=f"joint{i}", kind=kind, parent="world" if i == 0 else f"link{i - 1}",
                                child=f"link{i}", anchor=top.copy(), axes=axes))
        top = top + R @ np.array([0.0, 0.0, -length])
    return ModelSpec(name=name, bodies=tuple(bodies), joints=tuple(joints), gravity=np.asarray(gravity, float))


def double_pendulum_spec(theta1, theta2) -> ModelSpec:
    """Two 1 m, 1 kg rods on hinges about +y; `theta1`, `theta2` the absolute angles from
    hanging down (a positive angle about +y swings the rod's lower end towards -x)."""
    rot = [axis_angle_quat([0, 1, 0], theta1), axis_angle_quat([0, 1, 0], theta2)]
    inertia = np.diag([0.084, 0.084, 0.0004])
    spec = rod_chain_spec("double_pendulum", "revolute", rot, masses=[1.0, 1.0], lengths=[1.0, 1.0],
                          inertias=[inertia, inertia])
    names = ("upper", "lower")
    bodies = tuple(dataclasses.replace(b, name=n) for b, n in zip(spec.bodies, names))
    joints = (dataclasses.replace(spec.joints[0], name="shoulder", child="upper"),
              dataclasses.replace(spec.joints[1], name="elbow", parent="upper", child="lower"))
    return dataclasses.replace(spec, bodies=bodies, joints=joints)


def _cylinder_inertia(m, r, length):
    side = m * (3 * r * r + length * length) / 12
    return np.diag([side, side, m * r * r / 2])


def biped_tree_spec() -> ModelSpec:
    """The biped-size floating tree: torso and two 4-body legs, knees bent 0.2 rad, every
    body moving with one rigid motion (omega = (0.5, 1, 0.3) rad/s, torso v = (0.5, 0, 2) m/s)."""
    torso_com = np.array([0.0, 0.0, 1.25])
    bodies = [BodySpec(name="torso", mass=57.6, inertia=box_inertia(57.6, (0.2, 0.35, 0.6)),
                       position=torso_com)]
    joints = []
    for side, y in (("left", 0.1), ("right", -0.1)):
        hip = torso_com + np.array([0.0, y, -0.3])
        # Thigh leans forward 0.1 rad, shank back as much; body z points up each segment.
        thigh_q, shank_q = axis_angle_quat([0, 1, 0], -0.1), axis_angle_quat([0, 1, 0], 0.1)
        thigh_up, shank_up = quat_to_matrix(thigh_q)[:, 2], quat_to_matrix(shank_q)[:, 2]
        knee = hip - 0.441 * thigh_up
        ankle = knee - 0.443 * shank_up
        foot_com = ankle + np.array([0.05, 0.0, -0.04])
        toe_joint = foot_com + np.array([0.1, 0.0, -0.01])
        toe_com = toe_joint + np.array([0.035, 0.0, 0.0])
        bodies += [
            BodySpec(name=f"{side}_thigh", mass=8.5, inertia=_cylinder_inertia(8.5, 0.06, 0.441),
                     position=hip - 0.2205 * thigh_up, orientation=thigh_q),
            BodySpec(name=f"{side}_shank", mass=3.95, inertia=_cylinder_inertia(3.95, 0.045, 0.443),
                     position=knee - 0.2215 * shank_up, orientation=shank_q),
            BodySpec(name=f"{side}_foot", mass=1.0, inertia=box_inertia(1.0, (0.2, 0.09, 0.06)), position=foot_com),
            BodySpec(name=f"{side}_toe", mass=0.23, inertia=box_inertia(0.23, (0.07, 0.09, 0.04)), position=toe_com),
        ]
        ey, ex = np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])
        joints += [
            JointSpec(name=f"{side}_hip", kind="spherical", parent="torso", child=f"{side}_thigh", anchor=hip),
            JointSpec(name=f"{side}_knee", kind="revolute", parent=f"{side}_thigh", child=f"{side}_shank",
                      anchor=knee, axes=(ey,)),
            JointSpec(name=f"{side}_ankle", kind="universal", parent=f"{side}_shank", child=f"{side}_foot",
                      anchor=ankle, axes=(ey, ex)),
            JointSpec(name=f"{side}_toe", kind="revolute", parent=f"{side}_foot", child=f"{side}_toe",
                      anchor=toe_joint, axes=(ey,)),
        ]
    omega, v0 = np.array([0.5, 1.0, 0.3]), np.array([0.5, 0.0, 2.0])
    bodies = [dataclasses.replace(b, velocity=v0 + np.cross(omega, b.position - torso_com), angular_velocity=omega)
              for b in bodies]
    return ModelSpec(name="biped_tree", bodies=tuple(bodies), joints=tuple(joints), gravity=np.array([0.0, 0.0, -9.81]))


# --- MJCF ---------------------------------------------------------------------------

def _fmt(v) -> str:
    return " ".join(repr(float(x)) for x in np.atleast_1d(np.asarray(v, float)))


def spec_to_mjcf(spec: ModelSpec, dt: float, integrator: str = "RK4") -> str:
    """MJCF text of the spec's bodies and joints (trees only; see the module docstring).

    **Arguments:**
    - `spec`: a newtonjax model spec; its springs and joint spring-dampers must be absent.
    - `dt`: MuJoCo's `timestep`.
    - `integrator`: MuJoCo integrator ("RK4", "Euler", "implicit", "implicitfast").

    **Returns:** the XML string. Raises `ValueError` for what MuJoCo's tree cannot express.
    """
    if spec.springs:
        raise ValueError(f"spec '{spec.name}': springs are not translated to MJCF")
    names = [b.name for b in spec.bodies]
    by_name = {b.name: b for b in spec.bodies}
    parent_joint = {}
    for j in spec.joints:
        if any(j.stiffness) or any(j.damping):
            raise ValueError(f"joint '{j.name}': joint spring-dampers are not translated to MJCF")
        if j.child in parent_joint:
            raise ValueError(f"body '{j.child}' is the child of two joints ('{parent_joint[j.child].name}', "
                             f"'{j.name}'): a kinematic loop, which MuJoCo's tree cannot express")
        if j.child == "world":
            raise ValueError(f"joint '{j.name}': the world cannot be a child")
        parent_joint[j.child] = j
    children = {n: [] for n in ["world"] + names}
    for n in names:
        j = parent_joint.get(n)
        children[j.parent if j is not None else "world"].append(n)

    def frame(n):
        if n == "world":
            return np.zeros(3), np.array([1.0, 0, 0, 0])
        b = by_name[n]
        return np.asarray(b.position, float), np.asarray(b.orientation, float) / np.linalg.norm(b.orientation)

    lines = []

    def emit(n, depth, visiting):
        if n in visiting:
            raise ValueError(f"body '{n}' is its own ancestor")
        b = by_name[n]
        pp, pq = frame(parent_joint[n].parent if n in parent_joint else "world")
        cp, cq = frame(n)
        rel_pos = quat_to_matrix(pq).T @ (cp - pp)
        rel_quat = quat_mul(quat_conj(pq), cq)
        Rc = quat_to_matrix(cq)
        ind = "  " * depth
        lines.append(f'{ind}<body name="{n}" pos="{_fmt(rel_pos)}" quat="{_fmt(rel_quat)}">')
        I = np.asarray(b.inertia, float)
        I = 0.5 * (I + I.T)
        full = [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]
        lines.append(f'{ind}  <inertial pos="0 0 0" mass="{float(b.mass)!r}" fullinertia="{_fmt(full)}"/>')
        j = parent_joint.get(n)
        if j is None:
            lines.append(f'{ind}  <freejoint name="{n}_free"/>')
        else:
            pos = Rc.T @ (np.asarray(j.anchor, float) - cp)
            common = f'pos="{_fmt(pos)}" damping="0" armature="0" frictionloss="0"'
            if j.kind == "revolute":
                lines.append(f'{ind}  <joint name="{j.name}" type="hinge" axis="{_fmt(Rc.T @ j.axes[0])}" {common}/>')
            elif j.kind == "universal":
                for k, ax in enumerate(j.axes):
                    lines.append(f'{ind}  <joint name="{j.name}_{k}" type="hinge" axis="{_fmt(Rc.T @ ax)}" {common}/>')
            elif j.kind == "spherical":
                lines.append(f'{ind}  <joint name="{j.name}" type="ball" {common}/>')
            elif j.kind == "prismatic":
                lines.append(f'{ind}  <joint name="{j.name}" type="slide" axis="{_fmt(Rc.T @ j.axes[0])}" {common}/>')
            elif j.kind != "fixed":
                raise ValueError(f"joint '{j.name}': kind '{j.kind}' has no MJCF translation")
        for c in children[n]:
            emit(c, depth + 1, visiting | {n})
        lines.append(f"{ind}</body>")

    for n in children["world"]:
        emit(n, 2, frozenset())
    placed = sum(1 for ln in lines if ln.lstrip().startswith("<body "))
    if placed != len(names):
        raise ValueError(f"spec '{spec.name}': {len(names) - placed} bodies are not connected to the tree")
    body_xml = "\n".join(lines)
    return f"""<mujoco model="{spec.name}">
  <compiler angle="radian" inertiafromgeom="false" balanceinertia="false"/>
  <option timestep="{float(dt)!r}" integrator="{integrator}" gravity="{_fmt(spec.gravity)}">
    <flag contact="disable"/>
  </option>
  <worldbody>
{body_xml}
  </worldbody>
</mujoco>
"""


class MujocoOracle:
    """A compiled MuJoCo model of a spec plus the map from our body order to MuJoCo ids."""

    def __init__(self, spec: ModelSpec, dt: float, integrator: str = "RK4"):
        self.spec = spec
        self.xml = spec_to_mjcf(spec, dt, integrator)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self.body_ids = np.array([mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, b.name)
                                  for b in spec.bodies])
        self.reset()
        pos, quat = self.poses()
        want_pos = np.array([b.position for b in spec.bodies], float)
        want_quat = np.array([np.asarray(b.orientation, float) / np.linalg.norm(b.orientation) for b in spec.bodies])
        if np.max(np.abs(pos - want_pos)) > 1e-9 or np.max(quat_angle(quat, want_quat)) > 1e-9:
            raise AssertionError("MJCF reference pose does not reproduce the spec's t = 0 pose")

    def reset(self, qvel=None):
        """Reference pose (= the spec's t = 0 pose), generalised velocity `qvel` (default 0)."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = self.model.qpos0
        if qvel is not None:
            self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)

    def poses(self):
        """COM positions and body orientations (wxyz), in our body order."""
        return self.data.xipos[self.body_ids].copy(), self.data.xquat[self.body_ids].copy()

    def body_velocities(self):
        """World COM velocities and world angular velocities, in our body order."""
        vel, omega = [], []
        res = np.zeros(6)
        for i in self.body_ids:
            mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_BODY, int(i), res, 0)
            omega.append(res[:3].copy())
            vel.append(res[3:].copy())
        return np.array(vel), np.array(omega)

    def qvel_from_spec(self, tol: float = 1e-9) -> np.ndarray:
        """The generalised velocity whose body velocities are the spec's (least squares
        on the body Jacobians at the reference pose); `ValueError` if the spec's
        velocities do not fit the joints to `tol`."""
        self.reset()
        m, d = self.model, self.data
        rows, target = [], []
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        for i, b in zip(self.body_ids, self.spec.bodies):
            mujoco.mj_jacBodyCom(m, d, jacp, jacr, int(i))
            rows += [jacp.copy(), jacr.copy()]
            target += [np.asarray(b.velocity, float), np.asarray(b.angular_velocity, float)]
        J, v = np.concatenate(rows), np.concatenate(target)
        qvel = np.linalg.lstsq(J, v, rcond=None)[0]
        if np.max(np.abs(J @ qvel - v), initial=0.0) > tol:
            raise ValueError(f"spec '{self.spec.name}': body velocities are not consistent with the joints")
        return qvel

    def spec_with_velocities(self, qvel) -> ModelSpec:
        """Our spec with each body's initial velocity read back from MuJoCo at `qvel`, so both
        simulators start from the same, joint-consistent, state."""
        self.reset(qvel)
        vel, omega = self.body_velocities()
        bodies = tuple(dataclasses.replace(b, velocity=v, angular_velocity=w)
                       for b, v, w in zip(self.spec.bodies, vel, omega))
        return dataclasses.replace(self.spec, bodies=bodies)

    def rollout(self, n_steps: int, qvel=None, before_step=None):
        """`n_steps` of `mj_step` from the reference pose, generalised velocity `qvel`.

        `before_step(model, data)`, if given, runs before each step (to apply
        `data.xfrc_applied`, say). **Returns:** a dict of t (T,), pos (T,N,3) COM, quat
        (T,N,4) wxyz, vel (T,N,3) COM velocity and omega (T,N,3) angular velocity, both in
        world coordinates, in our body order; T = n_steps + 1 with row 0 the initial state,
        as newtonjax's `Trajectory`.
        """
        self.reset(qvel)
        n = len(self.body_ids)
        out = dict(t=np.zeros(n_steps + 1), pos=np.zeros((n_steps + 1, n, 3)), quat=np.zeros((n_steps + 1, n, 4)),
                   vel=np.zeros((n_steps + 1, n, 3)), omega=np.zeros((n_steps + 1, n, 3)))
        m, d = self.model, self.data

        def record(k):
            out["t"][k] = d.time
            out["pos"][k], out["quat"][k] = self.poses()
            out["vel"][k], out["omega"][k] = self.body_velocities()

        record(0)
        for k in range(1, n_steps + 1):
            if before_step is not None:
                before_step(m, d)
            mujoco.mj_step(m, d)
            # mj_step leaves the derived quantities at the start of the step: refresh the
            # ones the record reads at its end.
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_comVel(m, d)
            record(k)
        return out


FIELDS = {  # field -> (how the error is measured, unit)
    "pos": ("|COM position difference|", "m"),
    "quat": ("angle of the relative rotation", "rad"),
    "vel": ("|COM velocity difference|", "m/s"),
    "omega": ("|angular velocity difference|", "rad/s"),
}


def field_errors(ours: dict, theirs: dict, field: str) -> np.ndarray:
    """(T, N) error of one field between two trajectories on the same time grid."""
    a, b = np.asarray(ours[field]), np.asarray(theirs[field])
    if field == "quat":
        return quat_angle(a, b)
    return np.linalg.norm(a - b, axis=-1)


def compare_trajectories(names, t, ours: dict, theirs: dict, tolerances: dict):
    """Field-by-field worst errors: a list of (body, field, time, error, tolerance), worst
    relative to its tolerance first. `tolerances` maps a field of `FIELDS` to its tolerance."""
    rows = []
    for field, tol in tolerances.items():
        err = field_errors(ours, theirs, field)
        for i, n in enumerate(names):
            k = int(np.argmax(err[:, i]))
            rows.append((n, field, float(t[k]), float(err[k, i]), tol))
    return sorted(rows, key=lambda r: -r[3] / r[4])


def format_errors(rows) -> str:
    return "\n".join(f"  body '{n}', field '{f}' ({FIELDS[f][0]}): max error {e:.3e} {FIELDS[f][1]} "
                     f"at t = {t:.4f} s (tolerance {tol:.1e})" for n, f, t, e, tol in rows)


SOLE_HALF = (0.1, 0.045, 0.03)  # half the foot box of `biped_tree_spec` (0.2 x 0.09 x 0.06 m)


def sole_corners():
    hx, hy, hz = SOLE_HALF
    return np.array([[sx * hx, sy * hy, -hz] for sx in (1, -1) for sy in (1, -1)])


def tree_specs():
    """The biped-size tree at rest: (no contact, soles on a floor, soles with a floor out of reach);
    `benchmarks/contact.py`'s scenes."""
    spec = biped_tree_spec()
    rest = tuple(dataclasses.replace(b, velocity=np.zeros(3), angular_velocity=np.zeros(3)) for b in spec.bodies)
    free = dataclasses.replace(spec, name="tree9", bodies=rest)
    corners = sole_corners()
    bodies, lowest = [], np.inf
    for b in rest:
        if b.name.endswith("_foot"):
            b = dataclasses.replace(b, contact_points=corners)
            world = b.position + corners @ quat_to_matrix(b.orientation).T
            lowest = min(lowest, float(world[:, 2].min()))
        bodies.append(b)

    def with_floor(name, offset):
        floor = TerrainSpec(name="floor", kind="plane", normal=np.array([0.0, 0.0, 1.0]), offset=offset,
                            friction=0.8, restitution=0.0)
        return dataclasses.replace(free, name=name, bodies=tuple(bodies), terrain=(floor,))

    return free, with_floor("tree9_soles_on_floor", lowest), with_floor("tree9_floor_out_of_reach", lowest - 1.0e4)
