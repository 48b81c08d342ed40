"""`newtonjax walk`, `climb` and `check-gait`; the biped run's outputs; params files; the gait
metrics on synthetic trajectories (issue 5)."""

import dataclasses
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import newtonjax as nj
from controllers.biped_run import (
    ParamsError,
    params_from_json,
    params_to_dict,
    params_to_json,
    parse_push,
    run_walk,
)
from controllers.walking import WalkParams, hand_set_params
from newtonjax._step import Trajectory
from newtonjax_cli import main
from tuning import metrics as M

# --- check-gait on synthetic metrics.json files ---------------------------------------------


def _metrics(**over):
    m = {k: 0.0 for k in M.REQUIRED_KEYS}
    m.update(fell=False, time_to_fall=None, distance=12.0, mean_speed=0.6, steps=30, step_length=0.4, cadence=95.0,
             torso_height_min=1.2, max_tensile_contact_force=0.0, friction_cone_violation=-1e-12, foot_slip=1e-9,
             cost_of_transport=0.4, fall_reason=None, units=dict(M.UNITS))
    m.update(over)
    return m


def _write(tmp_path, data, name="run"):
    d = tmp_path / name
    d.mkdir()
    (d / "metrics.json").write_text(json.dumps(data) if not isinstance(data, str) else data)
    return d


