"""Control algorithms (issue 4): the low-level controllers against exact solutions, the
examples (Figure 1, the planar arm), compile-once, jit/vmap/grad through the parameter
pytree, composition, and build-time errors.

Compiled programs are built once per module (fixtures) and reused; rollouts are short.
"""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from bank import box_inertia
from scipy.spatial.transform import Rotation

import controllers as C
import controllers.examples as ex
import newtonjax as nj
from newtonjax import COM, BodySpec, JointAngle, JointSpec, ModelSpec, Point
from newtonjax._assembly import make_instant
from newtonjax._equations import FIGURE3_FACTOR, TRUE_ONE_PERCENT_FACTOR

ARM = nj.load_model("planar_arm")


def critically_damped(t, x0, xd, tau, v0=0.0):
    """Solution of x'' + (2/tau) x' + (x - xd)/tau^2 = 0 from x0, x0' = v0: from rest it is
    xd + (x0 - xd)(1 + t/tau) e^(-t/tau)."""
    e0 = x0 - xd
    return xd + (e0 + (v0 + e0 / tau) * t) * np.exp(-t / tau)


def tip_path(traj):
    """The arm's end point (`ex.TIP`) along a recorded trajectory, (T, 3)."""
    lower = ARM.body_index("lower")
    q = np.asarray(traj.quat)[:, lower]
    R = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    return np.asarray(traj.pos)[:, lower] + R @ np.array(ex.TIP.local)


# --- a free body: six actuated degrees of freedom, no gravity ------------------------------


def free_body_spec():
    """A 2 kg body with three principal moments, on a gantry: three light carriages on
    actuated prismatic joints (x, y, z) and a ball joint at the body's COM, all at the
    origin, no gravity. Its position and orientation are its six free coordinates.

    (A body with no joints at all has nothing to push it: the only forces allowed on a
    figure are gravity, its joints' wrenches and contact, so a PD row on it has no
    solution. The gantry gives it the actuators of a free body without coupling.)"""
    ex_, ey, ez = np.eye(3)
    carriages = [BodySpec(n, 0.3, box_inertia(0.3, 0.1, 0.1, 0.1), np.zeros(3)) for n in ("cx", "cy", "cz")]
    puck = BodySpec("puck", 2.0, np.diag([0.02, 0.03, 0.045]), np.zeros(3))
    joints = (
        JointSpec("px", "prismatic", "world", "cx", np.zeros(3), (ex_,), actuated=True),
        JointSpec("py", "prismatic", "cx", "cy", np.zeros(3), (ey,), actuated=True),
        JointSpec("pz", "prismatic", "cy", "cz", np.zeros(3), (ez,), actuated=True),
        JointSpec("ball", "spherical", "cz", "puck", np.zeros(3), actuated=True),
    )
    return ModelSpec("free_body", tuple(carriages) + (puck,), joints, gravity=np.zeros(3))


@pytest.fixture(scope="module")
def free_body():
    model = nj.build_model(free_body_spec())
    ctl = C.Controller(model)
    ctl.equation(C.position_with_pd("pos", Point("puck")), active=True)
    ctl.equation(C.orient_with_pd("orient", "puck"), active=True)
    ctl.machine("idle", initial="IDLE")
    program = ctl.build()

    def run(target_pos, target_quat, delta_time, n_steps, dt, omega0=None):
        st = program.init_state()
        st = nj.set_data(st, program.equations, "pos", target=target_pos, horizon=delta_time)
        st = nj.set_data(st, program.equations, "orient", target=target_quat, horizon=delta_time)
        if omega0 is not None:
            st = eqx.tree_at(lambda s: s.bodies.omega, st, st.bodies.omega.at[model.body_index("puck")].set(omega0))
        # RK4 on the equations alone: the program's machine does nothing here.
        return nj.rollout(model, st, n_steps, dt, equations=program.equations, integrator="rk4")

    return model, run


# RK4's global error scales as (dt/tau)^4: with dt = 2 ms and tau = 0.109 s (delta_time
# 0.5 s) that is ~1e-7 of the initial error, times a constant of order one; we allow 1e-6.
FREE_DT, FREE_DELTA, FREE_STEPS = 2e-3, 0.5, 400


