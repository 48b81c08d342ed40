"""The biped walking algorithm (the paper's Figure 8, with its lower-level procedures
written out) for the `biped` model (DESIGN.md section 7).

Machine `walk`: START -> LAUNCH (shift the weight onto the first stance foot) -> SWING ->
DOUBLE-SUPPORT -> SWING ... with swing <-> stance swapped at every lift-off; FALLEN when
the torso drops (nothing then holds the figure up: the fall shows).

The procedures (each a named equation; which foot they talk about is the role binding):
- TORSO-ORIENTATION: `orient_with_pd` of the torso to a slight forward lean.
- TORSO-ACCELERATION with the balance term F of Figure 8's Q: the COM's horizontal
  acceleration F = Kv (speed - v) forward and Kp (y_ref - y) - Kv v sideways, with y_ref
  over the stance foot in single support, between the feet in double support; plus the
  COM height held by PD.
- SWING-HEEL-TRAJECTORY (`move_to_target`): the swing heel follows a quintic, lifted by
  the swing height, to a foot placement re-planned every step from the COM state
  (x_com + k v, the capture-point rule), reaching the ground at the end of the time in air
  and going on down until it strikes.
- SWING-FOOT-ORIENTATION: the swing foot level, toe up by the strike angle near the end.
- SWING-TOE-ANGLE, STANCE-TOE-ANGLE: toes flat. STANCE-KNEE-ANGLE: a slightly bent knee.

Climbing (`walking_controller(model, climb=True)`, `climbing_program`, `ClimbParams`):
the same machine, with the swing heel rising for `lift_first` of the swing before it moves
forward (the rear toe stands against the next riser), the COM carried in double support
along the line from the rear support point to the front one (its sideways target follows
its forward progress, so it stays inside the support polygon), and the step's rise split:
`rise_in_double` of it in double support, the rest on the front leg after lift-off, its
height target ramped over `rise_time`.

How the equations hold: all of them are *loose* (weighted terms of Q, the paper's
Discussion), and the stance foot's contacts may be held by the controller (`hold_contacts`,
`newtonjax._contact.HOLD`): a point that would pull while the rest of its foot pushes
is kept down with zero force, so the QP picks torques whose centre of pressure stays on
the foot. The ground forces are the physics' own: they push, inside the friction cone; a
demand the contacts cannot meet is not met, and if balance is lost the figure falls.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from newtonjax import COM, BodyAccelerations, JointTorque, LinearEquation, Model, PDEquation, Point

from . import _algorithm as A
from ._lowlevel import Components, ContactForces, loose, move_to_target, orient_with_pd, set_angle_with_pd

# Heel: the middle of the foot body's two heel contact points (body coordinates).
SIDES = ("left", "right")
LEG_JOINTS = ("hip", "knee", "ankle", "toe")


class WalkParams(eqx.Module):
    """Every number of the walking algorithm (a pytree: differentiable, vmappable, tunable).

    `time_in_air` and `step_length` are the tuned gait's (`configs/tune_walk_time_in_air.toml`,
    Nelder-Mead from a start that falls), with its 2.5 s `launch_time`: that gait walks in
    every rerun whose parameters differ by rounding, where the hand-set 0.5 s, 0.25 m and
    1.2 s walked in 3 of 8 (`benchmarks/fragility.py`; `hand_set_params` gives those)."""

    time_in_air: float = 0.6445637206370702  # swing duration (s)
    double_support: float = 0.2  # least time in double support (s)
    max_double: float = 3.0  # longest double support before the next swing anyway (s)
    launch_time: float = 2.5  # weight shift onto the first stance foot (s)
    step_length: float = 0.26993473594863926  # swing heel lands this far ahead of the stance heel (m)
    edge_margin: float = 0.03  # a foothold on a tread starts this far past its edge (m)
    swing_height: float = 0.05  # lift of the heel path's middle (m)
    strike_speed: float = 0.05  # downward heel speed at the end of its path (m/s)
    strike_pitch: float = 0.0  # toe-up angle of the swing foot during swing (rad)
    heel_tracking: float = 0.05  # horizon of the correction toward the heel path (s)
    torso_pitch: float = 0.0  # forward lean (rad)
    torso_horizon: float = 0.3  # (s)
    stance_knee: float = 0.0  # stance knee angle relative to the standing pose (rad)
    knee_horizon: float = 0.3
    foot_horizon: float = 0.15
    toe_horizon: float = 0.15
    height_drop: float = 0.06  # COM height below the standing one (m)
    height_horizon: float = 0.6
    balance_kp: float = 6.0  # F = Kp (support - com) - Kv v  (1/s^2, 1/s)
    balance_kv: float = 5.0
    support_x: float = 0.02  # the support point sits this far ahead of the ankle (m)
    shift_tol: float = 0.04  # COM this close to the landed foot's support point (m) ...
    shift_speed: float = 0.05  # ... and this slow (m/s) starts the next swing
    w_torso: float = 100.0
    w_heel: float = 100.0
    w_foot: float = 30.0
    w_toe: float = 3.0
    w_knee: float = 0.0
    w_balance: float = 3.0
    w_height: float = 10.0
    w_torque: float = 1e-6
    w_force: float = 1e-7
    w_accel: float = 1e-2
    w_down: float = 0.0  # stance heel kept down (loose; its contacts normally do it)
    w_land: float = 30.0  # landed heel pressed down in double support
    heel_off: float = 0.0  # 1: the rear heel may rise in double support (TOE-OFF, stairs)
    toe_off_at: float = 0.5  # ... once the COM is this fraction of the way to the front foot
    fall_height: float = 0.7  # torso COM height below which the figure has fallen (m)


def _limp(ctx):
    """A fallen figure's joints go passive: nothing drives it any more (the fall shows)."""
    return dataclasses.replace(ctx.state, actuated=jnp.zeros_like(ctx.state.actuated))


