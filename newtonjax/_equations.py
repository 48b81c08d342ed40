"""Named equation slots, user unknowns and the quadratic cost (the paper's `add-equation`,
`new-unknown`, `add-function`, `add-quadratic`).

The table of slots is static: every named equation has a fixed row count decided when the
table is built. Whether a slot is active, and its data (targets, horizons), live in the
state, so equations are switched on and off and retargeted at run time without retracing.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._model import Model
from ._quantities import Instant, Layout, Orientation, Quantity, quantity_dim

# Figure 3: tau = -delta_time / log(0.01), so the envelope exp(-t/tau) is 1% at delta_time.
FIGURE3_FACTOR = -1.0 / math.log(0.01)
# From rest the critically damped error is (1 + s) exp(-s); it reaches 1% at s = 6.6384.
TRUE_ONE_PERCENT_FACTOR = 1.0 / 6.638352067993813


class Equation(eqx.Module):
    """A named equation slot: `rows` scalar equations `J x = rhs`, built each step."""

    name: str = eqx.field(static=True)

    def n_rows(self, model: Model, layout: Layout) -> int:
        raise NotImplementedError

    def init_data(self, model: Model, layout: Layout):
        return ()

    def build(self, inst: Instant, data):
        raise NotImplementedError

    def check(self, model: Model, layout: Layout) -> None:
        pass


class LinearEquation(Equation):
    """`sum_k c_k quantity_k'' = rhs(inst)`: an equation over quantities' second derivatives.

    With `rhs=None` the right-hand side is the slot data `value` (zeros unless set), so a
    transition can retarget it. A callable `rhs(inst) -> array` supplies the value each step
    (the paper's `add-function`, e.g. `f(time)`).
    """

    terms: tuple[tuple[float, Quantity], ...]
    rhs: Callable | None = eqx.field(static=True, default=None)

    def n_rows(self, model, layout):
        return quantity_dim(self.terms[0][1], model, layout)

    def init_data(self, model, layout):
        return {"value": jnp.zeros(self.n_rows(model, layout))}

    def build(self, inst, data):
        J = 0.0
        b = 0.0
        for c, q in self.terms:
            Jq, bq = q.accel(inst)
            J = J + c * Jq
            b = b + c * bq
        target = data["value"] if self.rhs is None else jnp.broadcast_to(jnp.asarray(self.rhs(inst), float), b.shape)
        return J, target - b

    def check(self, model, layout):
        if not self.terms:
            raise ValueError(f"equation '{self.name}' has no terms")
        dims = []
        for _, q in self.terms:
            q.check(model, layout)
            dims.append(quantity_dim(q, model, layout))
        if len(set(dims)) != 1:
            raise ValueError(f"equation '{self.name}': its quantities have different sizes {dims}; every term must have the same number of rows")


class PDEquation(Equation):
    """Figure 3: `q'' + (2/tau) q' + (1/tau^2) (q - target) = 0`, critically damped.

    `tau = -horizon / log(0.01)` (the paper, `settle="figure3"`): the envelope reaches 1% at
    the horizon, but from rest the error there is still 5.6%. `settle="one_percent"` picks
    tau so the error from rest truly falls to 1% at the horizon (tau = horizon / 6.638).
    Data: `target` (an orientation takes a wxyz quaternion) and `horizon` (s).
    """

    quantity: Quantity
    target: tuple[float, ...] | None = eqx.field(static=True, default=None)
    horizon: float = eqx.field(static=True, default=1.0)
    settle: str = eqx.field(static=True, default="figure3")

    def n_rows(self, model, layout):
        return quantity_dim(self.quantity, model, layout)

    def init_data(self, model, layout):
        n = self.n_rows(model, layout)
        if self.target is not None:
            target = jnp.asarray(self.target, float)
        elif isinstance(self.quantity, Orientation):
            target = jnp.array([1.0, 0.0, 0.0, 0.0])
        else:
            target = jnp.zeros(n)
        return {"target": target, "horizon": jnp.asarray(self.horizon, float)}

    def build(self, inst, data):
        factor = FIGURE3_FACTOR if self.settle == "figure3" else TRUE_ONE_PERCENT_FACTOR
        tau = factor * data["horizon"]
        J, b = self.quantity.accel(inst)
        err = self.quantity.error(inst, data["target"])
        return J, -b - (2.0 / tau) * self.quantity.rate(inst) - err / tau**2

    def check(self, model, layout):
        self.quantity.check(model, layout)
        if self.settle not in ("figure3", "one_percent"):
            raise ValueError(f"equation '{self.name}': settle must be 'figure3' or 'one_percent', not {self.settle!r}")
        if self.target is not None:
            want = self.quantity.target_shape() if isinstance(self.quantity, Orientation) else (self.n_rows(model, layout),)
            if np.shape(self.target) != want:
                raise ValueError(f"equation '{self.name}': target has shape {np.shape(self.target)}, its quantity needs {want}")


class CostTerm(eqx.Module):
    """A weighted term `w |quantity'' - target|^2` of the quadratic Q (the paper's `add-quadratic`).

    `target` is a callable `target(inst) -> array` (e.g. Figure 8's balance term F) or None for 0.
    """

    name: str = eqx.field(static=True)
    quantity: Quantity
    weight: float = eqx.field(static=True, default=1.0)
    target: Callable | None = eqx.field(static=True, default=None)

    def build(self, inst):
        L, b = self.quantity.accel(inst)
        t = jnp.zeros_like(b) if self.target is None else jnp.broadcast_to(jnp.asarray(self.target(inst), float), b.shape)
        return L, t - b


class Event(eqx.Module):
    """A user-defined event: `guard(inst)` (a scalar) changing sign during a step.

    `direction`: +1 fires on - to +, -1 on + to -, 0 on either. The crossing time is
    isolated inside the step to `tolerance` seconds (DESIGN.md section 5).
    """

    name: str = eqx.field(static=True)
    guard: Callable = eqx.field(static=True)
    direction: int = eqx.field(static=True, default=0)
    tolerance: float = eqx.field(static=True, default=1e-6)


class Equations(eqx.Module):
    """A built table: user unknowns, equation slots, cost terms and events, all static."""

    layout: Layout = eqx.field(static=True)
    slots: tuple[Equation, ...]
    costs: tuple[CostTerm, ...]
    force_regularization: float = eqx.field(static=True, default=1e-12)
    events: tuple[Event, ...] = ()
    # Per slot: None for a hard equation (rows of A), or the initial weight of a "loose"
    # one, whose rows are weighted terms of Q instead (the paper's Discussion).
    loose: tuple[float | None, ...] = eqx.field(static=True, default=())
    # At most this many hard slot rows are on at once (None: up to all of them). The solve
    # then factorises only that many slot rows: the active ones, gathered each step.
    max_active_rows: int | None = eqx.field(static=True, default=None)

    def is_loose(self, i: int) -> bool:
        return i < len(self.loose) and self.loose[i] is not None

    @property
    def slot_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.slots)

    @property
    def cost_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.costs)

    def slot_index(self, name: str) -> int:
        """Index of a named equation (ValueError listing the names if unknown)."""
        if name not in self.slot_names:
            raise ValueError(f"no equation named '{name}'; equations: {list(self.slot_names)}")
        return self.slot_names.index(name)

    def cost_index(self, name: str) -> int:
        if name not in self.cost_names:
            raise ValueError(f"no cost term named '{name}'; cost terms: {list(self.cost_names)}")
        return self.cost_names.index(name)


class EquationSystem:
    """Builder for an `Equations` table, with the paper's verbs.

    **Arguments:**
    - `model`: the model the equations talk about (names are checked against it).
    - `force_regularization`: relative weight of the `1/2 eps |forces|^2` term that picks
      the smallest internal forces where the equations and Q leave them open (relative to
      each unknown's curvature in Q).
    """

    def __init__(self, model: Model, *, force_regularization: float = 1e-12):
        self.model = model
        self.n_contacts = model.n_contacts
        self.force_regularization = force_regularization
        self._unknowns: list[tuple[str, int]] = []
        self._slots: list[Equation] = []
        self._loose: list[float | None] = []
        self._costs: list[CostTerm] = []
        self._events: list[Event] = []

    def _layout(self) -> Layout:
        return Layout(self.model.n_bodies, self.model.n_joints, self.n_contacts, tuple(self._unknowns))

    def new_unknown(self, name: str, dim: int = 1) -> "EquationSystem":
        """Declare a user unknown of `dim` components (the paper's `new-unknown`)."""
        if any(n == name for n, _ in self._unknowns):
            raise ValueError(f"unknown '{name}' is already declared")
        if dim < 1:
            raise ValueError(f"unknown '{name}': dim must be >= 1, got {dim}")
        self._unknowns.append((name, int(dim)))
        return self

    def add_slot(self, eq: Equation, *, loose: float | None = None) -> "EquationSystem":
        """Add a named equation slot. With `loose=w` its rows are not hard: they enter Q
        as `w |J x - rhs|^2` (a "loose constraint"); the weight can change at run time."""
        if eq.name in (s.name for s in self._slots):
            raise ValueError(f"an equation named '{eq.name}' already exists")
        if loose is not None and not loose >= 0:
            raise ValueError(f"equation '{eq.name}': a loose weight must be >= 0, not {loose!r}")
        self._slots.append(eq)
        self._loose.append(None if loose is None else float(loose))
        return self

    def add_equation(self, name: str, terms, rhs: Callable | None = None) -> "EquationSystem":
        """`sum c_k q_k'' = rhs`: terms are `(coefficient, Quantity)` pairs (`add-named-equation`)."""
        return self.add_slot(LinearEquation(name, tuple((float(c), q) for c, q in terms), rhs))

    def add_function(self, name: str, quantity: Quantity, fn: Callable) -> "EquationSystem":
        """`quantity'' = fn(inst)` each step (the paper's `add-function`, e.g. f(time))."""
        return self.add_slot(LinearEquation(name, ((1.0, quantity),), fn))

    def add_pd(self, name: str, quantity: Quantity, target=None, horizon: float = 1.0,
               settle: str = "figure3", loose: float | None = None) -> "EquationSystem":
        """A Figure 3 PD equation on a quantity (see `PDEquation`); `loose` as for `add_slot`."""
        tgt = None if target is None else tuple(float(v) for v in np.ravel(target))
        return self.add_slot(PDEquation(name, quantity, tgt, float(horizon), settle), loose=loose)

    def add_quadratic(self, name: str, quantity: Quantity, weight: float = 1.0,
                      target: Callable | None = None) -> "EquationSystem":
        """Add a term `weight |quantity'' - target|^2` to Q (the paper's `add-quadratic`)."""
        if name in (c.name for c in self._costs):
            raise ValueError(f"a cost term named '{name}' already exists")
        self._costs.append(CostTerm(name, quantity, float(weight), target))
        return self

    def add_event(self, name: str, guard: Callable, direction: int = 0, tolerance: float = 1e-6) -> "EquationSystem":
        """A user event: `guard(inst) -> scalar` crossing zero (see `Event`); it is logged with
        its isolated time in every rollout."""
        if name in (e.name for e in self._events) or name in ("touchdown", "release"):
            raise ValueError(f"an event named '{name}' already exists")
        if direction not in (-1, 0, 1):
            raise ValueError(f"event '{name}': direction must be -1, 0 or +1, not {direction!r}")
        if not tolerance > 0:
            raise ValueError(f"event '{name}': tolerance must be positive, not {tolerance!r}")
        self._events.append(Event(name, guard, int(direction), float(tolerance)))
        return self

    def add_time_event(self, name: str, time: float) -> "EquationSystem":
        """An event at a given time (a guard t - time going through zero upwards)."""
        return self.add_event(name, lambda inst, _t=float(time): inst.t - _t, +1, 1e-9)

    def hard_rows(self) -> int:
        """The number of rows of the hard (not loose) slots."""
        layout = self._layout()
        return sum(s.n_rows(self.model, layout) for s, w in zip(self._slots, self._loose) if w is None)

    def build(self, *, max_active_rows: int | None = None) -> Equations:
        """Check every slot and term against the model and freeze the table.

        `max_active_rows`: a bound on the hard slot rows on at any one time (the control
        layer derives it from its machines). The solve then factorises that many slot rows
        instead of all of them; a step with more on has an infinite residual, which the
        rollout diagnostics report as a fault."""
        layout = self._layout()
        if max_active_rows is not None:
            if isinstance(max_active_rows, bool) or not isinstance(max_active_rows, (int, np.integer)) or max_active_rows < 0:
                raise ValueError(f"max_active_rows must be a non-negative integer or None, not {max_active_rows!r}")
            max_active_rows = None if max_active_rows >= self.hard_rows() else int(max_active_rows)
        for s in self._slots:
            try:
                s.check(self.model, layout)
            except ValueError as e:
                raise ValueError(f"equation '{s.name}': {e}") from None
        for c in self._costs:
            try:
                c.quantity.check(self.model, layout)
            except ValueError as e:
                raise ValueError(f"cost term '{c.name}': {e}") from None
        return Equations(layout, tuple(self._slots), tuple(self._costs), self.force_regularization,
                         tuple(self._events), tuple(self._loose), max_active_rows)


def empty_equations(model: Model) -> Equations:
    """A table with no user equations: the model moves as physics alone says."""
    return EquationSystem(model).build()
