"""The core against exact answers: periods, conservation laws, drift, closed loops, gradients."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import newtonjax as nj
from bank import box_inertia, chain, four_bar, pendulum
from newtonjax import BodySpec, ModelSpec
from newtonjax._math import quat_to_matrix


def _run(spec, n, dt, **kw):
    model = nj.build_model(spec)
    return model, *nj.rollout(model, nj.init_state(model), n, dt, **kw)


def test_pendulum_small_angle_period():
    # Compound pendulum: T = 2 pi sqrt(I_pivot / (m g l_com)); 0.05 rad keeps the
    # amplitude correction (1 + th^2/16) below 2e-4.
    L, m, th0 = 1.0, 1.0, 0.05
    spec = pendulum(th0, L, m)
    model, _, tr = _run(spec, 6000, 1e-3)
    I_pivot = spec.bodies[0].inertia[0, 0] + m * (L / 2) ** 2
    T = 2 * np.pi * np.sqrt(I_pivot / (m * 9.81 * L / 2)) * (1 + th0**2 / 16)
    x, t = np.asarray(tr.pos[:, 0, 0]), np.asarray(tr.t)
    down = np.nonzero((x[:-1] > 0) & (x[1:] <= 0))[0]
    # Linear interpolation of the crossing times.
    tc = t[down] + (t[down + 1] - t[down]) * x[down] / (x[down] - x[down + 1])
    period = np.diff(tc).mean()
    assert len(tc) >= 3
    assert abs(period - T) / T < 5e-4, (period, T)


def test_joint_spring_oscillates_at_natural_frequency():
    # No gravity, torsion spring k at the pin: omega = sqrt(k / I_pivot), amplitude decays
    # with damping ratio c / (2 sqrt(k I)).
    k, c = 20.0, 0.2
    spec = pendulum(0.0, 1.0, 1.0, stiffness=k, damping=c, gravity=0.0)
    spec = dataclasses.replace(spec, bodies=(dataclasses.replace(spec.bodies[0], angular_velocity=np.array([0, 1.0, 0]),
                                                                  velocity=np.cross([0, 1.0, 0], spec.bodies[0].position)),))
    model, _, tr = _run(spec, 4000, 1e-4, integrator="rk4")
    I = spec.bodies[0].inertia[1, 1] + 0.25
    wn = np.sqrt(k / I)
    zeta = c / (2 * np.sqrt(k * I))
    wd = wn * np.sqrt(1 - zeta**2)
    t = np.asarray(tr.t)
    exact = np.exp(-zeta * wn * t) * np.sin(wd * t) / wd  # theta(0) = 0, theta'(0) = 1
    np.testing.assert_allclose(np.asarray(tr.joint_q[:, 0, 0]), exact, atol=2e-6)


def test_double_pendulum_energy_drift_bounded():
    # Semi-implicit Euler with velocity-level joint rows keeps a chaotic double pendulum's
    # energy within a small band (no secular growth); RK4 conserves it to ~1e-7.
    spec = chain(2, "revolute", length=1.0, theta0=np.pi / 2)
    model = nj.build_model(spec)
    st = nj.init_state(model)
    scale = 2 * 1.0 * 9.81 * 1.0  # m g L: the energy swapped between kinetic and potential
    _, tr = nj.rollout(model, st, 10_000, 1e-3)
    e = np.asarray(tr.energy)
    drift = np.max(np.abs(e - e[0]))
    print(f"double pendulum, 10 s at dt=1ms, euler: max |E - E0| = {drift:.3e} J ({drift / scale:.2e} of m g L), "
          f"max constraint error {np.max(tr.constraint_error):.1e} m")
    assert drift / scale < 5e-3
    assert np.max(tr.constraint_error) < 2e-4
    _, tr4 = nj.rollout(model, st, 10_000, 1e-3, integrator="rk4")
    e4 = np.asarray(tr4.energy)
    drift4 = np.max(np.abs(e4 - e4[0]))
    print(f"double pendulum, 10 s at dt=1ms, rk4: max |E - E0| = {drift4:.3e} J")
    assert drift4 / scale < 1e-6


def _euler_equations(I, w0, T):
    def f(t, w):
        return [(I[1] - I[2]) / I[0] * w[1] * w[2], (I[2] - I[0]) / I[1] * w[2] * w[0], (I[0] - I[1]) / I[2] * w[0] * w[1]]

    return solve_ivp(f, (0, T), w0, rtol=1e-11, atol=1e-12, dense_output=True)


@pytest.mark.parametrize("integrator,tol", [("rk4", 1e-7), ("euler", 2e-2)])
def test_free_body_intermediate_axis(integrator, tol):
    # Dzhanibekov: spin about the intermediate axis (body y) is unstable and flips.
    m, size = 1.0, (0.1, 0.2, 0.4)
    Ib = box_inertia(m, *size)
    w_body0 = np.array([0.01, 10.0, 0.01])
    spec = ModelSpec("box", (BodySpec("box", m, Ib, np.zeros(3), angular_velocity=w_body0),), gravity=np.zeros(3))
    T = 4.0
    model, _, tr = _run(spec, 4000, 1e-3, integrator=integrator)
    R = np.asarray(quat_to_matrix(tr.quat[:, 0]))
    w = np.asarray(tr.omega[:, 0])
    L = np.einsum("tij,jk,tlk,tl->ti", R, Ib, R, w)
    rel = np.max(np.linalg.norm(L - L[0], axis=-1)) / np.linalg.norm(L[0])
    print(f"{integrator}: angular momentum relative error over {T} s = {rel:.2e}")
    assert rel < tol
    # The flip: body y axis turns over.
    y_world = R[:, :, 1]
    assert y_world[:, 1].min() < -0.9
    # Body-frame angular velocity against Euler's equations integrated by scipy.
    w_body = np.einsum("tji,tj->ti", R, w)
    ref = _euler_equations(np.diag(Ib), w_body0, T).sol(np.asarray(tr.t)).T
    err = np.max(np.abs(w_body - ref))
    print(f"{integrator}: body angular velocity vs Euler's equations, max error {err:.2e} rad/s")
    # Near the separatrix nearby motions diverge exponentially, so even RK4's 1e-9 local
    # error grows to ~1e-4 rad/s by the second flip; Euler keeps the shape, not the phase.
    assert err < (1e-3 if integrator == "rk4" else 1.0)


def test_chain5_constraint_drift_20s():
    # A 5-link spherical chain released horizontally whips its tip round at ~40 rad/s.
    spec = chain(5, "spherical", length=0.3, mass=0.5, theta0=np.pi / 2)
    model, _, tr = _run(spec, 20_000, 1e-3, integrator="rk4")
    drift = float(np.max(tr.constraint_error))
    e = np.asarray(tr.energy)
    print(f"5-link spherical chain, 20 s, rk4 at 1 ms: max constraint violation {drift:.2e} m, max |E - E0| {np.abs(e - e[0]).max():.1e} J")
    assert drift < 1e-5
    assert np.abs(e - e[0]).max() < 1e-2
    # Semi-implicit Euler at the same step: bounded, at the 1e-4 m level.
    model, _, tr = _run(spec, 20_000, 1e-3)
    drift_e = float(np.max(tr.constraint_error))
    e = np.asarray(tr.energy)
    print(f"5-link spherical chain, 20 s, euler at 1 ms: max constraint violation {drift_e:.2e} m, max |E - E0| {np.abs(e - e[0]).max():.2f} J")
    assert drift_e < 1e-3
    assert np.abs(e - e[0]).max() < 0.05 * abs(e[0] - e.min() + 1.0) + 1.0


def test_four_bar_stays_closed():
    spec = four_bar()
    # Start the crank turning: a consistent velocity field is what the solver must keep.
    model = nj.build_model(spec)
    st = nj.init_state(model)
    # Crank and rocker start parallel (vertical): the coupler translates with B's velocity.
    wc = 2.0
    vB = np.cross([0, wc, 0], [0, 0, 0.2])
    wr = -vB[0] / 0.35 * np.array([0, -1.0, 0])  # rocker: C moves with vB about D
    bodies = st.bodies
    vel = jnp.stack([jnp.cross(jnp.array([0, wc, 0.0]), bodies.pos[0]), jnp.asarray(vB), jnp.cross(jnp.asarray(wr), bodies.pos[2] - jnp.array([0.4, 0, 0]))])
    omega = jnp.stack([jnp.array([0, wc, 0.0]), jnp.zeros(3), jnp.asarray(wr)])
    st = eqx.tree_at(lambda s: (s.bodies.vel, s.bodies.omega), st, (vel, omega))
    _, tr4 = nj.rollout(model, st, 5000, 1e-3, integrator="rk4")
    final, tr = nj.rollout(model, st, 5000, 1e-3)
    gap, gap4 = np.asarray(tr.constraint_error), np.asarray(tr4.constraint_error)
    print(f"four-bar, 5 s at 1 ms: max loop constraint violation euler {gap.max():.2e}, rk4 {gap4.max():.2e}")
    assert gap.max() < 1e-4
    assert gap4.max() < 1e-6
    assert np.asarray(tr4.residual).max() < 1e-6
    # The loop closes through joint d: its anchor on the rocker stays at D.
    R = np.asarray(quat_to_matrix(tr.quat[:, 2]))
    d_on_rocker = np.asarray(tr.pos[:, 2]) + R @ np.asarray(model.anchor_child[3])
    assert np.max(np.linalg.norm(d_on_rocker - [0.4, 0, 0], axis=-1)) < 1e-4
    assert np.asarray(tr.residual).max() < 1e-6
    # It moved (gravity and the initial spin): the crank turned by more than 0.5 rad.
    assert np.ptp(np.asarray(tr.joint_q[:, 0, 0])) > 0.5


def _rotate_all(state, angle):
    """Rotate every body of a world-pinned chain about the y axis through the origin."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    R = jnp.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])
    q = jnp.array([jnp.cos(angle / 2), 0, jnp.sin(angle / 2), 0])
    from newtonjax._math import quat_mul

    return eqx.tree_at(lambda st: (st.bodies.pos, st.bodies.quat), state,
                       (state.bodies.pos @ R.T, quat_mul(q, state.bodies.quat)))