def _pitch_quat(angle):
    return jnp.array([jnp.cos(angle / 2), 0.0, jnp.sin(angle / 2), 0.0])


def _heel(model: Model, side: str):
    pts = np.asarray(model.contact_local)[np.asarray(model.contact_body) == model.body_index(f"{side}_foot")]
    return tuple(float(v) for v in pts.mean(0))


def walking_controller(model: Model, *, climb: bool = False, until: str | None = None) -> A.Controller:
    """The walking algorithm as a `Controller` (build it, run with `WalkParams`).

    `climb=True` builds the stair-climbing variant (run it with `ClimbParams`): in double
    support the COM moves along the line from the rear support point to the front one,
    its sideways target and its height following its progress along that line, so it
    stays inside the support polygon and rises as it comes over the higher foot.

    `until` gives the algorithm an end, a state DONE it enters from double support, once
    the weight is over the front foot (when the next swing would start), and where it
    stands on both feet for a higher-level machine to hand over (`route_controller`):
    `"stairs"`: when the next step would land higher or lower than the front foot stands
    (a staircase begins within a step, or the ground ends); `"level"`: when both feet
    stand on one level and the next step would land on it too (the top of a staircase
    reached)."""
    if until not in (None, "stairs", "level"):
        raise ValueError(f"until must be None, 'stairs' or 'level', not {until!r}")
    torso = model.body_index("torso")
    heels = {s: _heel(model, s) for s in SIDES}
    com = COM()
    ctl = A.Controller(model, roles={"swing": ("right", "left"), "stance": ("left", "right")})

    ankle_joint = {s: model.joint_index(f"{s}_ankle") for s in SIDES}
    foot_body = {s: model.body_index(f"{s}_foot") for s in SIDES}

    def ankle_xy(inst, side):
        return inst.kin.point_c[ankle_joint[side], :2]

    def balance(inst, target):
        # Figure 8's balance term F: the COM's horizontal acceleration toward `target`
        # (critically damped with balance_kp, balance_kv), with no velocity wanted there.
        p = inst.params
        c, v = com.value(inst)[:2], com.rate(inst)[:2]
        return p.balance_kp * (target - c) - p.balance_kv * v

    def support_point(inst, side):
        return ankle_xy(inst, side) + jnp.stack([inst.params.support_x, 0.0])

    def single(r):  # in single support the COM stays over the stance foot
        def rhs(inst):
            return balance(inst, support_point(inst, r.stance))
        return loose(LinearEquation("balance-single", ((1.0, Components(com, (0, 1))),), rhs), 3.0)

    def progress_along(inst, r):
        # How far the COM has come (along x) from the rear support point to the front one.
        rear, front = support_point(inst, r.stance), support_point(inst, r.swing)
        span = front[0] - rear[0]
        u = (com.value(inst)[0] - rear[0]) / jnp.where(jnp.abs(span) > 1e-3, span, 1e-3)
        return jnp.clip(u, 0.0, 1.0), rear, front

    def double(r):  # in double support it moves over the foot that just landed
        def rhs(inst):
            if not climb:
                return balance(inst, support_point(inst, r.swing))
            u, rear, front = progress_along(inst, r)
            # forward to the front support; sideways no further than the progress allows
            y = rear[1] + jnp.clip(u + inst.params.lateral_lead, 0.0, 1.0) * (front[1] - rear[1])
            return balance(inst, jnp.stack([front[0], y]))
        return loose(LinearEquation("balance-double", ((1.0, Components(com, (0, 1))),), rhs), 3.0)

    ground = _Ground(model)
    foot_len = _foot_length(model)

    def placement(r):
        lane = float(np.asarray(model.init_pos)[foot_body[r.swing], 1])

        def target(inst):
            # The swing heel lands a step length ahead of the stance heel, in its own lane;
            # a foothold that would straddle a step's edge moves onto the next tread, and
            # the target's height is the ground's there.
            p = inst.params
            stance_heel = Point(f"{r.stance}_foot", heels[r.stance]).value(inst)
            x = ground.foothold(stance_heel[0] + p.step_length, lane, foot_len, p.edge_margin)
            return jnp.stack([x, lane, ground.height(x + 0.5 * foot_len, lane)])
        return target

    h0 = float(np.asarray(model.mass) @ np.asarray(model.init_pos)[:, 2] / float(np.sum(model.mass)))

    def height(role):
        # The COM held at its standing height (less a drop) above the support: the stance
        # foot's sole in single support; in double support ("swing": the landed foot) the
        # soles blended by how far the COM has moved from the rear foot to the front one,
        # so on stairs the body rises as it moves over the higher foot.
        def eq(r):
            front = Point(f"{r.swing}_foot", heels[r.swing])
            rear = Point(f"{r.stance}_foot", heels[r.stance])

            def rhs(inst):
                p = inst.params
                tau = -p.height_horizon / np.log(0.01)
                c, v = com.value(inst), com.rate(inst)
                zr, zf = rear.value(inst), front.value(inst)
                if role == "stance":
                    base = zr[2]
                elif climb:
                    base = zr[2] + p.rise_in_double * progress_along(inst, r)[0] * (zf[2] - zr[2])
                else:
                    span = zf[0] - zr[0]
                    u = jnp.clip((c[0] - zr[0]) / jnp.where(jnp.abs(span) > 1e-3, span, 1e-3), 0.0, 1.0)
                    base = zr[2] + u * (zf[2] - zr[2])
                return jnp.atleast_1d(-(2 / tau) * v[2] - (c[2] - base - (h0 - p.height_drop)) / tau**2)

            def ramped(inst, data):
                # Climbing, single support: the rest of the step's rise is made on the
                # stance leg, the target moving from where the COM was at lift-off
                # (`offset` from the stance height) to the stance height by a smooth step
                # over `rise_time`, its velocity and acceleration fed forward.
                p = inst.params
                tau = -p.height_horizon / np.log(0.01)
                c, v = com.value(inst), com.rate(inst)
                T = jnp.maximum(p.rise_time, 1e-3)
                s = jnp.clip((inst.t - data["t0"][0]) / T, 0.0, 1.0)
                act = (s > 0.0) & (s < 1.0)
                g = 1 - s**3 * (10 - 15 * s + 6 * s**2)
                dg = -30 * s**2 * (1 - s) ** 2 / T
                ddg = -60 * s * (1 - s) * (1 - 2 * s) / T**2
                off = data["offset"][0]
                z_ref = rear.value(inst)[2] + h0 - p.height_drop + off * g
                dz, ddz = jnp.where(act, off * dg, 0.0), jnp.where(act, off * ddg, 0.0)
                return jnp.atleast_1d(ddz - (2 / tau) * (v[2] - dz) - (c[2] - z_ref) / tau**2)

            if climb and role == "stance":
                return loose(_RampedHeight(f"com-height-{role}", ((1.0, Components(com, (2,))),), ramped), 10.0)
            return loose(LinearEquation(f"com-height-{role}", ((1.0, Components(com, (2,))),), rhs), 10.0)
        return eq

    def shifted(r):  # the COM has arrived over the landed foot and nearly stopped
        def fn(c):
            d = com.value(c.inst)[:2] - support_point(c.inst, r.swing)
            return (jnp.linalg.norm(d) < c.params.shift_tol) & (jnp.linalg.norm(com.rate(c.inst)[:2]) < c.params.shift_speed)
        return fn

    ctl.equation(A.per_role("balance-single", single))
    ctl.equation(A.per_role("balance-double", double))
    ctl.equation(loose(orient_with_pd("torso-orientation", "torso"), 100.0))
    ctl.equation(A.per_role("com-height-stance", height("stance")))
    ctl.equation(A.per_role("com-height-swing", height("swing")))
    boxes = tuple(zip(np.asarray(model.terrain.box_center).tolist(), (2 * np.asarray(model.terrain.box_half)).tolist()))
    boxes = tuple((tuple(c), tuple(z)) for c, z in boxes)
    ctl.equation(A.per_role("swing-heel", lambda r: loose(move_to_target(
        "swing-heel", Point(f"{r.swing}_foot", heels[r.swing]), target_fn=placement(r), clear=boxes,
        margin=0.04, reach=foot_len, delayed=climb), 30.0)))
    ctl.equation(A.per_role("swing-foot", lambda r: loose(orient_with_pd("swing-foot", f"{r.swing}_foot"), 10.0)))
    ctl.equation(A.per_role("swing-toe", lambda r: loose(set_angle_with_pd("swing-toe", f"{r.swing}_toe"), 3.0)))
    ctl.equation(A.per_role("stance-toe", lambda r: loose(set_angle_with_pd("stance-toe", f"{r.stance}_toe"), 3.0)))
    ctl.equation(A.per_role("stance-knee", lambda r: loose(set_angle_with_pd("stance-knee", f"{r.stance}_knee"), 1.0)))
    # Feet kept flat and down where they should be on the ground (satisfied, at no cost,
    # while their contacts hold; they press a foot that an impact bounced back down).
    def heel_down(role):
        return lambda r: loose(PDEquation(f"{role}-heel-down", Components(Point(f"{getattr(r, role)}_foot",
                                                                             heels[getattr(r, role)]), (2,)),
                                          (0.0,), 0.1), 30.0)
    ctl.equation(A.per_role("stance-heel-down", heel_down("stance")))
    ctl.equation(A.per_role("swing-heel-down", heel_down("swing")))
    ctl.equation(A.per_role("stance-foot", lambda r: loose(orient_with_pd("stance-foot", f"{r.stance}_foot"), 30.0)))
    for j in model.joint_names:
        ctl.quadratic(f"torque:{j}", JointTorque(j))
    ctl.quadratic("contact-forces", ContactForces())
    # Figure 1's Q: small accelerations wherever nothing else decides them (a leg that
    # loses its footing is not swung as a reaction mass).
    ctl.quadratic("accelerations", BodyAccelerations())

    P = lambda f: (lambda c: f(c.params))  # noqa: E731  (data from the parameters)
    torso_eq = A.add_equation("torso-orientation", target=P(lambda p: _pitch_quat(p.torso_pitch)),
                              horizon=P(lambda p: p.torso_horizon), weight=P(lambda p: p.w_torso))
    height_eq = A.add_equation("com-height-stance", weight=P(lambda p: p.w_height))
    toes = [A.add_equation("stance-toe", target=jnp.zeros(1), horizon=P(lambda p: p.toe_horizon), weight=P(lambda p: p.w_toe))]
    knee = A.add_equation("stance-knee", target=P(lambda p: jnp.atleast_1d(p.stance_knee)), horizon=P(lambda p: p.knee_horizon),
                          weight=P(lambda p: p.w_knee))
    torques = [A.add_quadratic(f"torque:{j}", weight=P(lambda p: p.w_torque)) for j in model.joint_names]
    torques.append(A.add_quadratic("contact-forces", weight=P(lambda p: p.w_force)))
    torques.append(A.add_quadratic("accelerations", weight=P(lambda p: p.w_accel)))
    if climb:  # the height ramps from where the COM is at lift-off
        def lift_offset(c):
            sole = Point(f"{c.roles.stance}_foot", heels[c.roles.stance]).value(c.inst)[2]
            return jnp.atleast_1d(com.value(c.inst)[2] - sole - (h0 - c.params.height_drop))
        rise_eq = A.add_equation("com-height-stance", weight=P(lambda p: p.w_height),
                                 t0=lambda c: jnp.atleast_1d(c.inst.t), offset=lift_offset)
    else:
        rise_eq = height_eq
    swing_start = [
        A.hold_contacts("{stance}_foot", "{stance}_toe"),
        A.lift_contacts("{swing}_foot", "{swing}_toe"),
        A.add_equation("swing-heel", duration=P(lambda p: p.time_in_air), lift=P(lambda p: p.swing_height),
                       target_vel=P(lambda p: jnp.array([0.0, 0.0, -p.strike_speed])),
                       tracking=P(lambda p: p.heel_tracking), weight=P(lambda p: p.w_heel),
                       **({"delay": P(lambda p: p.lift_first)} if climb else {})),
        A.add_equation("swing-foot", target=P(lambda p: _pitch_quat(-p.strike_pitch)), horizon=P(lambda p: p.foot_horizon),
                       weight=P(lambda p: p.w_foot)),
        A.add_equation("swing-toe", target=jnp.zeros(1), horizon=P(lambda p: p.toe_horizon), weight=P(lambda p: p.w_toe)),
        A.remove_equation("balance-double", "swing-heel-down", "com-height-swing"),
        rise_eq,
        A.add_equation("balance-single", weight=P(lambda p: p.w_balance)),
        A.add_equation("stance-foot", target=jnp.array([1.0, 0.0, 0.0, 0.0]), horizon=P(lambda p: p.foot_horizon),
                       weight=P(lambda p: p.w_foot)),
        *toes,
        A.add_equation("stance-heel-down", target=lambda c: Point(f"{c.roles.stance}_foot", heels[c.roles.stance]).value(c.inst)[2:],
                       horizon=P(lambda p: p.foot_horizon), weight=P(lambda p: p.w_down)),
        knee,
    ]
    def torso_low(c):  # the torso COM below fall_height above the terrain under it
        x = c.inst.kin.pos[torso]
        return x[2] - ground.height(x[0], x[1]) < c.params.fall_height
    fallen = A.Predicate(torso_low, "torso-below-fall-height")
    # A strike counts once the foot has been on its way a while (a foot lifting off can
    # touch again in its first instants).
    strike = (A.hits_ground("{swing}_foot") | A.hits_ground("{swing}_toe")) & A.after(lambda c: 0.3 * c.params.time_in_air)

    double_start = [
        A.remove_equation("swing-heel", "swing-toe", "balance-single", "stance-knee"),
        A.set_data("swing-foot", target=jnp.array([1.0, 0.0, 0.0, 0.0])),
        A.add_equation("balance-double", weight=P(lambda p: p.w_balance)),
        A.remove_equation("com-height-stance"),
        A.add_equation("com-height-swing", weight=P(lambda p: p.w_height)),
        # pressed down to where it struck (the tread's height on stairs)
        A.add_equation("swing-heel-down", target=lambda c: Point(f"{c.roles.swing}_foot", heels[c.roles.swing]).value(c.inst)[2:],
                       horizon=P(lambda p: p.foot_horizon), weight=P(lambda p: p.w_land)),
    ]
    walk = ctl.machine("walk", "START")
    walk.transition("START", "LAUNCH", A.TRUE, [
        A.hold_contacts("left_foot", "left_toe", "right_foot", "right_toe"),
        torso_eq, height_eq, *toes, *torques,
        A.add_equation("balance-single", weight=P(lambda p: p.w_balance)),
    ])
    walk.transition("LAUNCH", "SWING", A.after(lambda c: c.params.launch_time), swing_start)
    walk.transition("SWING", "DOUBLE-SUPPORT", strike, [
        A.hold_contacts("left_foot", "left_toe", "right_foot", "right_toe"),
        A.lift_contacts(),
        *double_start])
    # The next swing starts once the landed foot is flat and the weight is over it (a
    # predicate on the world state), or at the latest after max_double.
    flat = A.on_ground("{swing}_toe") & A.on_ground("{swing}_foot")
    ready = A.after(lambda c: c.params.double_support) & flat & A.per_binding(shifted)
    if until is not None:
        def end(r):
            def fn(c):
                _, up, moved = _next_step(model, c.inst, r, c.params)
                if until == "stairs":  # the ground a step ahead is not where the front foot stands
                    return moved | jnp.any(jnp.abs(up) > 0.02)
                rear = Point(f"{r.stance}_foot", heels[r.stance]).value(c.inst)
                front = Point(f"{r.swing}_foot", heels[r.swing]).value(c.inst)
                return (jnp.abs(front[2] - rear[2]) < 0.02) & ~moved & jnp.all(jnp.abs(up) < 0.02)
            return fn
        done = ready & A.per_binding(end, f"until-{until}")
        for s in ("DOUBLE-SUPPORT", "TOE-OFF"):  # before the next swing, so it wins when both hold
            walk.transition(s, "DONE", done)
    walk.transition("DOUBLE-SUPPORT", "SWING", ready | A.after(lambda c: c.params.max_double),
                    [A.swap_roles(), *swing_start])
    # TOE-OFF (stairs): once the COM is toe_off_at of the way to the front foot, the rear
    # heel may rise, the rear foot pivoting on its toe with the toe joint free, so the
    # rear leg still reaches while the COM goes on over the higher foot.
    def progress(r):
        def fn(c):
            rear, front = ankle_xy(c.inst, r.stance)[0], ankle_xy(c.inst, r.swing)[0]
            u = (com.value(c.inst)[0] - rear) / jnp.maximum(front - rear, 1e-3)
            return (c.params.heel_off > 0.5) & (u > c.params.toe_off_at)
        return fn
    walk.transition("DOUBLE-SUPPORT", "TOE-OFF", A.per_binding(progress, "toe-off"), [
        A.hold_contacts("{swing}_foot", "{swing}_toe", "{stance}_toe"),
        A.lift_contacts("{stance}_foot"),
        A.remove_equation("stance-toe", "stance-foot"),
    ])
    walk.transition("TOE-OFF", "SWING", ready | A.after(lambda c: c.params.max_double),
                    [A.swap_roles(), *swing_start])
    for s in ("LAUNCH", "SWING", "DOUBLE-SUPPORT", "TOE-OFF") + (("DONE",) if until else ()):
        walk.transition(s, "FALLEN", fallen, [A.remove_equation(
            "torso-orientation", "com-height-stance", "com-height-swing", "balance-single", "balance-double", "swing-heel", "swing-foot",
            "swing-toe", "stance-toe", "stance-knee", "stance-foot", "stance-heel-down", "swing-heel-down"),
            A.remove_quadratic("accelerations"), A.call(_limp)])
    return ctl


