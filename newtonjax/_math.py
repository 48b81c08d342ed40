"""Quaternions (wxyz, body to world) and small vector helpers, all batched over leading axes."""

import jax.numpy as jnp


def skew(v):
    """[v]x such that skew(v) @ u = v x u."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack(
        [jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2
    )


def quat_mul(p, q):
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        -1,
    )


def quat_conj(q):
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_to_matrix(q):
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def quat_rotate(q, v):
    return jnp.einsum("...ij,...j->...i", quat_to_matrix(q), v)


def _safe_norm(v):
    # The gradient of |v| at v = 0 is NaN; route the zero case through a constant.
    sq = jnp.sum(v * v, -1)
    ok = sq > 1e-30
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0), ok


def quat_exp(rotvec):
    """Unit quaternion of the rotation by |rotvec| about rotvec (the exponential map)."""
    theta, ok = _safe_norm(rotvec)
    half = 0.5 * theta
    # sin(half)/theta -> 1/2 as theta -> 0 (series keeps the derivative finite).
    t2 = jnp.where(ok, theta, 1.0)
    k = jnp.where(ok, jnp.sin(half) / t2, 0.5 - theta**2 / 48.0)
    return jnp.concatenate([jnp.cos(half)[..., None], k[..., None] * rotvec], -1)


def quat_log(q):
    """Rotation vector of a unit quaternion, taking the short way round (double cover)."""
    q = jnp.where(q[..., :1] < 0, -q, q)
    w = jnp.clip(q[..., 0], -1.0, 1.0)
    s, ok = _safe_norm(q[..., 1:])
    angle = 2.0 * jnp.arctan2(s, w)
    s2 = jnp.where(ok, s, 1.0)
    # angle / sin(angle/2) -> 2 as s -> 0.
    k = jnp.where(ok, angle / s2, 2.0 + s**2 / 3.0)
    return k[..., None] * q[..., 1:]


def quat_normalize(q):
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def quat_integrate(q, omega, dt):
    """Advance an orientation by a constant world-frame angular velocity for dt."""
    return quat_normalize(quat_mul(quat_exp(omega * dt), q))


def quat_derivative(q, omega):
    """dq/dt for a world-frame angular velocity."""
    zero = jnp.zeros_like(omega[..., :1])
    return 0.5 * quat_mul(jnp.concatenate([zero, omega], -1), q)