def test_gradient_of_final_state_matches_finite_differences():
    model = nj.build_model(chain(2, "revolute", length=1.0, theta0=1.0))
    st = nj.init_state(model)

    def final_x(mass0, angle):
        m = eqx.tree_at(lambda mm: mm.mass, model, model.mass.at[0].set(mass0))
        s = _rotate_all(st, angle)
        fin, _ = nj.rollout(m, s, 400, 1e-3)
        return fin.bodies.pos[1, 0]

    g = jax.grad(final_x, argnums=(0, 1))(1.0, 0.0)
    h = 1e-5
    fd_m = (final_x(1.0 + h, 0.0) - final_x(1.0 - h, 0.0)) / (2 * h)
    fd_a = (final_x(1.0, h) - final_x(1.0, -h)) / (2 * h)
    print(f"d x/d mass: AD {float(g[0]):.8f} FD {float(fd_m):.8f}; d x/d angle: AD {float(g[1]):.8f} FD {float(fd_a):.8f}")
    assert abs(g[0] - fd_m) < 1e-6 * max(1.0, abs(fd_m))
    assert abs(g[1] - fd_a) < 1e-6 * max(1.0, abs(fd_a))
    assert abs(float(g[0])) > 1e-3 and abs(float(g[1])) > 1e-3  # non-trivial


