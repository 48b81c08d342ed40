"""The solve: minimise Q subject to the active rows, with the Newton-Euler blocks eliminated.

Newton-Euler (always active, 6 per body) is used to eliminate the accelerations with the
block-diagonal mass matrix: acc = M^-1 (f + B z), z = the forces and user unknowns.
Pinned (passive) joint components are substituted. What is left is a convex QP in y (the
free part of z) with masked equality rows D (A y - b) = 0:

- no cost terms (physics alone, Q = 1/2 |z|^2): range space, H = I,
  (D A A^T D + cfm D + (I - D)) mu = -D b, by Cholesky (without contact rows, with two
  steps of iterative refinement against the rows without cfm);
- with cost terms: the masked KKT matrix [[H, A^T D], [D A, -(I - D) - cfm D]], by LU with
  pivoting, after equilibration. H = L^T W L is singular wherever only the rows fix a
  direction (a user unknown, a loop's internal forces), which the KKT form tolerates.

Inactive rows read mu_r = 0. Redundant active rows (closed loops, four coplanar contact
corners) make the row block singular; the small constraint-force-mixing term cfm keeps the
factorisation defined and resolves them in the least-squares sense, with a residual of
order cfm on consistent rows. A relative 1e-12 regularisation of the forces picks the
smallest internal forces where Q leaves them open.

The solve is split in two (`prepare`, then `solve_rows`) so that the contact active-set
passes, which change only the contact rows, reuse everything else: the elimination of the
accelerations, the cost's Hessian, the base rows and their products.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import jax.scipy.linalg as jsl

from ._custom_types import Array, Bool, Float
from ._assembly import System
from ._equations import Equations
from ._model import Model

CFM = 1e-11
REFINEMENT_STEPS = 2  # of the range-space solve (physics alone)


class Solution(eqx.Module):
    """The unknowns of one instant and how well the active rows hold."""

    x: Float[Array, " n_x"]
    acc: Float[Array, "n_bodies 6"]
    residual: Float[Array, ""]  # max |A x - b| over active rows


class Prepared(eqx.Module):
    """What the solves of one instant share, whatever the extra (contact) rows: x = X y + x0
    with y the free unknowns, the base rows over y, and (with cost terms) the cost's
    regularised Hessian and gradient over y."""

    P: Float[Array, "n_acc n_z"]  # acc per unit z
    p0: Float[Array, " n_acc"]
    keep: Float[Array, " n_z"]
    s: Float[Array, " n_z"]
    x0: Float[Array, " n_x"]
    Ay: Float[Array, "n_rows n_y"]  # base rows over y
    by: Float[Array, " n_rows"]
    D: Float[Array, " n_rows"]
    H: Float[Array | None, "n_y n_y"]  # with cost terms: the cost's Hessian and gradient at y = 0
    g: Float[Array | None, " n_y"]
    force_regularization: float = eqx.field(static=True, default=1e-12)
    overflow: Bool[Array, ""] | None = None  # slot rows cut to a capacity: were more on?

    def map_rows(self, A, b):
        """Rows `A x = b` over all unknowns as rows over y."""
        return _over_y(A, self.P, self.keep), b - A @ self.x0


def _over_y(A, P, keep):
    """The columns of rows over x = (acc, z) as columns over y: acc = P z + p0, z = keep y + s."""
    n_acc = P.shape[0]
    return (A[:, :n_acc] @ P + A[:, n_acc:]) * keep


def _apply_inv_mass(model: Model, inv_inertia_world, Y):
    """M^-1 Y for Y of shape (6 n_bodies, ...), block by block."""
    nb = model.n_bodies
    Yb = Y.reshape((nb, 6) + Y.shape[1:])
    lin = Yb[:, :3] / model.mass.reshape((nb, 1) + (1,) * (Y.ndim - 1))
    ang = jnp.einsum("bij,bj...->bi...", inv_inertia_world, Yb[:, 3:])
    return jnp.concatenate([lin, ang], 1).reshape(Y.shape)


def prepare(model: Model, equations: Equations, system: System) -> Prepared:
    """Eliminate the accelerations and build what every solve of this instant shares."""
    inv_i = system.inst.kin.inv_inertia_world
    P = _apply_inv_mass(model, inv_i, system.wrench_map)
    p0 = _apply_inv_mass(model, inv_i, system.bias)
    keep = (~system.pinned).astype(P.dtype)
    s = system.pinned_value
    x0 = jnp.concatenate([P @ s + p0, s])
    Ay, by = _over_y(system.A, P, keep), system.b - system.A @ x0
    D = system.active.astype(P.dtype)
    H = g = None
    if system.L.shape[0]:
        Ly = _over_y(system.L, P, keep)
        r0 = system.L @ x0 - system.t
        WLy = system.w[:, None] * Ly
        H = Ly.T @ WLy
        g = WLy.T @ r0
    return Prepared(P=P, p0=p0, keep=keep, s=s, x0=x0, Ay=Ay, by=by, D=D, H=H, g=g,
                    force_regularization=equations.force_regularization, overflow=system.overflow)


def _solve_range_space(S, Ay, by, D, refine: bool = False):  # S = Ay Ay^T
    """Q = 1/2 |z|^2 only (no cost terms): H = I, so solve (D A A^T D) mu = -D b by Cholesky
    (`refine`: then `REFINEMENT_STEPS` of iterative refinement)."""
    if Ay.shape[0] == 0:
        return jnp.zeros(Ay.shape[1])
    diag = jnp.diag(S)
    scale = jnp.sum(diag * D) / jnp.maximum(jnp.sum(D), 1.0)
    SD = D[:, None] * S * D[None, :]
    K = SD + jnp.diag(D * (CFM * diag + 1e-20 * scale) + (1.0 - D))
    factor = jsl.cho_factor(K, lower=True)
    mu = jsl.cho_solve(factor, -D * by)
    # Iterative refinement against the unregularised rows: where S is badly conditioned
    # (light bodies far out on a chain, near-parallel axes) the compliance leaves a residual
    # cfm * diag * mu, up to 1e-1 m/s^2 on random 3-body trees; each step multiplies it by
    # about cfm * diag / lambda_min. Consistent redundant rows (a closed loop) have no
    # residual outside S's range, so the steps leave their null-space part alone. Rows
    # that are only nearly consistent (the four corners of a foot, each with its own
    # impact or drift target) get their null-space multipliers, and the rounding those
    # leave in the forces, doubled by each step. Contact passes are therefore not refined:
    # refining them changed the walking biped's impacts at rounding level, and its 20 s
    # walk then blew up at 8.9 s (the gait is chaotic; README, "The biped").
    for _ in range(REFINEMENT_STEPS if refine else 0):
        mu = mu + jsl.cho_solve(factor, -D * by - SD @ mu - (1.0 - D) * mu)
    return -(Ay.T @ (D * mu))


def _solve_kkt(H, g, hbar, Ay, by, D):
    """With cost terms: the masked KKT system, solved by LU with pivoting.

    H = L_y^T W L_y is often singular where only the rows fix a direction (a user unknown
    defined by its equation, internal forces of a loop); the range-space method would need
    H^-1 there, while the KKT matrix stays well-posed as long as the active rows pin those
    directions down. The small regularisation picks the smallest internal forces.
    """
    n_y = H.shape[0]
    # Compliance on active rows keeps redundant rows solvable; inactive rows read mu_r = 0.
    # Equilibrate the unknowns by sqrt(mean diag H) and the rows to unit length before the
    # LU: the rows mix accelerations of light feet with forces on the torso.
    sy = 1.0 / jnp.sqrt(hbar)
    As = Ay * sy
    row2 = jnp.sum(As * As, -1)
    sr = 1.0 / jnp.sqrt(row2 + (row2 == 0))
    As = As * sr[:, None]
    c22 = -(1.0 - D) - D * CFM
    K = jnp.block([[H * (sy * sy), As.T * D[None, :]], [D[:, None] * As, jnp.diag(c22)]])
    sol = jnp.linalg.solve(K, jnp.concatenate([-g * sy, D * by * sr]))
    return sol[:n_y] * sy


def solve_rows(prep: Prepared, A_extra=None, b_extra=None, D_extra=None, free=None) -> Solution:
    """Solve with the prepared base rows plus extra rows over y (`Prepared.map_rows`), each
    active where `D_extra` is 1 (the contact rows of one active-set pass), and the unknowns
    where `free` (over y) is 0 fixed at zero (the forces of HOLD contacts)."""
    Ay, by, D = prep.Ay, prep.by, prep.D
    contact = A_extra is not None and A_extra.shape[0] > 0
    if contact:
        Ay, by, D = jnp.concatenate([Ay, A_extra]), jnp.concatenate([by, b_extra]), jnp.concatenate([D, D_extra])
    m = jnp.ones(Ay.shape[1]) if free is None else free
    Aym = Ay * m
    if prep.H is not None:
        # The fixed unknowns drop out of the cost; the regularisation (relative to the
        # Hessian's diagonal) is taken over the free ones, and the fixed ones get a unit
        # (scaled) diagonal of their own.
        Hq = prep.H * (m[:, None] * m[None, :])
        hd = jnp.diag(Hq)
        hbar = jnp.mean(hd) + 1e-30
        free_all = prep.keep * m
        eps = prep.force_regularization * (hd + 1e-2 * hbar)
        H = Hq + jnp.diag(eps * free_all + hbar * (1.0 - free_all))
        y = _solve_kkt(H, prep.g * m, hbar, Aym, by, D) * m
    else:
        y = _solve_range_space(Aym @ Aym.T, Aym, by, D, refine=not contact)
    z = prep.keep * y + prep.s
    acc = prep.P @ z + prep.p0
    x = jnp.concatenate([acc, z])
    # A x - b = A_y y - b_y on every row (x = X y + x0).
    residual = jnp.max(jnp.abs(D * (Ay @ y - by)), initial=0.0)
    if prep.overflow is not None:
        # Rows were cut (more on than `Equations.max_active_rows`): the solution is not one.
        residual = jnp.where(prep.overflow, jnp.inf, residual)
    return Solution(x=x, acc=acc.reshape(-1, 6), residual=residual)


def solve(model: Model, equations: Equations, system: System) -> Solution:
    """Solve the instant's equation system for the accelerations and forces."""
    return solve_rows(prepare(model, equations, system))