def _next_step(model: Model, inst, r, p):
    """Where the next swing (of the rear foot `r.stance`, from the front one `r.swing`) would
    land, from where the front foot stands: the foothold's x, how much higher the ground is
    than the front heel under the landed foot's heel, middle and toe (3,), and whether a
    step's edge moved the foothold. (A toe over the end of a landing, with the heel on it,
    leaves the foot unable to settle flat: the whole foot is checked, not its middle.)"""
    ground, foot_len = _Ground(model), _foot_length(model)
    front = Point(f"{r.swing}_foot", _heel(model, r.swing)).value(inst)
    want = front[0] + p.step_length
    x = ground.foothold(want, front[1], foot_len, p.edge_margin)
    up = jnp.stack([ground.height(x + k * foot_len, front[1]) for k in (0.0, 0.5, 1.0)]) - front[2]
    return x, up, x != want


class _RampedHeight(LinearEquation):
    """A `LinearEquation` whose `rhs(inst, data)` also reads its slot data: the time it
    was switched on (`t0`) and an `offset` (both set by the transition)."""

    def init_data(self, model, layout):
        return {"value": jnp.zeros(self.n_rows(model, layout)), "t0": jnp.zeros(1), "offset": jnp.zeros(1)}

    def build(self, inst, data):
        J, b = self.terms[0][1].accel(inst)
        return J, jnp.broadcast_to(jnp.asarray(self.rhs(inst, data), float), b.shape) - b


