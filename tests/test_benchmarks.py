"""The benchmark harness's plumbing (issue 9): `benchmarks/run.py --smoke` end to end on one
scene, the MuJoCo translation of our contact scenes, the paired-ratio timing and the
report's target verdicts. The timings themselves are not asserted (the machine is shared)."""

import importlib.util
import json
import os
import pathlib
import sys

import mujoco
import numpy as np
import pytest

import newtonjax as nj

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def run():
    return _load("bench_run", ROOT / "benchmarks" / "run.py")


def test_interleave_pairs_ratios_per_round(run):
    common = run.common
    times = {"a": iter([9.0, 1.0, 2.0, 3.0]), "b": iter([9.0, 2.0, 4.0, 12.0])}
    cases = {k: common.Case(lambda k=k: next(times[k]), work=10) for k in times}
    out = common.interleave(cases, repeats=3, peer="a")
    assert out["b"]["median_s"] == 4.0 and out["b"]["min_s"] == 2.0 and out["b"]["max_s"] == 12.0
    assert out["b"]["compile_s"] == 5.0  # the first call less the median
    assert out["b"]["rate"] == 10 / 4.0
    # Paired per round: 2/1, 4/2, 12/3 -> median 2, min 2, max 4 (not 4 / 2 of the medians).
    assert (out["b"]["ratio_vs_peer"], out["b"]["ratio_vs_peer_min"], out["b"]["ratio_vs_peer_max"]) == (2.0, 2.0, 4.0)
    assert out["a"]["ratio_vs_peer"] == 1.0


def test_contact_points_become_spheres_resting_on_their_points(run):
    spec = nj.load_model_spec(nj.example_path("biped"))
    m = run.common.mujoco_spec_with_contact(spec, 1e-3).compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    model = nj.build_model(spec)
    # Masses survive (the geoms carry none), and every contact point is one small sphere.
    np.testing.assert_allclose(m.body_mass[1:].sum(), sum(b.mass for b in spec.bodies), rtol=1e-12)
    spheres = [g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE]
    assert len(spheres) == model.n_contacts == 8
    lowest = np.sort(d.geom_xpos[spheres, 2] - m.geom_size[spheres, 0])
    pos, quat = np.asarray(model.init_pos), np.asarray(model.init_quat)
    body, local = np.asarray(model.contact_body), np.asarray(model.contact_local)
    from mujoco_helpers import quat_to_matrix
    ours = np.sort([pos[b, 2] + (quat_to_matrix(quat[b]) @ p)[2] for b, p in zip(body, local)])
    np.testing.assert_allclose(lowest, ours, atol=1e-12)
    # Only contact geoms and the floor collide, and not with each other.
    plane = [g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE]
    assert len(plane) == 1 and m.geom_conaffinity[plane[0]] == 1 and m.geom_contype[plane[0]] == 0
    assert all(m.geom_contype[g] == 1 and m.geom_conaffinity[g] == 0 for g in spheres)
    assert not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT


def test_ball_restitution_is_a_damping_ratio(run):
    spec = nj.load_model_spec(nj.example_path("bouncing_ball"))
    m = run.common.mujoco_spec_with_contact(spec, 1e-3).compile()
    e = spec.bodies[0].restitution
    zeta = -np.log(e) / np.sqrt(np.pi**2 + np.log(e) ** 2)
    np.testing.assert_allclose(m.geom_solref[:, 1], zeta, rtol=1e-12)
    assert m.geom_type[1] == mujoco.mjtGeom.mjGEOM_SPHERE and m.geom_size[1, 0] == spec.bodies[0].shape.radius


