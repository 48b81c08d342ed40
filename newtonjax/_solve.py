"""The solve: minimise Q subject to the active rows, with the Newton-Euler blocks eliminated.

Newton-Euler (always active, 6 per body) is used to eliminate the accelerations with the
block-diagonal mass matrix: acc = M^-1 (f + B z). Pinned (passive) joint components are
substituted. What is left is a strictly convex QP in y (the free part of z) with masked
equality rows, solved in range space:

    H y + g + A^T D mu = 0,   D (A y - b) = 0,
    (D A H^-1 A^T D + cfm D + (I - D)) mu = -D (b + A H^-1 g).

Inactive rows read mu_r = 0. Redundant active rows (closed loops, four coplanar contact
corners) make D A H^-1 A^T D singular; the small constraint-force-mixing term cfm (relative
to the rows' diagonal) keeps the Cholesky factorisation defined and resolves them in the
least-squares sense, with a residual of order cfm on consistent rows.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import jax.scipy.linalg as jsl

from ._custom_types import Array, Float
from ._assembly import System
from ._equations import Equations
from ._model import Model

CFM = 1e-11


class Solution(eqx.Module):
    """The unknowns of one instant and how well the active rows hold."""

    x: Float[Array, " n_x"]
    acc: Float[Array, "n_bodies 6"]
    residual: Float[Array, ""]  # max |A x - b| over active rows


def _apply_inv_mass(model: Model, inv_inertia_world, Y):
    """M^-1 Y for Y of shape (6 n_bodies, ...), block by block."""
    nb = model.n_bodies
    Yb = Y.reshape((nb, 6) + Y.shape[1:])
    lin = Yb[:, :3] / model.mass.reshape((nb, 1) + (1,) * (Y.ndim - 1))
    ang = jnp.einsum("bij,bj...->bi...", inv_inertia_world, Yb[:, 3:])
    return jnp.concatenate([lin, ang], 1).reshape(Y.shape)


def solve(model: Model, equations: Equations, system: System) -> Solution:
    """Solve the instant's equation system for the accelerations and forces."""
    nb = model.n_bodies
    n_acc = 6 * nb
    inv_i = system.inst.kin.inv_inertia_world
    P = _apply_inv_mass(model, inv_i, system.wrench_map)  # acc per unit z
    p0 = _apply_inv_mass(model, inv_i, system.bias)
    keep = (~system.pinned).astype(P.dtype)
    s = system.pinned_value
    # x = X y + x0, with X = [P diag(keep); diag(keep)], x0 = [P s + p0; s].
    x0 = jnp.concatenate([P @ s + p0, s])
    A_acc, A_z = system.A[:, :n_acc], system.A[:, n_acc:]
    Ay = (A_acc @ P + A_z) * keep
    by = system.b - system.A @ x0
    D = system.active.astype(P.dtype)

    if system.L.shape[0]:
        Ly = (system.L[:, :n_acc] @ P + system.L[:, n_acc:]) * keep
        r0 = system.L @ x0 - system.t
        WLy = system.w[:, None] * Ly
        Hq = Ly.T @ WLy
        eps = equations.force_regularization * (1.0 + jnp.trace(Hq) / Hq.shape[0])
        H = Hq + jnp.diag(eps * keep + (1.0 - keep))
        g = WLy.T @ r0
        cho = jsl.cho_factor(H, lower=True)
        Hinv_At = jsl.cho_solve(cho, Ay.T)
        Hinv_g = jsl.cho_solve(cho, g)
    else:
        # Q = 1/2 |z|^2 only: H is diagonal, and the solve is independent of its scale.
        h = keep + (1.0 - keep)
        Hinv_At = Ay.T / h[:, None]
        Hinv_g = jnp.zeros_like(h)

    if Ay.shape[0]:
        S = Ay @ Hinv_At
        diag = jnp.diag(S)
        scale = jnp.sum(diag * D) / jnp.maximum(jnp.sum(D), 1.0)
        K = D[:, None] * S * D[None, :] + jnp.diag(D * (CFM * diag + 1e-20 * scale) + (1.0 - D))
        rhs = -D * (by + Ay @ Hinv_g)
        mu = jsl.cho_solve(jsl.cho_factor(K, lower=True), rhs)
        y = -(Hinv_g + Hinv_At @ (D * mu))
    else:
        y = -Hinv_g
    z = keep * y + s
    acc = P @ z + p0
    x = jnp.concatenate([acc, z])
    residual = jnp.max(jnp.abs(D * (system.A @ x - system.b)), initial=0.0)
    return Solution(x=x, acc=acc.reshape(nb, 6), residual=residual)
