"""The 14-DOF biped (`newtonjax.models._biped`, `biped.toml`, `biped_stairs.toml`).

Its numbers (Winter's proportions, DESIGN.md section 7), its standing pose and contact
points, the bundled files against the generator, and its dynamics against MuJoCo: hung
from nothing, the passive biped tumbles in free fall exactly as MuJoCo's does.
"""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from helpers import assert_specs_equal, joint_velocity_residual, rotation_matrix
from mujoco_helpers import MujocoOracle, compare_trajectories, format_errors, quat_angle

import newtonjax as nj
from newtonjax._contact import contact_geometry
from newtonjax._kinematics import BodyState, kinematics
from newtonjax._spec import JOINT_DOF
from newtonjax.models import example_path
from newtonjax.models._biped import BUNDLED, biped_spec, write_bundled
from newtonjax_cli import main

SEGMENTS = ("thigh", "shank", "foot", "toe")
BODIES = ("torso",) + tuple(f"{side}_{seg}" for side in ("left", "right") for seg in SEGMENTS)
JOINTS = {"hip": "spherical", "knee": "revolute", "ankle": "universal", "toe": "revolute"}
SIZES = [(1.8, 85.0), (1.6, 60.0)]


def _by_name(items):
    return {item.name: item for item in items}


def _lengths(spec):
    """Hip-knee and knee-ankle distances, heel-to-toe-tip length, ankle height (left leg)."""
    joints = _by_name(spec.joints)
    hip, knee, ankle = (joints[f"left_{j}"].anchor for j in ("hip", "knee", "ankle"))
    points = _contact_points_world(spec)
    return (np.linalg.norm(hip - knee), np.linalg.norm(knee - ankle),
            np.ptp(points[:, 0]), ankle[2])


def _contact_points_world(spec):
    out = []
    for body in spec.bodies:
        if body.contact_points is not None:
            out += list(body.position + np.asarray(body.contact_points) @ rotation_matrix(body.orientation).T)
    return np.array(out)


def _top_of_torso(spec):
    torso = _by_name(spec.bodies)["torso"]
    return torso.position[2] + 0.5 * torso.shape.size[2]


# --- the numbers ---------------------------------------------------------------------

@pytest.mark.parametrize("height, mass", SIZES)
def test_masses_and_lengths_are_winters(height, mass):
    spec = biped_spec(height, mass)
    bodies = _by_name(spec.bodies)
    assert tuple(bodies) == BODIES
    assert abs(sum(b.mass for b in spec.bodies) - mass) < 1e-9
    for side in ("left", "right"):
        assert bodies[f"{side}_thigh"].mass == pytest.approx(0.100 * mass, rel=1e-12)
        assert bodies[f"{side}_shank"].mass == pytest.approx(0.0465 * mass, rel=1e-12)
        foot = bodies[f"{side}_foot"].mass + bodies[f"{side}_toe"].mass
        assert foot == pytest.approx(0.0145 * mass, rel=1e-12)
    assert bodies["torso"].mass == pytest.approx(0.678 * mass, rel=1e-12)
    thigh, shank, foot, ankle_height = _lengths(spec)
    np.testing.assert_allclose([thigh, shank, foot, ankle_height],
                               np.array([0.245, 0.246, 0.152, 0.039]) * height, rtol=1e-12)
    # Winter's COM positions: 0.433 of the segment from its proximal joint.
    joints = _by_name(spec.joints)
    for seg, (top, bottom) in (("thigh", ("hip", "knee")), ("shank", ("knee", "ankle"))):
        a, b = joints[f"left_{top}"].anchor, joints[f"left_{bottom}"].anchor
        np.testing.assert_allclose(bodies[f"left_{seg}"].position, a + 0.433 * (b - a), atol=1e-12)


@pytest.mark.parametrize("height, mass", SIZES)
def test_standing_height(height, mass):
    spec = biped_spec(height, mass)
    assert _top_of_torso(spec) == pytest.approx(height, rel=0.05)
    assert _top_of_torso(spec) < height