def test_rk4_converges_at_fourth_order():
    spec = chain(2, "revolute", length=1.0, theta0=1.0)
    model = nj.build_model(spec)
    st = nj.init_state(model)
    ref, _ = nj.rollout(model, st, 4000, 0.25e-3, integrator="rk4")
    errs = []
    for dt, n in ((4e-3, 250), (2e-3, 500)):
        fin, _ = nj.rollout(model, st, n, dt, integrator="rk4")
        errs.append(float(jnp.max(jnp.abs(fin.bodies.pos - ref.bodies.pos))))
    order = np.log2(errs[0] / errs[1])
    print(f"rk4 errors {errs}, observed order {order:.2f}")
    # Baumgarte terms are part of the vector field, so RK4 keeps its order.
    assert order > 3.5


def test_prismatic_slider_spring_frequency_and_incline():
    # A block on a prismatic joint along x with a spring: x(t) = x0 cos(sqrt(k/m) t).
    m, k = 2.0, 50.0
    spec = ModelSpec(
        "slider",
        (BodySpec("block", m, box_inertia(m, 0.1, 0.1, 0.1), np.array([0.1, 0, 0])),),
        (nj.JointSpec("rail", "prismatic", "world", "block", np.array([0.1, 0, 0]), (np.array([1.0, 0, 0]),),
                      stiffness=(k,), rest=(-0.1,)),),
        gravity=np.array([0, 0, -9.81]),
    )
    model, _, tr = _run(spec, 2000, 1e-3, integrator="rk4")
    t = np.asarray(tr.t)
    np.testing.assert_allclose(np.asarray(tr.pos[:, 0, 0]), 0.1 * np.cos(np.sqrt(k / m) * t), atol=1e-7)
    np.testing.assert_allclose(np.asarray(tr.pos[:, 0, 1:]), 0.0, atol=1e-9)  # gravity held by the rail
    # Rail tilted 30 degrees down: slides at g sin(30).
    th = np.radians(30)
    axis = np.array([np.cos(th), 0, -np.sin(th)])
    spec = dataclasses.replace(spec, joints=(nj.JointSpec("rail", "prismatic", "world", "block", np.array([0.1, 0, 0]), (axis,)),))
    model, _, tr = _run(spec, 1000, 1e-3, integrator="rk4")
    s = np.asarray(tr.joint_q[:, 0, 0])
    np.testing.assert_allclose(s, 0.5 * 9.81 * np.sin(th) * np.asarray(tr.t) ** 2, atol=1e-7)


