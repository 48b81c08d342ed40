"""A bank of small models built in Python, for tests that should not depend on model files."""

import dataclasses

import numpy as np

from newtonjax import BodySpec, JointSpec, ModelSpec

Y = np.array([0.0, 1.0, 0.0])


def rod_inertia(m, length, width=0.02):
    """Slender box along body z."""
    return np.diag([m * (width**2 + length**2) / 12, m * (width**2 + length**2) / 12, m * width**2 / 6])


def box_inertia(m, sx, sy, sz):
    return np.diag([m * (sy**2 + sz**2) / 12, m * (sx**2 + sz**2) / 12, m * (sx**2 + sy**2) / 12])


def rot_y(th):
    return np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])


def quat_y(th):
    return np.array([np.cos(th / 2), 0.0, np.sin(th / 2), 0.0])


def pendulum(theta0=0.05, length=1.0, mass=1.0, stiffness=0.0, damping=0.0, gravity=-9.81):
    """A rod hanging from a world revolute (axis y) at the origin, started at theta0."""
    com = rot_y(theta0) @ np.array([0, 0, -length / 2])
    return ModelSpec(
        "pendulum",
        (BodySpec("rod", mass, rod_inertia(mass, length), com, quat_y(theta0)),),
        (JointSpec("pin", "revolute", "world", "rod", np.zeros(3), (Y,), stiffness=(stiffness,), damping=(damping,), rest=(0.0,)),),
        gravity=np.array([0, 0, gravity]),
    )


def chain(n, kind="revolute", length=0.5, mass=1.0, theta0=np.pi / 2, actuated=False, gravity=-9.81):
    """n rods hanging from the world, all rotated by theta0 about y (theta0 = pi/2: horizontal)."""
    R = rot_y(theta0)
    bodies, joints = [], []
    axis = (Y,) if kind in ("revolute", "prismatic") else ((Y, np.array([1.0, 0, 0])) if kind == "universal" else ())
    for i in range(n):
        top = R @ np.array([0, 0, -length * i])
        com = R @ np.array([0, 0, -length * (i + 0.5)])
        name = f"link{i}"
        bodies.append(BodySpec(name, mass, rod_inertia(mass, length, 0.05), com, quat_y(theta0)))
        joints.append(JointSpec(f"j{i}", kind, "world" if i == 0 else f"link{i - 1}", name, top, axis, actuated=actuated))
    return ModelSpec(f"chain{n}", tuple(bodies), tuple(joints), gravity=np.array([0, 0, gravity]))


def four_bar():
    """A planar four-bar (x-z plane, revolute joints about y) closed through the world:
    crank A-B, coupler B-C, rocker C-D with world pivots A=(0,0,0), D=(0.4,0,0)."""
    A, B, C, D = (np.array(p, float) for p in ([0, 0, 0], [0, 0, 0.2], [0.4, 0, 0.35], [0.4, 0, 0]))

    def link(name, p, q, m=0.5):
        d = q - p
        L = np.linalg.norm(d)
        th = np.arctan2(-d[0], -d[2])  # rotation about y taking body -z onto d
        return BodySpec(name, m, rod_inertia(m, L), (p + q) / 2, quat_y(th))

    bodies = (link("crank", A, B), link("coupler", B, C), link("rocker", D, C))
    joints = (
        JointSpec("a", "revolute", "world", "crank", A, (Y,)),
        JointSpec("b", "revolute", "crank", "coupler", B, (Y,)),
        JointSpec("c", "revolute", "coupler", "rocker", C, (Y,)),
        JointSpec("d", "revolute", "world", "rocker", D, (Y,)),
    )
    return ModelSpec("four_bar", bodies, joints)


def with_rigid_motion(spec, omega, v_ref=np.zeros(3), ref=np.zeros(3)):
    """Give every body the velocity of one rigid motion (consistent with any joints to a
    point at rest only if the motion keeps those anchors still)."""
    omega = np.asarray(omega, float)
    bodies = tuple(
        dataclasses.replace(b, velocity=v_ref + np.cross(omega, b.position - ref), angular_velocity=omega)
        for b in spec.bodies
    )
    return dataclasses.replace(spec, bodies=bodies)