def test_fourteen_actuated_degrees_of_freedom():
    spec = biped_spec()
    assert sum(JOINT_DOF[j.kind] for j in spec.joints) == 14
    assert all(j.actuated for j in spec.joints)
    joints = _by_name(spec.joints)
    tree9 = nj.load_model_spec(example_path("tree9"))
    assert [b.name for b in spec.bodies] == [b.name for b in tree9.bodies]
    assert list(joints) == [j.name for j in tree9.joints]
    ey, ex = [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]
    for side in ("left", "right"):
        for joint, kind in JOINTS.items():
            assert joints[f"{side}_{joint}"].kind == kind
        hip, knee = joints[f"{side}_hip"], joints[f"{side}_knee"]
        ankle, toe = joints[f"{side}_ankle"], joints[f"{side}_toe"]
        assert (hip.parent, hip.child) == ("torso", f"{side}_thigh")
        assert (ankle.parent, ankle.child) == (f"{side}_shank", f"{side}_foot")
        np.testing.assert_array_equal(knee.axes[0], ey)
        np.testing.assert_array_equal(toe.axes[0], ey)
        np.testing.assert_array_equal(np.array(ankle.axes), [ey, ex])  # pitch, then roll


def test_standing_pose():
    knee_bend = 0.1
    spec = biped_spec(knee_bend=knee_bend)
    bodies, joints = _by_name(spec.bodies), _by_name(spec.joints)
    for side, y in (("left", 0.1), ("right", -0.1)):
        hip, knee, ankle = (joints[f"{side}_{j}"].anchor for j in ("hip", "knee", "ankle"))
        np.testing.assert_allclose(hip, [0.0, y, hip[2]], atol=1e-15)
        thigh, shank = hip - knee, knee - ankle
        bend = np.arccos(thigh @ shank / np.linalg.norm(thigh) / np.linalg.norm(shank))
        assert bend == pytest.approx(knee_bend, rel=1e-9)
        assert knee[0] > hip[0] and knee[0] > ankle[0]  # knees forward
        assert abs(ankle[0] - hip[0]) < 1e-3  # ankle under the hip
        for seg, up in (("thigh", thigh), ("shank", shank)):  # body z points up the segment
            z = rotation_matrix(bodies[f"{side}_{seg}"].orientation)[:, 2]
            np.testing.assert_allclose(z, up / np.linalg.norm(up), atol=1e-12)
    for body in spec.bodies:
        np.testing.assert_array_equal(body.velocity, 0.0)
        np.testing.assert_array_equal(body.angular_velocity, 0.0)
    for joint in spec.joints:
        for residual in joint_velocity_residual(spec, joint):
            np.testing.assert_array_equal(residual, 0.0)
        # Every anchor lies on or inside the shapes of both bodies it joins.
        for name in (joint.parent, joint.child):
            body = bodies[name]
            local = rotation_matrix(body.orientation).T @ (joint.anchor - body.position)
            assert _outside(body.shape, local) < 1e-12, (joint.name, name, local)
    # Facing +x: the toe tips ahead of the heels, the whole-body COM over the feet.
    points = _contact_points_world(spec)
    com = sum(b.mass * b.position for b in spec.bodies) / sum(b.mass for b in spec.bodies)
    assert points[:, 0].min() < com[0] < points[:, 0].max()
    assert abs(com[1]) < 1e-12


def _outside(shape, p):
    """Distance of body point `p` outside a box or capsule (negative inside)."""
    if shape.kind == "capsule":
        return np.linalg.norm(p - [0.0, 0.0, np.clip(p[2], -shape.length / 2, shape.length / 2)]) - shape.radius
    q = np.abs(p) - np.asarray(shape.size) / 2
    return np.linalg.norm(np.maximum(q, 0)) + min(q.max(), 0)


