"""Worked control algorithms (issue 4): the paper's Figure 1, and a two-state planar arm.

Every numeric constant of an algorithm is a leaf of its parameter module (`Figure1Params`,
`ArmParams`), passed to `Program.rollout`, so a rollout can be jitted once and then
differentiated, vmapped or tuned with respect to it. Only structure (which equations,
which machines, event tolerances) is fixed when the algorithm is built.

```python
import controllers.examples as ex
program = ex.figure1()
final, traj, machine = program.rollout(program.init_state(), 2000, 1e-3, ex.Figure1Params())

program, final, traj, machine = ex.planar_arm(ex.ArmParams())
```
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import newtonjax as nj
from newtonjax import COM, BodyAccelerations, JointTorque, Point, Unknown
from newtonjax._custom_types import Scalar, Vec3

from . import _algorithm as C
from ._lowlevel import move_to_target, set_angle_with_pd


def _array(x):
    # Strongly typed float64 leaves: parameters built from Python numbers and from arrays
    # then share one compiled rollout.
    return jnp.asarray(x, float)


# --- Figure 1 ---------------------------------------------------------------------------


class Figure1Params(eqx.Module):
    """Parameters of Figure 1: the COM acceleration f(time) is a circle in the y-z plane,
    `amplitude * (0, cos 2 pi nu t, sin 2 pi nu t)`, and Q's weight."""

    amplitude: Scalar = eqx.field(converter=_array, default=0.5)  # m/s^2
    frequency: Scalar = eqx.field(converter=_array, default=1.0)  # Hz
    q_weight: Scalar = eqx.field(converter=_array, default=1.0)


def cm_accel(inst):
    """Figure 1's `f(time)`: the commanded COM acceleration, a gentle circle (y-z plane)."""
    p = inst.params
    phase = 2 * jnp.pi * p.frequency * inst.t
    return p.amplitude * jnp.stack([jnp.zeros_like(phase), jnp.cos(phase), jnp.sin(phase)])


# Link directions of the draped chain, degrees from straight down toward +x.
DRAPE_DEGREES = (70.0, 35.0, 0.0, -35.0, -70.0)


def draped_chain5() -> nj.Model:
    """The `chain5` example (five capsules on ball joints hanging from the world), at rest
    and draped in a U in the x-z plane (`DRAPE_DEGREES`).

    The file's own pose, laid out straight and horizontal, is at full stretch: there every
    body's acceleration along the chain is zero whatever the joints do, so a COM
    acceleration with a component toward the anchor (which any motion of the COM soon
    needs) cannot be met, and the demand tears the joints apart. Draped, the COM sits well
    inside the chain's reach and can be accelerated in every direction.
    """
    spec = nj.load_model_spec(nj.example_path("chain5"))
    length = 0.36  # tip to tip
    anchor = np.zeros(3)
    bodies, joints = [], []
    for body, joint, deg in zip(spec.bodies, spec.joints, DRAPE_DEGREES):
        a = np.deg2rad(deg)
        d = np.array([np.sin(a), 0.0, -np.cos(a)])
        phi = np.arctan2(d[0], d[2])  # body z (along the link) onto d: a turn about y
        quat = np.array([np.cos(phi / 2), 0.0, np.sin(phi / 2), 0.0])
        bodies.append(dataclasses.replace(body, position=anchor + 0.5 * length * d, orientation=quat))
        joints.append(dataclasses.replace(joint, anchor=anchor.copy()))
        anchor = anchor + length * d
    return nj.build_model(dataclasses.replace(spec, name="chain5_draped", bodies=tuple(bodies), joints=tuple(joints)))


def figure1(model: nj.Model | None = None) -> C.Program:
    """The paper's Figure 1, line for line:

        initial-states { START }
        transition START -> CM-ACCEL when TRUE
        begin
          new-unknown "r_cm''"
          add-equation "r_cm'' = 1/M sum m_i r_i''"
          add-function "r_cm'' = f(time)"
          add-quadratic "Q = sum r_i'' + sum w_i'"
        end

    **Arguments:**
    - `model`: the figure (default `draped_chain5()`); every joint is actuated.

    **Returns:** the built `Program`; run it with `Figure1Params`.
    """
    model = draped_chain5() if model is None else model
    ctl = C.Controller(model)
    fig1 = ctl.machine("figure1", initial="START")
    fig1.transition("START", "CM-ACCEL", when=C.TRUE, actions=[
        C.new_unknown("cm-accel", 3),
        C.add_named_equation("cm-accel-def", [(1.0, Unknown("cm-accel")), (-1.0, COM())]),
        C.add_function("cm-accel", cm_accel),
        C.add_quadratic("Q", BodyAccelerations(), weight=lambda c: c.params.q_weight),
    ])
    return ctl.build()


# --- the planar arm -----------------------------------------------------------------------