def test_position_and_orientation_pd_follow_closed_form_on_free_body(free_body):
    model, run = free_body
    puck = model.body_index("puck")
    x_d = np.array([0.3, -0.2, 0.1])
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    theta = 2.0  # a large turn: the log map, not a small-angle error
    q_d = np.concatenate([[np.cos(theta / 2)], np.sin(theta / 2) * axis])
    _, traj = run(x_d, q_d, FREE_DELTA, FREE_STEPS, FREE_DT)
    t = np.asarray(traj.t)[:, None]
    tau = FIGURE3_FACTOR * FREE_DELTA
    want = critically_damped(t, np.zeros(3), x_d, tau)
    np.testing.assert_allclose(np.asarray(traj.pos)[:, puck], want, rtol=0, atol=1e-6 * np.abs(x_d).max())
    # From rest about a fixed axis the error rotation vector log(q q_d^-1) obeys the same
    # scalar law, from -theta * axis to 0.
    q = np.asarray(traj.quat)[:, puck]
    err = (Rotation.from_quat(q[:, [1, 2, 3, 0]]) * Rotation.from_quat(q_d[[1, 2, 3, 0]]).inv()).as_rotvec()
    np.testing.assert_allclose(err, critically_damped(t, -theta * axis, 0.0, tau), rtol=0, atol=1e-6 * theta)
    # Figure 3's horizon: the envelope is 1% at delta_time, the error from rest 5.6%.
    k = round(FREE_DELTA / FREE_DT)
    assert abs(np.linalg.norm(err[k]) / theta - (1 - np.log(0.01)) * 0.01) < 1e-6


def test_orient_with_pd_double_cover(free_body):
    """q and -q are one rotation: the same motion (to rounding), also far from rest."""
    model, run = free_body
    puck = model.body_index("puck")
    q_d = Rotation.from_rotvec([0.4, -2.2, 1.1]).as_quat()[[3, 0, 1, 2]]
    omega0 = jnp.array([1.5, -0.7, 2.0])
    _, a = run(np.zeros(3), q_d, 0.3, FREE_STEPS, FREE_DT, omega0)  # same shapes: no recompile
    _, b = run(np.zeros(3), -q_d, 0.3, FREE_STEPS, FREE_DT, omega0)
    np.testing.assert_allclose(np.asarray(a.quat), np.asarray(b.quat), rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.asarray(a.omega), np.asarray(b.omega), rtol=0, atol=1e-12)
    # ...and it really settles on the target (the short way round).
    q_end = np.asarray(a.quat)[-1, puck]
    assert abs(abs(q_end @ q_d) - 1.0) < 1e-6
    # (Spinning at 2.6 rad/s the error's rate is not quite omega, so this is not the linear
    # law; it still settles.)
    assert np.linalg.norm(np.asarray(a.omega)[-1, puck]) < 1e-2


# --- a joint of a chain: the planar arm's elbow --------------------------------------------


ELBOW_DELTA, ELBOW_TARGET = 0.25, 0.7


@pytest.fixture(scope="module")
def elbow_rk4():
    """set_angle_with_pd on the elbow (both horizons), the shoulder held at 0 against
    gravity, RK4 on the equations."""
    ctl = C.Controller(ARM)
    ctl.equation(C.set_angle_with_pd("shoulder-hold", "shoulder", [0.0], 0.2), active=True)
    ctl.equation(C.set_angle_with_pd("elbow-fig3", "elbow", [ELBOW_TARGET], ELBOW_DELTA))
    ctl.equation(C.set_angle_with_pd("elbow-1pct", "elbow", [ELBOW_TARGET], ELBOW_DELTA, settle="one_percent"))
    ctl.machine("idle", initial="IDLE")
    program = ctl.build()

    def run(name, dt=1e-3, n_steps=300):
        st = nj.set_active(program.init_state(), program.equations, name)
        return nj.rollout(ARM, st, n_steps, dt, equations=program.equations, integrator="rk4")[1]

    return run


@pytest.mark.parametrize("name, factor, at_delta", [("elbow-fig3", FIGURE3_FACTOR, (1 - np.log(0.01)) * 0.01),
                                                     ("elbow-1pct", TRUE_ONE_PERCENT_FACTOR, 0.01)])
def test_set_angle_with_pd_follows_closed_form_on_chain(elbow_rk4, name, factor, at_delta):
    traj = elbow_rk4(name)
    t = np.asarray(traj.t)
    q = np.asarray(traj.joint_q)[:, ARM.joint_index("elbow"), 0]
    want = critically_damped(t, 0.0, ELBOW_TARGET, factor * ELBOW_DELTA)
    # RK4 at dt = 1 ms against tau = 54 ms (figure3) or 38 ms (one_percent): (dt/tau)^4
    # ~ 1e-7..5e-7 of the 0.7 rad swing; the joint's Baumgarte drift correction adds
    # less. 1e-6 rad leaves a margin of a few.
    np.testing.assert_allclose(q, want, rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(traj.joint_q)[:, ARM.joint_index("shoulder"), 0], 0.0, atol=1e-7)
    k = round(ELBOW_DELTA / 1e-3)
    assert abs((ELBOW_TARGET - q[k]) / ELBOW_TARGET - at_delta) < 1e-5


# --- the quintic -----------------------------------------------------------------------------


