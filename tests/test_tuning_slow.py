"""Slow tuning tests (`-m slow`): the biped's gait-loss gradient through heel strikes, and
jaxopt's L-BFGS-B (its compile alone takes most of a minute here).

The biped test compiles three rollouts of the walking program (forward-mode, reverse-mode
with checkpoints, and the plain one): several minutes on a loaded 2-core CPU."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import newtonjax as nj
import tuning
from controllers.walking import hand_set_params, walking_program
from test_tuning import SPACE2, Rosenbrock

pytestmark = pytest.mark.slow


def test_lbfgsb_lowers_the_loss_and_keeps_its_box():
    space = tuning.ParamSpace(SPACE2.base, [tuning.Bounded("a", -2.0, 0.5), tuning.Bounded("b", -2.0, 2.0)])
    res = tuning.tune(Rosenbrock(), space, solver="lbfgsb", max_steps=30, progress=False)
    assert res.loss < 0.5 * res.history[0]["loss"]
    # The unconstrained minimum (1, 1) is outside the box: the best point sits on a <= 0.5.
    assert all(e["params"]["a"] <= 0.5 + 1e-12 for e in res.history)


# --- the biped -----------------------------------------------------------------------------

N_STEPS = 1000  # 1 s: launch 0.15 s, swings of 0.2 s: several heel strikes
NAMES = ("time_in_air", "balance_kp", "step_length")


KINEMATIC = [tuning.Term("speed", target=0.1, scale=0.1), tuning.Term("torso_pitch", scale=0.05),
             tuning.Term("fall", kind="max", scale=0.1)]


def test_gait_loss_gradient_forward_and_reverse_mode_agree_along_one_walk():
    # The walk launched at 2.5 s, over 6 s: its first heel strike at 3.0 s, and one more. A
    # gradient compiled for differentiation rounds differently from the forward run, and
    # past a strike the walk takes another way (over 5 s, value_and_grad once returned a
    # loss of 0.187 against the forward's 0.0131). Anchored (`Scenario.anchors`), every
    # step restarts from the forward run's state, so value and derivatives, in both modes,
    # belong to the forward's walk. The loss reads the motion only (speed, pitch, fall):
    # the joint torques' share of the ground's internal force between the two feet is
    # fixed by a 1e-12 regularisation, and rounds differently between programs by 1e-2 N.
    model = nj.load_model("biped")
    prog = walking_program(model)
    space = tuning.ParamSpace(hand_set_params(launch_time=2.5), [tuning.Bounded(n) for n in NAMES])
    n = 6000
    plain = tuning.Scenario(prog, n, 1e-3)
    anchored = tuning.Objective(tuning.Scenario(prog, n, 1e-3, checkpoint=1), KINEMATIC)

    def loss(z, A):
        res = anchored.evaluate(space.params(z), anchors=A)[0]
        return jnp.sum(res * res)

    z0 = space.unconstrained(space.base)
    traj = jax.jit(lambda z: plain.run(space.params(z)).traj)(z0)
    strikes = tuning.metrics.heel_strikes(model, traj)
    assert len(strikes) >= 2, strikes
    value = float(jax.jit(lambda z: tuning.Objective(plain, KINEMATIC).loss(space.params(z))[0])(z0))
    A = jax.jit(lambda z: anchored.scenario.anchors(space.params(z)))(z0)
    v, jr = jax.jit(jax.value_and_grad(loss))(z0, A)
    assert abs(float(v) - value) <= 1e-9 * abs(value), (float(v), value)
    E = jnp.eye(3)
    _, jf = jax.jit(jax.vmap(lambda e, z, A: jax.jvp(lambda y: loss(y, A), (z,), (e,)), in_axes=(0, None, None)))(E, z0, A)
    print("loss", value, "reverse", np.asarray(jr), "forward", np.asarray(jf))
    assert np.all(np.abs(np.asarray(jf)) > 1e-3)  # each parameter moves the loss
    np.testing.assert_allclose(np.asarray(jr), np.asarray(jf), rtol=1e-8)


@pytest.mark.xfail(run=False, reason="not yet passing: AD and central differences through the walking rollout "
                   "disagree. With launch_time 2.5 over 5 s (2026-12-20), d(pelvis x)/d(time_in_air) is -0.083 by AD "
                   "and 0.17, 920, 0.019, -0.15 by FD at h = 1e-3..1e-6, and the +-h rollouts log different numbers "
                   "of touch-downs even at h = 1e-6: the metric jumps where contact-mode and step-quantised "
                   "transition decisions move; benchmarks/strike_phase.py shows a strike's outcome jumping with "
                   "its fraction of the step. This scenario (launch 0.15 s, swings of 0.2 s) also falls "
                   "(loss 1.7e7, 3 touch-downs, not >= 8); issue 6 is open on this")
def test_gait_loss_gradient_through_heel_strikes_matches_central_differences():
    model = nj.load_model("biped")
    prog = walking_program(model)
    base = jax.tree.map(lambda x: jnp.asarray(x, float), hand_set_params(launch_time=0.15, time_in_air=0.2,
                                                                     double_support=0.05))
    space = tuning.ParamSpace(base, [tuning.Bounded(n) for n in NAMES])
    terms = [tuning.Term("speed", target=0.3, scale=0.1), tuning.Term("torso_pitch", scale=0.05),
             tuning.Term("cost_of_transport", scale=1.0), tuning.Term("fall", kind="max", scale=0.1)]
    plain = tuning.Objective(tuning.Scenario(prog, N_STEPS, 1e-3), terms)
    ckpt = tuning.Objective(tuning.Scenario(prog, N_STEPS, 1e-3, checkpoint=50), terms)

    def loss_and_strikes(obj, z):
        r = obj.scenario.run(space.params(z))
        res = jnp.stack([math.sqrt(t.weight) * t.residual(t.metric(r)) for t in obj.terms])
        return jnp.sum(res * res), jnp.sum(r.traj.touchdown).astype(float)

    z0 = space.unconstrained(base)
    E = jnp.eye(3)
    # Forward mode: one jvp per parameter (vmapped), the primal with it.
    fwd = jax.jit(jax.vmap(lambda v, z: jax.jvp(lambda y: loss_and_strikes(plain, y), (z,), (v,)),
                           in_axes=(0, None)))
    (values, strikes), (jf, _) = fwd(E, z0)
    value = float(values[0])
    assert float(strikes[0]) >= 8  # heel and toe slots of at least two heel strikes
    # Reverse mode through the checkpointed rollout: the same numbers.
    jr = jax.jit(jax.grad(lambda z: loss_and_strikes(ckpt, z)[0]))(z0)
    np.testing.assert_allclose(np.asarray(jr), np.asarray(jf), rtol=1e-8)
    # Central differences, step h in each parameter (its own units: s, 1/s^2, m).
    h = 1e-6
    fd = []
    for i in range(3):
        (vp, _), _ = fwd(E, z0 + h * E[i])
        (vm, _), _ = fwd(E, z0 - h * E[i])
        fd.append((float(vp[0]) - float(vm[0])) / (2 * h))
    fd = np.array(fd)
    print("loss", value, "jvp", np.asarray(jf), "fd", fd)
    assert np.all(np.abs(fd) > 1e-4)  # each parameter matters
    np.testing.assert_allclose(np.asarray(jf), fd, rtol=1e-4)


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
