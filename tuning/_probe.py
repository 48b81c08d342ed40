"""A loss term that sees what the stability check sees: how far one stride of the walk
carries a small perturbation of its state at a touch-down (`ReturnProbe`).

A loss scored over a horizon rewards a gait that lasts that long. `newtonjax stability`
also asks whether the walk comes back from small perturbations at a touch-down, and a gait
with a low loss can fail that (the tuned gait of 2026-12-18: 1e-4 off along one tangent
direction, 32 off a stride later, then a fall). The probe runs that experiment on the
parameters being scored: walk to the `strides`-th touch-down of a foot, take its section
`x`, step `perturb` off along `directions` fixed random tangent directions (moved back onto
the constraints, as the stability check does), follow one stride from each, and compare
with the stride from `x` itself. A contracting gait gives ratios
`|P(x + d) - P(x)| / |d|` well below 1.

It runs on the host, outside any compiled loss, and has no derivative: Nelder-Mead's
evaluations (`tune(host_terms=...)`) add it to the objective's loss.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from ._stability import MIN_STRIDE_STEPS, BipedStrideMap


@dataclasses.dataclass(eq=False)
class ReturnProbe:
    """`probe(params) -> penalty`: `weight * mean_k log(1 + min(r_k, cap))` over the ratios
    `r_k = |P(x + d_k) - P(x)| / perturb` (`ratios`). A stride that finds no touch-down (a
    fall), or a walk that never reaches the sampled touch-down, counts as `cap`.

    **Arguments:** `program` (the walking program), `dt`, `side` (the foot whose touch-downs
    are the section), `strides` (which touch-down, counting from the start), `directions`
    (how many random tangent directions), `perturb` (their length), `max_stride` (s searched
    for a touch-down), `seed` (of the directions; `newtonjax stability` draws its own with
    seed 0, so a tuned gait is checked along other directions than it was tuned on),
    `weight`, `cap`, `from_stage` (the first of `tune`'s stages it is added in; 0: all)."""

    program: object
    dt: float
    side: str = "right"
    strides: int = 1
    directions: int = 2
    perturb: float = 1e-4
    max_stride: float = 6.0
    seed: int = 1
    weight: float = 1.0
    cap: float = 1e6
    from_stage: int = 0
    name: str = "return_probe"

    def __post_init__(self):
        checks = (("dt", self.dt > 0, "positive"), ("strides", self.strides >= 1, "at least 1"),
                  ("directions", self.directions >= 1, "at least 1"), ("perturb", self.perturb > 0, "positive"),
                  ("max_stride", round(self.max_stride / self.dt) > MIN_STRIDE_STEPS,
                   f"more than {MIN_STRIDE_STEPS} steps of dt"),
                  ("cap", self.cap > 0, "positive"), ("seed", self.seed >= 0, "0 or more"),
                  ("from_stage", self.from_stage >= 0, "0 or more"),
                  ("side", self.side in ("right", "left"), "'right' or 'left'"))
        for field, ok, want in checks:
            if not ok:
                raise ValueError(f"ReturnProbe: {field} must be {want}, got {getattr(self, field)!r}")
        self._map = None

    def _smap(self, params) -> BipedStrideMap:
        if self._map is None:
            self._map = BipedStrideMap(self.program, params, self.dt, side=self.side,
                                       n_max=round(self.max_stride / self.dt), loop="while")
            smap = self._map
            # The template (controller state at the touch-down) is an argument, so one
            # compile serves every parameter set.
            self._stride = jax.jit(lambda tmpl, t0, x, p: smap.stride_from(tmpl, t0, x, p))
        return self._map

    def ratios(self, params) -> np.ndarray:
        """`|P(x + d_k) - P(x)| / perturb` for each direction (`cap` where a stride finds no
        touch-down or the walk never reaches the sampled one)."""
        params = jax.tree.map(lambda v: jnp.asarray(v, float), params)
        smap = self._smap(params)
        tmpl, found = smap.find_template(self.strides, params)
        if not found:
            return np.full(self.directions, self.cap)
        x = np.asarray(smap.section(tmpl))
        if not np.all(np.isfinite(x)):
            return np.full(self.directions, self.cap)
        t0 = smap.template_touchdown
        y, aux = self._stride(tmpl, t0, jnp.asarray(x), params)
        if not bool(aux["found"]):
            return np.full(self.directions, self.cap)
        y = np.asarray(y)
        B = smap.tangent_basis(x, compiled=True)
        rng = np.random.default_rng(self.seed)
        out = []
        for _ in range(self.directions):
            c = rng.standard_normal(B.shape[1])
            xp = smap.project(x + self.perturb * (B @ c) / np.linalg.norm(c), x)
            yp, aux = self._stride(tmpl, t0, jnp.asarray(xp), params)
            r = float(np.linalg.norm(np.asarray(yp) - y)) / self.perturb if bool(aux["found"]) else math.inf
            out.append(min(r, self.cap) if math.isfinite(r) else self.cap)
        return np.asarray(out)

    def __call__(self, params) -> float:
        return float(self.weight * np.mean(np.log1p(self.ratios(params))))


__all__ = ["ReturnProbe"]