def test_quintic_boundary_conditions():
    rng = np.random.default_rng(0)
    p0, v0, a0, p1, v1, a1 = (jnp.asarray(rng.normal(size=3)) for _ in range(6))
    T = 0.7
    c = C.quintic_coefficients(p0, v0, a0, p1, v1, a1, T)
    for s, (p, v, a) in ((0.0, (p0, v0, a0)), (1.0, (p1, v1, a1))):
        pos, vel, acc = C.quintic_eval(c, jnp.asarray(s), T)
        np.testing.assert_allclose(pos, p, atol=1e-12)
        np.testing.assert_allclose(vel, v, atol=1e-12)
        np.testing.assert_allclose(acc, a, atol=1e-12)
    # Velocity and acceleration are the time derivatives of the position.
    s = jnp.asarray(0.37)
    dpos = jax.jacfwd(lambda s: C.quintic_eval(c, s, T)[0])(s) / T
    dvel = jax.jacfwd(lambda s: C.quintic_eval(c, s, T)[1])(s) / T
    np.testing.assert_allclose(dpos, C.quintic_eval(c, s, T)[1], atol=1e-12)
    np.testing.assert_allclose(dvel, C.quintic_eval(c, s, T)[2], atol=1e-12)


BOX = ((0.75, 0.0, -0.3), (0.1, 0.3, 0.2))  # centre, size: top at z = -0.2
BOX_TOP = BOX[0][2] + BOX[1][2] / 2


def _path_data(eq, duration=1.0):
    """The data `eq.start` sets when switched on at the arm's t = 0 pose (jitted: eager
    dispatch of the 49-sample lift search is slow)."""
    @jax.jit
    def start(st):
        inst = make_instant(ARM, nj.empty_equations(ARM), st)
        data = {**eq.init_data(ARM, None), "target": jnp.array([0.5, 0.0, -0.5]), "duration": jnp.asarray(duration)}
        return eq.start(inst, data)
    return start(nj.init_state(ARM))


def test_quintic_path_with_lift_keeps_boundary_conditions_and_clears_box():
    eq = C.move_to_target("m", ex.TIP, clear=[BOX])
    plain = C.move_to_target("m", ex.TIP)
    data, data0 = _path_data(eq), _path_data(plain)
    assert float(data["lift"]) > 0 and float(data0["lift"]) == 0
    ts = jnp.linspace(0.0, 1.0, 401)
    lifted = np.asarray(jax.vmap(lambda t: eq.reference(data, t)[0])(ts))
    base = np.asarray(jax.vmap(lambda t: plain.reference(data0, t)[0])(ts))
    over = np.abs(base[:, 0] - BOX[0][0]) <= BOX[1][0] / 2
    assert over.any() and base[over, 2].min() < BOX_TOP  # without the lift the path goes through the box
    over_l = np.abs(lifted[:, 0] - BOX[0][0]) <= BOX[1][0] / 2
    # The lift is chosen on 49 samples; between them the path may dip a little below the margin.
    assert lifted[over_l, 2].min() > BOX_TOP + 0.5 * eq.margin
    # The lift (64 s^3 (1-s)^3 on z) leaves position, velocity, acceleration at both ends.
    for t, p in ((0.0, np.array([1.0, 0.0, 0.0])), (1.0, np.array([0.5, 0.0, -0.5]))):
        pos, vel, acc = eq.reference(data, jnp.asarray(t - 1e-15 if t else 0.0))
        np.testing.assert_allclose(pos, p, atol=1e-9)
        np.testing.assert_allclose(vel, 0.0, atol=1e-9)
        np.testing.assert_allclose(acc, 0.0, atol=1e-6)


def test_quintic_delay_holds_the_horizontal_start_then_reaches_the_target():
    # `delay` d: the vertical follows the plain quintic over the whole duration; the
    # horizontal stays at the start for the first d of it, then follows the quintic over
    # the rest; both ends keep their boundary conditions.
    eq = C.move_to_target("m", ex.TIP, delayed=True)
    d0 = _path_data(eq)
    d3 = {**d0, "delay": jnp.asarray(0.3)}
    ts = jnp.linspace(0.0, 1.0, 201)
    plain = np.asarray(jax.vmap(lambda t: eq.reference(d0, t)[0])(ts))
    late = np.asarray(jax.vmap(lambda t: eq.reference(d3, t)[0])(ts))
    np.testing.assert_allclose(late[:, 2], plain[:, 2], atol=1e-12)
    early = np.asarray(ts) <= 0.3
    np.testing.assert_allclose(late[early, 0], 1.0, atol=1e-12)
    assert late[~early, 0].min() < 0.99  # it does move, later
    # The delayed horizontal at time d + u (1 - d) is the plain one at u.
    u = np.asarray(ts)[::4]
    shifted = np.asarray(jax.vmap(lambda t: eq.reference(d3, 0.3 + 0.7 * t)[0])(jnp.asarray(u)))
    base = np.asarray(jax.vmap(lambda t: eq.reference(d0, t)[0])(jnp.asarray(u)))
    np.testing.assert_allclose(shifted[:, 0], base[:, 0], atol=1e-12)
    pos, vel, acc = eq.reference(d3, jnp.asarray(1.0 - 1e-15))
    np.testing.assert_allclose(pos, [0.5, 0.0, -0.5], atol=1e-9)
    np.testing.assert_allclose(vel, 0.0, atol=1e-9)


