"""Low-level controllers (the paper's section "Low-level Controllers"): equations an
algorithm switches on and off.

- `position_with_pd`, `orient_with_pd`, `set_angle_with_pd`: Figure 3's critically damped
  PD equations, `q'' + (2/tau) q' + (q - target)/tau^2 = 0` with
  `tau = -delta_time / log(0.01)`. That choice puts the *envelope* at 1% at delta_time;
  from rest the error there is (1 + 4.605) e^-4.605 = 5.6% (DESIGN.md section 3).
  `settle="one_percent"` picks the tau at which the error truly falls to 1%.
- `move_to_target`: a point follows a quintic from where it is when the equation is
  switched on to a target, in a given time, matching position, velocity and acceleration
  at both ends; with `clear=` boxes, the path is lifted so it passes above them (stair
  edges).
- `accelerate`: a quantity's acceleration set to a value (a body, the COM).
- `loose`: any of these as a weighted term of Q instead of hard rows.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from newtonjax import COM, JointAngle, LinearEquation, Orientation, PDEquation, Point, Quantity
from newtonjax._equations import Equation
from newtonjax._quantities import quantity_dim


def position_with_pd(name: str, point: Quantity, target=None, delta_time: float = 1.0,
                     settle: str = "figure3") -> PDEquation:
    """Figure 3's `position-with-PD`: a point (`Point`, or the `COM`) driven to `target`
    (world coordinates), settling in `delta_time` seconds.

    **Arguments:**
    - `name`: the equation's name.
    - `point`: a `Point(body, local)` or `COM(...)`.
    - `target`: the world position (3,), or None to set it when the equation is switched on.
    - `delta_time`: the horizon (s); `settle` "figure3" (the paper) or "one_percent".

    **Returns:** a `PDEquation` (data: `target`, `horizon`).
    """
    if not isinstance(point, (Point, COM)):
        raise TypeError(f"position_with_pd '{name}': needs a Point or COM, not {type(point).__name__}")
    return PDEquation(name, point, _tuple(target), float(delta_time), settle)


def orient_with_pd(name: str, body: str, target=None, delta_time: float = 1.0,
                   settle: str = "figure3") -> PDEquation:
    """Figure 3's `orient-with-PD`: a body's orientation driven to the quaternion `target`
    (wxyz, body to world). The error is `log(q target^-1)` taken the short way round, so
    `target` and `-target` (the same rotation) give the same equation."""
    return PDEquation(name, Orientation(body), _tuple(target), float(delta_time), settle)


def set_angle_with_pd(name: str, joint: str, target=None, delta_time: float = 1.0, *,
                      dof: int | None = None, settle: str = "figure3") -> PDEquation:
    """Figure 3's `set-angle-with-PD`: a joint's angle (one `dof`, or all of them) driven
    to `target` (radians, measured from the model's t = 0 pose)."""
    return PDEquation(name, JointAngle(joint, dof), _tuple(target), float(delta_time), settle)


def accelerate(name: str, quantity: Quantity, value=None) -> LinearEquation:
    """`quantity'' = value`: accelerate a point, body (`BodyAccelerations`) or the COM.
    `value` is a constant, None (data `value`, set when switched on), or `fn(inst)`."""
    if callable(value):
        return LinearEquation(name, ((1.0, quantity),), value)
    eq = LinearEquation(name, ((1.0, quantity),), None)
    if value is None:
        return eq
    return _WithValue(eq, tuple(float(v) for v in np.ravel(value)))


class _WithValue(Equation):
    """A `LinearEquation` whose data `value` starts at a given constant."""

    inner: LinearEquation
    value: tuple[float, ...] = eqx.field(static=True)

    def __init__(self, inner, value):
        self.name = inner.name
        self.inner = inner
        self.value = value

    def n_rows(self, model, layout):
        return self.inner.n_rows(model, layout)

    def init_data(self, model, layout):
        return {"value": jnp.broadcast_to(jnp.asarray(self.value, float), (self.n_rows(model, layout),))}

    def build(self, inst, data):
        return self.inner.build(inst, data)

    def check(self, model, layout):
        self.inner.check(model, layout)
        if len(self.value) not in (1, self.n_rows(model, layout)):
            raise ValueError(f"value has {len(self.value)} entries, its quantity has {self.n_rows(model, layout)} rows")


class Components(Quantity):
    """Some components of another quantity (e.g. the COM's horizontal ones: `(0, 1)`)."""

    quantity: Quantity
    index: tuple[int, ...] = eqx.field(static=True)

    def dim_for(self, model, layout):
        return len(self.index)

    def value(self, inst):
        return self.quantity.value(inst)[np.asarray(self.index)]

    def rate(self, inst):
        return self.quantity.rate(inst)[np.asarray(self.index)]

    def accel(self, inst):
        J, b = self.quantity.accel(inst)
        i = np.asarray(self.index)
        return J[i], b[i]

    def check(self, model, layout):
        self.quantity.check(model, layout)
        d = quantity_dim(self.quantity, model, layout)
        if not all(0 <= k < d for k in self.index):
            raise ValueError(f"components {self.index} of a quantity with {d}")

    @property
    def dim(self):
        return len(self.index)


class ContactForces(Quantity):
    """All contact forces (3 per slot, world axes): a small weight on them in Q picks the
    least internal force between the feet where the equations leave it open."""

    def dim_for(self, model, layout):
        return 3 * layout.n_contacts

    def accel(self, inst):
        lay = inst.layout
        n = 3 * lay.n_contacts
        J = jnp.zeros((n, lay.n_x)).at[:, lay.contact_offset: lay.contact_offset + n].set(jnp.eye(n))
        return J, jnp.zeros(n)

    def check(self, model, layout):
        if layout.n_contacts == 0:
            raise ValueError("the model has no contact slots")


@dataclasses.dataclass(frozen=True)
class Loose:
    """An equation used as a weighted term of Q instead of hard rows (the paper's
    Discussion: "loosely constrained" heel trajectory, torso uprightness)."""

    equation: Equation
    weight: float = 1.0


def loose(equation: Equation, weight: float = 1.0) -> Loose:
    """Mark an equation as loose: `weight |J x - rhs|^2` in Q (see `Loose`)."""
    if not weight >= 0:
        raise ValueError(f"loose '{equation.name}': weight must be >= 0, not {weight!r}")
    return Loose(equation, float(weight))


# --- quintic trajectories -------------------------------------------------------------


def quintic_coefficients(p0, v0, a0, p1, v1, a1, duration):
    """Coefficients c (6, d) of p(s) = sum_k c_k s^k, s = time / duration in [0, 1], meeting
    position, velocity and acceleration at both ends."""
    T = duration
    h = p1 - p0
    c3 = 10 * h - (6 * v0 + 4 * v1) * T - (3 * a0 - a1) * T**2 / 2
    c4 = -15 * h + (8 * v0 + 7 * v1) * T + (3 * a0 - 2 * a1) * T**2 / 2
    c5 = 6 * h - 3 * (v0 + v1) * T - (a0 - a1) * T**2 / 2
    return jnp.stack([p0, v0 * T, a0 * T**2 / 2, c3, c4, c5])


def quintic_eval(c, s, duration):
    """Position, velocity and acceleration (per unit time) of the quintic at s in [0, 1]."""
    k = jnp.arange(6.0)
    sp = jnp.cumprod(jnp.concatenate([jnp.ones(1), jnp.full(5, s)]))  # 1, s, ..., s^5 (safe gradients at 0)
    pos = sp @ c
    vel = (k[1:] * sp[:5]) @ c[1:] / duration
    acc = (k[2:] * (k[2:] - 1) * sp[:4]) @ c[2:] / duration**2
    return pos, vel, acc


def _bump(s):
    """64 s^3 (1 - s)^3: 1 at s = 1/2, with value, slope and curvature 0 at both ends.
    Returns the value and its first two derivatives in s."""
    u = s - s * s
    du = 1.0 - 2.0 * s
    return 64 * u**3, 64 * 3 * u**2 * du, 64 * (6 * u * du**2 - 6 * u**2)


MAX_LIFT = 0.5  # m


class QuinticEquation(Equation):
    """`move_to_target`: the point's acceleration follows a quintic from its position and
    velocity when the equation is switched on (`t0`) to `target` (with `target_vel`) in
    `duration`, plus a critically damped correction of horizon `tracking` toward the path
    (so the point does not drift from it). After `duration` it holds the target. Built
    with `delayed=True` it has the data `delay` d: the horizontal components follow their
    quintic over the last (1 - d) of `duration` (the vertical one over all of it).

    With `clear` boxes ((center, size) pairs, world, axis-aligned), the vertical path is
    lifted by `lift * b(s)`, b = 64 s^3 (1-s)^3, the least lift keeping the point
    `margin * b(s)` above every box its horizontal path passes over (within `reach` of the
    box's sides): the full margin mid-path, tapering to the ends, which may lie on a box.
    """

    point: Quantity
    clear: tuple = eqx.field(static=True, default=())
    margin: float = eqx.field(static=True, default=0.03)
    reach: float = eqx.field(static=True, default=0.0)
    up: int = eqx.field(static=True, default=2)
    # Optional `target_fn(inst) -> (3,)`: the target re-planned every step (foot placement
    # from the state), replacing the data `target`; the path keeps its start and timing.
    target_fn: object = eqx.field(static=True, default=None)
    delayed: bool = eqx.field(static=True, default=False)  # has the data `delay` (a second, horizontal quintic)

    def n_rows(self, model, layout):
        return 3

    def init_data(self, model, layout):
        z3 = jnp.zeros(3)
        def scalar(v):  # strongly typed, so a state restarted from a rollout's end does not retrace
            return jnp.asarray(v, jnp.float64)
        return {"target": z3, "target_vel": z3, "duration": scalar(0.5), "tracking": scalar(0.03),
                "t0": scalar(0.0), "p0": z3, "v0": z3, "lift": scalar(0.0),
                **({"delay": scalar(0.0)} if self.delayed else {})}

    def check(self, model, layout):
        if not isinstance(self.point, (Point, COM)):
            raise ValueError(f"move_to_target needs a Point or COM, not {type(self.point).__name__}")
        self.point.check(model, layout)

    def _path(self, data, s):
        T = data["duration"]
        c = quintic_coefficients(data["p0"], data["v0"], jnp.zeros(3), data["target"], data["target_vel"],
                                 jnp.zeros(3), T)
        pos, vel, acc = quintic_eval(c, s, T)
        if not self.delayed:
            return self._lifted(data, s, pos, vel, acc)
        # The horizontal quintic starts `delay` of the way in (the point rises first).
        d = data["delay"]
        Th = T * (1.0 - d)
        ch = quintic_coefficients(data["p0"], data["v0"], jnp.zeros(3), data["target"], data["target_vel"],
                                  jnp.zeros(3), Th)
        pos_h, vel_h, acc_h = quintic_eval(ch, jnp.clip((s - d) / (1.0 - d), 0.0, 1.0), Th)
        e = jnp.zeros(3).at[self.up].set(1.0)
        pos, vel, acc = (jnp.where(e > 0, a, b) for a, b in ((pos, pos_h), (vel, vel_h), (acc, acc_h)))
        return self._lifted(data, s, pos, vel, acc)

    def _lifted(self, data, s, pos, vel, acc):
        T = data["duration"]
        e = jnp.zeros(3).at[self.up].set(1.0)
        b, db, ddb = _bump(s)
        return pos + data["lift"] * b * e, vel + data["lift"] * db / T * e, acc + data["lift"] * ddb / T**2 * e

    def start(self, inst, data):
        """Capture the start of the path when the equation is switched on; choose the lift."""
        data = {**data, "t0": inst.t, "p0": self.point.value(inst), "v0": self.point.rate(inst)}
        if self.target_fn is not None:
            data = {**data, "target": jnp.asarray(self.target_fn(inst), float)}
        if not self.clear:
            return data
        s = jnp.linspace(0.02, 0.98, 49)
        flat = {**data, "lift": jnp.zeros_like(data["lift"])}
        base = jax.vmap(lambda sk: self._path(flat, sk)[0])(s)  # (49, 3): one traced path, not 49
        b = _bump(s)[0]
        need = jnp.zeros(())
        horiz = [k for k in range(3) if k != self.up]
        for center, size in self.clear:
            c, h = np.asarray(center, float), 0.5 * np.asarray(size, float)
            over = jnp.all(jnp.stack([jnp.abs(base[:, k] - c[k]) <= h[k] + self.reach for k in horiz]), 0)
            # Above the box by `margin` in the path's middle, tapering like the lift itself,
            # so a path may start or end on the box's top.
            top = c[self.up] + h[self.up]
            need = jnp.maximum(need, jnp.max(jnp.where(over, (top - base[:, self.up]) / b + self.margin, 0.0)))
        # A box the path cannot clear by a sane lift (its end sits against a box) is not
        # cleared at all: the lift is capped at MAX_LIFT.
        return {**data, "lift": jnp.clip(jnp.maximum(need, data["lift"]), 0.0, MAX_LIFT)}

    def reference(self, data, t):
        """The path's position, velocity and acceleration at time t; after `duration` the
        point goes on from the target at `target_vel` (a foot keeps reaching for the ground)."""
        s = jnp.clip((t - data["t0"]) / data["duration"], 0.0, 1.0)
        pos, vel, acc = self._path(data, s)
        late = jnp.maximum(t - data["t0"] - data["duration"], 0.0)
        done = late > 0
        return pos + late * data["target_vel"], jnp.where(done, data["target_vel"], vel), jnp.where(done, 0.0, acc)

    def build(self, inst, data):
        if self.target_fn is not None:
            data = {**data, "target": jnp.asarray(self.target_fn(inst), float)}
        pos, vel, acc = self.reference(data, inst.t)
        tau = data["tracking"]
        J, b = self.point.accel(inst)
        rhs = acc + (2.0 / tau) * (vel - self.point.rate(inst)) + (pos - self.point.value(inst)) / tau**2
        return J, rhs - b


def move_to_target(name: str, point: Quantity, *, clear=(), margin: float = 0.03, reach: float = 0.0,
                   target_fn=None, delayed: bool = False) -> QuinticEquation:
    """The paper's `move-to-target` by quintic interpolation (see `QuinticEquation`).

    Data set when it is switched on: `target` (3,), `target_vel` (3,), `duration` (s),
    `tracking` (s, the horizon of the correction toward the path), `lift` (m, a vertical
    lift of the path's middle; chosen for you with `clear`), and with `delayed=True`
    `delay` (the fraction of `duration` the point rises before it moves horizontally: a
    foot lifting clear of a riser its toe stands against; 0 by default). `clear`: boxes as
    `(center, size)` pairs (or `TerrainSpec` boxes) the path must pass above.
    `target_fn(inst)`: re-plan the target every step instead (see `QuinticEquation`).
    """
    boxes = tuple((tuple(map(float, np.ravel(getattr(b, "center", b[0] if isinstance(b, tuple) else None)))),
                   tuple(map(float, np.ravel(getattr(b, "size", b[1] if isinstance(b, tuple) else None)))))
                  for b in clear)
    return QuinticEquation(name, point, boxes, float(margin), float(reach), 2, target_fn, bool(delayed))


def _tuple(target):
    return None if target is None else tuple(float(v) for v in np.ravel(target))


__all__ = ["Loose", "QuinticEquation", "accelerate", "loose", "move_to_target", "orient_with_pd",
           "position_with_pd", "quintic_coefficients", "quintic_eval", "set_angle_with_pd"]
