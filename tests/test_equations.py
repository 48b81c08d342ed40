"""Equation slots, user unknowns, the quadratic cost, and quantities' second derivatives."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import newtonjax as nj
from bank import pendulum, rod_inertia
from newtonjax import BodySpec, JointSpec, ModelSpec
from newtonjax._assembly import assemble


def _quat_from_down(d):
    """Unit quaternion rotating body -z onto the direction d."""
    d = np.asarray(d, float) / np.linalg.norm(d)
    a = np.array([0.0, 0.0, -1.0])
    axis = np.cross(a, d)
    s, c = np.linalg.norm(axis), a @ d
    if s < 1e-12:
        return np.array([1.0, 0, 0, 0])
    ang = np.arctan2(s, c)
    return np.concatenate([[np.cos(ang / 2)], np.sin(ang / 2) * axis / s])


def zigzag_arm(actuated=True):
    """Three rods hanging from a world spherical joint in a bent (non-singular) pose."""
    pts = [np.zeros(3), np.array([0.3, 0.0, -0.3]), np.array([0.3, 0.3, -0.6]), np.array([0.0, 0.35, -0.8])]
    bodies, joints = [], []
    for i in range(3):
        p, q = pts[i], pts[i + 1]
        L = np.linalg.norm(q - p)
        bodies.append(BodySpec(f"l{i}", 1.0 + i * 0.5, rod_inertia(1.0 + i * 0.5, L, 0.04), (p + q) / 2, _quat_from_down(q - p)))
        joints.append(JointSpec(f"j{i}", "spherical", "world" if i == 0 else f"l{i - 1}", f"l{i}", p, actuated=actuated))
    return ModelSpec("zigzag", tuple(bodies), tuple(joints))


def f_cm(inst):
    t = inst.t
    return jnp.stack([0.3 * jnp.sin(2 * t), 0.2 * jnp.cos(3 * t), -0.5 + 0.1 * t])


def figure1(model):
    """The paper's Figure 1: new unknown r_cm'', its defining equation, f(time), and Q."""
    eqs = nj.EquationSystem(model)
    eqs.new_unknown("a_cm", 3)
    eqs.add_equation("CM-DEF", [(1.0, nj.Unknown("a_cm")), (-1.0, nj.COM())])
    eqs.add_function("CM-ACCEL", nj.Unknown("a_cm"), f_cm)
    eqs.add_quadratic("Q", nj.BodyAccelerations())
    return eqs.build()


def test_figure1_com_follows_commanded_acceleration():
    model = nj.build_model(zigzag_arm())
    eqs = figure1(model)
    st = nj.init_state(model, eqs, active=("CM-DEF", "CM-ACCEL"))
    dt, n = 1e-3, 400  # later the arm nears full stretch, where the demand turns infeasible
    final, tr = nj.rollout(model, st, n, dt, equations=eqs)
    m = np.asarray(model.mass)
    com = np.einsum("b,tbi->ti", m / m.sum(), np.asarray(tr.pos))
    # Solver precision at each instant: COM'' from the solved accelerations equals f(t).
    _, info = jax.lax.scan(lambda s, _: nj.step(model, s, dt, equations=eqs), st, None, length=50)
    t = np.arange(50) * dt
    want = np.stack([0.3 * np.sin(2 * t), 0.2 * np.cos(3 * t), -0.5 + 0.1 * t], -1)
    # Solver precision is set by the constraint-force mixing (1e-11 of each row's diagonal).
    np.testing.assert_allclose(np.asarray(info.user), want, atol=1e-8, rtol=0)
    assert np.max(info.residual) < 1e-8
    # Along the trajectory: semi-implicit Euler makes the second difference of the COM
    # positions exactly the step's COM acceleration, so it equals f(t) to solver precision.
    acc_fd = (com[2:] - 2 * com[1:-1] + com[:-2]) / dt**2
    tt = np.asarray(tr.t[1:-1])
    want = np.stack([0.3 * np.sin(2 * tt), 0.2 * np.cos(3 * tt), -0.5 + 0.1 * tt], -1)
    assert np.max(np.abs(acc_fd - want)) < 1e-6
    # And it really moved as commanded (not trivially at rest).
    assert np.linalg.norm(com[-1] - com[0]) > 0.03


def _independent_qp(model, eqs, state):
    """min 1/2 |L x - t|_W^2 s.t. Newton-Euler, joint rows and active slot rows, by the
    null-space method in numpy on the full unknown vector (no elimination, no masks)."""
    sys_ = assemble(model, eqs, state)
    nb = model.n_bodies
    n_acc = 6 * nb
    A, b, act = np.asarray(sys_.A), np.asarray(sys_.b), np.asarray(sys_.active)
    n_x = A.shape[1]
    r = np.asarray(sys_.inst.kin.rot[:-1])
    M = np.zeros((n_acc, n_acc))
    for i in range(nb):
        M[6 * i:6 * i + 3, 6 * i:6 * i + 3] = np.eye(3) * float(model.mass[i])
        M[6 * i + 3:6 * i + 6, 6 * i + 3:6 * i + 6] = r[i] @ np.asarray(model.inertia[i]) @ r[i].T
    NE = np.concatenate([M, -np.asarray(sys_.wrench_map)], 1)
    E = np.concatenate([NE, A[act]])
    e = np.concatenate([np.asarray(sys_.bias), b[act]])
    xp = np.linalg.lstsq(E, e, rcond=None)[0]
    N = scipy.linalg.null_space(E)
    L, t, w = np.asarray(sys_.L), np.asarray(sys_.t), np.asarray(sys_.w)
    WL = w[:, None] * L
    wopt = np.linalg.lstsq(N.T @ L.T @ WL @ N, -N.T @ L.T @ (w * (L @ xp - t)), rcond=None)[0]
    return xp + N @ wopt, n_x