def test_scales_with_height_and_mass():
    big, small = biped_spec(1.8, 85.0), biped_spec(1.6, 60.0)
    length, weight = 1.6 / 1.8, 60.0 / 85.0
    for a, b in zip(big.bodies, small.bodies):
        assert b.mass == pytest.approx(weight * a.mass, rel=1e-12)
        np.testing.assert_allclose(b.position, length * a.position, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(b.inertia, weight * length**2 * a.inertia, rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(b.orientation, a.orientation, rtol=0, atol=0)
    nj.build_model(small)


# --- contact and terrain ------------------------------------------------------------

@pytest.mark.parametrize("name", ["biped", "biped_stairs"])
def test_contact_points_touch_the_ground(name):
    model = nj.load_model(name)
    assert model.n_contacts == 8 and model.contact_pairs == ()  # no body-body contact
    assert not model.edge_body
    feet = [model.body_names[b] for b in model.contact_body]
    assert feet == [f"{side}_{seg}" for side in ("left", "right") for seg in ("foot", "foot", "toe", "toe")]
    bs = BodyState(model.init_pos, model.init_quat, model.init_vel, model.init_omega)
    geom = contact_geometry(model, kinematics(model, bs))
    np.testing.assert_allclose(geom.dist, 0.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(geom.point[:, 2], 0.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(geom.normal, np.tile([0.0, 0.0, 1.0], (8, 1)), atol=1e-12)
    np.testing.assert_allclose(geom.mu, 0.8)
    np.testing.assert_allclose(geom.e, 0.0)
    # Heels behind the ankles, toe tips ahead; each pair of points spans the foot's width.
    x = np.asarray(geom.point[:, 0]).reshape(2, 4)
    assert np.all(x[:, :2] < 0) and np.all(x[:, 2:] > 0.2)
    np.testing.assert_allclose(np.ptp(np.asarray(geom.point[:4, 1]).reshape(2, 2), 1), 0.055 * 1.8)


def test_friction_is_the_grounds():
    spec = biped_spec(friction=0.5, stairs={"start": 2.0, "steps": 3, "rise": 0.1, "run": 0.25})
    assert {t.friction for t in spec.terrain} == {0.5}
    assert {t.restitution for t in spec.terrain} == {0.0}
    assert all(b.friction is None and b.restitution is None for b in spec.bodies)


def test_stairs():
    spec = nj.load_model_spec(example_path("biped_stairs"))
    ground, *steps = spec.terrain
    assert ground.kind == "plane" and ground.offset == 0.0
    np.testing.assert_array_equal(ground.normal, [0.0, 0.0, 1.0])
    assert len(steps) == 8 and {s.kind for s in steps} == {"box"} and {s.group for s in steps} == {"stairs"}
    for k, step in enumerate(steps):
        front, top = step.center[0] - step.size[0] / 2, step.center[2] + step.size[2] / 2
        bottom = step.center[2] - step.size[2] / 2
        assert front == pytest.approx(1.5 + 0.30 * k) and top == pytest.approx(0.15 * (k + 1))
        assert bottom == pytest.approx(0.0, abs=1e-15)
        if k < 7:
            assert step.size[0] == pytest.approx(0.30)
    assert steps[-1].size[0] >= 3.0
    # Away from the steps the biped stands as on flat ground.
    assert _contact_points_world(spec)[:, 0].max() < 1.5
    with pytest.raises(ValueError, match="unknown stairs keys"):
        biped_spec(stairs={"start": 1.0, "steps": 2, "rise": 0.1, "run": 0.3, "height": 1.0})


# --- the bundled files --------------------------------------------------------------

def test_bundled_files_are_the_generators(tmp_path):
    assert {"biped", "biped_stairs"} <= set(nj.list_examples())
    for name, kwargs in BUNDLED.items():
        assert_specs_equal(biped_spec(**kwargs), nj.load_model_spec(example_path(name)), atol=0.0)
    # Regenerating changes nothing: the files are up to date with the generator.
    for path in write_bundled(tmp_path):
        assert path.read_text() == example_path(path.stem).read_text(), f"regenerate {path.name}"
    assert example_path("biped").read_text().startswith("# The 14-DOF biped")


@pytest.mark.parametrize("name", ["biped", "biped_stairs"])
def test_round_trip(name):
    spec = nj.load_model_spec(example_path(name))
    again = nj.loads_model_spec(nj.dumps_model_spec(spec))
    assert_specs_equal(spec, again, atol=0.0)
    a, b = nj.build_model(spec), nj.build_model(again)
    leaves_a, tree_a = jax.tree_util.tree_flatten(a)
    leaves_b, tree_b = jax.tree_util.tree_flatten(b)
    assert tree_a == tree_b
    for x, y in zip(leaves_a, leaves_b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_examples_command_lists_the_bipeds(capsys):
    assert main(["examples"]) == 0
    out = capsys.readouterr().out
    assert "biped " in out and "biped_stairs " in out


# --- against MuJoCo: the passive biped in free fall ------------------------------------

def passive_free_biped():
    """The biped without terrain or contact points, its joints passive, the torso free."""
    spec = biped_spec()
    return dataclasses.replace(
        spec, name="biped_free", terrain=(),
        bodies=tuple(dataclasses.replace(b, contact_points=None) for b in spec.bodies),
        joints=tuple(dataclasses.replace(j, actuated=False) for j in spec.joints))


def _mujoco_joint_angles(oracle, spec, qvel, n_steps):
    """(T, n_joints, 3) joint coordinates from MuJoCo's qpos, in newtonjax's convention:
    hinge angles, a universal joint's two hinges, a ball joint's rotation vector in the
    joint frame (world axes at t = 0: MuJoCo's ball rotation turned by the child's
    initial orientation)."""
    m, d = oracle.model, oracle.data
    bodies = _by_name(spec.bodies)
    columns = []
    for j in spec.joints:
        names = [f"{j.name}_{k}" for k in range(2)] if j.kind == "universal" else [j.name]
        columns.append([int(m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]) for n in names])
    oracle.reset(qvel)
    out = np.zeros((n_steps + 1, len(spec.joints), 3))
    for k in range(n_steps + 1):
        if k:
            mujoco.mj_step(m, d)
        for i, (j, adr) in enumerate(zip(spec.joints, columns)):
            if j.kind == "spherical":
                q = d.qpos[adr[0]:adr[0] + 4] * (1 if d.qpos[adr[0]] >= 0 else -1)
                s = np.linalg.norm(q[1:])
                rotvec = 2 * np.arctan2(s, q[0]) * q[1:] / s if s > 0 else np.zeros(3)
                out[k, i] = rotation_matrix(bodies[j.child].orientation) @ rotvec
            else:
                out[k, i, :len(adr)] = d.qpos[adr]
    return out


def test_free_fall_agrees_with_mujoco():
    # A twist about the torso's long axis, a tumble and every joint turning at up to
    # 2 rad/s: the tree's whole inertia, its joint frames and axis orders are exercised.
    # Observed worst errors (float64, CPU): 1.7e-9 m, 3.1e-7 m/s, 2.7e-6 rad/s, joint
    # angles 2.3e-8 rad; the tolerances are those of the biped-size tree in
    # test_mujoco_oracle. Swapping the ankles' axis order moves a toe by 2 cm.
    dt, n = 1e-3, 300
    oracle = MujocoOracle(passive_free_biped(), dt)
    qvel = oracle.qvel_from_spec()
    qvel[:6] = [0.3, -0.2, 1.0, 1.0, -0.8, 4.0]  # free joint: world velocity, local rates
    qvel[6:] = np.random.default_rng(7).uniform(-2.0, 2.0, oracle.model.nv - 6)
    spec = oracle.spec_with_velocities(qvel)
    model = nj.build_model(spec)
    _, traj = nj.rollout(model, nj.init_state(model), n, jnp.asarray(dt), integrator="rk4")
    traj = jax.device_get(traj)
    ours = {f: np.asarray(getattr(traj, f)) for f in ("pos", "quat", "vel", "omega")}
    theirs = oracle.rollout(n, qvel)
    np.testing.assert_allclose(np.asarray(traj.t), theirs["t"], rtol=0, atol=1e-9)
    # It really moves: the torso turns by more than a radian, the joints by tenths of one.
    assert quat_angle(theirs["quat"][0, 0], theirs["quat"][-1, 0]) > 1.0
    rows = compare_trajectories([b.name for b in spec.bodies], theirs["t"], ours, theirs,
                                {"pos": 1e-6, "quat": 3e-5, "vel": 1e-4, "omega": 5e-4})
    bad = [r for r in rows if not r[3] <= r[4]]
    assert not bad, f"newtonjax differs from MuJoCo\n{format_errors(bad)}\nall fields:\n{format_errors(rows)}"
    angles = _mujoco_joint_angles(oracle, spec, qvel, n)
    assert np.abs(angles[-1] - angles[0]).max() > 0.3
    err = np.abs(np.asarray(traj.joint_q) - angles).max(axis=(0, 2))
    worst = {j.name: float(e) for j, e in zip(spec.joints, err)}
    assert max(worst.values()) < 3e-5, f"joint angles differ from MuJoCo's (rad): {worst}"
    assert np.asarray(traj.constraint_error).max() < 1e-6