class _Ground:
    """The terrain's height and footholds, from the model's planes and boxes (static)."""

    def __init__(self, model: Model):
        t = model.terrain
        n, off = np.asarray(t.plane_normal), np.asarray(t.plane_offset)
        self.planes = [float(o / nz[2]) for nz, o in zip(n, off) if abs(nz[2]) > 0.99]  # level planes
        self.c, self.h = np.asarray(t.box_center), np.asarray(t.box_half)

    def height(self, x, y):
        z = jnp.asarray(max(self.planes) if self.planes else 0.0)
        for c, h in zip(self.c, self.h):
            inside = (jnp.abs(x - c[0]) <= h[0]) & (jnp.abs(y - c[1]) <= h[1])
            z = jnp.where(inside, jnp.maximum(z, c[2] + h[2]), z)
        return z

    def foothold(self, x, y, foot_len, margin):
        """Heel x for a wanted heel x: moved past the first edge (a box's near side) that the
        foot would straddle."""
        out = x
        for c, h in sorted(zip(self.c.tolist(), self.h.tolist()), key=lambda b: -(b[0][0] - b[1][0])):
            e = c[0] - h[0]
            hit = (e > x - 0.5 * margin) & (e < x + foot_len + margin) & (jnp.abs(y - c[1]) <= h[1])
            out = jnp.where(hit, e + margin, out)
        return out


