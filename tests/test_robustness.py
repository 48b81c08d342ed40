"""Issue 8: bad input, numerical faults and diagnostics (model files through the CLI,
conflicting equations named by the KKT residual, divergence stopped and saved, outputs
written whole or not at all)."""

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import newtonjax as nj
from newtonjax import _diagnose as diag
from newtonjax._output import atomic_path, save_json, save_trajectory
from newtonjax._run import DivergenceError
from newtonjax_cli import EXIT_DIVERGED, EXIT_USAGE, main

from test_model_files import BAD, _bad_meshes, _bad_text

DATA = pathlib.Path(__file__).parent / "data"


# --- malformed model files through the CLI: one line, file/entry/field, exit 2 -------------

@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_bad_model_file_cli(case, tmp_path, capsys):
    name, _, entry, field, part = case
    _bad_meshes(tmp_path)
    model = tmp_path / f"{name}.toml"
    model.write_text(_bad_text(case))
    out = tmp_path / "out.npz"
    assert main(["simulate", str(model), "--seconds", "0.01", "--out", str(out)]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"newtonjax: error: {model}")
    assert "Traceback" not in err and part in err
    if entry is not None:
        assert entry in err
    if field is not None:
        assert f"field '{field}'" in err
    assert not out.exists()


def test_debug_shows_the_exception(tmp_path):
    model = tmp_path / "m.toml"
    model.write_text(_bad_text(BAD[1]))
    with pytest.raises(nj.ModelError, match="expected a number"):
        main(["--debug", "simulate", str(model), "--seconds", "0.01", "--out", str(tmp_path / "o.npz")])


