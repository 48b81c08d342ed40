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
from controllers.walking import WalkParams, walking_program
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


@pytest.mark.xfail(run=False, reason="not yet passing: notebook 04 measured AD against central differences through "
                   "the walking rollout and they disagree (the metric jumps where step-quantised contact-mode and "
                   "transition decisions move); issue 6 is open on this")
def test_gait_loss_gradient_through_heel_strikes_matches_central_differences():
    model = nj.load_model("biped")
    prog = walking_program(model)
    base = jax.tree.map(lambda x: jnp.asarray(x, float), WalkParams(launch_time=0.15, time_in_air=0.2,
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