def test_move_to_target_clears_box_in_simulation():
    """The arm's end point follows the lifted quintic over the box to target A."""
    ctl = C.Controller(ARM)
    arm = ctl.machine("arm", initial="START")
    arm.transition("START", "REACH", C.TRUE, [
        C.add_equation(C.move_to_target("reach", ex.TIP, clear=[BOX]), target=(0.5, 0.0, -0.5), duration=1.0)])
    program = ctl.build()
    _, traj, _ = program.rollout(program.init_state(), 300, 4e-3)
    tip = tip_path(traj)
    over = np.abs(tip[:, 0] - BOX[0][0]) <= BOX[1][0] / 2
    assert over.sum() > 5 and tip[over, 2].min() > BOX_TOP
    np.testing.assert_allclose(tip[-1], [0.5, 0.0, -0.5], atol=2e-3)


# --- Figure 1 ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def figure1():
    return ex.figure1()


@pytest.mark.parametrize("amplitude", [0.5, 0.25])
def test_figure1_com_acceleration_is_f_of_time(figure1, amplitude):
    program = figure1
    params = ex.Figure1Params(amplitude=amplitude, frequency=1.5)
    dt, n = 1e-3, 400
    _final, traj, machine = program.rollout(program.init_state(), n, dt, params)
    assert program.state_names("figure1")[int(machine[-1, 0])] == "CM-ACCEL"
    m = np.asarray(program.model.mass)
    com = np.einsum("b,tbi->ti", m / m.sum(), np.asarray(traj.pos))
    # Semi-implicit Euler: the second difference of the COM positions is exactly each
    # step's solved COM acceleration, so it equals f(t) to solver precision.
    acc = (com[2:] - 2 * com[1:-1] + com[:-2]) / dt**2
    t = np.asarray(traj.t[1:-1])
    w = 2 * np.pi * 1.5
    want = amplitude * np.stack([0 * t, np.cos(w * t), np.sin(w * t)], -1)
    assert np.max(np.abs(acc - want)) < 1e-6
    assert np.max(np.asarray(traj.residual)) < 1e-8
    assert np.max(np.asarray(traj.constraint_error)) < 1e-6
    assert np.linalg.norm(com[-1] - com[0]) > 0.01


# --- the planar arm: the two-state example, vmap, no retrace -------------------------------


@eqx.filter_jit
def _batched_rollout(program, state, params, n_steps, dt):
    return jax.vmap(lambda p: program.rollout(state, n_steps, dt, p))(params)


def _stack(*trees):
    return jax.tree.map(lambda *x: jnp.stack(x), *trees)


ARM_BATCH = (ex.ArmParams(), ex.ArmParams(target_a=(0.35, 0.0, -0.65), reach_duration=0.8,
                                          hold_angle=-0.4, hold_horizon=0.3))
ARM_DT, ARM_STEPS = 2e-3, 1300


@pytest.fixture(scope="module")
def arm_runs():
    """The example program, with a trace counter in its `arrived` predicate, rolled out
    (vmapped over two parameter sets) twice with different values."""
    traces = {"n": 0}
    orig = ex.arrived

    def counting(c):
        traces["n"] += 1
        return orig(c)

    ex.arrived = counting
    try:
        program = ex.planar_arm_program()
    finally:
        ex.arrived = orig
    st = program.init_state()
    first = _batched_rollout(program, st, _stack(*ARM_BATCH), ARM_STEPS, ARM_DT)
    n_first = traces["n"]
    other = tuple(dataclasses.replace(p, hold_angle=p.hold_angle - 0.1, arrive_tol=p.arrive_tol * 1.5) for p in ARM_BATCH)
    second = _batched_rollout(program, st, _stack(*other), ARM_STEPS, ARM_DT)
    return program, first, second, n_first, traces["n"]


def test_arm_rollout_with_new_params_does_not_retrace(arm_runs):
    _, first, second, n_first, n_after = arm_runs
    assert n_first > 0
    assert n_after == n_first
    # ...and the new values took effect.
    assert not np.allclose(np.asarray(first[1].joint_q), np.asarray(second[1].joint_q))


