"""User-defined events: guards changing sign, isolated inside the step and logged."""

import equinox as eqx
import jax
import numpy as np
import pytest

import newtonjax as nj
from bank import pendulum

G = 9.81


def test_guard_crossings_isolated_at_the_motions_times():
    # The pendulum's angle from vertical goes through zero downwards at T/4, 5T/4, ...
    th0 = 0.05
    spec = pendulum(th0)
    model = nj.build_model(spec)
    eqs = (nj.EquationSystem(model)
           .add_event("swing-back", lambda inst: inst.joint_q[0, 0] + th0, direction=-1, tolerance=1e-9)
           .add_event("either-way", lambda inst: inst.joint_q[0, 0] + th0, direction=0, tolerance=1e-9)
           .add_time_event("bell", 0.1234)
           .build())
    final, tr = nj.rollout(model, nj.init_state(model, eqs), 4000, 1e-3, equations=eqs, integrator="rk4")
    log = nj.event_log(model, tr, eqs)
    back = [e["time"] for e in log if e["kind"] == "swing-back"]
    both = [e["time"] for e in log if e["kind"] == "either-way"]
    bell = [e["time"] for e in log if e["kind"] == "bell"]
    I_pivot = spec.bodies[0].inertia[0, 0] + 0.25
    T = 2 * np.pi * np.sqrt(I_pivot / (G * 0.5)) * (1 + th0**2 / 16)
    assert len(back) == 3 and len(both) == 5
    np.testing.assert_allclose(np.diff(back), T, rtol=5e-4)
    np.testing.assert_allclose(back[0], T / 4, rtol=5e-4)
    np.testing.assert_allclose(np.diff(both), T / 2, rtol=5e-4)
    assert abs(bell[0] - 0.1234) < 1e-12
    # The isolated time is where the guard is zero on the recorded motion: the angle at the
    # step before and after brackets it, and linear interpolation agrees to O(dt^2).
    t = np.asarray(tr.t)
    q = np.asarray(tr.joint_q[:, 0, 0]) + th0
    i = np.searchsorted(t, back[0])
    t_lin = t[i - 1] + (t[i] - t[i - 1]) * q[i - 1] / (q[i - 1] - q[i])
    assert abs(back[0] - t_lin) < 1e-6


def test_guard_on_a_contact_model_and_its_time_gradient():
    # A ball (a contact model) passing 0.5 m on its way down: t = sqrt(2 (h - 0.5) / g)
    # exactly, and dt/dh = 1 / sqrt(2 g (h - 0.5)) by AD through the isolation.
    model = nj.load_model("bouncing_ball")
    eqs = nj.EquationSystem(model).add_event("half-way", lambda inst: inst.bodies.pos[0, 2] - 0.6, -1, 1e-10).build()

    def passing_time(h):
        st = nj.init_state(model, eqs)
        st = eqx.tree_at(lambda s: s.bodies.pos, st, st.bodies.pos.at[0, 2].set(h + 0.1))
        _, tr = nj.rollout(model, st, 400, 1e-3, equations=eqs)
        fired = tr.event_fired[:, 0]
        return jax.numpy.sum(jax.numpy.where(fired, tr.event_time[:, 0], 0.0)), jax.numpy.sum(fired)

    t, count = passing_time(1.0)
    assert int(count) == 1
    assert abs(float(t) - np.sqrt(2 * 0.5 / G)) < 1e-9
    dt_dh = jax.grad(lambda h: passing_time(h)[0])(1.0)
    want = 1 / np.sqrt(2 * G * 0.5)
    assert abs(float(dt_dh) - want) < 1e-6 * want


def test_bad_events_are_refused():
    model = nj.build_model(pendulum())
    with pytest.raises(ValueError, match="direction"):
        nj.EquationSystem(model).add_event("x", lambda inst: inst.t, direction=2)
    with pytest.raises(ValueError, match="tolerance"):
        nj.EquationSystem(model).add_event("x", lambda inst: inst.t, tolerance=0.0)
    with pytest.raises(ValueError, match="already exists"):
        nj.EquationSystem(model).add_time_event("x", 1.0).add_time_event("x", 2.0)
