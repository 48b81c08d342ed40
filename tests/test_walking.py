"""The walking algorithm's contact-aware control (HOLD, LIFT) on the biped: honest contact
in the phases that use it. (The walk itself is checked through the CLI, test_walk_cli.)"""

import jax.numpy as jnp
import numpy as np
import pytest

import newtonjax as nj
from controllers.walking import WalkParams, walking_program
from newtonjax._contact import HOLD, OFF, contact_geometry
from newtonjax._kinematics import BodyState, kinematics


@pytest.fixture(scope="module")
def launch():
    """3.5 s of the walk: the 2.5 s weight shift (HOLD on the unloaded points) and the first
    swing (LIFT on the swing foot) and strike."""
    model = nj.load_model("biped")
    prog = walking_program(model)
    p = WalkParams()
    final, traj, machine = prog.rollout(prog.init_state(p), 3500, 1e-3, p)
    return model, prog, traj, np.asarray(machine)[:, 0]


def test_held_points_carry_no_force_and_do_not_move(launch):
    model, _, traj, _ = launch
    mode = np.asarray(traj.contact_mode)
    f = np.asarray(traj.contact_force)
    held = mode == HOLD
    assert held.sum() > 1000  # the weight shift holds unloaded points down
    assert np.abs(f[held]).max() == 0.0
    # A held point stays put: its velocity at the end of the step is (nearly) zero.
    for i in np.nonzero(held.any(1))[0][::200]:
        g = contact_geometry(model, kinematics(model, BodyState(traj.pos[i], traj.quat[i], traj.vel[i], traj.omega[i])))
        v = np.linalg.norm(np.asarray(g.vel), axis=-1)[held[i]]
        assert v.max() < 1e-4


def test_contacts_only_push_inside_the_cone(launch):
    _, _, traj, _ = launch
    f = np.asarray(traj.contact_force)
    fn = f[..., 2]  # flat ground: the normal is +z
    ft = np.linalg.norm(f[..., :2], axis=-1)
    assert fn.min() >= -1e-9
    assert np.max(ft - 0.8 * fn) <= 1e-6
    assert bool(np.all(np.asarray(traj.settled)))


def test_the_swing_foot_lifts_and_strikes(launch):
    model, prog, traj, machine = launch
    names = prog.state_names("walk")
    swing = machine == names.index("SWING")
    assert swing.any() and (machine == names.index("DOUBLE-SUPPORT")).any()
    right = np.asarray(model.contact_bodies[0]) == model.body_index("right_foot")
    mode = np.asarray(traj.contact_mode)
    # The right foot swings first: its heel is off the ground mid-swing, and strikes.
    mid = np.nonzero(swing)[0][len(np.nonzero(swing)[0]) // 2]
    assert np.all(mode[mid, right] == OFF)
    assert np.asarray(traj.touchdown)[:, right].any()
    assert float(jnp.min(traj.pos[:, model.body_index("torso"), 2])) > 1.2  # upright


def test_a_landing_whose_passes_drop_every_support_keeps_the_last_pass_that_pushed(monkeypatch):
    """The crouched gait with `time_in_air` 0.73875 s lands its right foot flat at 3.2406 s.
    In the rest of that step the passes flip a left toe corner between stick and slide,
    and the release-only passes then let the last pushing corner go: nothing pushed, every
    HOLD released, and the figure stepped in free fall with its feet sinking. It blew up
    at 5.52 s, where `time_in_air` 3e-5 s either side walks on. The step now takes the
    last pass whose contacts all pushed (`_events._support_lost`)."""
    import dataclasses

    import jax

    import newtonjax._events as E
    from newtonjax._contact import SLIDE, STICK

    model = nj.load_model("biped")
    prog = walking_program(model)
    p = jax.tree.map(lambda x: jnp.asarray(x, float),
                     dataclasses.replace(WalkParams(), launch_time=2.5, step_length=0.25))
    n = 3240  # the step after it is the landing's

    @jax.jit
    def to_landing(tia, hd):
        q = dataclasses.replace(p, time_in_air=tia, height_drop=hd)
        return prog.rollout(prog.init_state(q), n, 1e-3, q)[0], q

    state, q = to_landing(0.7387455781498913, 0.17128999451512206)
    assert np.all(np.asarray(state.contact_mode)[:4] != OFF)  # the left foot stands
    new, info = jax.jit(lambda s: prog.step(s, 1e-3, q))(state)
    right = np.asarray(model.contact_bodies[0]) == model.body_index("right_foot")
    mode = np.asarray(info.contact_mode)
    fn = np.asarray(info.contact_force)[:, 2]
    assert np.asarray(info.touchdown)[right].all()  # the heel corners land...
    active = (mode == STICK) | (mode == SLIDE)
    assert np.any(active & (fn > 1.0)) and fn.min() >= -1e-9  # ...and the feet still push
    assert np.all(mode != OFF)
    # Without the rule (the passes' own last solution), the same step ends with every
    # contact off: the case the rule is for.
    monkeypatch.setattr(E, "_support_lost", lambda *a: jnp.asarray(False))
    _, old = jax.jit(lambda s: prog.step(s, 1e-3, q))(state)
    assert np.all(np.asarray(old.contact_mode) == OFF)