@pytest.mark.parametrize("b", [0, 1])
def test_arm_reaches_target_then_holds_elbow_and_counts(arm_runs, b):
    program, (final, traj, machine), _, _, _ = arm_runs
    p = ARM_BATCH[b]
    traj = jax.tree.map(lambda x: np.asarray(x[b]), traj)
    arm_state = np.asarray(machine[b, :, 0])
    names = program.state_names("arm")
    t = traj.t
    # START -> REACH at once, REACH -> HOLD when the end point has arrived.
    assert names[arm_state[1]] == "REACH"
    hold = np.nonzero(arm_state == names.index("HOLD"))[0]
    assert hold.size > 0 and np.all(np.diff(hold) == 1) and hold[-1] == len(t) - 1
    k = hold[0] - 1  # the state the HOLD transition fired on
    tip = tip_path(traj)
    target = np.asarray(p.target_a)
    assert np.linalg.norm(tip[k] - target) < float(p.arrive_tol)
    assert 0.9 * float(p.reach_duration) < t[k] < 1.2 * float(p.reach_duration)
    # ...and not before: `arrived` (near and slow) first holds on that record.
    lower = ARM.body_index("lower")
    arm_vec = tip - traj.pos[:, lower]
    tip_vel = traj.vel[:, lower] + np.cross(traj.omega[:, lower], arm_vec)
    ok = (np.linalg.norm(tip - target, axis=1) < float(p.arrive_tol)) & \
        (np.linalg.norm(tip_vel, axis=1) < float(p.arrive_speed))
    assert np.argmax(ok) == k
    # HOLD: the elbow follows the critically damped law from where it was. Semi-implicit
    # Euler is first order: each step runs ahead by about a dt^2 / 2, and the gap peaks
    # near (dt / tau) |e0| / e, 0.012 rad for set 1 (dt / tau = 0.031, |e0| = 1.1 rad,
    # 0.0104 observed); 2e-2 rad bounds both sets.
    j = ARM.joint_index("elbow")
    q = traj.joint_q[:, j, 0]
    tau = FIGURE3_FACTOR * float(p.hold_horizon)
    v0 = (q[k] - q[k - 1]) / ARM_DT  # semi-implicit Euler: the velocity at record k
    want = critically_damped(t[k:] - t[k], q[k], float(p.hold_angle), tau, v0)
    assert np.max(np.abs(q[k:] - want)) < 2e-2
    assert abs(q[-1] - float(p.hold_angle)) < 1e-4
    # ...while the limp shoulder swings: the counter counts the end point's crossings of
    # the vertical line (events isolated inside the steps).
    g = tip[:, 0] - float(p.swing_line_x)
    crossings = int(np.sum(np.sign(g[1:]) != np.sign(g[:-1])))
    fired = int(traj.event_fired[:-1, 0].sum())  # an event in the last step is counted in the next
    swings = float(final.control.vars[b, program.var_names.index("swings")])
    assert crossings >= 1
    assert swings == fired == crossings - int(traj.event_fired[-1, 0])
    assert np.max(traj.constraint_error) < 1e-4


# --- compile once: many transitions, one trace ----------------------------------------------


class SwapParams(eqx.Module):
    up: jax.Array
    down: jax.Array
    margin: jax.Array
    horizon: jax.Array
    delay: jax.Array


SWAP = SwapParams(*(jnp.asarray(v, float) for v in (0.6, -0.6, 0.1, 0.15, 0.05)))


@pytest.fixture(scope="module")
def composition():
    """A supervisor hands the elbow from one sub-algorithm (flex, active in FLEX) to another
    (extend, active in EXTEND) on a predicate of the world state, back and forth. Each
    sub-algorithm waits `delay` in its own state before switching its PD on. The
    supervisor's predicates count their traces."""
    traces = {"n": 0}

    def elbow(c):
        traces["n"] += 1
        return JointAngle("elbow").value(c.inst)[0]

    ctl = C.Controller(ARM)
    ctl.equation(C.set_angle_with_pd("shoulder-hold", "shoulder", [0.0], 0.2), active=True)
    sup = ctl.machine("sup", initial="FLEX")
    sup.transition("FLEX", "EXTEND", lambda c: elbow(c) > c.params.up - c.params.margin)
    sup.transition("EXTEND", "FLEX", lambda c: elbow(c) < c.params.down + c.params.margin)
    for name, state, key in (("flex", "FLEX", "up"), ("extend", "EXTEND", "down")):
        sub = ctl.machine(name, initial="WAIT", active_in=("sup", state))
        sub.transition("WAIT", "ON", C.after(lambda c: c.params.delay), [
            C.add_equation(C.set_angle_with_pd(f"elbow-{key}", "elbow"),
                           target=lambda c, key=key: getattr(c.params, key),
                           horizon=lambda c: c.params.horizon)])
    program = ctl.build()
    step = eqx.filter_jit(program.step)
    elbow_angle = jax.jit(lambda s: JointAngle("elbow").value(make_instant(ARM, program.equations, s))[0])
    st = program.init_state()
    rec = []
    n_first = None
    for _ in range(300):
        st, _ = step(st, 5e-3, SWAP)
        if n_first is None:
            n_first = traces["n"]
        rec.append((float(st.t), np.asarray(st.control.machine), np.asarray(st.slot_active),
                    float(elbow_angle(st))))
    # Different parameter values: the same compiled step.
    st, _ = step(st, 5e-3, SwapParams(*(v * 1.1 for v in jax.tree.leaves(SWAP))))
    return program, rec, n_first, traces["n"], int(st.control.transitions)


def test_step_traces_once_across_many_transitions(composition):
    _program, _rec, n_first, n_end, transitions = composition
    assert n_first > 0
    assert n_end == n_first
    assert transitions >= 15  # supervisor hand-overs and the sub-machines' switches