def test_smoke_run_writes_results_and_table(run, tmp_path):
    js, md = tmp_path / "r.json", tmp_path / "r.md"
    res = run.main(["--smoke", "--scenes", "bouncing_ball", "--json", str(js), "--md", str(md)])
    assert not res["errors"], res["errors"]
    saved = json.loads(js.read_text())
    assert saved["config"]["mode"] == "smoke" and saved["meta"]["cpu_model"]
    assert saved["meta"]["versions"]["jax"] and saved["meta"]["versions"]["mujoco"] == mujoco.__version__
    sc = saved["scenes"]["bouncing_ball"]
    assert sc["n_contacts"] == 1 and set(sc["engines"]) >= {"newtonjax", "mujoco mj_step loop"}
    for eng, r in sc["engines"].items():
        assert r["steps"] == 20 and r["run_min_s"] <= r["run_s"] <= r["run_max_s"], eng
        assert r["steps_per_s_min"] <= r["steps_per_s"] <= r["steps_per_s_max"]
        if eng != "newtonjax":
            assert 0 < r["newtonjax_over_this_min"] <= r["newtonjax_over_this"] <= r["newtonjax_over_this_max"]
    # The timed rollouts did what the scene says: the ball is falling (20 ms: 2 mm) in both.
    ch = sc["checks"]
    assert ch["newtonjax_finite"]
    z0 = 1.1 - 0.5 * 9.81 * 0.02**2
    assert abs(ch["newtonjax_final_z0"] - z0) < 1e-4 and abs(ch["mujoco_final_z0"] - z0) < 1e-4
    text = md.read_text()
    assert "--smoke run" in text and "| bouncing_ball | 1 | 1 | 20 | newtonjax |" in text


def test_targets_and_markdown_from_results(run):
    res = {"scenes": {"tree9": {"n_bodies": 9, "n_contacts": 0, "engines": {
        "newtonjax": {"steps": 10, "compile_s": 1.0, "steps_per_s": 100.0, "steps_per_s_min": 90.0,
                      "steps_per_s_max": 110.0, "us_per_step": 1e4},
        "mujoco mj_step loop": {"steps": 10, "compile_s": 0.0, "steps_per_s": 600.0, "steps_per_s_min": 500.0,
                                "steps_per_s_max": 700.0, "us_per_step": 1e3, "newtonjax_over_this": 6.0,
                                "newtonjax_over_this_min": 5.5, "newtonjax_over_this_max": 7.0},
        "mjx (CPU)": {"steps": 10, "compile_s": 9.0, "steps_per_s": 50.0, "steps_per_s_min": 40.0,
                      "steps_per_s_max": 60.0, "us_per_step": 2e4, "newtonjax_over_this": 0.5,
                      "newtonjax_over_this_min": 0.4, "newtonjax_over_this_max": 0.6}}}}}
    t = run.targets(res)
    assert t["tree9_vs_mujoco_c"]["measured"] == 6.0 and not t["tree9_vs_mujoco_c"]["met"]
    assert t["tree9_vs_mjx"]["met"] and "walking_20s_wall_s" not in t
    res.update(targets=t, load_average_end=[0.0, 0.0, 0.0], config={"mode": "quick", "repeats": 3},
               meta={"date": "d", "cpu_model": "cpu", "cpu_count": 2, "usable_cores": 2, "load_average": [1.0] * 3,
                     "versions": {"jax": "x"}, "git_commit": "c"})
    text = run.markdown(res)
    assert "**--quick run**" in text
    assert "| passive tree within 5x of MuJoCo C per step (mj_step loop) | 6 | no |" in text
    assert "| tree9 | 9 | 0 | 10 | mjx (CPU) | 9 | 50 [40, 60] | 20,000 | 0.5x [0.4, 0.6] |" in text


def test_push_trial_reports_a_fall_before_a_blow_up_as_the_fall(monkeypatch):
    # A pushed figure that falls, then blows up lying on the ground, failed by falling: the
    # trial says so with the fall's time, and keeps the divergence's time and message.
    push = _load("bench_push", ROOT / "benchmarks" / "push.py")
    from newtonjax._run import DivergenceError

    def fake(metrics, at):
        def run_walk(**kw):
            e = DivergenceError("the simulation diverged at step 7295", step=7295, time=at)
            e.metrics = metrics
            raise e
        return run_walk

    fell_first = {"fell": True, "time_to_fall": 5.872, "fall_reason": "torso below 0.7 m"}
    monkeypatch.setattr(push, "run_walk", fake(fell_first, 7.295))
    row = push.trial(400.0, "forward", 5.0, 0.2, 12.0, log=lambda *a: None)
    assert row["fell"] and row["diverged"] and not row["survived"]
    assert row["time_to_fall"] == 5.872 and row["diverged_at"] == 7.295
    assert row["reason"].startswith("torso below 0.7 m") and "diverged at step 7295" in row["reason"]
    # Blown up while still standing: the divergence is the failure.
    monkeypatch.setattr(push, "run_walk", fake({"fell": False, "time_to_fall": None}, 6.1))
    row = push.trial(400.0, "forward", 5.0, 0.2, 12.0, log=lambda *a: None)
    assert row["time_to_fall"] == 6.1 and row["reason"] == "the simulation diverged at step 7295"


