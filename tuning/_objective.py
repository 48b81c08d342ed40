"""Objectives in the optimistix style: `loss(params, args)` (a scalar) and
`residuals(params, args)` (a vector, for least squares), composed from gait metrics with
targets, scales and weights.

A `Term` turns one metric `m` of a rollout into a residual `r`:

- `kind="target"`: `r = (m - target) / scale` (e.g. a target speed);
- `kind="max"`: `r = max(m - target, 0) / scale` (m should stay below the target: a peak
  torque, a fall penalty);
- `kind="min"`: `r = max(target - m, 0) / scale`.

The loss is `sum_i weight_i r_i^2`, the residual vector `sqrt(weight_i) r_i`: the two
forms have one minimum. Metrics are the smooth variants of `tuning.metrics` (see
`METRICS`); a non-finite loss (a rollout that blew up) becomes +inf, which the solvers'
line searches reject.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp

from . import metrics as M
from ._rollout import Rollout, Scenario


def _fall_height(r: Rollout):
    """The fall height of `gait_metrics`: the parameters' `fall_height` when they have one,
    else a fraction of the initial torso height (no gradient through it)."""
    return M.fall_height_of(r.model, r.params, r.traj)


def fall(r: Rollout):
    """Smooth fall penalty in (0, 1) (`metrics.soft_fall`): about 1 for a fall, and 1 for
    a rollout that blew up (`metrics.blown_up`)."""
    return M.soft_fall(r.model, r.traj, _fall_height(r), blown=M.blown_up(r.traj))


def upright(r: Rollout):
    """Fraction of the horizon spent upright, smoothly (`metrics.soft_time_to_fall` / T);
    it ends at a fall or at a blow-up."""
    span = r.traj.t[-1] - r.traj.t[0]
    return M.soft_time_to_fall(r.model, r.traj, _fall_height(r), blown=M.blown_up(r.traj)) / span


def speed(r: Rollout):
    """Mean forward speed of the centre of mass over the horizon (m/s)."""
    return M.mean_speed(r.model, r.traj)


def late_speed(r: Rollout):
    """Mean forward COM speed over the second half of the horizon (m/s): the launch's weight
    shift left out."""
    c = M.com_position(r.model, r.traj)
    h = c.shape[0] // 2
    return (c[-1, 0] - c[h, 0]) / jnp.maximum(r.traj.t[-1] - r.traj.t[h], 1e-12)


def torso_pitch(r: Rollout):
    """RMS torso pitch (rad)."""
    return M.torso_pitch_rms(r.model, r.traj)


def torso_height(r: Rollout):
    """Smooth minimum torso COM height above the terrain (m)."""
    return M.soft_torso_height_min(r.model, r.traj)


def cost_of_transport(r: Rollout):
    """Smooth mechanical cost of transport: sum |P| dt / (m g d), |P| smoothed at 0 (1 W)
    and the distance kept above 1 cm (the plain metric is undefined below 0)."""
    p = M.joint_power(r.model, r.traj)[1:]
    work = jnp.sum(M.soft_abs(p, 1.0) * jnp.diff(r.traj.t)[:, None])
    weight = jnp.sum(jnp.asarray(r.model.mass)) * jnp.linalg.norm(jnp.asarray(r.model.gravity))
    d = M.distance(r.model, r.traj)
    d_eff = 0.01 + jax.nn.softplus((d - 0.01) / 0.01) * 0.01
    return work / (weight * d_eff)


def peak_torque(r: Rollout):
    """Smooth peak joint torque (N m; `soft_max` at 5 N m)."""
    return M.peak_joint_torque(r.model, r.traj, temperature=5.0)


def foot_slip(r: Rollout):
    """RMS tangential speed of the contact points that the steps left sticking (m/s)."""
    _, _, vt = M.contact_frames(r.model, r.traj)
    stuck = (r.traj.contact_mode == M.STICK) | (r.traj.contact_mode == M.HOLD)
    n = jnp.maximum(jnp.sum(stuck), 1)
    return jnp.sqrt(jnp.sum(jnp.where(stuck, vt * vt, 0.0)) / n + 1e-12)


def periodicity(r: Rollout):
    """Distance between the section states (`stride_states`) at the last two touch-downs
    of the right foot in the rollout (10 when it has fewer than two)."""
    from ._stability import touchdown_sections

    x, count = touchdown_sections(r.model, r.traj, "right", 2, from_end=True)
    d = jnp.sqrt(jnp.sum(jnp.square(x[1] - x[0])) + 1e-12)
    return jnp.where(count >= 2, d, 10.0)


METRICS: dict[str, Callable[[Rollout], jax.Array]] = {
    "fall": fall, "upright": upright, "speed": speed, "late_speed": late_speed, "torso_pitch": torso_pitch,
    "torso_height": torso_height, "cost_of_transport": cost_of_transport, "peak_torque": peak_torque,
    "foot_slip": foot_slip, "periodicity": periodicity,
}

KINDS = ("target", "max", "min")


class Term(eqx.Module):
    """One part of an objective: `metric` (a name of `METRICS` or a function of a
    `Rollout`), its `target`, `scale` (the residual's unit), `weight` and `kind`
    ("target", "max" or "min"; see the module docstring)."""

    name: str = eqx.field(static=True)
    metric: Callable = eqx.field(static=True)
    target: float = eqx.field(static=True, default=0.0)
    scale: float = eqx.field(static=True, default=1.0)
    weight: float = eqx.field(static=True, default=1.0)
    kind: str = eqx.field(static=True, default="target")

    def __init__(self, name: str, metric=None, target: float = 0.0, scale: float = 1.0, weight: float = 1.0,
                 kind: str = "target"):
        metric = name if metric is None else metric
        if isinstance(metric, str):
            if metric not in METRICS:
                raise ValueError(f"term '{name}': unknown metric '{metric}' (metrics: {', '.join(METRICS)})")
            metric = METRICS[metric]
        if kind not in KINDS:
            raise ValueError(f"term '{name}': kind must be one of {KINDS}, not {kind!r}")
        if not (scale > 0 and math.isfinite(scale)):
            raise ValueError(f"term '{name}': scale must be a positive number, got {scale!r}")
        if not (weight >= 0 and math.isfinite(weight)):
            raise ValueError(f"term '{name}': weight must be a number >= 0, got {weight!r}")
        self.name, self.metric, self.target = name, metric, float(target)
        self.scale, self.weight, self.kind = float(scale), float(weight), kind

    def residual(self, value):
        """The term's residual for a metric value."""
        x = (value - self.target) / self.scale
        if self.kind == "max":
            return jnp.maximum(x, 0.0)
        if self.kind == "min":
            return jnp.maximum(-x, 0.0)
        return x


class Objective(eqx.Module):
    """A gait objective over one `Scenario` (or `None`: terms on the parameters alone,
    e.g. a `StabilityMargin` of a map built from them; their metrics get a `Rollout` that
    holds only `params`).

    `loss(params, args)` returns `(loss, aux)` with `aux = {"loss", "metrics": {term name:
    metric value}}`; `residuals(params, args)` returns `(r, aux)`. `params` is the parameter
    module (see `ParamSpace` for the unconstrained vector form); `args` is unused (the
    scenario and the terms are part of the objective)."""

    scenario: Scenario | None
    terms: tuple[Term, ...] = eqx.field(static=True)

    def __init__(self, scenario: Scenario | None, terms: Sequence[Term]):
        if not terms:
            raise ValueError("an objective needs at least one term")
        names = [t.name for t in terms]
        if len(set(names)) != len(names):
            raise ValueError(f"term names must be unique, got {names}")
        self.scenario, self.terms = scenario, tuple(terms)

    def with_steps(self, n_steps: int) -> Objective:
        """The same objective over another horizon (itself when it has no scenario)."""
        if self.scenario is None:
            return self
        return Objective(self.scenario.with_steps(n_steps), self.terms)

    def evaluate(self, params, anchors=None) -> tuple[jax.Array, dict]:
        """`(residual vector, metric values)` of one rollout with `params` (`anchors`: as
        for `Scenario.run`)."""
        if self.scenario is None:
            r = Rollout(None, None, None, None, params)
        else:
            r = self.scenario.run(params, anchors=anchors)
        return self.score(r)

    def score(self, r: Rollout) -> tuple[jax.Array, dict]:
        """`(residual vector, metric values)` of a rollout already run (e.g. one whose
        trajectory is wanted as well)."""
        values = {t.name: t.metric(r) for t in self.terms}
        res = jnp.stack([math.sqrt(t.weight) * t.residual(values[t.name]) for t in self.terms])
        return res, values

    def residuals(self, params, args=None):
        """`(sqrt(w) r, aux)` (non-finite entries become 1e6)."""
        res, values = self.evaluate(params)
        loss = jnp.sum(res * res)
        res = jnp.where(jnp.isfinite(res), res, 1e6)
        return res, {"loss": jnp.where(jnp.isfinite(loss), loss, jnp.inf), "metrics": values}

    def loss(self, params, args=None):
        """`(sum w r^2, aux)` (+inf for a non-finite value)."""
        res, values = self.evaluate(params)
        loss = jnp.sum(res * res)
        loss = jnp.where(jnp.isfinite(loss), loss, jnp.inf)
        return loss, {"loss": loss, "metrics": values}


def make_terms(spec: Mapping[str, Mapping]) -> tuple[Term, ...]:
    """Terms from `{name: {metric=..., target=..., scale=..., weight=..., kind=...}}` (the
    `[objective]` table of a tune config; `metric` defaults to the name)."""
    out = []
    for name, entry in spec.items():
        if not isinstance(entry, Mapping):
            raise ValueError(f"objective term '{name}' must be a table of metric, target, scale, weight, kind")
        unknown = set(entry) - {"metric", "target", "scale", "weight", "kind"}
        if unknown:
            raise ValueError(f"objective term '{name}': unknown keys {sorted(unknown)} "
                             "(allowed: metric, target, scale, weight, kind)")
        out.append(Term(name, entry.get("metric", name), float(entry.get("target", 0.0)),
                        float(entry.get("scale", 1.0)), float(entry.get("weight", 1.0)),
                        str(entry.get("kind", "target"))))
    return tuple(out)


__all__ = ["KINDS", "METRICS", "Objective", "Term", "make_terms"]