def _foot_length(model: Model) -> float:
    """Heel to toe tip along x (standing pose), from the contact points."""
    body = np.asarray(model.contact_body)
    local = np.asarray(model.contact_local)
    pos = np.asarray(model.init_pos)
    x = [pos[b, 0] + local[k, 0] for k, b in enumerate(body) if model.body_names[b].startswith("left")]
    return float(max(x) - min(x))


# The walk's defaults before they were the tuned gait's (every figure measured before
# 2026-12-20's switch used them).
HAND_SET = dict(time_in_air=0.5, launch_time=1.2, step_length=0.25)


def hand_set_params(**overrides) -> "WalkParams":
    """`WalkParams` with the hand-set `time_in_air` 0.5 s, `launch_time` 1.2 s and
    `step_length` 0.25 m (the defaults until 2026-12-20), then `overrides`."""
    return WalkParams(**(HAND_SET | overrides))


def walking_program(model: Model):
    """`walking_controller(model).build()`."""
    return walking_controller(model).build()


class ClimbParams(WalkParams):
    """The climbing algorithm's numbers (run `climbing_program` with them): a step of one
    tread (the foothold snaps to the tread's start), a higher, slower swing whose heel
    rises before it moves forward and whose path clears the step edges, the torso loosely
    upright (it may sway), the COM carried along the line to the front support and up, part
    of the rise in double support and the rest on the front leg."""

    time_in_air: float = 0.9
    launch_time: float = 1.2
    step_length: float = 0.3
    swing_height: float = 0.06
    edge_margin: float = 0.012
    w_torso: float = 30.0
    height_drop: float = 0.14
    support_x: float = -0.02
    balance_kp: float = 3.0
    balance_kv: float = 3.5
    height_horizon: float = 0.8
    max_double: float = 4.0
    lift_first: float = 0.3  # the swing heel rises this fraction of the swing before it moves forward
    rise_in_double: float = 0.3  # fraction of a step's rise made in double support (the rest on the front leg)
    rise_time: float = 0.8  # ... the rest over this time from lift-off (s)
    lateral_lead: float = 0.0  # in double support the sideways target leads the forward progress by this fraction


