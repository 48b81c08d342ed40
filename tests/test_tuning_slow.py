"""Slow tuning tests (`-m slow`): the biped's gait-loss gradient through heel strikes, and
jaxopt's L-BFGS-B (its compile alone takes most of a minute here).

The gradient test compiles four rollouts of the walking program (the plain one, its
anchors, forward mode and checkpointed reverse mode): several minutes on a loaded 2-core
CPU."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import newtonjax as nj
import tuning
from controllers.walking import WalkParams, hand_set_params, walking_program
from test_tuning import SPACE2, Rosenbrock

pytestmark = pytest.mark.slow


def test_lbfgsb_lowers_the_loss_and_keeps_its_box():
    space = tuning.ParamSpace(SPACE2.base, [tuning.Bounded("a", -2.0, 0.5), tuning.Bounded("b", -2.0, 2.0)])
    res = tuning.tune(Rosenbrock(), space, solver="lbfgsb", max_steps=30, progress=False)
    assert res.loss < 0.5 * res.history[0]["loss"]
    # The unconstrained minimum (1, 1) is outside the box: the best point sits on a <= 0.5.
    assert all(e["params"]["a"] <= 0.5 + 1e-12 for e in res.history)


# --- the biped -----------------------------------------------------------------------------

KINEMATIC = [tuning.Term("speed", target=0.1, scale=0.1), tuning.Term("torso_pitch", scale=0.05),
             tuning.Term("fall", kind="max", scale=0.1)]


def test_gait_loss_gradient_through_heel_strikes_forward_reverse_and_central_differences():
    # The default (tuned) gait over 8.5 s: heel strikes at 3.15, 5.67 and 8.18 s. The loss
    # (speed, torso pitch, fall) is piecewise smooth, and its pieces are short. Measured
    # 2026-12-21 on 21 samples 1e-6 apart: it jumps by 2.6e-5 between two levels at 40-60%
    # of them (one decision taken either way), and by 1e-7 to 5e-7 more rarely. A single
    # central quotient at h = 1e-5 measures whichever jump it straddles, and which one that
    # is depends on the machine's compiled rounding (it once gave time_in_air -1.918 against
    # AD's -0.846). So the difference check reads the slope of the loss between its jumps:
    # `tuning.piece_slope` over 13 samples 1.5e-6 apart, the largest set of them on one line
    # to 1e-7. Measured 2026-12-21 on this test's 13 samples: time_in_air AD -0.86036 against
    # a piece slope of -0.86238 (0.23%, 6 of 13), step_length 0.29%, support_x 0.09%. Before
    # the contact search loop's sliding directions were differentiated (newtonjax/_events.py,
    # `search`), time_in_air's AD was -0.846, 2.2% off its slope on both levels. AD is the
    # slope of the piece the rollout is on (anchored, so it is the plain run's piece).
    names = ("time_in_air", "step_length", "support_x")
    model = nj.load_model("biped")
    prog = walking_program(model)
    space = tuning.ParamSpace(jax.tree.map(lambda v: jnp.asarray(v, float), WalkParams()),
                              [tuning.Bounded(n) for n in names])
    n = 8500
    plain = tuning.Objective(tuning.Scenario(prog, n, 1e-3), KINEMATIC)
    anchored = tuning.Objective(tuning.Scenario(prog, n, 1e-3, checkpoint=1), KINEMATIC)
    z0 = space.unconstrained(space.base)

    def loss_and_decisions(z):
        r = plain.scenario.run(space.params(z))
        res = plain.score(r)[0]
        return jnp.sum(res * res), r.traj, r.machine

    f = jax.jit(loss_and_decisions)
    value, traj, _ = f(z0)
    assert len(tuning.metrics.heel_strikes(model, traj)) >= 3
    assert not bool(jnp.any(tuning.metrics.fallen(model, traj, WalkParams().fall_height)))
    A = jax.jit(lambda z: anchored.scenario.anchors(space.params(z)))(z0)

    def loss(z, A):
        res = anchored.evaluate(space.params(z), anchors=A)[0]
        return jnp.sum(res * res)

    E = jnp.eye(len(names))
    va, ad = jax.jit(jax.vmap(lambda e, z, A: jax.jvp(lambda y: loss(y, A), (z,), (e,)), in_axes=(0, None, None)))(E, z0, A)
    assert abs(float(va[0]) - float(value)) <= 1e-9 * float(value)
    # Reverse mode (checkpointed, one step a chunk) through the same anchored walk: its value
    # is the forward run's, and its gradient the forward mode's (measured 2026-12-21:
    # 2.6e-9, 1.6e-9 and 3.1e-9 relative).
    vr, rev = jax.jit(jax.value_and_grad(loss))(z0, A)
    assert abs(float(vr) - float(value)) <= 1e-9 * float(value), (float(vr), float(value))
    np.testing.assert_allclose(np.asarray(rev), np.asarray(ad), rtol=1e-8)
    h, m, tol = 1.5e-6, 6, 1e-7
    t = h * np.arange(-m, m + 1)
    for i, name in enumerate(names):
        vals = np.array([float(f(z0 + tj * E[i])[0]) for tj in t])
        slope, inl = tuning.piece_slope(t, vals, tol)
        print(name, "AD", float(ad[i]), "piece slope", slope, "on", int(inl.sum()), "of", len(t),
              "quotients", np.diff(vals) / h)
        assert int(inl.sum()) >= 5, (name, inl)  # a piece of at least 5 samples (6 h) on one line
        assert abs(slope) > 0.1  # each parameter moves the loss, by more than tol over one h
        assert abs(slope - float(ad[i])) <= 1e-2 * abs(float(ad[i])), (name, slope, float(ad[i]))


def test_biped_gait_is_an_attracting_limit_cycle():
    # The stride map of the walk with its hand-set parameters, from the third touch-down
    # of the right foot (the first two are the start's): input and output sections are
    # the same kind of state (the end of the touch-down step), so the map can be iterated.
    from controllers.biped_run import setup

    _, program = setup()
    params = jax.tree.map(lambda x: jnp.asarray(x, float), hand_set_params())
    smap = tuning.BipedStrideMap(program, params, 1e-3, side="right", n_max=6000, loop="while")
    tmpl, found = smap.find_template(3)
    assert found
    P = jax.jit(lambda x: smap(x))
    x0 = smap.section(tmpl)
    x1, a1 = P(x0)
    x2, a2 = P(x1)
    assert bool(a1["found"]) and bool(a2["found"])
    assert 4.0 < float(a2["stride_time"]) < 5.5  # two steps of about 2.3 s
    r1, r2 = float(jnp.linalg.norm(x1 - x0)), float(jnp.linalg.norm(x2 - x1))
    assert r1 < 1e-5 and r2 < 1e-5, (r1, r2)  # by its third landing the walk is on the cycle, and stays
    # Multipliers on the tangent space that keeps the joints and the standing feet.
    B = smap.tangent_basis(x1)
    assert len(smap.touching_slots(x1)) == 8 and 8 <= B.shape[1] < 40
    JB = np.asarray(jax.jit(lambda x: tuning.tangent_jacobian(lambda y, a: P(y), x, B))(x1))
    mu = tuning.multipliers(B.T @ JB)
    assert np.max(np.abs(mu)) < 0.5, mu
    # And the nonlinear map: 1e-4 off along a tangent direction comes back within a stride.
    c = np.random.default_rng(1).standard_normal(B.shape[1])
    y, aux = P(x1 + 1e-4 * B @ (c / np.linalg.norm(c)))
    assert bool(aux["found"])
    assert float(jnp.linalg.norm(y - x2)) < 2e-5


def test_return_probe_tells_the_stable_step_from_a_gait_that_does_not_return():
    # The probe at the right foot's second touch-down, two directions (seed 1), one stride:
    # the hand-set step with the 2.5 s launch (stable by `newtonjax stability`'s three
    # checks) carries 1e-4 to about 5e-6 and 1.4e-6 (ratios 0.049, 0.014; 2026-12-21). The
    # same step with `time_in_air` 0.55 s (its 20 s walk blew up at 10.2 s, README "The
    # return probe") finds no touch-down along the first direction, and along the second
    # ends 6.0e5 times as far off as it started (ratios 1e6 and 6.0e5, 2026-12-23). Until
    # the sliding directions' drift rule (2026-12-23) this test used the tuned gait
    # (`walk_tuned_time_in_air.json`, ratios 255 and 2.3); with the rule it measures 0.29
    # and 1.10.
    from controllers.biped_run import setup

    _, program = setup()
    probe = tuning.ReturnProbe(program, 1e-3, strides=2, directions=2, perturb=1e-4, seed=1)
    step = hand_set_params(launch_time=2.5)
    r_step = probe.ratios(step)
    assert np.all(r_step < 0.5), r_step
    r_off = probe.ratios(hand_set_params(launch_time=2.5, time_in_air=0.55))
    assert np.max(r_off) > 5.0, r_off
    assert probe(step) == pytest.approx(np.mean(np.log1p(r_step)), rel=1e-12)
    assert probe(step) < 0.1 < 1.0 < probe.weight * np.mean(np.log1p(r_off))
