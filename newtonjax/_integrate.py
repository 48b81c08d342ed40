"""The semi-implicit Euler update of the bodies (DESIGN.md section 6)."""

import jax.numpy as jnp

from ._kinematics import BodyState
from ._math import quat_integrate


def advance(model, bodies: BodyState, acc, h) -> BodyState:
    """Bodies after a semi-implicit step of h with accelerations acc (n_bodies, 6).

    A body in no joint moves its centre of mass by the mean of the old and new velocities,
    which is exact for constant acceleration (ballistic flight and bounce times come out
    exact). Jointed bodies keep the semi-implicit update their velocity-level rows are
    written for (the mean there pumps energy into a swinging chain).
    """
    return advance_rows(bodies, acc, h, jnp.asarray(model.unjointed)[:, None])


def advance_rows(bodies: BodyState, acc, h, free) -> BodyState:
    """`advance` for any rows of bodies: `free` (n, 1) marks the unjointed ones, and `h`
    is one step or one per row ((n, 1))."""
    vel = bodies.vel + h * acc[:, :3]
    omega = bodies.omega + h * acc[:, 3:]
    pos = bodies.pos + h * jnp.where(free, 0.5 * (bodies.vel + vel), vel)
    return BodyState(pos, quat_integrate(bodies.quat, omega, h), vel, omega)
