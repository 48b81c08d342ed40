"""Shared test helpers."""

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from newtonjax._spec import JOINT_N_AXES


def rotation_matrix(quaternion):
    """Body-to-world rotation of a unit quaternion (w, x, y, z), in numpy."""
    return Rotation.from_quat(quaternion, scalar_first=True).as_matrix()


def joint_velocity_residual(spec, joint):
    """How far a spec's initial velocities break a joint: (linear, angular) residuals.

    Both are zero when the parent's and child's velocities at the anchor agree along the
    joint's constrained directions (e.g. a revolute joint allows relative rotation about
    its axis only).
    """
    bodies = {body.name: body for body in spec.bodies}

    def at_anchor(name):
        if name == "world":
            return np.zeros(3), np.zeros(3)
        body = bodies[name]
        arm = np.asarray(joint.anchor) - body.position
        return body.velocity + np.cross(body.angular_velocity, arm), body.angular_velocity

    (v_p, w_p), (v_c, w_c) = at_anchor(joint.parent), at_anchor(joint.child)
    dv, dw = v_c - v_p, w_c - w_p
    if joint.kind == "prismatic":
        dv = dv - np.dot(dv, joint.axes[0]) * joint.axes[0]
    elif JOINT_N_AXES[joint.kind] == 1:
        dw = dw - np.dot(dw, joint.axes[0]) * joint.axes[0]
    elif joint.kind == "universal":
        dw = np.dot(dw, np.cross(*joint.axes)) * np.cross(*joint.axes)
    elif joint.kind == "spherical":
        dw = np.zeros(3)
    return dv, dw


def assert_specs_equal(a, b, path="spec", atol=1e-14):
    """Assert two specs (or any nesting of spec dataclasses, tuples, arrays) are equal.

    Floats are compared to `atol` because normalising an already-unit quaternion or axis
    again may move its last bit; `source` is ignored (it names where a spec was read).
    """
    if dataclasses.is_dataclass(a):
        assert type(a) is type(b), f"{path}: {type(a).__name__} != {type(b).__name__}"
        for field in dataclasses.fields(a):
            if field.name != "source":
                assert_specs_equal(getattr(a, field.name), getattr(b, field.name),
                                   f"{path}.{field.name}", atol)
    elif isinstance(a, (tuple, list)) and not all(np.isscalar(x) for x in a):
        assert len(a) == len(b), f"{path}: length {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_specs_equal(x, y, f"{path}[{i}]", atol)
    elif isinstance(a, str) or a is None or isinstance(a, bool):
        assert a == b, f"{path}: {a!r} != {b!r}"
    else:
        np.testing.assert_allclose(np.asarray(b, float), np.asarray(a, float), rtol=0,
                                   atol=atol, err_msg=path)


G = 9.81


def ball_spec(h=1.0, e=0.5, radius=0.1, **changes):
    """The bundled bouncing ball, its lowest point `h` above the floor, restitution `e`;
    `changes` go to the `ModelSpec` (e.g. `touchdown="end"`)."""
    import newtonjax as nj

    spec = nj.load_model_spec(nj.example_path("bouncing_ball"))
    body = dataclasses.replace(spec.bodies[0], position=np.array([0.0, 0.0, h + radius]), restitution=e)
    return dataclasses.replace(spec, bodies=(body,), **changes)


def bounce_height(h, e, T):
    """Height z(T) of a ball dropped from `h` with restitution `e`, between its first and
    second bounces, and its derivatives `(z, dz/dh, dz/de)`: z(T) = e v1 (T - t1) -
    g/2 (T - t1)^2 with v1 = sqrt(2 g h), t1 = sqrt(2 h / g)."""
    v1, t1 = np.sqrt(2 * G * h), np.sqrt(2 * h / G)
    # d/dh [e v1 (T - t1) - g/2 (T - t1)^2] = e v1' (T - t1) - e v1 t1' + g (T - t1) t1'
    dv1, dt1 = np.sqrt(2 * G) / (2 * np.sqrt(h)), np.sqrt(2 / G) / (2 * np.sqrt(h))
    z = e * v1 * (T - t1) - G / 2 * (T - t1) ** 2
    return z, e * dv1 * (T - t1) - e * v1 * dt1 + G * (T - t1) * dt1, v1 * (T - t1)