def test_fragility_moves_one_parameter_per_run_and_counts_the_walks(monkeypatch, tmp_path, capsys):
    # Run k gets the parameter times (1 + k eps); a fall, a blow-up standing and a walk are
    # told apart, and only the walks count.
    frag = _load("bench_fragility", ROOT / "benchmarks" / "fragility.py")
    from newtonjax._run import DivergenceError

    seen = []
    base = {"fell": False, "time_to_fall": None, "distance": 2.0, "steps": 8, "peak_joint_torque": 200.0}

    def run_walk(seconds, params, **kw):
        seen.append(params)
        k = len(seen) - 1
        if k == 1:
            return None, None, base | {"fell": True, "time_to_fall": 3.25}
        if k == 2:
            e = DivergenceError("the simulation diverged at step 4162", step=4162, time=4.162)
            e.metrics = base | {"distance": 1.35, "steps": 3}
            raise e
        return None, None, base

    monkeypatch.setattr(frag, "run_walk", run_walk)
    out = tmp_path / "f.json"
    assert frag.main(["--runs", "4", "--eps", "1e-3", "--set", "launch_time=2.5", "--json", str(out)]) == 0
    from controllers.walking import WalkParams

    t0 = WalkParams().time_in_air
    assert [p["time_in_air"] for p in seen] == [t0 * (1 + k * 1e-3) for k in range(4)]
    assert all(p["launch_time"] == 2.5 for p in seen)
    res = json.loads(out.read_text())
    assert res["walked"] == 2 and [r["k"] for r in res["runs"]] == [0, 1, 2, 3]
    assert res["runs"][1]["fell"] and res["runs"][1]["time_to_fall"] == 3.25
    assert res["runs"][2]["diverged"] and res["runs"][2]["diverged_at"] == 4.162 and not res["runs"][2]["fell"]
    text = capsys.readouterr().out
    assert "fell at 3.250 s" in text and "blew up standing at 4.162 s" in text and "2 of 4 runs walked" in text
    with pytest.raises(SystemExit):
        frag.main(["--set", "no_such_field=1", "--json", str(out)])


