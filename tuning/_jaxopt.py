"""jaxopt's bounded L-BFGS-B, the one place jaxopt is imported (it is no longer
maintained and warns on import; replace this module to drop it).

The solver works on the parameter values themselves with true box bounds, where the
optimistix solvers of `tuning.tune` use the reparameterised unconstrained variables.
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp


def _lbfgsb_class():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # jaxopt's "no longer maintained" notice
        from jaxopt import LBFGSB
    return LBFGSB


class LBFGSBStepper:
    """L-BFGS-B one iteration at a time (for progress and history).

    **Arguments:**
    - `fn`: `fn(x, args) -> (loss, aux)` on the bounded values `x` (n,).
    - `lower`, `upper`: the box (n,) (may be infinite).
    - `tol`: jaxopt's tolerance on the projected gradient.
    - `autodiff`: "bwd" (reverse mode, `jax.value_and_grad`) or "fwd" (`jax.jacfwd`).
    """

    def __init__(self, fn, lower, upper, *, tol: float = 1e-6, autodiff: str = "bwd", maxls: int = 15):
        if autodiff not in ("bwd", "fwd"):
            raise ValueError(f"autodiff must be 'bwd' or 'fwd', not {autodiff!r}")

        def value_and_grad(x, args):
            if autodiff == "bwd":
                (f, aux), g = jax.value_and_grad(fn, has_aux=True)(x, args)
            else:
                (f, aux), (g, _) = (fn(x, args), jax.jacfwd(fn, has_aux=True)(x, args))
            # A non-finite gradient (a rollout that blew up) is a failed trial: a huge loss
            # and no slope make the line search back off.
            bad = ~jnp.all(jnp.isfinite(g)) | ~jnp.isfinite(f)
            return (jnp.where(bad, 1e30, f), aux), jnp.where(bad, 0.0, g)

        cls = _lbfgsb_class()
        self.solver = cls(fun=value_and_grad, value_and_grad=True, has_aux=True, tol=tol, maxls=maxls, jit=True)
        self.bounds = (jnp.asarray(lower, float), jnp.asarray(upper, float))
        self._update = eqx.filter_jit(lambda x, s, args: self.solver.update(x, s, self.bounds, args))

    def init(self, x0, args=None):
        """The solver state at `x0` (one loss and gradient evaluation)."""
        x0 = jnp.clip(jnp.asarray(x0, float), *self.bounds)
        return x0, self.solver.init_state(x0, self.bounds, args)

    def step(self, x, state, args=None):
        """One L-BFGS-B iteration: `(x, state)`; `state.value`, `state.grad`, `state.aux`."""
        out = self._update(x, state, args)
        return out.params, out.state

    @staticmethod
    def projected_grad_norm(x, state, lower, upper) -> float:
        """max |x - clip(x - g)|: the first-order optimality measure with bounds."""
        g = state.grad
        return float(jnp.max(jnp.abs(x - jnp.clip(x - g, lower, upper))))


__all__ = ["LBFGSBStepper"]