def test_supervisor_hands_control_between_sub_algorithms(composition):
    program, rec, *_ = composition
    sup = program.state_names("sup")
    up, down = program.equations.slot_index("elbow-up"), program.equations.slot_index("elbow-down")
    ts = np.array([r[0] for r in rec])
    state = np.array([r[1][0] for r in rec])
    active = np.array([r[2] for r in rec])
    q = np.array([r[3] for r in rec])
    flex = state == sup.index("FLEX")
    # The first algorithm's equation is off whenever the other one has control, and back.
    assert not np.any(active[~flex, up]) and not np.any(active[flex, down])
    assert np.sum(np.diff(state) != 0) >= 6
    # Each time a sub-algorithm is entered it starts afresh: it waits `delay` in WAIT
    # before its equation goes on (record i holds what the evaluation at i * dt decided).
    n_wait = round(float(SWAP.delay) / 5e-3)
    entries = np.nonzero(np.diff(state) != 0)[0] + 1
    for e in entries[entries + n_wait + 2 < len(state)]:
        slot = up if flex[e] else down
        assert np.all(state[e: e + n_wait + 2] == state[e])  # control stays long enough to see it
        assert not np.any(active[e: e + n_wait - 1, slot]), f"entry at t = {ts[e]}: on before its wait"
        assert active[e + n_wait + 1, slot], f"entry at t = {ts[e]}: not on after its wait"
    # And the elbow really swings between the two targets.
    assert q.max() > float(SWAP.up - SWAP.margin) and q.min() < float(SWAP.down + SWAP.margin)


# --- one algorithm included twice, each copy with its own parameters ---------------------------


class ReachParams(eqx.Module):
    target: jax.Array
    horizon: jax.Array
    delay: jax.Array


class TwoReaches(eqx.Module):
    flex: ReachParams
    extend: ReachParams
    margin: jax.Array


def reach_algorithm():
    """One algorithm: wait `delay`, then drive the elbow to `target` by PD; its own event
    (the elbow past the middle of its way) counted in a variable."""
    ctl = C.Controller(ARM, variables={"passed": 0.0})
    ctl.add_event("half-way", lambda inst: JointAngle("elbow").value(inst)[0] - 0.5 * inst.params.target)
    m = ctl.machine("reach", initial="WAIT")
    m.transition("WAIT", "ON", C.after(lambda c: c.params.delay), [
        C.add_equation(C.set_angle_with_pd("elbow", "elbow"), target=lambda c: c.params.target,
                       horizon=lambda c: c.params.horizon)])
    m.transition("ON", "ON", C.event("half-way"), [C.set_var("passed", lambda c: c.var("passed") + 1.0)])
    return ctl


@pytest.fixture(scope="module")
def included():
    """The same algorithm included twice under a supervisor that hands the elbow from one
    copy to the other by its angle; the copies read different parts of the parameters."""
    ctl = C.Controller(ARM)
    ctl.equation(C.set_angle_with_pd("shoulder-hold", "shoulder", [0.0], 0.2), active=True)
    sup = ctl.machine("sup", initial="FLEX")
    ctl.include(reach_algorithm(), "flex/", within=("sup", "FLEX"), params=lambda p: p.flex)
    ctl.include(reach_algorithm(), "extend/", within=("sup", "EXTEND"), params=lambda p: p.extend)
    elbow = lambda c: JointAngle("elbow").value(c.inst)[0]  # noqa: E731
    sup.transition("FLEX", "EXTEND", lambda c: elbow(c) > c.params.flex.target - c.params.margin)
    sup.transition("EXTEND", "FLEX", lambda c: elbow(c) < c.params.extend.target + c.params.margin)
    program = ctl.build()
    f = lambda *v: jnp.asarray(v, float)  # noqa: E731
    params = TwoReaches(ReachParams(*f(0.7, 0.15, 0.05)), ReachParams(*f(-0.4, 0.25, 0.1)), jnp.asarray(0.1))
    final, traj, machine = program.rollout(program.init_state(), 600, 5e-3, params)
    return program, params, final, traj, np.asarray(machine)


def test_include_prefixes_every_name(included):
    program, *_ = included
    names = [m.name for m in program.machines]
    assert names == ["sup", "flex/reach", "extend/reach"]
    assert [m.active_in for m in program.machines[1:]] == [("sup", "FLEX"), ("sup", "EXTEND")]
    assert {"flex/elbow", "extend/elbow"} <= set(program.equations.slot_names)
    assert set(program.var_names) == {"flex/passed", "extend/passed"}
    assert [e.name for e in program.equations.events] == ["flex/half-way", "extend/half-way"]


