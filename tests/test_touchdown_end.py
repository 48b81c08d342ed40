"""`touchdown = "end"`: a contact step that ends at its touch-down, the next one lengthened
to the time grid (`newtonjax._events.contact_step`)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import newtonjax as nj
from newtonjax._diagnose import step_length
from newtonjax._events import event_log
from helpers import G, ball_spec, bounce_height
from mujoco_helpers import tree_specs

DT = 1e-3


def test_the_step_ends_at_the_touch_down_and_the_next_one_ends_on_the_grid():
    h, e = 1.0, 0.5
    model = nj.build_model(ball_spec(h, e, touchdown="end"))
    final, tr = nj.rollout(model, nj.init_state(model), 1500, DT)
    t = np.asarray(tr.t)
    td = np.asarray(tr.touchdown).any(1)
    t1 = np.sqrt(2 * h / G)
    want = [t1 * (1 + 2 * sum(e**j for j in range(1, k))) for k in range(1, 4)]
    got = [x["time"] for x in event_log(model, tr) if x["kind"] == "touchdown"][:3]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    # The touch-down steps' records are at the touch-downs; every other record is on the grid,
    # and the rollout covers its 1500 steps of dt.
    k_td = np.nonzero(td)[0]
    np.testing.assert_allclose(t[k_td[:3]], want, rtol=0, atol=1e-9)
    grid = np.arange(len(t)) * DT
    np.testing.assert_allclose(t[~td], grid[~td], rtol=0, atol=1e-12)
    assert abs(float(final.t) - 1500 * DT) < 1e-12 and float(final.t_gap) == 0.0
    # (The ball's last touch-downs, its bounces under BOUNCE_SPEED, are impacts at a step's
    # start, and those steps are finished: their records are on the grid.)
    assert np.all(t[k_td[:3]] < grid[k_td[:3]] - 1e-9), "a touch-down record on the grid: the step was finished"
    assert np.all(np.diff(t) > 0)
    # The diagnostics' step length (`_diagnose.step_length`, what a fault's re-assembly
    # solves for) is the step each record after one took, a touch-down's step aside (its
    # record comes before the end it was solved for).
    after = np.nonzero(~td[1:])[0] + 1
    lengths = [step_length(float(t[i - 1]), DT) for i in after]
    np.testing.assert_allclose(lengths, np.diff(t)[after - 1], rtol=0, atol=1e-12)
    assert max(lengths) > 1.5 * DT  # the steps after the touch-downs are among them
    # Right after the impact the record holds the bounce: upward at e times the impact speed.
    v_in = np.sqrt(2 * G * h)
    assert abs(float(tr.vel[k_td[0], 0, 2]) - e * v_in) < 1e-9
    # Apex heights e^(2k) h, from the first record after each bounce.
    z, vz = np.asarray(tr.pos[:, 0, 2]) - 0.1, np.asarray(tr.vel[:, 0, 2])
    for k, i in enumerate(k_td[:2], start=1):
        apex = z[i + 1] + vz[i + 1] ** 2 / (2 * G)
        assert abs(apex - e ** (2 * k) * h) < 1e-9, (k, apex)


def test_the_bounce_height_gradient_through_the_shortened_step_is_the_analytic_one():
    # z(T) after the first bounce, as in test_contact's gradient test: the touch-down's time
    # now sets the lengths of two steps, and its derivative must come through both.
    T = 0.6
    base = nj.build_model(ball_spec(1.0, 0.5, touchdown="end"))
    st0 = nj.init_state(base)

    def height(h, e):
        m = dataclasses.replace(base, contact_restitution=jnp.array([e]))
        st = dataclasses.replace(st0, bodies=dataclasses.replace(st0.bodies, pos=st0.bodies.pos.at[0, 2].set(h + 0.1)))
        fin, _ = nj.rollout(m, st, int(round(T / DT)), DT)
        return fin.bodies.pos[0, 2] - 0.1

    h, e = 1.0, 0.5
    z_want, dz_dh, dz_de = bounce_height(h, e, T)
    assert abs(float(height(h, e)) - z_want) < 1e-9
    gh, ge = jax.grad(height, argnums=(0, 1))(h, e)
    fh, fe = jax.jacfwd(height, argnums=(0, 1))(h, e)
    assert abs(float(gh) - dz_dh) < 1e-6 * abs(dz_dh) and abs(float(ge) - dz_de) < 1e-6 * abs(dz_de)
    assert abs(float(fh) - float(gh)) < 1e-8 * abs(float(gh)) and abs(float(fe) - float(ge)) < 1e-8 * abs(float(ge))


def _collapsing_tree(touchdown):
    """`benchmarks/contact.py`'s soles scene: the passive biped-size tree from rest, 4 points
    on each sole's corners, a floor through the lowest."""
    return nj.build_model(dataclasses.replace(tree_specs()[1], touchdown=touchdown))


@pytest.fixture(scope="module")
def collapses():
    out = {}
    for mode in ("finish", "end"):
        model = _collapsing_tree(mode)
        _, tr = nj.rollout(model, nj.init_state(model), 1200, DT)
        out[mode] = tr
    return out


def test_a_collapsing_tree_gains_no_energy_when_steps_end_at_their_touch_downs(collapses):
    # Passive joints and plastic contact: the energy may only fall. Finishing each step
    # after its impact on its own (the default) gains energy in this scene; ending the step
    # there does not (2026-12-22, 2 s of it: 1.7 kJ above the start against none, and 2.3 kJ
    # against 0.85 J in one step).
    tr = collapses["end"]
    E = np.asarray(tr.energy)
    t = np.asarray(tr.t)
    assert np.all(np.isfinite(E))
    assert abs(t[-1] - 1200 * DT) < 1e-12
    assert int(np.asarray(tr.touchdown).any(1).sum()) >= 20  # the feet land and land again
    print("end: energy above start", (E - E[0]).max(), "largest one-step gain", np.diff(E).max())
    assert (E - E[0]).max() <= 1e-9 * E[0]
    assert np.diff(E).max() < 2.0
    Ef = np.asarray(collapses["finish"].energy)
    print("finish: energy above start", (Ef - Ef[0]).max(), "largest one-step gain", np.diff(Ef).max())
    assert np.diff(Ef).max() > 100.0  # the scene does test it: the default finish gains here


def test_touchdown_end_is_read_from_the_model_file_and_written_back(tmp_path):
    spec = nj.load_model_spec(nj.example_path("bouncing_ball"))
    assert spec.touchdown == "finish"
    path = tmp_path / "ball_end.toml"
    path.write_text(nj.dumps_model_spec(dataclasses.replace(spec, touchdown="end")))
    again = nj.load_model_spec(path)
    assert again.touchdown == "end" and nj.build_model(again).touchdown == "end"


def test_the_walk_setup_builds_the_biped_with_the_touchdown_asked():
    from controllers.biped_run import setup

    model, _ = setup(touchdown="end")
    assert model.touchdown == "end" and setup()[0].touchdown == "finish"
    with pytest.raises(ValueError, match="touchdown must be one of 'finish', 'end', not 'stop'"):
        setup(touchdown="stop")