def test_not_utf8_data_file(tmp_path, capsys):
    assert main(["simulate", str(DATA / "bad_latin1.toml"), "--seconds", "0.1",
                 "--out", str(tmp_path / "o.npz")]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert "bad_latin1.toml:4: not UTF-8 text (byte 0xf6 at line 4)" in err


def test_open_mesh_data_file(tmp_path, capsys):
    assert main(["simulate", str(DATA / "bad_open_mesh.toml"), "--seconds", "0.1",
                 "--out", str(tmp_path / "o.npz")]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert "bad_open_mesh.toml:6, bodies[0] 'lid', field 'shape.file': mesh file" in err
    assert "open_box.stl' is not watertight" in err


# --- conflicting and over-constrained equations, named at run time -------------------------

@pytest.fixture(scope="module")
def pendulum_eqs():
    model = nj.load_model("pendulum")
    es = nj.EquationSystem(model)
    es.add_pd("swing_to_a", nj.JointAngle("pivot"), target=[0.5], horizon=0.5)
    es.add_pd("swing_to_b", nj.JointAngle("pivot"), target=[-0.3], horizon=0.5)
    es.add_pd("swing_to_a_again", nj.JointAngle("pivot"), target=[0.5], horizon=0.5)
    es.add_pd("hold_tip", nj.Point("rod", (0.0, 0.0, -0.5)), target=[0.0, 0.0, -1.0], horizon=0.5)
    return model, es.build()


def _run(model, eqs, state, n=50):
    # One compiled rollout serves every test here: masks are state, dt an array.
    return nj.rollout(model, state, n, jnp.asarray(1e-3), equations=eqs)


def test_consistent_equations_pass(pendulum_eqs):
    model, eqs = pendulum_eqs
    # Two copies of one equation are redundant rows, but consistent: no fault.
    for active in (["swing_to_a"], ["swing_to_a", "swing_to_a_again"]):
        _, traj = _run(model, eqs, nj.init_state(model, eqs, active=active))
        status = diag.rollout_status(model, traj)
        assert int(status.code) == diag.OK and int(status.record) == -1
        assert float(jnp.max(traj.residual)) < 1e-6
        assert diag.explain(model, traj, status, equations=eqs) is None
    # The pendulum does swing towards the target (the equation acts).
    assert float(traj.joint_q[-1, 0, 0]) > float(traj.joint_q[0, 0, 0]) + 1e-3


def test_conflicting_targets_are_named_with_the_time(pendulum_eqs):
    model, eqs = pendulum_eqs
    state = nj.init_state(model, eqs, active=["swing_to_a"])
    state, traj = _run(model, eqs, state)
    assert bool(diag.rollout_status(model, traj).ok)
    # At t = 0.05 s a second target for the same joint angle is switched on.
    state = nj.set_active(state, eqs, "swing_to_b")
    _, traj = _run(model, eqs, state)
    status = diag.rollout_status(model, traj)
    assert int(status.code) == diag.RESIDUAL and int(status.record) == 1
    fault = diag.explain(model, traj, status, equations=eqs, state=state)
    assert fault.kind == "residual" and fault.step == 1
    assert set(fault.equations) == {"swing_to_a", "swing_to_b"}
    assert "t = 0.0500 s" in fault.message and "swing_to_b" in fault.message
    assert fault.value > 1.0  # 0.8 rad apart over a 0.5 s horizon: not a rounding residual
    # The least-squares compromise of two rows J x = a, J x = b leaves |a - b| / 2 on each:
    # the PD right-hand sides differ by (0.5 - (-0.3)) / tau^2 (the rate terms cancel). The
    # constraint-force mixing splits it unevenly by ~1e-5 relative.
    rows = diag.equation_residuals(model, eqs, state, dt=1e-3)
    top = {name: r for kind, name, r, _ in rows if kind == "equation" and r > 1e-3}
    tau = nj._equations.FIGURE3_FACTOR * 0.5
    assert set(top) == {"swing_to_a", "swing_to_b"}
    for r in top.values():
        assert r == pytest.approx(0.4 / tau**2, rel=1e-4)


def test_over_constrained_point_names_the_joint_and_the_equation(pendulum_eqs):
    """Three rows on a one-degree-of-freedom figure: the hinge and the equation conflict."""
    model, eqs = pendulum_eqs
    state = nj.init_state(model, eqs, active=["hold_tip"])
    _, traj = _run(model, eqs, state)
    status = diag.rollout_status(model, traj)
    assert int(status.code) == diag.RESIDUAL
    fault = diag.explain(model, traj, status, equations=eqs, state=state)
    assert fault.equations == ("hold_tip",) and fault.joints == ("pivot",)
    assert "equation 'hold_tip'" in fault.message and "joint 'pivot'" in fault.message


def test_program_conflict_is_named_with_the_machine_time():
    """A control algorithm whose transition adds a second, different target for the elbow
    while the first still holds: the conflict is found at the transition's step and named
    by the algorithm's own equation names, after replaying the machines to that instant."""
    import controllers as C

    arm_model = nj.load_model("planar_arm")
    ctl = C.Controller(arm_model)
    arm = ctl.machine("arm", initial="START")
    arm.transition("START", "HOLD", C.TRUE, [C.add_equation(C.set_angle_with_pd("elbow-hold", "elbow"),
                                                            target=[0.0], horizon=0.5)])
    arm.transition("HOLD", "BEND", C.after(0.02), [C.add_equation(C.set_angle_with_pd("elbow-bend", "elbow"),
                                                                   target=[0.6], horizon=0.5)])
    arm.transition("BEND", "RELAX", C.after(0.02), [C.remove_equation("elbow-bend")])
    program = ctl.build()
    state = program.init_state()
    _, traj, machine = program.rollout(state, 60, 1e-3)
    status = diag.rollout_status(arm_model, traj)
    assert int(status.code) == diag.RESIDUAL
    k = int(status.record)
    # The fault is the first step solved in BEND, and only BEND's steps are faulty.
    bend = program.state_names("arm").index("BEND")
    assert int(machine[k - 1, 0]) != bend and int(machine[k, 0]) == bend
    assert np.all(np.asarray(traj.residual)[np.asarray(machine[:, 0]) != bend][1:] < 1e-6)
    fault = C.explain_rollout(program, state, traj, status=status)
    assert fault.kind == "residual" and fault.step == k
    assert set(fault.equations) == {"elbow-hold", "elbow-bend"}
    assert f"t = {float(traj.t[k - 1]):.4f} s" in fault.message
    # Without the replay the initial masks (nothing switched on) cannot name anything.
    blind = diag.explain(arm_model, traj, status, equations=program.equations)
    assert blind.equations == ()
    # A chunk of a longer rollout reports whole-rollout step numbers.
    shifted = C.explain_rollout(program, state, traj, status=status, start_step=1000)
    assert shifted.step == k + 1000 and f"step {k + 1000}" in shifted.message


def _arm_program(build):
    """A control algorithm on the planar arm: `build(C, machine)` adds its transitions."""
    import controllers as C

    ctl = C.Controller(nj.load_model("planar_arm"))
    build(C, ctl.machine("arm", initial="START"))
    return ctl.build()


def test_chunked_program_run_stops_on_exploding_energy():
    """`rollout_chunks` (what `newtonjax walk` runs) stops when the energy explodes, before
    any speed limit: a shoulder PD to a target 100 turns away spins the arm up."""
    from controllers.biped_run import rollout_chunks

    def spin(horizon):
        def build(C, arm):
            arm.transition("START", "SPIN", C.TRUE, [C.add_equation(C.set_angle_with_pd("spin", "shoulder"),
                                                                     target=[600.0], horizon=horizon)])
        return _arm_program(build)

    with pytest.raises(DivergenceError, match=r"diverged at step \d+ \(t = .*\): exploding energy .* J "
                                                 r"\(limit .* J\); largest kinetic energies: lower") as info:
        rollout_chunks(spin(2.0), None, 400, 1e-3, chunk=100)
    e = info.value
    assert e.step > 1 and e.trajectory.t.shape[0] == e.step  # the records before the bad one are kept
    # The speeds were still well inside the controllers' blow-up guard: energy tripped first.
    assert float(np.abs(np.asarray(e.trajectory.vel)).max()) < 100.0
    # A horizon of 0.05 s asks for 1e5 rad/s^2 at once: the guard stops the first step, and
    # the message says it was the guard (not a joint coming apart).
    with pytest.raises(DivergenceError, match=r"at step 1 .*the controllers' blow-up guard stopped the step"):
        rollout_chunks(spin(0.05), None, 400, 1e-3, chunk=100)


def test_chunked_program_run_reports_a_conflict_and_goes_on():
    """A conflict in the third chunk is named with whole-rollout step numbers and the
    algorithm's equation names; the run completes (only the report says it)."""
    from controllers.biped_run import rollout_chunks

    def build(C, arm):
        arm.transition("START", "HOLD", C.TRUE, [C.add_equation(C.set_angle_with_pd("elbow-hold", "elbow"),
                                                                 target=[0.0], horizon=0.5)])
        arm.transition("HOLD", "BEND", C.after(0.25), [C.add_equation(C.set_angle_with_pd("elbow-bend", "elbow"),
                                                                       target=[0.6], horizon=0.5)])
        arm.transition("BEND", "RELAX", C.after(0.02), [C.remove_equation("elbow-bend")])

    warnings = []
    traj, machine, stats = rollout_chunks(_arm_program(build), None, 400, 1e-3, chunk=100, warn=warnings.append)
    assert traj.t.shape == (401,)
    c = stats["conflict"]
    assert 250 <= c["step"] <= 252 and set(c["equations"]) == {"elbow-hold", "elbow-bend"}
    assert c["residual"] > 1.0 and c["steps_over_limit"] == 20
    assert f"step {c['step']} " in c["message"] and warnings == [c["message"]]
    assert float(np.asarray(traj.residual)[c["step"]]) == pytest.approx(c["residual"])


def test_status_under_jit(pendulum_eqs):
    model, eqs = pendulum_eqs
    _, traj = _run(model, eqs, nj.init_state(model, eqs, active=["swing_to_a", "swing_to_b"]))
    eager = diag.rollout_status(model, traj)
    jitted = jax.jit(lambda m, tr: diag.rollout_status(m, tr))(model, traj)
    assert int(jitted.code) == int(eager.code) == diag.RESIDUAL
    assert int(jitted.record) == int(eager.record) == 1


# --- divergence: stopped, named, saved --------------------------------------------------------

@pytest.fixture(scope="module")
def stiff():
    model = nj.load_model(DATA / "stiff_slider.toml")
    return model, nj.init_state(model)


def test_exploding_energy_stops_the_run(stiff, tmp_path):
    model, state = stiff
    final, traj, stats, fault = diag.simulate_checked(model, state, 1.0, 1e-3)
    assert fault is not None and fault.kind == "energy"
    k = fault.step
    e = np.asarray(traj.energy)
    assert len(e) == k + 1 and stats["n_steps"] == k  # stopped at the fault
    limit = e[0] + diag.ENERGY_GROWTH * float(diag.energy_scale(model, e[0]))
    assert e[k] > limit >= e[k - 1] and fault.limit == pytest.approx(limit)
    assert fault.time == pytest.approx(k * 1e-3) and fault.bodies == ("block",)
    assert f"step {k} (t = {k * 1e-3:.4f} s)" in fault.message and "exploding energy" in fault.message
    assert np.isfinite(np.asarray(final.bodies.pos)).all()  # the state handed back is usable
    saved = diag.save_fault_state(tmp_path / "fault.npz", model, traj, fault)
    data = np.load(saved)
    assert str(data["fault_kind"]) == "energy" and int(data["fault_step"]) == k
    np.testing.assert_array_equal(data["pos"], np.asarray(traj.pos)[k - 1: k + 1])
    assert list(data["fault_bodies"]) == ["block"] and "exploding" in str(data["fault_message"])
    with pytest.raises(nj.OutputExistsError):
        diag.save_fault_state(saved, model, traj, fault)


def test_non_finite_is_found_when_the_other_checks_are_off(stiff):
    model, state = stiff
    _, traj, _, fault = diag.simulate_checked(model, state, 1.0, 1e-3, energy_growth=None,
                                              constraint_limit=None, residual_limit=None)
    assert fault.kind == "non-finite"
    k = fault.step
    state_k = [np.asarray(a)[k] for a in (traj.pos, traj.quat, traj.vel, traj.omega)]
    assert not all(np.isfinite(a).all() for a in state_k)
    assert all(np.isfinite(np.asarray(a)[:k]).all() for a in (traj.pos, traj.quat, traj.vel, traj.omega))
    # x 7.9 a step from ~1e-5 m: the float64 range (1e308) is left after ~340 steps.
    assert 250 < k < 450
    assert fault.bodies == ("block",) and "non-finite block" in fault.message


def test_constraint_error_names_the_joint(stiff):
    """A record whose block has come off its rail by 0.3 m (as a blown-up step leaves it)."""
    model, state = stiff
    _, traj, _, _ = diag.simulate_checked(model, state, 1.0, 1e-3)  # the compiled run above
    pos = traj.pos.at[2, 0, 0].add(0.3)  # across the (vertical) rail
    err = traj.constraint_error.at[2].set(0.3)
    import equinox as eqx

    bad = eqx.tree_at(lambda t: (t.pos, t.constraint_error), traj, (pos, err))
    fault = diag.explain(model, bad)
    assert fault.kind == "constraint" and fault.step == 2 and fault.joints == ("rail",)
    assert "joint 'rail' (world - block) is off by 0.3" in fault.message
    # `controllers.Program.step` records a step it stopped (a body past MAX_SPEED...) as inf.
    flagged = eqx.tree_at(lambda t: t.constraint_error, traj, traj.constraint_error.at[3].set(jnp.inf))
    fault = diag.explain(model, flagged)
    assert fault.kind == "constraint" and fault.step == 3 and "flagged the step as blown up" in fault.message


def test_cli_divergence_exits_3_and_saves_the_state(tmp_path, capsys):
    out = tmp_path / "run.npz"
    rc = main(["simulate", str(DATA / "stiff_slider.toml"), "--seconds", "1", "--out", str(out)])
    assert rc == EXIT_DIVERGED
    err = capsys.readouterr().err
    assert "Traceback" not in err and "exploding energy" in err and "block" in err
    fault = np.load(tmp_path / "run.fault.npz")
    k = int(fault["fault_step"])
    assert f"at step {k} " in err and str(tmp_path / "run.fault.npz") in err
    assert len(np.load(out)["t"]) == k + 1  # the trajectory up to the fault
    # Run again: the outputs exist, nothing is overwritten without --force.
    before = out.read_bytes()
    assert main(["simulate", str(DATA / "stiff_slider.toml"), "--seconds", "1", "--out", str(out)]) == EXIT_USAGE
    assert out.read_bytes() == before and "--force" in capsys.readouterr().err


# --- outputs: whole or not at all, never overwritten without force ----------------------------

def test_failed_write_keeps_the_old_file_and_leaves_no_temporary(stiff, tmp_path, monkeypatch):
    model, state = stiff
    _, traj, _, _ = diag.simulate_checked(model, state, 1.0, 1e-3)  # the compiled run above
    out = tmp_path / "t.npz"
    out.write_bytes(b"old results")

    def half_written(f, **arrays):
        f.write(b"PK\x03\x04 half")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", half_written)
    with pytest.raises(OSError, match="disk full"):
        save_trajectory(out, model, traj, force=True)
    assert out.read_bytes() == b"old results"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.npz"]


def test_writers_refuse_to_overwrite(tmp_path):
    spec = nj.load_model_spec(nj.example_path("pendulum"))
    model = nj.load_model("pendulum")
    _, traj = nj.rollout(model, nj.init_state(model), 5, 1e-3)
    for write in (lambda p, **kw: save_json(p, {"a": 1}, **kw),
                  lambda p, **kw: nj.dump_model_spec(spec, p, **kw),
                  lambda p, **kw: nj.plot_trajectory(model, traj, p, **kw)):
        path = tmp_path / "x"
        path.write_text("keep")
        with pytest.raises(nj.OutputExistsError, match="--force"):
            write(path)
        assert path.read_text() == "keep"
        write(path, force=True)
        assert path.read_bytes() != b"keep"
        assert [q.name for q in tmp_path.iterdir()] == ["x"]  # no temporary left beside it
        path.unlink()
    assert json.loads(save_json(tmp_path / "j.json", {"b": 2}).read_text()) == {"b": 2}
    assert nj.load_model_spec(nj.dump_model_spec(spec, tmp_path / "m.toml")).name == "pendulum"


def test_atomic_path_keeps_mode_and_cleans_up(tmp_path):
    path = tmp_path / "a.txt"
    with pytest.raises(RuntimeError):
        with atomic_path(path) as tmp:
            tmp.write_text("partial")
            raise RuntimeError("interrupted")
    assert not path.exists() and list(tmp_path.iterdir()) == []
    with atomic_path(path) as tmp:
        tmp.write_text("whole")
    assert path.read_text() == "whole" and path.stat().st_mode & 0o777 != 0o600


def test_cli_plot_is_refused_before_the_work(tmp_path, capsys):
    plot = tmp_path / "p.png"
    plot.write_bytes(b"old plot")
    rc = main(["simulate", "pendulum", "--seconds", "0.01", "--out", str(tmp_path / "o.npz"), "--plot", str(plot)])
    assert rc == EXIT_USAGE and plot.read_bytes() == b"old plot"
    assert not (tmp_path / "o.npz").exists() and "--force" in capsys.readouterr().err


@pytest.mark.parametrize("args, needle", [
    (["--seconds", "nan"], "--seconds must be positive, got nan"),
    (["--seconds", "-1"], "--seconds must be positive, got -1.0"),
    (["--seconds", "1", "--dt", "nan"], "--dt must be positive, got nan"),
    (["--seconds", "1", "--dt", "0"], "--dt must be positive, got 0.0"),
])
def test_cli_bad_numbers(args, needle, tmp_path, capsys):
    assert main(["simulate", "pendulum", *args, "--out", str(tmp_path / "o.npz")]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "o.npz").exists()