def test_fixed_joint_welds_bodies():
    # Two boxes welded together and spun freely: they move as one rigid body, so angular
    # momentum about the common COM is conserved and the relative pose never changes.
    Ib = box_inertia(1.0, 0.2, 0.1, 0.1)
    bodies = (BodySpec("a", 1.0, Ib, np.array([-0.1, 0, 0])), BodySpec("b", 3.0, 3 * Ib, np.array([0.1, 0, 0])))
    spec = ModelSpec("weld", bodies, (nj.JointSpec("w", "fixed", "a", "b", np.zeros(3)),), gravity=np.zeros(3))
    from bank import with_rigid_motion

    spec = with_rigid_motion(spec, [0.3, 2.0, 1.0], ref=np.array([0.05, 0, 0]))
    model, _, tr = _run(spec, 2000, 1e-3, integrator="rk4")
    d = np.asarray(tr.pos[:, 1] - tr.pos[:, 0])
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 0.2, atol=1e-8)
    qa, qb = np.asarray(tr.quat[:, 0]), np.asarray(tr.quat[:, 1])
    np.testing.assert_allclose(np.abs(np.sum(qa * qb, -1)), 1.0, atol=1e-9)
    R = np.asarray(quat_to_matrix(tr.quat))
    com = (1.0 * np.asarray(tr.pos[:, 0]) + 3.0 * np.asarray(tr.pos[:, 1])) / 4
    w = np.asarray(tr.omega)
    v = np.asarray(tr.vel)
    L = sum(np.einsum("tij,jk,tlk,tl->ti", R[:, i], Ibi, R[:, i], w[:, i]) + mi * np.cross(np.asarray(tr.pos[:, i]) - com, v[:, i])
            for i, (mi, Ibi) in enumerate(((1.0, Ib), (3.0, 3 * Ib))))
    assert np.max(np.linalg.norm(L - L[0], axis=-1)) / np.linalg.norm(L[0]) < 1e-7


def test_spring_element_between_free_bodies():
    # Two free spheres joined by a spring (no gravity): the separation oscillates at
    # sqrt(k / mu), mu the reduced mass, about the rest length.
    m1, m2, k, L0 = 1.0, 3.0, 40.0, 0.5
    Is = lambda m: np.eye(3) * 0.4 * m * 0.05**2  # noqa: E731
    bodies = (BodySpec("p", m1, Is(m1), np.array([0.0, 0, 0])), BodySpec("q", m2, Is(m2), np.array([0.6, 0, 0])))
    spec = ModelSpec("spring", bodies, (), (nj.SpringSpec("s", "p", np.zeros(3), "q", np.zeros(3), k, 0.0, L0),), gravity=np.zeros(3))
    model, _, tr = _run(spec, 3000, 1e-3, integrator="rk4")
    sep = np.asarray(tr.pos[:, 1, 0] - tr.pos[:, 0, 0])
    mu = m1 * m2 / (m1 + m2)
    np.testing.assert_allclose(sep, L0 + 0.1 * np.cos(np.sqrt(k / mu) * np.asarray(tr.t)), atol=1e-7)
    com = (m1 * np.asarray(tr.pos[:, 0]) + m2 * np.asarray(tr.pos[:, 1])) / (m1 + m2)
    np.testing.assert_allclose(com, np.broadcast_to(com[0], com.shape), atol=1e-12)