def test_push_return_measures_each_push_against_the_unpushed_walk(monkeypatch, tmp_path, capsys):
    # Sections of a fake rollout: the unpushed walk's, offset by the push's force (its fx)
    # at every touch-down after the first, and a fall for one push; the rows must hold the
    # distances from the unpushed sections, and the gaits their parameters.
    pr = _load("bench_push_return", ROOT / "benchmarks" / "push_return.py")
    from controllers.walking import WalkParams

    x0 = np.arange(12.0).reshape(4, 3)
    seen = []

    def sections_fn(program, seconds, dt, pushes):
        assert program == "program" and seconds == 3.0 and dt == 0.001
        off = pushes[0][1] if pushes else 0.0

        def run(params):
            seen.append((tuple(pushes), params.time_in_air))
            x = x0.copy()
            x[1:, 0] += off * 1e-6
            return x, 4, bool(pushes) and pushes[0][5] == "right_foot"
        return run

    monkeypatch.setattr(pr, "sections_fn", sections_fn)
    monkeypatch.setattr(pr, "problem", lambda name: ("program", WalkParams(), None))
    out = tmp_path / "p.json"
    assert pr.main(["--seconds", "3", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    rows = res["rows"]
    assert len(rows) == 2 * (1 + len(pr.PUSHES))
    assert {t for _, t in seen} == {WalkParams().time_in_air, 0.5}  # the defaults and the hand-set step
    none = [r for r in rows if r["push"] == "no push"]
    assert all(r["stride_to_stride"] == pytest.approx([np.sqrt(27.0)] * 3) for r in none)  # rows 3 apart
    for label, push in pr.PUSHES:
        for r in (r for r in rows if r["push"] == label):
            assert r["distance_from_unpushed"] == pytest.approx([0.0] + [abs(push[1]) * 1e-6] * 3)
            assert r["fell"] == (push[5] == "right_foot") and r["push_tuple"] == list(push)
    table = capsys.readouterr().out
    assert "| right foot 5 N sideways at 5.0 s, 0.05 s | fell; " in table


def test_threads_benchmark_runs_both_settings_and_compares_the_motion(tmp_path):
    """`benchmarks/threads.py` end to end on the smallest scene: a child per setting, the
    same motion in both (the thread count must not change a bit of it), a JSON of it all."""
    import subprocess

    out = tmp_path / "threads.json"
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "threads.py"), "--rounds", "1", "--repeats", "1",
                        "--scenes", "tree9", "--json", str(out)], capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads(out.read_text())
    row = res["scenes"]["tree9"]
    assert row["same_motion"] is True
    assert set(res["rounds"]) == {"one thread", "all cores"}
    assert all(len(v) == 1 and v[0]["tree9"]["us_per_step"] > 0 for v in res["rounds"].values())
    assert row["all_over_one"]["median"] > 0
    # A scene it does not know is a usage error that names the scenes it does.
    bad = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "threads.py"), "--scenes", "nope"],
                         capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 2 and "tree9" in bad.stderr


def test_param_scan_reads_value_ranges_and_counts_a_touch_down_only_after_the_foot_was_off():
    scan = _load("bench_param_scan", ROOT / "benchmarks" / "param_scan.py")
    assert scan.values_arg("0.1:0.2:0.05") == [0.1, 0.15, 0.2]
    assert scan.values_arg("0.5,0.7") == [0.5, 0.7]
    t = np.arange(0.0, 0.3, 0.01)
    down = np.zeros((t.size, 2), int)
    down[:5] = 1         # standing at the start: no touch-down
    down[6:8] = 1        # back down 10 ms after lifting: too soon to count
    down[20:] = 1        # down again 120 ms after: a touch-down
    td = np.zeros((t.size, 2), bool)
    td[20] = True
    td_time = np.where(td, 0.195, 0.0)
    out = scan.touchdowns(t, np.linspace(0.0, 1.0, t.size), down, td, td_time)
    assert [(i, tt) for i, tt, _ in out] == [(20, 0.195)]


def test_thunk_counts_charge_every_thunk_to_a_function_and_the_contact_scenes_run_more(tmp_path):
    """`benchmarks/thunks.py` end to end on a few steps (in a child: it wraps newtonjax's
    functions in named scopes): every counted thunk is charged to exactly one row, the
    contact stage's functions appear only in the scenes with contact points, and those
    scenes execute more thunks a step than the tree without contact."""
    import subprocess

    out = tmp_path / "thunks.json"
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "thunks.py"), "--steps", "20", "--chunk", "10",
                        "--json", str(out)], capture_output=True, text=True, cwd=ROOT,
                       env={**os.environ, "PJRT_NPROC": "1"})
    assert p.returncode == 0, p.stderr[-2000:]
    scenes = json.loads(out.read_text())["scenes"]
    free, reach, soles = (scenes[k] for k in ("no contact", "8 points, floor out of reach", "8 points, soles on floor"))
    for r in scenes.values():
        assert r["steps"] == 20
        assert sum(r["by_function"].values()) == pytest.approx(r["thunks_per_step"], rel=1e-12)
    contact_rows = lambda r: [k for k in r["by_function"] if "contact_step" in k or "solve_contacts" in k]  # noqa: E731
    assert not contact_rows(free) and contact_rows(reach) and contact_rows(soles)
    assert reach["thunks_per_step"] > free["thunks_per_step"]
    assert soles["thunks_per_step"] >= reach["thunks_per_step"]
    assert "| 8 points, soles on floor |" in p.stdout