class ArmParams(eqx.Module):
    """Parameters of the planar-arm algorithm (`planar_arm_program`)."""

    target_a: Vec3 = eqx.field(converter=_array, default=(0.5, 0.0, -0.5))  # m, world
    reach_duration: Scalar = eqx.field(converter=_array, default=1.0)  # s
    tracking: Scalar = eqx.field(converter=_array, default=0.03)  # s, quintic's correction
    arrive_tol: Scalar = eqx.field(converter=_array, default=2e-3)  # m
    arrive_speed: Scalar = eqx.field(converter=_array, default=2e-2)  # m/s
    hold_angle: Scalar = eqx.field(converter=_array, default=-0.8)  # rad, elbow
    hold_horizon: Scalar = eqx.field(converter=_array, default=0.4)  # s, PD delta_time
    shoulder_relax: Scalar = eqx.field(converter=_array, default=1.0)  # weight on |shoulder torque|^2
    swing_line_x: Scalar = eqx.field(converter=_array, default=0.0)  # m: the counted crossings


# The arm's end point: the far tip of the lower link (links 0.5 m, body z along the link).
TIP = Point("lower", (0.0, 0.0, 0.25))


def arrived(c: C.Context):
    """The end point is at target A and has (nearly) stopped: a predicate on the world state."""
    p = c.params
    near = jnp.linalg.norm(TIP.value(c.inst) - p.target_a) < p.arrive_tol
    slow = jnp.linalg.norm(TIP.rate(c.inst)) < p.arrive_speed
    return near & slow


def swing_guard(inst):
    """Event guard: the end point's x relative to the vertical line x = swing_line_x."""
    return TIP.value(inst)[0] - inst.params.swing_line_x


def planar_arm_program(model: nj.Model | None = None) -> C.Program:
    """The two-state example on `planar_arm` (two revolute joints about y).

    Machine `arm`:

        START -> REACH when TRUE:
            move_to_target(REACH, tip) to target A in reach_duration (quintic)
        REACH -> HOLD when arrived(tip, A):
            remove_equation(REACH)
            set_angle_with_pd(ELBOW-HOLD, elbow, hold_angle, hold_horizon)
            add_quadratic(SHOULDER-RELAX, |shoulder torque|^2): the shoulder goes limp
                and the arm swings under gravity with its elbow held

    Machine `counter`, side by side: COUNT -> COUNT when event(swing), adding one to the
    variable `swings`; `swing` is a user event, the end point crossing x = swing_line_x
    (isolated inside the step).

    **Returns:** the built `Program`; run it with `ArmParams`.
    """
    model = nj.load_model("planar_arm") if model is None else model
    ctl = C.Controller(model, variables={"swings": 0.0})
    ctl.add_event("swing", swing_guard, direction=0)

    arm = ctl.machine("arm", initial="START")
    arm.transition("START", "REACH", when=C.TRUE, actions=[
        C.add_equation(move_to_target("REACH", TIP),
                       target=lambda c: c.params.target_a,
                       duration=lambda c: c.params.reach_duration,
                       tracking=lambda c: c.params.tracking),
    ])
    arm.transition("REACH", "HOLD", when=C.Predicate(arrived, "arrived(tip, A)"), actions=[
        C.remove_equation("REACH"),
        C.add_equation(set_angle_with_pd("ELBOW-HOLD", "elbow"),
                       target=lambda c: c.params.hold_angle,
                       horizon=lambda c: c.params.hold_horizon),
        C.add_quadratic("SHOULDER-RELAX", JointTorque("shoulder"), weight=lambda c: c.params.shoulder_relax),
    ])

    counter = ctl.machine("counter", initial="COUNT")
    counter.transition("COUNT", "COUNT", when=C.event("swing"), actions=[
        C.set_var("swings", lambda c: c.var("swings") + 1.0),
    ])
    return ctl.build()


@functools.cache
def _default_arm_program() -> C.Program:
    # One Program object, so repeated runs reuse its compiled rollout.
    return planar_arm_program()


def planar_arm(params: ArmParams | None = None, n_steps: int = 3000, dt: float = 1e-3):
    """Run the planar-arm example.

    **Arguments:**
    - `params`: `ArmParams` (default: the defaults).
    - `n_steps`, `dt`: the rollout (default 3 s at 1 ms).

    **Returns:** `(program, final_state, Trajectory, machine)`, `machine` the machines'
    states per recorded instant (T, 2).
    """
    program = _default_arm_program()
    params = ArmParams() if params is None else params
    final, traj, machine = program.rollout(program.init_state(), n_steps, dt, params)
    return program, final, traj, machine


__all__ = [
    "TIP",
    "ArmParams",
    "Figure1Params",
    "arrived",
    "cm_accel",
    "draped_chain5",
    "figure1",
    "planar_arm",
    "planar_arm_program",
    "swing_guard",
]