def test_check_gait_passes(tmp_path, capsys):
    d = _write(tmp_path, _metrics())
    rc = main(["check-gait", str(d), "--no-fall", "--min-distance", "5", "--max-foot-slip", "1e-3",
               "--max-max-tensile-contact-force=1e-6", "--min-time-to-fall", "10", "--max_fell", "0"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "all 6 checks passed" in out
    for word in ("metric", "value", "bound", "verdict", "distance", "12 m", ">= 5", "foot_slip", "<= 0.001",
                 "none (no fall)"):
        assert word in out, word


@pytest.mark.parametrize("data,args,bad", [
    (_metrics(fell=True, time_to_fall=3.2, fall_reason="torso tilted"), ["--no-fall"], "fell"),
    (_metrics(), ["--min-distance", "50"], "distance"),
    (_metrics(foot_slip=0.2), ["--max-foot-slip", "1e-3"], "foot_slip"),
    (_metrics(max_tensile_contact_force=0.5), ["--max-max_tensile_contact_force", "1e-6"], "max_tensile_contact_force"),
    (_metrics(cost_of_transport=None), ["--max-cost-of-transport", "1"], "cost_of_transport"),
    (_metrics(fell=True, time_to_fall=3.2), ["--min-time-to-fall", "10"], "time_to_fall"),
    (_metrics(steps=3), ["--min-steps", "10", "--min-distance", "1"], "steps"),
])
def test_check_gait_fails_each_kind(tmp_path, capsys, data, args, bad):
    d = _write(tmp_path, data)
    rc = main(["check-gait", str(d), *args])
    out = capsys.readouterr().out
    assert rc == 1, out
    line = next(ln for ln in out.splitlines() if ln.strip().startswith(bad))
    assert "OUT OF BOUNDS" in line
    assert f"checks failed: {bad}" in out


def test_check_gait_without_bounds_lists_the_metrics(tmp_path, capsys):
    d = _write(tmp_path, _metrics())
    assert main(["check-gait", str(d / "metrics.json")]) == 0
    out = capsys.readouterr().out
    assert "distance" in out and "no bounds given" in out


@pytest.mark.parametrize("content,args,needle", [
    (None, [], "no such file"),
    ("{not json", [], "not valid JSON"),
    ("[1, 2]", [], "not a metrics file"),
    (json.dumps(_metrics()), ["--max-foot-slpi", "1"], "did you mean 'foot_slip'"),
    (json.dumps(_metrics()), ["--max-distance", "far"], "must be a number"),
    (json.dumps(_metrics(fall_reason="x")), ["--max-fall-reason", "1"], "not a number"),
    (json.dumps({"distance": 1.0}), ["--no-fall"], "no metric 'fell'"),
])
def test_check_gait_bad_input_exits_2_naming_the_file(tmp_path, capsys, content, args, needle):
    d = tmp_path / "run"
    d.mkdir()
    if content is not None:
        (d / "metrics.json").write_text(content)
    rc = main(["check-gait", str(d), *args])
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err
    if "--max-distance" not in args:
        assert "metrics.json" in err
    assert "Traceback" not in err


def test_check_gait_bound_without_value(tmp_path, capsys):
    d = _write(tmp_path, _metrics())
    assert main(["check-gait", str(d), "--min-distance"]) == 2
    assert "needs a value" in capsys.readouterr().err


# --- params files ------------------------------------------------------------------------


def test_params_json_round_trip(tmp_path):
    p = WalkParams(step_length=0.3, w_torso=42.0)
    path = tmp_path / "p.json"
    params_to_json(p, path)
    assert params_from_json(path) == p
    partial = tmp_path / "partial.json"
    partial.write_text('{"balance_kp": 7, "time_in_air": 0.5}')
    q = params_from_json(partial)
    assert q.balance_kp == 7.0 and isinstance(q.balance_kp, float) and q.time_in_air == 0.5
    assert q.w_torso == WalkParams().w_torso


@pytest.mark.parametrize("text,needles", [
    ('{"step_lenght": 1.0}', ["unknown parameter 'step_lenght'", "did you mean 'step_length'"]),
    ('{"step_length": "far"}', ["'step_length' must be a finite number"]),
    ('{"step_length": true}', ["'step_length' must be a finite number"]),
    ('{"step_length": 1.0,\n "time_in_air": }', ["not valid JSON", "line 2"]),
    ('[1.0]', ["JSON object"]),
])
def test_params_json_errors_name_the_file_and_key(tmp_path, text, needles):
    path = tmp_path / "bad_params.json"
    path.write_text(text)
    with pytest.raises(ParamsError) as info:
        params_from_json(path)
    msg = str(info.value)
    assert "bad_params.json" in msg
    for n in needles:
        assert n in msg, msg


def test_walk_with_bad_params_exits_2_before_running(tmp_path, capsys):
    path = tmp_path / "p.json"
    path.write_text('{"swing_hieght": 0.1}')
    out = tmp_path / "out"
    rc = main(["walk", "--seconds", "0.1", "--params", str(path), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert "p.json" in err and "swing_hieght" in err and "did you mean 'swing_height'" in err
    assert not out.exists() or not any(out.iterdir())
    assert main(["walk", "--params", str(tmp_path / "missing.json"), "--out", str(out)]) == 2
    assert "missing.json" in capsys.readouterr().err


@pytest.mark.parametrize("args,needle", [
    (["walk", "--push", "1,2,3"], "TIME,FX,FY,FZ,DURATION"),
    (["walk", "--push", "1,a,0,0,0.2"], "must be numbers"),
    (["walk", "--push", "1,0,0,0,-0.2"], "duration"),
    (["walk", "--push", "1,0,0,0,0.2,nose"], "no body 'nose'"),
    (["walk", "--steps", "3"], "--stairs-at"),
    (["walk", "--seconds", "0"], "--seconds"),
    (["climb", "--steps", "0"], "--steps"),
    (["climb", "--rise", "-0.1"], "--rise"),
])
def test_walk_and_climb_option_errors(tmp_path, capsys, args, needle):
    rc = main([*args, "--out", str(tmp_path / "o"), "--no-animation"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert needle in err and "Traceback" not in err


def test_parse_push():
    assert parse_push("5, 0, 300, 0, 0.2") == (5.0, 0.0, 300.0, 0.0, 0.2, "torso")
    assert parse_push("5,10,0,0,0.2,left_thigh")[-1] == "left_thigh"


def test_existing_outputs_need_force(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "metrics.json").write_text("keep me")
    rc = main(["walk", "--seconds", "0.1", "--out", str(out), "--no-animation"])
    assert rc == 2
    assert "--force" in capsys.readouterr().err
    assert (out / "metrics.json").read_text() == "keep me"


# --- gait metrics on synthetic trajectories -------------------------------------------------

T_SYNTH = 401


@pytest.fixture(scope="module")
def biped():
    return nj.load_model("biped")


def _synthetic(model, *, speed=1.0, lift=(), force_z=300.0, drop_from=None):
    """The standing biped translated at `speed`; left foot slots off over `lift` ranges."""
    T, K, N, J = T_SYNTH, model.n_contacts, model.n_bodies, model.n_joints
    t = np.arange(T) * 1e-3
    pos = np.repeat(np.asarray(model.init_pos)[None], T, 0).copy()
    pos[:, :, 0] += speed * t[:, None]
    if drop_from is not None:  # the whole figure sinks from then on
        pos[drop_from:, :, 2] -= np.linspace(0.0, 1.0, T - drop_from)[:, None]
    vel = np.zeros((T, N, 3))
    vel[:, :, 0] = speed
    mode = np.ones((T, K), np.int32)
    sides = np.array([model.body_names[b].split("_")[0] for b in model.contact_bodies[0]])
    for side, a, b in lift:
        mode[a:b, sides == side] = 0
    force = np.zeros((T, K, 3))
    force[1:, :, 2] = force_z
    force[mode == 0] = 0.0
    z = lambda *s: jnp.zeros(s)
    return Trajectory(
        t=jnp.asarray(t), pos=jnp.asarray(pos), quat=jnp.asarray(np.repeat(np.asarray(model.init_quat)[None], T, 0)),
        vel=jnp.asarray(vel), omega=z(T, N, 3), energy=z(T), constraint_error=jnp.full(T, 1e-9), residual=z(T),
        joint_q=z(T, J, 3), joint_wrench=z(T, J, 6), contact_force=jnp.asarray(force),
        contact_mode=jnp.asarray(mode), touchdown=jnp.zeros((T, K), bool), touchdown_time=z(T, K),
        release=jnp.zeros((T, K), bool), settled=jnp.ones(T, bool), event_fired=jnp.zeros((T, 0), bool),
        event_time=z(T, 0))


def test_metrics_count_heel_strikes_and_gait(biped):
    traj = _synthetic(biped, lift=[("left", 50, 150), ("right", 200, 300), ("left", 310, 312)])
    m = M.gait_metrics(biped, traj, np.zeros((T_SYNTH, 1), int), {"walk": ("START", "FALLEN")}, 2.0, run_time=1.0)
    for key in M.REQUIRED_KEYS:
        assert key in m, key
    assert m["fell"] is False and m["time_to_fall"] is None
    # Two strikes (the 2 ms blip is a scuff, not a step), 150 ms apart: 400 steps/min.
    assert m["steps"] == 2 and m["heel_strike_sides"] == ["left", "right"]
    np.testing.assert_allclose(m["heel_strike_times"], [0.150, 0.300])
    np.testing.assert_allclose(m["cadence"], 400.0)
    np.testing.assert_allclose(m["distance"], 0.4, atol=1e-9)
    np.testing.assert_allclose(m["mean_speed"], 1.0, atol=1e-9)
    assert m["max_tensile_contact_force"] <= 0 and m["friction_cone_violation"] <= 0
    assert m["foot_slip"] == pytest.approx(1.0)  # the stuck points move at 1 m/s: slipping
    assert m["steps_per_second"] == pytest.approx(400.0)
    json.dumps(m)


def test_time_in_state_adds_the_steps_own_lengths(biped):
    # With touchdown "end" a touch-down ends its step early and the next one is longer: the
    # record at 0.1 s lies at 0.0996 s. The machine is in state 0 up to it, then in state 1.
    traj = _synthetic(biped)
    traj = dataclasses.replace(traj, t=traj.t.at[100].set(0.0996))
    machine = np.zeros(T_SYNTH, int)
    machine[101:] = 1
    m = M.gait_metrics(biped, traj, machine, ("START", "SWING"), 1.0)
    assert m["time_in_state"]["machine"] == {"START": pytest.approx(0.0996, abs=1e-9), "SWING": pytest.approx(0.3004, abs=1e-9)}


def test_metrics_report_pulls_and_falls(biped):
    traj = _synthetic(biped, force_z=-50.0, drop_from=200)
    m = M.gait_metrics(biped, traj, np.zeros(T_SYNTH, int), ("START", "FALLEN"), 1.0)
    assert m["max_tensile_contact_force"] == pytest.approx(50.0)
    assert m["worst"]["max_tensile_contact_force"] == {"time": 0.001, "at": "left_foot"}
    assert m["fell"] is True and 0.2 < m["time_to_fall"] < 0.4 and "torso COM below" in m["fall_reason"]
    machine = np.zeros(T_SYNTH, int)
    machine[100:] = 1
    m2 = M.gait_metrics(biped, _synthetic(biped), machine, ("START", "FALLEN"), 1.0)
    assert m2["fell"] is True and m2["time_to_fall"] == pytest.approx(0.1) and "FALLEN" in m2["fall_reason"]
    np.testing.assert_allclose(m2["distance"], 0.1, atol=1e-9)  # the walking window ends at the fall


def test_smooth_metrics_are_differentiable(biped):
    traj = _synthetic(biped, drop_from=300)
    fh = 0.7

    def f(dz):
        tr = dataclasses.replace(traj, pos=traj.pos.at[:, :, 2].add(dz))
        return M.soft_fall(biped, tr, fh) + M.soft_time_to_fall(biped, tr, fh) + M.soft_torso_height_min(biped, tr)

    g = jax.jit(jax.grad(f))(0.0)
    assert np.isfinite(g) and g != 0.0
    assert 0.5 < float(M.soft_fall(biped, traj, fh)) <= 1.0
    assert float(M.soft_fall(biped, _synthetic(biped), fh)) < 1e-3


def test_a_blow_up_counts_as_a_fall_in_the_objective(biped):
    # `Program.step` keeps the bodies where they were once a step blows up, and the rollout
    # records a constraint error of inf from then on: an upright figure that stopped
    # simulating must not score as one standing still.
    import types

    import tuning

    traj = _synthetic(biped, speed=0.0)
    T = traj.t.shape[0]
    blown = dataclasses.replace(traj, constraint_error=traj.constraint_error.at[T // 2:].set(jnp.inf))
    params = types.SimpleNamespace(fall_height=jnp.asarray(0.7))
    fine, bad = (tuning.Rollout(biped, tr, None, None, params) for tr in (traj, blown))
    fall, upright = tuning.METRICS["fall"], tuning.METRICS["upright"]
    assert float(fall(fine)) < 1e-3 and float(upright(fine)) > 0.99
    assert float(fall(bad)) > 0.99
    assert float(upright(bad)) == pytest.approx((T // 2 - 1) / (T - 1), abs=0.01)
    # the plain metrics of metrics.json keep their own meaning: no fall by the torso
    assert not bool(jnp.any(M.fallen(biped, blown, 0.7)))


# --- real runs (one compile per process: the runs below share it) ----------------------------

WALK_KEYS = ("t", "pos", "quat", "vel", "omega", "energy", "joint_q", "joint_wrench", "joint_torque",
             "contact_force", "contact_mode", "machine", "machine_names", "machine_state_names",
             "external_force", "pushes", "events")


def test_walk_cli_writes_metrics_and_trajectory(tmp_path, capsys):
    out = tmp_path / "walk"
    rc = main(["walk", "--seconds", "0.3", "--out", str(out), "--no-animation"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    metrics = json.loads((out / "metrics.json").read_text())
    for key in M.REQUIRED_KEYS:
        assert key in metrics, key
    assert isinstance(metrics["fell"], bool)
    assert metrics["n_steps"] == 300
    assert metrics["equation_conflict"] is None and metrics["diverged"] is False
    # Honest contact: never pulls, stays in the cone (solver precision).
    assert metrics["max_tensile_contact_force"] <= 1e-6
    assert metrics["friction_cone_violation"] <= 1e-6
    data = np.load(out / "trajectory.npz")
    for key in WALK_KEYS:
        assert key in data, key
    assert data["t"].shape == (301,) and data["machine"].shape == (301, 1)
    assert data["joint_torque"].shape == (301, 8, 3)
    assert "FALLEN" in list(data["machine_state_names"][0])
    assert (out / "summary.png").stat().st_size > 10_000 and (out / "params.json").exists()
    assert not (out / "walk.gif").exists()
    assert "steps/s" in captured.err  # the progress bar
    for word in ("bodies", "unknowns", "heel strikes", "cadence", "max tensile contact force", "wall time"):
        assert word in captured.out, word
    # The CI gate on it.
    assert main(["check-gait", str(out), "--max-max-tensile-contact-force", "1e-6",
                 "--max-friction-cone-violation", "1e-6", "--max-max-constraint-error", "1e-3"]) == 0


def test_walk_writes_the_animation(tmp_path):
    traj, machine, _ = run_walk(seconds=0.3, out=tmp_path / "w", progress=False, animation_seconds=0.12,
                                fps=25, pushes=())
    gif = tmp_path / "w" / "walk.gif"
    assert gif.stat().st_size > 1000
    from PIL import Image

    assert Image.open(gif).n_frames == 4
    assert machine.shape == (301, 1) and traj.t.shape == (301,)
    # Refuses to overwrite; force does.
    with pytest.raises(nj.OutputExistsError):
        run_walk(seconds=0.3, out=tmp_path / "w", progress=False, animate=False)


def test_walk_command_moves_exactly_as_a_tuning_loss_sees_it(tmp_path):
    # `newtonjax walk --params` must show the motion the tuner scored. A rollout compiled
    # with the parameters folded in as constants rounds differently from the tuning loss's
    # (parameters as inputs), and the walk amplifies rounding at its strikes: with these
    # parameters the two differed from the fourth record on, by up to 4.4e-2 m in a position
    # and 8.3e2 in a joint wrench component within 3 s (2026-12-20), before every rollout
    # took its parameters as inputs.
    import equinox as eqx

    import tuning
    from controllers.biped_run import setup

    _, program = setup()
    base = WalkParams()
    space = tuning.ParamSpace(base, [tuning.Bounded("time_in_air", 0.2, 1.0), tuning.Bounded("step_length", 0.1, 0.5)])
    z = space.unconstrained(base) + 0.01
    params = space.params(z)
    scored = eqx.filter_jit(lambda sp, z: tuning.Scenario(program, 300, 1e-3).run(sp.params(z)).traj)(space, z)
    shown, _, _ = run_walk(seconds=0.3, out=tmp_path / "w", progress=False, animate=False,
                           params={n: float(getattr(params, n)) for n in space.names})
    for name in ("pos", "quat", "vel", "omega", "joint_wrench", "contact_force", "contact_mode"):
        np.testing.assert_array_equal(np.asarray(getattr(shown, name)), np.asarray(getattr(scored, name)), err_msg=name)


@pytest.mark.slow
def test_push_is_recorded(tmp_path):
    _, _, metrics = run_walk(seconds=0.3, out=tmp_path / "p", progress=False, animate=False,
                             pushes=[(0.1, 0.0, 50.0, 0.0, 0.1)])
    assert metrics["pushes"] == [{"time": 0.1, "force": [0.0, 50.0, 0.0], "duration": 0.1, "body": "torso"}]
    data = np.load(tmp_path / "p" / "trajectory.npz")
    f = data["external_force"][:, 0, 1]
    assert f.max() == 50.0 and np.count_nonzero(f) == 100
    np.testing.assert_allclose(data["pushes"], [[0.1, 0.0, 50.0, 0.0, 0.1]])
    # A push's time, force and duration are inputs of the compiled rollout: another push on
    # the same body runs on the same compiled chunk (a bisection over the force compiles once).
    from controllers import biped_run
    before = {k: v[-1] for k, v in biped_run._COMPILED.items()}
    _, _, m2 = run_walk(seconds=0.3, out=tmp_path / "p2", progress=False, animate=False,
                        pushes=[(0.15, -30.0, 0.0, 0.0, 0.05)])
    assert {k: v[-1] for k, v in biped_run._COMPILED.items()} == before
    f2 = np.load(tmp_path / "p2" / "trajectory.npz")["external_force"][:, 0]
    assert f2[:, 0].min() == -30.0 and np.count_nonzero(f2) == 50 and m2["pushes"][0]["time"] == 0.15
    assert not np.array_equal(np.load(tmp_path / "p2" / "trajectory.npz")["pos"], data["pos"])


def test_a_walk_that_blows_up_stops_and_keeps_its_outputs(tmp_path):
    """A 1 MN shove on the torso (not physics gone wrong: a deliberate disturbance far past
    anything the gait can take): the run stops at the first bad step with the step, the
    time and the quantity, writes what went before it, and saves the state before and at
    the fault in fault.npz."""
    from newtonjax._run import DivergenceError

    out = tmp_path / "w"
    with pytest.raises(DivergenceError, match=r"diverged at step 10\d \(t = 0\.10\d+ s\): exploding energy .*torso")\
            as info:
        run_walk(seconds=0.2, out=out, progress=False, animate=False, chunk=200,
                 pushes=[(0.1, 1e6, 0.0, 0.0, 0.05)])
    e = info.value
    assert "fault.npz" in str(e)
    m = json.loads((out / "metrics.json").read_text())
    assert m["diverged"] is True and m["divergence"].startswith(str(e).split(" (the outputs")[0])
    assert e.metrics["diverged"] is True and e.metrics["n_steps"] == m["n_steps"]  # the error carries them too
    data = np.load(out / "trajectory.npz")
    assert data["t"].shape == (e.step,)  # the records before the bad one
    fault = np.load(out / "fault.npz")
    assert str(fault["fault_kind"]) == "energy" and int(fault["fault_step"]) == e.step
    assert fault["t"].shape == (2,) and fault["t"][1] == pytest.approx(e.step * 1e-3)
    assert np.all(np.isfinite(fault["pos"]))  # what blew up is there to look at
    assert fault["energy"][1] > fault["energy"][0] and "torso" in list(fault["fault_bodies"])
    # A second run into the same folder is refused before the work, fault.npz included.
    for name in ("metrics.json", "trajectory.npz", "params.json", "summary.png"):
        (out / name).unlink()
    with pytest.raises(nj.OutputExistsError, match="fault.npz"):
        run_walk(seconds=0.2, out=out, progress=False, animate=False, chunk=200)


def test_walk_defaults_are_the_tuned_gait_and_the_hand_set_file_the_old_defaults():
    # The shipped defaults are the committed tuned gait's, field for field (issue 6: ship the
    # tuned parameters as the defaults only with the figures that justify it, README), and
    # configs/walk_hand_set.json reproduces the defaults the older figures were measured with.
    root = pathlib.Path(__file__).resolve().parent.parent / "configs"
    assert params_to_dict(WalkParams()) == params_to_dict(params_from_json(root / "walk_tuned_time_in_air.json"))
    hand = params_to_dict(params_from_json(root / "walk_hand_set.json"))
    assert hand == params_to_dict(hand_set_params())
    assert (hand["time_in_air"], hand["launch_time"], hand["step_length"]) == (0.5, 1.2, 0.25)
    changed = {k for k, v in hand.items() if v != params_to_dict(WalkParams())[k]}
    assert changed == {"time_in_air", "launch_time", "step_length"}


# Issue 5's CI runs: a 6 s walk and a 3-step climb, checked with check-gait. The pipeline
# tests pass whatever the gait does (a fall or a blow-up is reported, not hidden); the gate
# tests hold the gait to walking (or climbing) without a fall, with honest contact.

HONEST = ["--max-max-tensile-contact-force", "1e-6", "--max-friction-cone-violation", "1e-6",
          "--max-foot-slip", "1e-3", "--max-max-penetration", "1e-6"]


@pytest.fixture(scope="module")
def ci_walk(tmp_path_factory):
    out = tmp_path_factory.mktemp("ci") / "walk"
    return out, main(["walk", "--seconds", "6", "--out", str(out), "--no-animation"])


@pytest.fixture(scope="module")
def ci_climb(tmp_path_factory):
    out = tmp_path_factory.mktemp("ci") / "climb"
    # The staircase 0.4 m ahead, so that the first swing meets it: 20 s climb all three steps.
    return out, main(["climb", "--steps", "3", "--stairs-at", "0.4", "--seconds", "20", "--out", str(out),
                      "--no-animation"])


def _pipeline(out, rc):
    assert rc in (0, 3)  # 3: diverged, the outputs before it written
    m = json.loads((out / "metrics.json").read_text())
    for key in M.REQUIRED_KEYS:
        assert key in m, key
    assert m["diverged"] is (rc == 3)
    assert (out / "trajectory.npz").exists() and (out / "summary.png").exists()
    verdict = main(["check-gait", str(out), "--no-fall", *HONEST])
    assert verdict in (0, 1)
    assert (verdict == 0) == (not m["fell"] and not m["diverged"] and m["max_tensile_contact_force"] <= 1e-6
                              and m["friction_cone_violation"] <= 1e-6 and m["foot_slip"] <= 1e-3
                              and m["max_penetration"] <= 1e-6)
    return m


@pytest.mark.slow
def test_ci_walk_pipeline(ci_walk):
    m = _pipeline(*ci_walk)
    assert m["stairs"] is None and m["n_steps"] <= 6000


@pytest.mark.slow
def test_ci_climb_pipeline(ci_climb):
    m = _pipeline(*ci_climb)
    assert m["stairs"] == {"start": 0.4, "steps": 3, "rise": 0.15, "run": 0.3}
    assert (ci_climb[0] / "climb.gif").exists() is False  # --no-animation


@pytest.mark.slow
def test_ci_walk_gate(ci_walk):
    # The statically balanced gait: 2 s of weight shift, then a step of 0.2 m about every
    # 2.5 s (measured: strikes at 2.60 and 5.16 s). It must not fall, and contact must
    # stay honest.
    out, rc = ci_walk
    assert rc == 0
    assert main(["check-gait", str(out), "--no-fall", "--min-distance", "0.2", "--min-steps", "2", *HONEST]) == 0


@pytest.mark.slow
def test_ci_climb_gate(ci_climb):
    # Up three steps of 0.15 m, one step about every 4.3 s, without falling and with honest
    # contact. The COM climbs 0.45 m with the treads less the 0.14 m crouch it climbs in
    # (height_drop; metrics measure from the upright start): 0.31 m once both feet are on
    # top, 0.16-0.20 m on the second tread.
    out, rc = ci_climb
    assert rc == 0
    assert main(["check-gait", str(out), "--no-fall", "--min-height-gained", "0.28", "--min-steps", "4", *HONEST]) == 0


def test_check_gait_fails_a_diverged_run(tmp_path, capsys):
    d = _write(tmp_path, _metrics(diverged=True, divergence="the simulation diverged at step 3"))
    assert main(["check-gait", str(d), "--min-distance", "1"]) == 1
    out = capsys.readouterr().out
    assert "diverged" in out and "OUT OF BOUNDS" in out


def test_divergence_names_step_body_and_quantity(biped):
    from controllers.biped_run import _divergence, _first_bad

    traj = _synthetic(biped)
    assert _first_bad(traj, 0.1) is None
    bad = dataclasses.replace(traj, vel=traj.vel.at[7, 2, 0].set(jnp.nan))
    k = _first_bad(bad, 0.1)
    assert k == 7
    msg = str(_divergence(biped, bad, k, 1000, 1e-3, None, 0.1))
    assert "step 1007" in msg and "t = 1.0070 s" in msg and "left_shank velocity" in msg
    blown = dataclasses.replace(traj, constraint_error=traj.constraint_error.at[5].set(0.5))
    assert _first_bad(blown, 0.1) == 5
    assert "joint constraint error 0.5" in str(_divergence(biped, blown, 5, 0, 1e-3, None, 0.1))


@pytest.mark.parametrize("args,needle", [
    (["--dt", "0"], "--dt must be positive"),
    (["--strides", "0"], "--strides must be at least 1"),
    (["--max-stride", "-1"], "--max-stride must be positive"),
    (["--max-stride", "0.1"], "skips touch-downs"),
    (["--settle", "-1"], "--settle must be 0 or more"),
    (["--fd-step", "0"], "--fd-step must be positive"),
    (["--perturb=-1e-4"], "--perturb must be positive"),
    (["--return-strides", "0"], "--return-strides must be at least 1"),
])
def test_stability_refuses_bad_options_before_running(tmp_path, capsys, args, needle):
    out = tmp_path / "stab"
    assert main(["stability", *args, "--out", str(out)]) == 2
    assert needle in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())


def test_stability_with_bad_params_exits_2_naming_the_file(tmp_path, capsys):
    path = tmp_path / "p.json"
    path.write_text('{"time_in_ari": 0.5}')
    assert main(["stability", "--params", str(path), "--out", str(tmp_path / "stab")]) == 2
    err = capsys.readouterr().err
    assert "p.json" in err and "time_in_ari" in err and "did you mean 'time_in_air'" in err


def test_stability_report_reads_only_what_stability_json_holds():
    """The report is printed from the saved record (a run's minutes are not lost to a
    printing slip): every figure shows, a lost return stride says where."""
    from newtonjax_cli._tune import stability_report

    data = {"params": "p.json", "side": "right", "stride_time": 5.028, "settle_residuals": [3e-4, 2e-4],
            "fixed_point": "not run (--fixed-point finds it)", "section_dimension": 117,
            "tangent_dimension": 53, "contacts_kept": [4, 5, 6, 7], "off_tangent": 1.5e-9,
            "multipliers_real": [0.93, -0.5, 0.1], "multipliers_imag": [0.2, 0.0, 0.0],
            "spectral_radius": float(abs(0.93 + 0.2j)), "fd_relative_errors": [2e-3], "fd_gains": [0.9],
            "fd_step": 1e-5, "stable": False, "verdict": "not shown: because",
            "return_map": {"perturbation": 1e-4, "distances": [[1e-4, 5e-5, 2e-5], [1e-4, 3e-3]],
                           "lost": [None, 2]},
            "wall_time": 201.0}
    text = stability_report(data, show=2)
    assert "p.json (right foot touch-downs)" in text
    assert "5.028 s" in text and "3.000e-04 -> 2.000e-04" in text
    assert "53 directions (of 117" in text and "4 contact points kept" in text
    assert "0.9513 (inside the unit circle)" in text and "not shown: because" in text and "9.00e-01" in text
    assert "1.00e-04 -> 5.00e-05 -> 2.00e-05; 1.00e-04 -> 3.00e-03 -> no touch-down at stride 2" in text
    assert "+0.93000 +0.20000i" in text and "-0.50000" in text and "+0.10000" not in text  # show=2
    data["spectral_radius"] = 1.2
    assert "1.2000 (NOT inside the unit circle)" in stability_report(data)
    data.update(fd_relative_errors=[None], fd_gains=[None], fd_lost=["-h"])
    assert stability_report(data).count("no touch-down from -h") == 2


def test_stability_verdict_needs_the_map_to_agree_with_its_multipliers():
    from newtonjax_cli._tune import stability_verdict

    ok = ([[1e-4, 1e-6, 2e-7]], [None])
    assert stability_verdict(0.01, [0.02, 0.01], *ok, 1e-4)[0]
    assert not stability_verdict(1.01, [0.02], *ok, 1e-4)[0]
    # Tiny multipliers, but the map jumps (a perturbation changes the contact sequence).
    stable, why = stability_verdict(0.0025, [3.0, 0.5], *ok, 1e-4)
    assert not stable and "not smooth" in why and "direction(s) 1" in why
    stable, why = stability_verdict(0.0025, [0.1], [[1e-4, 47.0]], [2], 1e-4)
    assert not stable and "start(s) 1 not back closer" in why
    assert not stability_verdict(0.0025, [0.1], [[1e-4, 2e-4, 3e-4]], [None], 1e-4)[0]  # drifting away
    stable, why = stability_verdict(0.5, [], [], [], 1e-4)
    assert stable and "alone" in why
    # An FD start lost to the perturbation (no next touch-down): its quotient is None.
    stable, why = stability_verdict(0.0025, [0.1, None], *ok, 1e-4)
    assert not stable and "direction(s) 2 found no next touch-down" in why and "not smooth" not in why


class _LinearStrideMap:
    """A stand-in for `BipedStrideMap`: x -> a x (a fixed point at 0), found unless the
    state is past `lose_at` (a start the map cannot step from)."""

    gain, lose_at = 0.5, np.inf

    def __init__(self, program, params, dt, **kw):
        self.n_max = kw["n_max"]

    def find_template(self, n_strides):
        return "template", True

    def section(self, tmpl):
        return jnp.zeros(4)

    def __call__(self, x, params=None):
        found = jnp.max(jnp.abs(x)) < self.lose_at
        return self.gain * x, {"found": found, "stride_time": jnp.asarray(1.25)}

    def tangent_basis(self, x, contacts=True):
        return np.eye(4)[:, :3]

    def touching_slots(self, x):
        return np.array([1, 2])

    def project(self, x, ref, contacts=True):
        return x


@pytest.mark.parametrize("gain, lose_at, stable", [(0.5, np.inf, True), (1.5, np.inf, False), (0.5, 5e-5, False),
                                                    (0.5, 5e-6, False)])
def test_stability_command_end_to_end_on_a_stand_in_map(tmp_path, capsys, monkeypatch, gain, lose_at, stable):
    """The command's whole flow (template, settle, tangent Jacobian, FD and return checks,
    verdict, files, `--check`) on a linear map instead of the biped's minutes-long one."""
    import controllers.biped_run
    import tuning

    monkeypatch.setattr(controllers.biped_run, "setup", lambda *a, **k: (None, None))
    monkeypatch.setattr(tuning, "BipedStrideMap", type("M", (_LinearStrideMap,), {"gain": gain, "lose_at": lose_at}))
    out = tmp_path / "stab"
    rc = main(["stability", "--out", str(out), "--check", "--return-strides", "3"])
    text = capsys.readouterr().out
    assert rc == (0 if stable else 1)
    data = json.loads((out / "stability.json").read_text())
    assert (out / "multipliers.png").stat().st_size > 0
    assert data["stable"] is stable and data["linear_stable"] is (gain < 1)
    assert data["multipliers_real"] == pytest.approx([gain] * 3) and data["stride_time"] == 1.25
    if lose_at < 1e-5:  # below --fd-step: every FD start's +h side is lost, and the command still reports
        assert data["fd_lost"] == ["+h", "+h"] and data["fd_gains"] == [None, None]
        assert "found no next touch-down" in data["verdict"] and "no touch-down from +h" in text
    else:
        assert data["fd_gains"] == pytest.approx([gain] * 2) and data["fd_lost"] == [None, None]
    assert data["contacts_kept"] == [1, 2]
    assert data["section_dimension"] == 4 and data["tangent_dimension"] == 3
    if lose_at < 1:
        assert data["return_map"]["lost"] == [1, 1] and "not back closer" in data["verdict"]
    else:
        assert data["return_map"]["lost"] == [None, None]
        assert data["return_map"]["distances"][0] == pytest.approx([1e-4 * gain ** k for k in range(4)])
    assert data["verdict"] in text and "2 contact points kept" in text