def test_cost_picks_the_rest_like_an_independent_qp():
    model = nj.build_model(zigzag_arm())
    eqs = figure1(model)
    st = nj.init_state(model, eqs, active=("CM-DEF", "CM-ACCEL"))
    st, _ = nj.rollout(model, st, 100, 1e-3, equations=eqs)  # somewhere with velocities
    sol, sys_ = nj.accelerations(model, eqs, st)
    x_ref, _ = _independent_qp(model, eqs, st)
    x = np.asarray(sol.x)
    A, b, act = np.asarray(sys_.A), np.asarray(sys_.b), np.asarray(sys_.active)
    L, t, w = np.asarray(sys_.L), np.asarray(sys_.t), np.asarray(sys_.w)

    def Q(v):
        return 0.5 * np.sum(w * (L @ v - t) ** 2)

    # Ours is feasible and as good as the independent optimum (Q is flat near the optimum,
    # so a 1e-11 gap in Q still allows ~1e-5 in x along its flattest direction).
    assert np.max(np.abs(A @ x - b)[act]) < 1e-9
    assert Q(x) <= Q(x_ref) * (1 + 1e-9)
    n_acc = 6 * model.n_bodies
    np.testing.assert_allclose(x[:n_acc], x_ref[:n_acc], rtol=0, atol=1e-4)


def test_switching_equations_does_not_retrace():
    model = nj.build_model(zigzag_arm())
    eqs = figure1(model)
    traces = []

    @eqx.filter_jit
    def jstep(state):
        traces.append(1)
        return nj.step(model, state, 1e-3, equations=eqs)

    st = nj.init_state(model, eqs)
    for k in range(6):
        st = nj.set_active(st, eqs, "CM-ACCEL", k % 2 == 0)
        st = nj.set_active(st, eqs, "CM-DEF", k % 3 != 0)
        st = nj.set_cost_weight(st, eqs, "Q", 1.0 + k)
        st, info = jstep(st)
        assert np.isfinite(float(info.residual))
    assert len(traces) == 1


def test_pd_equation_on_a_joint_and_retargeting():
    # A set-angle PD on a pendulum's pin (the pin actuated): angle follows the critically
    # damped law; then retarget the slot's data and it follows the new target.
    spec = pendulum(0.0)
    model = nj.build_model(spec)
    eqs = nj.EquationSystem(model).add_pd("PIN-ANGLE", nj.JointAngle("pin"), target=[0.5], horizon=0.3).build()
    st = nj.init_state(model, eqs, active=("PIN-ANGLE",))
    dt = 1e-4
    final, tr = nj.rollout(model, st, 3000, dt, equations=eqs, integrator="rk4")
    tau = -0.3 / np.log(0.01)
    t = np.asarray(tr.t)
    exact = 0.5 + (0.0 - 0.5) * (1 + t / tau) * np.exp(-t / tau)
    np.testing.assert_allclose(np.asarray(tr.joint_q[:, 0, 0]), exact, atol=1e-6)
    st2 = nj.set_data(final, eqs, "PIN-ANGLE", target=[-0.2])
    fin2, tr2 = nj.rollout(model, st2, 10_000, dt, equations=eqs, integrator="rk4")
    # After 1 s = 15 tau the error (1 + t/tau) e^(-t/tau) has fallen below 1e-5 of the step.
    assert abs(float(tr2.joint_q[-1, 0, 0]) - (-0.2)) < 1e-5


QUANTITIES = [
    nj.Point("l2", (0.0, 0.0, -0.1)),
    nj.Orientation("l1"),
    nj.COM(),
    nj.JointAngle("j1"),
]


@pytest.mark.parametrize("q", QUANTITIES, ids=lambda q: type(q).__name__)
def test_quantity_second_derivative_matches_trajectory(q):
    # quantity'' = J x + b at each instant; check against finite differences of its rate
    # along a passive RK4 trajectory (smooth, no velocity-level rows).
    model = nj.build_model(zigzag_arm(actuated=False))
    eqs = nj.empty_equations(model)
    st = nj.init_state(model)
    st, _ = nj.rollout(model, st, 200, 1e-3, integrator="rk4")
    h = 1e-5
    from newtonjax._assembly import make_instant

    def rate_at(s):
        return q.rate(make_instant(model, eqs, s))

    s_plus, _ = nj.step(model, st, h, integrator="rk4")
    s_minus, _ = nj.step(model, st, -h, integrator="rk4")
    fd = (rate_at(s_plus) - rate_at(s_minus)) / (2 * h)
    sol, _ = nj.accelerations(model, eqs, st)
    J, b = q.accel(make_instant(model, eqs, st))
    pred = J @ sol.x + b
    np.testing.assert_allclose(np.asarray(pred), np.asarray(fd), rtol=1e-5, atol=1e-5)


def test_bad_equations_are_refused_at_build_time():
    model = nj.build_model(zigzag_arm())
    with pytest.raises(ValueError, match="no body 'nope'"):
        nj.EquationSystem(model).add_pd("X", nj.Point("nope")).build()
    with pytest.raises(ValueError, match="different sizes"):
        nj.EquationSystem(model).add_equation("X", [(1.0, nj.COM()), (1.0, nj.JointAngle("j0", 0))]).build()
    with pytest.raises(ValueError, match="no unknown named"):
        nj.EquationSystem(model).add_function("X", nj.Unknown("a_cm"), f_cm).build()
    with pytest.raises(ValueError, match="already exists"):
        nj.EquationSystem(model).add_pd("X", nj.COM()).add_pd("X", nj.COM())
    with pytest.raises(ValueError, match="no equation named"):
        nj.set_active(nj.init_state(model), nj.empty_equations(model), "X")