def climbing_program(model: Model):
    """The stair-climbing algorithm: the walking machines with the terrain-aware
    procedures (footholds on treads, swing paths clearing the edges, COM height over the
    support foot); run it with `ClimbParams`."""
    return walking_controller(model, climb=True).build()


def _route_walk():
    return hand_set_params(launch_time=2.0, torso_horizon=0.6)


def _route_climb():
    return ClimbParams(launch_time=0.5)


class RouteParams(eqx.Module):
    """The combined algorithm's numbers: the walking algorithm's (`walk`) and the climbing
    algorithm's (`climb`), each used while its algorithm runs. The climb starts with the
    weight already over the front foot, so its weight shift (`launch_time`) is short. The
    walk on the landing starts from the climber's crouch with the torso swaying (the
    climb holds it upright loosely): its weight shift is longer (2 s) and its torso
    correction slower (0.6 s), or the first steps on the landing throw it over."""

    walk: WalkParams = eqx.field(default_factory=_route_walk)
    climb: ClimbParams = eqx.field(default_factory=_route_climb)


def route_controller(model: Model) -> A.Controller:
    """Walk on the flat, climb a staircase, walk on along its landing, in one rollout.

    A higher-level machine `route` (WALK <-> CLIMB) hands control from one algorithm to the
    other by the world state: the walking algorithm (`walk/`, `until="stairs"`) ends in DONE
    when its next step would land higher or lower than the foot it stands on; before a step
    up the climbing algorithm (`climb/`, `until="level"`) runs from there and ends once both
    feet stand on one level with level ground a step ahead; then the walk starts again. At
    a drop (the landing's far end) the walk stays in DONE, standing. Each hand-over swaps the
    roles, so the foot the weight is on becomes the stance foot of the next algorithm's
    first swing. Run it with `RouteParams`."""
    ctl = A.Controller(model, roles={"swing": ("right", "left"), "stance": ("left", "right")})
    route = ctl.machine("route", "WALK")
    ctl.include(walking_controller(model, until="stairs"), "walk/", within=("route", "WALK"), params=lambda p: p.walk)
    ctl.include(walking_controller(model, climb=True, until="level"), "climb/", within=("route", "CLIMB"),
                params=lambda p: p.climb)
    def rising(r):  # the walk stopped before a step up (not at a drop, where it stays standing)
        return lambda c: jnp.any(_next_step(model, c.inst, r, c.params.walk)[1] > 0.02)
    route.transition("WALK", "CLIMB", A.in_state("walk/walk", "DONE") & A.per_binding(rising, "step-up-ahead"),
                     [A.swap_roles()])
    route.transition("CLIMB", "WALK", A.in_state("climb/walk", "DONE"), [A.swap_roles()])
    return ctl


def route_program(model: Model):
    """`route_controller(model).build()`: run it with `RouteParams`."""
    return route_controller(model).build()


__all__ = ["ClimbParams", "RouteParams", "WalkParams", "climbing_program", "hand_set_params", "route_controller",
           "route_program", "walking_controller", "walking_program"]