def test_included_copies_read_their_own_parameters(included):
    program, params, final, traj, machine = included
    sup = program.state_names("sup")
    q = np.asarray(traj.joint_q)[:, ARM.joint_index("elbow"), 0]
    flex = machine[:, 0] == sup.index("FLEX")
    hand_overs = np.nonzero(np.diff(machine[:, 0]) != 0)[0] + 1
    assert len(hand_overs) >= 4
    # Each copy drives the elbow toward its own target (up while FLEX, down while EXTEND)
    # after its own delay; the other copy's equation is off meanwhile.
    active = {n: program.equations.slot_index(n) for n in ("flex/elbow", "extend/elbow")}
    for a, b in zip(hand_overs[:-1], hand_overs[1:]):
        if flex[a]:
            assert q[b] > q[a + 2], "flexing: the elbow rose toward flex.target"
        else:
            assert q[b] < q[a + 2], "extending: the elbow fell toward extend.target"
    assert q.max() > float(params.flex.target - params.margin)
    assert q.min() < float(params.extend.target + params.margin)
    assert not np.any(np.asarray(final.slot_active)[active["flex/elbow"]] & np.asarray(final.slot_active)[active["extend/elbow"]])
    # Each copy's own event, counted in its own variable.
    passed = dict(zip(program.var_names, np.asarray(final.control.vars)))
    assert passed["flex/passed"] >= 1 and passed["extend/passed"] >= 1


def test_gradient_through_an_included_copys_parameters(included):
    program, params, *_ = included

    def final_angle(h):
        p = eqx.tree_at(lambda p: p.flex.horizon, params, h)
        final, _, _ = program.rollout(program.init_state(), 40, 5e-3, p)
        return JointAngle("elbow").value(make_instant(ARM, program.equations, final))[0]

    h = jnp.asarray(0.15)
    g = jax.grad(final_angle)(h)
    fd = (final_angle(h + 1e-5) - final_angle(h - 1e-5)) / 2e-5
    assert abs(float(g)) > 1e-3
    assert float(g) == pytest.approx(float(fd), rel=1e-4)


@pytest.mark.parametrize("case, match", [
    ("model", r"built for another model"),
    ("within", r"within names no machine 'boss'"),
    ("twice", r"a machine named 'a/reach' already exists"),
    ("roles", r"role bindings"),
])
def test_include_errors(case, match):
    ctl = C.Controller(ARM)
    ctl.machine("sup", initial="A")
    other = reach_algorithm()
    with pytest.raises(ValueError, match=match):
        if case == "model":
            ctl.include(C.Controller(nj.load_model("pendulum")), "a/", within=("sup", "A"))
        elif case == "within":
            ctl.include(other, "a/", within=("boss", "A"))
        elif case == "twice":
            ctl.include(other, "a/", within=("sup", "A"))
            ctl.include(reach_algorithm(), "a/", within=("sup", "A"))
        else:
            ctl.include(C.Controller(ARM, roles={"side": ("l", "r")}), "a/", within=("sup", "A"))


# --- gradient through the parameter pytree ----------------------------------------------------


class HoldParams(eqx.Module):
    target: jax.Array
    horizon: jax.Array


def test_grad_of_final_angle_wrt_pd_horizon_matches_central_differences():
    ctl = C.Controller(ARM)
    ctl.equation(C.set_angle_with_pd("shoulder-hold", "shoulder", [0.0], 0.2), active=True)
    m = ctl.machine("m", initial="START")
    m.transition("START", "HOLD", C.TRUE, [
        C.add_equation(C.set_angle_with_pd("elbow", "elbow"), target=lambda c: c.params.target,
                       horizon=lambda c: c.params.horizon)])
    program = ctl.build()
    st = program.init_state()
    dt, n = 2e-3, 60
    j = ARM.joint_index("elbow")

    @jax.jit
    @jax.value_and_grad
    def final_angle(params):
        return program.rollout(st, n, dt, params)[1].joint_q[-1, j, 0]

    p = HoldParams(jnp.asarray(0.7), jnp.asarray(0.3))
    value, grad = final_angle(p)
    h = 1e-5
    plus = final_angle(HoldParams(p.target, p.horizon + h))[0]
    minus = final_angle(HoldParams(p.target, p.horizon - h))[0]
    fd = (plus - minus) / (2 * h)
    assert abs(float(fd)) > 0.1  # a real dependence
    # Central differences: truncation ~ h^2 f''' ~ 1e-10, rounding ~ 1e-16 / h ~ 1e-11.
    np.testing.assert_allclose(float(grad.horizon), float(fd), rtol=1e-6)
    # Close to the closed form's derivative (first order in dt for the Euler steps).
    tau, T = FIGURE3_FACTOR * 0.3, n * dt
    dq_dtau = -0.7 * T**2 / tau**3 * np.exp(-T / tau)
    assert abs(float(grad.horizon) / (dq_dtau * FIGURE3_FACTOR) - 1) < 0.1
    assert 0 < float(value) < 0.7


# --- build-time errors -------------------------------------------------------------------------


def _arm_ctl():
    ctl = C.Controller(ARM)
    return ctl, ctl.machine("arm", initial="START")


