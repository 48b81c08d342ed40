"""Named, bounded parameters: the map between a parameter module (e.g. `WalkParams`) and
the unconstrained vector `z` an optimiser moves.

Bounds are handled by reparameterisation (optimistix has no box constraints): a parameter
with both bounds is `lower + (upper - lower) * sigmoid(z)`, one with a lower bound only
`lower + softplus(z)`, an upper bound only `upper - softplus(z)`, none `z` itself (each
times a scale, so that `z` steps of order one move every parameter by a sensible amount).
`z = 0` is the middle of a two-sided interval. jaxopt's L-BFGS-B (`tuning._jaxopt`) works
on the parameters themselves, with true box bounds.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


class Bounded(eqx.Module):
    """One tuned parameter: the field `name` of the parameter module, kept within
    `[lower, upper]` (either may be infinite). `scale`: how far one unit of the optimiser's
    variable moves an unbounded or one-sided parameter (default 1)."""

    name: str = eqx.field(static=True)
    lower: float = eqx.field(static=True, default=-math.inf)
    upper: float = eqx.field(static=True, default=math.inf)
    scale: float = eqx.field(static=True, default=1.0)

    def __check_init__(self):
        if not self.lower < self.upper:
            raise ValueError(f"parameter '{self.name}': lower bound {self.lower} is not below upper bound {self.upper}")
        if not self.scale > 0:
            raise ValueError(f"parameter '{self.name}': scale must be positive, got {self.scale}")

    def to_value(self, z):
        """The parameter value for the unconstrained variable `z`."""
        lo, hi, s = self.lower, self.upper, self.scale
        if math.isfinite(lo) and math.isfinite(hi):
            return lo + (hi - lo) * jax.nn.sigmoid(z)
        if math.isfinite(lo):
            return lo + s * jax.nn.softplus(z)
        if math.isfinite(hi):
            return hi - s * jax.nn.softplus(z)
        return s * z

    def to_unconstrained(self, value: float) -> float:
        """The variable `z` giving `value` (which must lie strictly inside the bounds)."""
        lo, hi, s = self.lower, self.upper, self.scale
        v = float(value)
        if not (lo < v < hi) and (math.isfinite(lo) or math.isfinite(hi)):
            raise ValueError(f"parameter '{self.name}' = {v} is not strictly inside its bounds [{lo}, {hi}]")
        if math.isfinite(lo) and math.isfinite(hi):
            u = (v - lo) / (hi - lo)
            return math.log(u / (1 - u))
        if math.isfinite(lo):
            y = (v - lo) / s
            return y + math.log(-math.expm1(-y))  # inverse softplus
        if math.isfinite(hi):
            y = (hi - v) / s
            return y + math.log(-math.expm1(-y))
        return v / s


class ParamSpace(eqx.Module):
    """The tuned parameters of a parameter module and their bounds.

    `base` is the module (its untuned fields keep their values); `params(z)` returns it with
    the tuned fields set from the unconstrained vector `z` (n,), `unconstrained(params)`
    goes back. Field values become float64 arrays, so every `z` shares one compile."""

    base: eqx.Module
    bounded: tuple[Bounded, ...] = eqx.field(static=True)

    def __init__(self, base, bounded: Sequence[Bounded]):
        names = tuple(f.name for f in dataclasses.fields(type(base)))
        seen = set()
        for b in bounded:
            if b.name not in names:
                close = difflib.get_close_matches(b.name, names, n=3, cutoff=0.6)
                hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
                raise ValueError(f"unknown parameter '{b.name}'{hint} ({type(base).__name__} has: {', '.join(names)})")
            if b.name in seen:
                raise ValueError(f"parameter '{b.name}' is named twice")
            seen.add(b.name)
        if not bounded:
            raise ValueError("no parameters to tune: name at least one")
        self.base = jax.tree.map(lambda x: jnp.asarray(x, float), base)
        self.bounded = tuple(bounded)

    @property
    def names(self) -> tuple[str, ...]:
        """The tuned fields, in the order of `z`."""
        return tuple(b.name for b in self.bounded)

    @property
    def size(self) -> int:
        """Number of tuned parameters."""
        return len(self.bounded)

    def values(self, z):
        """The tuned values (n,) for the unconstrained `z` (n,)."""
        z = jnp.asarray(z)
        return jnp.stack([b.to_value(z[i]) for i, b in enumerate(self.bounded)])

    def with_values(self, values, base=None):
        """`base` (default `self.base`) with the tuned fields set to `values` (n,)."""
        base = self.base if base is None else base
        values = jnp.asarray(values, float)
        return eqx.tree_at(lambda p: tuple(getattr(p, n) for n in self.names), base,
                           tuple(values[i] for i in range(self.size)))

    def params(self, z):
        """The parameter module for the unconstrained vector `z`."""
        return self.with_values(self.values(z))

    def unconstrained(self, params) -> jax.Array:
        """The unconstrained vector `z` of a parameter module (or a `{name: value}` dict)."""
        get = (lambda n: params[n]) if isinstance(params, Mapping) else (lambda n: getattr(params, n))
        return jnp.asarray([b.to_unconstrained(float(get(b.name))) for b in self.bounded], float)

    def lower(self) -> np.ndarray:
        """Lower bounds (n,) (-inf where none)."""
        return np.array([b.lower for b in self.bounded], float)

    def upper(self) -> np.ndarray:
        """Upper bounds (n,) (+inf where none)."""
        return np.array([b.upper for b in self.bounded], float)

    def as_dict(self, params) -> dict[str, float]:
        """`{name: value}` of the tuned fields of a parameter module."""
        return {n: float(getattr(params, n)) for n in self.names}


def all_fields(params) -> dict:
    """Every field of a parameter module as `{name: float}` (a `--params` JSON object;
    array-valued fields as lists)."""
    out = {}
    for f in dataclasses.fields(type(params)):
        v = np.asarray(getattr(params, f.name), float)
        out[f.name] = float(v) if v.ndim == 0 else v.tolist()
    return out


__all__ = ["Bounded", "ParamSpace", "all_fields"]
