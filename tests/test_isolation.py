"""Touch-down isolation's gap function: the per-slot shortcut (each slot's own body moved
to its own fraction of the step) against the general one (the whole figure moved, every
distance computed, the slot's own taken)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import newtonjax as nj
from newtonjax import _events as E
from newtonjax._integrate import advance


@pytest.mark.parametrize("name", ["biped", "bouncing_ball", "resting_box"])
def test_per_slot_gaps_equal_the_whole_figure_gaps(name):
    model = nj.load_model(name)
    assert not model.contact_pairs and not model.edge_body  # the shortcut applies
    rng = np.random.default_rng(3)
    b = nj.init_state(model).bodies
    bodies = nj.BodyState(b.pos, b.quat, b.vel + rng.normal(size=b.vel.shape), b.omega + rng.normal(size=b.omega.shape))
    acc = jnp.asarray(10.0 * rng.normal(size=(model.n_bodies, 6)))
    dt = 1e-3
    slots = jnp.arange(model.n_contacts)
    whole = jax.jit(lambda s: jax.vmap(lambda sk, k: E._distances(model, advance(model, bodies, acc, sk * dt))[k])(s, slots))
    short = jax.jit(E._terrain_gaps(model, bodies, acc, dt))
    ones = jnp.ones(model.n_contacts)
    for _ in range(4):
        s = jnp.asarray(rng.uniform(size=model.n_contacts))
        # The same arithmetic: the same numbers, not merely close ones.
        np.testing.assert_array_equal(np.asarray(short(s)), np.asarray(whole(s)))
        # Their slopes (the Newton steps' and the event time's derivative) agree to rounding.
        _, d_short = jax.jvp(short, (s,), (ones,))
        _, d_whole = jax.jvp(whole, (s,), (ones,))
        np.testing.assert_allclose(np.asarray(d_short), np.asarray(d_whole), rtol=1e-14, atol=1e-18)