def test_error_transition_from_unknown_state():
    ctl, arm = _arm_ctl()
    arm.transition("START", "REACH")
    arm.transition("REACHH", "HOLD")
    with pytest.raises(ValueError, match=r"arm.*REACHH -> HOLD starts from state 'REACHH', which is neither "
                                         r"the initial state nor entered by any transition"):
        ctl.build()


@pytest.mark.parametrize("case, match", [
    ("in_state", r"in_state\(arm, HOLDD\).*: machine 'arm' has no state 'HOLDD'; states: \['START', 'HOLD'\]"),
    ("in_machine", r"names no machine 'arms'"),
    ("active_in", r"machine 'arm' has no state 'HOLDD'"),
])
def test_error_reference_to_unknown_state(case, match):
    ctl, arm = _arm_ctl()
    arm.transition("START", "HOLD")
    if case == "active_in":
        ctl.machine("sub", initial="A", active_in=("arm", "HOLDD"))
    else:
        counter = ctl.machine("counter", initial="A")
        counter.transition("A", "B", C.in_state("arms" if case == "in_machine" else "arm", "HOLDD") & C.after(1.0))
    with pytest.raises(ValueError, match=match):
        ctl.build()


def test_error_remove_equation_nobody_adds():
    ctl, arm = _arm_ctl()
    ctl.equation(C.set_angle_with_pd("elbow-hold", "elbow"))
    arm.transition("START", "HOLD", C.TRUE, [C.remove_equation("elbow-hold")])
    with pytest.raises(ValueError, match=r"remove_equation 'elbow-hold': no transition adds it"):
        ctl.build()
    ctl, arm = _arm_ctl()
    arm.transition("START", "HOLD", C.TRUE, [C.remove_equation("no-such")])
    with pytest.raises(ValueError, match=r"remove_equation 'no-such': no equation of that name"):
        ctl.build()


@pytest.mark.parametrize("eq, match", [
    (lambda: C.position_with_pd("p", Point("hand", (0.0, 0.0, 0.1))), r"has no body 'hand'"),
    (lambda: C.orient_with_pd("o", "forearm"), r"has no body 'forearm'"),
    (lambda: C.set_angle_with_pd("k", "knee"), r"has no joint 'knee'; joints: \['shoulder', 'elbow'\]"),
    (lambda: C.move_to_target("m", Point("hand")), r"has no body 'hand'"),
    (lambda: C.position_with_pd("c", COM(("upper", "hand"))), r"has no body 'hand'"),
])
def test_error_model_lacks_body_joint_point(eq, match):
    ctl, arm = _arm_ctl()
    arm.transition("START", "ON", C.TRUE, [C.add_equation(eq())])
    with pytest.raises(ValueError, match=match):
        ctl.build()


def test_error_hits_ground_body_without_contacts():
    ctl, arm = _arm_ctl()
    arm.transition("START", "ON", C.hits_ground("lower"))
    with pytest.raises(ValueError, match=r"hits_ground\(lower\).*no contact slots"):
        ctl.build()


@pytest.mark.parametrize("action, match", [
    (lambda: C.add_equation(C.set_angle_with_pd("e", "elbow", target=[0.1, 0.2])),
     r"equation 'e'.*target has shape \(2,\), its quantity needs \(1,\)"),
    (lambda: C.add_equation(C.set_angle_with_pd("e", "elbow"), target=np.zeros(3)),
     r"equation 'e', data 'target' has shape \(3,\); it needs \(1,\)"),
    (lambda: C.add_equation(C.orient_with_pd("o", "upper", target=[1.0, 0.0, 0.0])),
     r"target has shape \(3,\), its quantity needs \(4,\)"),
    (lambda: C.add_equation(C.move_to_target("m", ex.TIP), target=np.zeros(2)),
     r"equation 'm', data 'target' has shape \(2,\); it needs \(3,\)"),
    (lambda: C.add_named_equation("mix", [(1.0, Point("upper")), (1.0, JointAngle("elbow"))]),
     r"different sizes \[3, 1\]"),
    (lambda: C.add_equation(C.set_angle_with_pd("e", "elbow"), gain=2.0), r"equation 'e' has no data 'gain'"),
    # A delay is only taken by a path built for it (the walk's does not pay for a second quintic).
    (lambda: C.add_equation(C.move_to_target("m", ex.TIP), delay=0.3), r"equation 'm' has no data 'delay'"),
])
def test_error_rows_do_not_fit_quantity(action, match):
    ctl, arm = _arm_ctl()
    arm.transition("START", "ON", C.TRUE, [action()])
    with pytest.raises(ValueError, match=match):
        ctl.build()


def test_error_two_machines_write_one_slot():
    ctl, arm = _arm_ctl()
    pd = C.set_angle_with_pd("elbow-hold", "elbow")
    arm.transition("START", "ON", C.TRUE, [C.add_equation(pd)])
    other = ctl.machine("other", initial="A")
    other.transition("A", "B", C.after(1.0), [C.remove_equation("elbow-hold")])
    with pytest.raises(ValueError, match=r"machines 'arm' and 'other' both write 'elbow-hold'"):
        ctl.build()
