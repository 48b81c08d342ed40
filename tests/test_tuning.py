"""The tuning package (issue 6): bounded parameters, the tuning loop (every solver, failed
trial points, history and resume), a real rollout's loss decreasing under BFGS, Floquet
multipliers of a limit cycle with a known multiplier (autodiff, reverse mode, central
differences, the fixed point by root finding), the `tune` command, vmap and sharding.

The biped's gradients (several heel strikes, forward vs reverse vs central differences)
are in tests/test_tuning_biped.py (slow: the biped's compile alone takes most of a minute).
"""

import json
import math
import os
import subprocess
import sys
import textwrap

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tuning
from newtonjax_cli import main
from tuning import _stability as S
from tuning._config import config_from_dict

# --- bounded parameters -------------------------------------------------------------------


class Two(eqx.Module):
    a: float = 0.3
    b: float = 2.0
    c: float = -1.0
    d: float = 5.0


def test_param_space_maps_back_and_respects_bounds():
    space = tuning.ParamSpace(Two(), [tuning.Bounded("a", 0.0, 1.0), tuning.Bounded("b", lower=0.5),
                                      tuning.Bounded("c", upper=0.0), tuning.Bounded("d", scale=2.0)])
    z = space.unconstrained(Two())
    back = space.params(z)
    for n in "abcd":
        assert float(getattr(back, n)) == pytest.approx(getattr(Two(), n), rel=1e-12)
    extreme = space.values(jnp.array([40.0, -40.0, 40.0, 3.0]))
    assert 0.0 < float(extreme[0]) <= 1.0 and float(extreme[1]) >= 0.5 and float(extreme[2]) <= 0.0
    assert float(extreme[3]) == pytest.approx(6.0)
    with pytest.raises(ValueError, match="unknown parameter 'e'"):
        tuning.ParamSpace(Two(), [tuning.Bounded("e", 0.0, 1.0)])
    with pytest.raises(ValueError, match="not strictly inside"):
        space.unconstrained({"a": 1.5, "b": 1.0, "c": -1.0, "d": 0.0})


# --- the loop, on an analytic objective ---------------------------------------------------


class _Scn(eqx.Module):
    n_steps: int = eqx.field(static=True, default=10)
    seconds: float = eqx.field(static=True, default=1.0)


class Rosenbrock(eqx.Module):
    """Rosenbrock in (a, b) (or a round bowl, with `bowl`), with a wall: +inf (a failed
    rollout) where a > wall."""

    scenario: _Scn = _Scn()
    wall: float = eqx.field(static=True, default=math.inf)
    bowl: bool = eqx.field(static=True, default=False)

    def with_steps(self, n):
        return self

    def residuals(self, p, args=None):
        r = jnp.stack([1.0 - p.a, (1.0 if self.bowl else 10.0) * (p.b - (1.0 if self.bowl else p.a**2))])
        bad = p.a > self.wall
        return jnp.where(bad, 1e6, r), {"loss": jnp.sum(r * r), "metrics": {"a": p.a, "b": p.b}}

    def loss(self, p, args=None):
        r, aux = self.residuals(p, args)
        loss = jnp.where(p.a > self.wall, jnp.inf, jnp.sum(r * r))
        return loss, aux


SPACE2 = tuning.ParamSpace(Two(a=-1.0, b=1.0), [tuning.Bounded("a"), tuning.Bounded("b")])


@pytest.mark.parametrize("solver", ["bfgs", "lm", "nelder_mead"])  # lbfgsb: test_tuning_slow.py; normalized_gd: below
def test_every_solver_lowers_the_loss(solver):
    res = tuning.tune(Rosenbrock(), SPACE2, solver=solver, max_steps=40, progress=False)
    start = res.history[0]["loss"]
    assert start == pytest.approx(4.0)  # (1 - (-1))^2 + 100 (1 - 1)^2
    assert res.loss < 0.5 * start
    assert all(e["loss"] is not None for e in res.history)


@pytest.mark.parametrize("solver", ["bfgs", "lm"])
def test_forward_mode_tuning_follows_the_reverse_mode_path(solver):
    runs = [tuning.tune(Rosenbrock(), SPACE2, solver=solver, max_steps=15, autodiff=mode, progress=False)
            for mode in ("bwd", "fwd")]
    bwd, fwd = ([e["loss"] for e in r.history] for r in runs)
    assert len(bwd) == len(fwd) and bwd[-1] < 0.5 * bwd[0]
    np.testing.assert_allclose(fwd, bwd, rtol=1e-9)


class Cliff(eqx.Module):
    """A round bowl in (a, b) with a step 0.01 high and 1e-11 wide right at the start
    (a = -1): like a walk's loss at a fall, its gradient there (about 1e9) says nothing
    of the loss a step away, though its direction does."""

    scenario: _Scn = _Scn()

    def with_steps(self, n):
        return self

    def loss(self, p, args=None):
        loss = (p.a - 1.0) ** 2 + (p.b - 1.0) ** 2 - 0.01 * jnp.tanh(1e11 * (p.a + 1.0))
        return loss, {"loss": loss, "metrics": {"a": p.a, "b": p.b}}


def test_normalized_gradient_descent_takes_steps_of_the_set_length_where_bfgs_takes_none():
    runs = {s: tuning.tune(Cliff(), SPACE2, solver=s, max_steps=12, progress=False,
                           **({"step": 0.5} if s == "normalized_gd" else {})) for s in ("bfgs", "normalized_gd")}
    bfgs, gd = runs["bfgs"], runs["normalized_gd"]
    assert bfgs.history[0]["grad_norm"] > 1e8  # the ripple's slope
    # BFGS's first trial is -grad (1e9 long) and Armijo's test asks the loss to fall by a
    # tenth of what that slope predicts: no halving gets there.
    assert bfgs.loss == pytest.approx(bfgs.history[0]["loss"])
    # Normalised descent: the first trial step is 0.5 long along -grad / |grad|, the next
    # ones double (at most to 1) after an accepted step and halve after a rejected one.
    z = [np.asarray(e["z"]) for e in gd.history if e["accepted"]]
    assert np.linalg.norm(z[1] - z[0]) == pytest.approx(0.5, rel=1e-9)
    assert gd.loss < 0.01 * gd.history[0]["loss"]
    # Steepest descent zigzags down Rosenbrock's valley (3.89 after 40 steps from 4); on
    # the round bowl it goes straight in.
    bowl = tuning.tune(Rosenbrock(bowl=True), SPACE2, solver="normalized_gd", max_steps=20, progress=False)
    assert bowl.loss < 1e-3 * bowl.history[0]["loss"]
    with pytest.raises(ValueError, match="step is normalized_gd's"):
        tuning.tune(Rosenbrock(), SPACE2, solver="bfgs", step=0.5, progress=False)


def test_forward_jacobian_keeps_only_the_jacobian_for_the_linear_map():
    """optimistix linearises the loss; through `_ForwardJacobian` the linear map holds the
    Jacobian, not a tape of the rollout (here a 1000-step scan), and its gradient is
    reverse mode's."""
    from tuning._tune import _ForwardJacobian

    def rollout(z, args):
        def step(x, _):
            return x + 1e-3 * jnp.sin(z[0] * x + z[1]), None
        x, _ = jax.lax.scan(step, jnp.ones(3), None, length=1000)
        loss = jnp.sum(x * x)
        return loss, {"loss": loss, "metrics": {"x0": x[0]}}

    z = jnp.array([0.7, -0.2])
    wrapped = _ForwardJacobian(rollout)
    linearize = jax.jit(lambda f, y: jax.linearize(lambda w: f(w, None), y), static_argnums=0)
    (loss, aux), lin = linearize(wrapped, z)
    (loss0, aux0), lin0 = linearize(rollout, z)
    assert float(loss) == float(loss0) and float(aux["metrics"]["x0"]) == float(aux0["metrics"]["x0"])
    stored = lambda f: sum(np.asarray(c).size for c in jax.tree.leaves(f))  # noqa: E731
    assert stored(lin) <= 2 * 3 < 1000 < stored(lin0)  # the Jacobian (loss, loss, x0 by 2), against a tape
    g = jax.jacfwd(lambda t: lin(t)[0])(z)
    np.testing.assert_allclose(g, jax.grad(lambda y: rollout(y, None)[0])(z), rtol=1e-12)
    np.testing.assert_allclose(jax.jacfwd(lambda t: lin(t)[1]["metrics"]["x0"])(z),
                               jax.grad(lambda y: rollout(y, None)[1]["metrics"]["x0"])(z), rtol=1e-12)


def test_nelder_mead_history_pairs_each_loss_with_its_parameters():
    # Each entry's loss is the objective at that entry's parameters, and the result is the
    # best entry (optimistix's own `state.best` pairs a value with another vertex).
    obj = Rosenbrock()
    res = tuning.tune(obj, SPACE2, solver="nelder_mead", max_steps=30, progress=False, simplex=0.5)
    for e in res.history:
        p = SPACE2.params(jnp.asarray(e["z"]))
        assert e["loss"] == pytest.approx(float(obj.loss(p)[0]), rel=1e-12, abs=1e-300), e["iteration"]
    best = min(res.history, key=lambda e: e["loss"])
    assert res.loss == best["loss"] and res.loss == pytest.approx(float(obj.loss(res.params)[0]), rel=1e-12)
    losses = [e["loss"] for e in res.history]
    assert all(b <= a for a, b in zip(losses, losses[1:])), losses  # the best vertex never gets worse


class Chaos(eqx.Module):
    """A loss that rounds chaotically: 3000 steps of a coupled logistic map, whose last
    digits depend on how the program that computes it was compiled (vmapped, or inside
    another program)."""

    scenario: _Scn = _Scn()

    def with_steps(self, n):
        return self

    def loss(self, p, args=None):
        r = 3.8 + 0.1 * jnp.tanh(p.a)

        def step(x, _):
            x = r * x * (1 - x)
            return x.at[0].set(0.9 * x[0] + 0.1 * jnp.sin(x[1] + p.b) ** 2), None
        x, _ = jax.lax.scan(step, jnp.array([0.3, 0.6, 0.2]), None, length=3000)
        loss = jnp.sum(x * x) + (p.a - 1) ** 2 + (p.b - 0.5) ** 2
        return loss, {"loss": loss, "metrics": {"x0": x[0]}}


def test_nelder_mead_losses_are_the_ones_the_parameters_score_again():
    # Every loss in the history, the first simplex's included, is exactly what
    # `evaluate_loss` (the CLI's before/after summary) gives at that entry's parameters.
    # Evaluated inside optimistix's compiled steps (vmapped for the first simplex), the
    # first entry here was 4.00634 against 4.00359 on its own.
    from tuning._tune import evaluate_loss

    res = tuning.tune(Chaos(), SPACE2, solver="nelder_mead", max_steps=20, progress=False, simplex=0.5)
    assert len(res.history) == 21
    for e in res.history:
        again = float(evaluate_loss(Chaos(), SPACE2.params(jnp.asarray(e["z"])))[0])
        assert e["loss"] == again, (e["iteration"], e["loss"], again)
    assert res.loss == float(evaluate_loss(Chaos(), res.params)[0])


def test_nelder_mead_initial_simplex_is_the_size_asked_for():
    # Start at z = 0 (a = 0, b = 0 in the unbounded space): optimistix's default simplex
    # steps 2.5e-4 there; `simplex` sets one step for every unconstrained coordinate.
    z0 = {"a": 0.0, "b": 0.0}
    for simplex, lo, hi in ((None, 1e-4, 2e-3), (0.5, 0.2, 2.0)):
        res = tuning.tune(Rosenbrock(bowl=True), SPACE2, z0, solver="nelder_mead", max_steps=1, progress=False,
                          simplex=simplex)
        moved = max(abs(e["params"]["a"]) + abs(e["params"]["b"]) for e in res.history)
        assert lo < moved < hi, (simplex, moved)
    with pytest.raises(ValueError, match=r"\[solver\] simplex"):
        config_from_dict(dict(ARM_CONFIG, solver={"name": "nelder_mead", "simplex": -1.0}))
    assert config_from_dict(dict(ARM_CONFIG, solver={"name": "nelder_mead", "simplex": 0.5})).simplex == 0.5


def test_infinite_trial_losses_are_rejected_and_the_loop_ends_cleanly():
    # The minimum (1, 1) of a bowl lies beyond a wall at a = 0.5 where the "rollout" fails
    # (+inf): the line search must back off from every trial past it, never accept one, and
    # stop with a reason instead of raising.
    res = tuning.tune(Rosenbrock(wall=0.5, bowl=True), SPACE2, solver="bfgs", max_steps=40, progress=False)
    accepted = [e for e in res.history if e["accepted"]]
    assert all(e["params"]["a"] <= 0.5 for e in accepted)
    assert any(not e["accepted"] for e in res.history)
    assert res.loss < res.history[0]["loss"]
    assert math.isfinite(res.loss)
    assert isinstance(res.stop_reason, str) and res.stop_reason


def test_a_non_finite_start_is_a_clear_error():
    with pytest.raises(ValueError, match="non-finite loss"):
        tuning.tune(Rosenbrock(wall=-2.0), SPACE2, progress=False)


def test_history_is_saved_and_a_run_resumes_where_it_stopped(tmp_path):
    path = tmp_path / "history.json"
    lines = []
    first = tuning.tune(Rosenbrock(), SPACE2, max_steps=3, progress=lines.append, history_path=path)
    saved = tuning.load_history(path)
    assert [e["iteration"] for e in saved] == [0, 1, 2, 3] and len(lines) == 4
    assert saved[-1]["stage_done"]
    assert "loss" in tuning.format_progress(saved[1], ("a",))
    stages = [tuning.Stage(10, 3), tuning.Stage(10, 3)]
    again = tuning.tune(Rosenbrock(), SPACE2, stages=stages, resume=path, progress=False)
    # It goes on at stage 1 from the saved parameters: its start is where the first run ended.
    new = again.history[len(saved):]
    assert new[0]["stage"] == 1 and new[0]["iteration"] == 4
    np.testing.assert_allclose(new[0]["z"], saved[-1]["z"])
    assert again.loss <= first.loss
    # Resumed with nothing left to do: the best of the last stage, not its last entry.
    hist = [dict(e) for e in again.history]
    hist[-1]["loss"] = max(e["loss"] for e in hist) + 1.0  # a noisy last evaluation
    done = tuning.tune(Rosenbrock(), SPACE2, stages=stages, resume=hist, progress=False)
    best = min((e for e in hist if e["stage"] == 1), key=lambda e: e["loss"])
    assert done.loss == best["loss"] and done.iterations == 0
    np.testing.assert_allclose(np.asarray(done.z), best["z"])
    path.write_text("[1, 2]")
    with pytest.raises(ValueError, match="not a tuning history"):
        tuning.load_history(path)


# --- a real rollout (the planar arm: small, quick to compile) -----------------------------

ARM_CONFIG = {
    "problem": {"name": "arm", "dt": 2e-3, "seconds": 0.2},
    "start": {"reach_duration": 1.0},
    "params": {"reach_duration": {"lower": 0.1, "upper": 3.0}, "tracking": {"lower": 0.005, "upper": 0.5}},
    "objective": {"x": {"metric": "tip_x", "target": 0.3, "scale": 0.1},
                  "z": {"metric": "tip_z", "target": -0.3, "scale": 0.1}},
    "solver": {"name": "bfgs", "max_steps": 3},
}


def test_bfgs_on_a_rollout_lowers_the_loss():
    cfg = config_from_dict(ARM_CONFIG)
    res = tuning.tune(cfg.objective, cfg.space, cfg.params0, max_steps=3, progress=False)
    losses = [e["loss"] for e in res.history]
    assert losses[0] > 1.0  # far from the targets at the start
    assert res.loss < 0.8 * losses[0]
    assert min(losses[1:]) == res.loss
    # The best parameters stay inside their bounds and reproduce the recorded loss.
    p = res.params
    assert 0.1 < float(p.reach_duration) < 3.0 and 0.005 < float(p.tracking) < 0.5
    from newtonjax_cli._tune import _evaluate  # compiled once, for the CLI test too

    assert float(_evaluate(cfg.objective, p)[0]) == pytest.approx(res.loss, rel=1e-9)


def test_cli_tune_writes_params_history_plot_and_summary(tmp_path, capsys):
    cfg = tmp_path / "arm.toml"
    cfg.write_text(textwrap.dedent("""
        [problem]
        name = "arm"
        dt = 0.002
        seconds = 0.2
        [start]
        reach_duration = 1.0
        [params]
        reach_duration = { lower = 0.1, upper = 3.0 }
        tracking = { lower = 0.005, upper = 0.5 }
        [objective]
        x = { metric = "tip_x", target = 0.3, scale = 0.1 }
        z = { metric = "tip_z", target = -0.3, scale = 0.1 }
        [solver]
        name = "bfgs"
        max_steps = 2
    """))
    out = tmp_path / "out"
    assert main(["tune", str(cfg), "--out", str(out), "--quiet"]) == 0
    for name in ("params.json", "history.json", "loss.png", "summary.json"):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["after"]["loss"] < summary["before"]["loss"]
    params = json.loads((out / "params.json").read_text())
    assert params["reach_duration"] == pytest.approx(summary["after"]["params"]["reach_duration"])
    assert "before" in capsys.readouterr().out
    # Outputs are kept unless --force; a bad config names the file and the entry.
    assert main(["tune", str(cfg), "--out", str(out), "--quiet"]) == 2
    bad = tmp_path / "bad.toml"
    bad.write_text(cfg.read_text().replace('metric = "tip_x"', 'metric = "tip_y"'))
    assert main(["tune", str(bad), "--out", str(tmp_path / "o2")]) == 2
    assert "unknown metric 'tip_y'" in capsys.readouterr().err


def test_cli_tune_multi_start_scores_the_start_and_draws_then_tunes_from_the_best(tmp_path, capsys):
    """`[multi_start]`: the start is candidate 0, the draws around it are scored in one
    batch on the first stage's horizon, each loss is the one the candidate scores alone
    (up to the batch's rounding), and the tuning starts from the least. "before" stays the
    config's start."""
    import dataclasses

    from newtonjax_cli._tune import _evaluate
    from tuning._config import load_config

    cfg_path = tmp_path / "arm_ms.toml"
    cfg_path.write_text(textwrap.dedent("""
        [problem]
        name = "arm"
        dt = 0.002
        seconds = 0.05
        [start]
        reach_duration = 1.0
        [params]
        reach_duration = { lower = 0.1, upper = 3.0 }
        tracking = { lower = 0.005, upper = 0.5 }
        [objective]
        x = { metric = "tip_x", target = 0.3, scale = 0.1 }
        z = { metric = "tip_z", target = -0.3, scale = 0.1 }
        [solver]
        name = "bfgs"
        max_steps = 1
        [multi_start]
        candidates = 4
        spread = 1.0
        seed = 3
    """))
    out = tmp_path / "out"
    assert main(["tune", str(cfg_path), "--out", str(out)]) == 0
    text = capsys.readouterr()
    summary = json.loads((out / "summary.json").read_text())
    ms = summary["multi_start"]
    assert len(ms["candidates"]) == 4 and ms["seed"] == 3 and ms["horizon"] == pytest.approx(0.05)
    assert ms["candidates"][0]["params"]["reach_duration"] == pytest.approx(1.0)  # the start itself
    assert summary["before"]["params"]["reach_duration"] == pytest.approx(1.0)
    losses = [c["loss"] for c in ms["candidates"]]
    assert len(set(losses)) == 4 and ms["chosen"] == int(np.argmin(losses))
    cfg = load_config(cfg_path)
    for c in ms["candidates"]:
        alone = dataclasses.replace(cfg.params0, **{k: jnp.asarray(v) for k, v in c["params"].items()})
        assert float(_evaluate(cfg.objective, alone)[0]) == pytest.approx(c["loss"], rel=1e-9)
    history = json.loads((out / "history.json").read_text())["iterations"]
    assert history[0]["params"] == pytest.approx(ms["candidates"][ms["chosen"]]["params"], rel=1e-9)
    assert "<- best" in text.out and f"tuning from candidate {ms['chosen']}" in text.out


def test_multi_start_config_errors_name_the_entry():
    for spec, msg in (({"candidates": 0}, r"\[multi_start\] candidates must be positive"),
                      ({"candidates": 2.5}, "candidates must be a whole number"),
                      ({"spread": -1.0}, "spread must be positive"),
                      ({"seed": -2}, "seed must be a whole number 0 or more"),
                      ({"loop": "pmap"}, "loop must be one of auto, vmap, map"),
                      ({"candidate": 4}, r"unknown keys \['candidate'\]")):
        with pytest.raises(ValueError, match=msg):
            config_from_dict(dict(ARM_CONFIG, multi_start=spec))
    assert config_from_dict(ARM_CONFIG).multi_start is None
    assert config_from_dict(dict(ARM_CONFIG, multi_start={})).multi_start == {
        "candidates": 16, "spread": 1.0, "seed": 0, "loop": "auto"}


def test_committed_configs_load():
    import pathlib

    root = pathlib.Path(__file__).resolve().parent.parent / "configs"
    from tuning._config import load_config

    arm = load_config(root / "tune_arm.toml")
    assert arm.name == "arm" and arm.space.names == ("reach_duration", "tracking")
    walks = sorted(root.glob("tune_walk*.toml"))
    assert {"tune_walk.toml", "tune_walk_time_in_air.toml", "tune_walk_time_in_air_bfgs.toml"} <= {p.name for p in walks}
    for path in walks:
        cfg = load_config(path)  # every committed config loads as it stands
        assert cfg.name == "walk" and cfg.space.names
    gd = load_config(root / "tune_walk_crouch_gd.toml")
    assert gd.solver == "normalized_gd" and gd.step == 1.0 and gd.autodiff == "fwd"
    cont = load_config(root / "tune_walk_crouch_gd_continuation.toml")  # its first horizon short of the fall
    assert cont.solver == "normalized_gd" and cont.params0 == gd.params0
    assert [(s.n_steps, s.advance_below) for s in cont.stages] == [(4000, 5.0), (5000, None)]
    crouch_bfgs = load_config(root / "tune_walk_crouch_bfgs_truncated.toml").objective.scenario
    assert crouch_bfgs.stop_at_fall and crouch_bfgs.truncate and crouch_bfgs.checkpoint == 500
    stable = load_config(root / "tune_walk_stable.toml")  # the return probe from its second stage
    assert len(stable.stages) == 2 and [t.from_stage for t in stable.host_terms] == [1]
    whole = load_config(root / "tune_walk_time_in_air_20s.toml")  # the loss over the whole 20 s walk
    ms = load_config(root / "tune_walk_time_in_air_20s_ms.toml")  # the same, a multi-start first
    assert [s.n_steps for s in whole.stages] == [20000] and whole.objective.scenario.stop_at_fall
    assert whole.multi_start is None and ms.multi_start == {"candidates": 16, "spread": 2.0, "seed": 0, "loop": "auto"}
    assert ms.params0 == whole.params0 == load_config(root / "tune_walk_time_in_air.toml").params0


def test_anchored_rollout_has_the_plain_value_and_the_derivatives_through_every_chunk():
    # The arm has no contact (no discrete choices): anchoring must change nothing, values
    # bitwise, derivatives to rounding, in both modes; only the chunk starts' values come
    # from the anchors (a perturbed anchor moves the value, not the derivative chain).
    cfg = config_from_dict(ARM_CONFIG)
    obj, space = cfg.objective, cfg.space
    sc = obj.scenario
    assert sc.n_steps == 100
    ck = tuning.Scenario(sc.program, sc.n_steps, sc.dt, checkpoint=30)  # 3 chunks and a rest of 10
    z0 = space.unconstrained(cfg.params0)
    A = jax.jit(lambda z: ck.anchors(space.params(z)))(z0)
    assert A.t.shape == (4,)
    np.testing.assert_allclose(np.asarray(A.t), [0.0, 0.06, 0.12, 0.18], atol=1e-12)
    tip = lambda r: r.traj.pos[-1, -1]  # noqa: E731  (the last body's final position)
    plain = jax.jit(lambda z: tip(sc.run(space.params(z))))
    anch = lambda z, A: tip(ck.run(space.params(z), anchors=A))  # noqa: E731
    np.testing.assert_array_equal(np.asarray(jax.jit(anch)(z0, A)), np.asarray(plain(z0)))
    J_plain = np.asarray(jax.jit(jax.jacfwd(lambda z: tip(sc.run(space.params(z)))))(z0))
    J_fwd = np.asarray(jax.jit(jax.jacfwd(anch))(z0, A))
    J_rev = np.asarray(jax.jit(jax.jacrev(anch))(z0, A))
    assert np.abs(J_plain).max() > 1e-3
    np.testing.assert_allclose(J_fwd, J_plain, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(J_rev, J_plain, rtol=1e-9, atol=1e-12)
    # The last chunk restarts from its anchor: move the anchor and the end moves with it.
    moved = eqx.tree_at(lambda s: s.bodies.pos, A, A.bodies.pos.at[3].add(1e-3))
    assert float(jnp.abs(jax.jit(anch)(z0, moved) - plain(z0)).max()) > 1e-4
    # anchor=True computes them itself; anchors without chunks are an error.
    auto = tuning.Scenario(sc.program, sc.n_steps, sc.dt, anchor=True)
    np.testing.assert_array_equal(np.asarray(jax.jit(lambda z: tip(auto.run(space.params(z))))(z0)),
                                  np.asarray(plain(z0)))
    with pytest.raises(ValueError, match="anchors need"):
        sc.run(space.params(z0), anchors=A)
    assert config_from_dict(dict(ARM_CONFIG, problem=dict(ARM_CONFIG["problem"], anchor=True))).objective.scenario.anchor
    with pytest.raises(ValueError, match=r"\[problem\] anchor must be true or false"):
        config_from_dict(dict(ARM_CONFIG, problem=dict(ARM_CONFIG["problem"], anchor="yes")))


def test_truncated_derivatives_restart_at_every_chunk():
    # Within the first chunk the truncated derivative is the full one; after it, only what
    # the parameters do since the last chunk start; the values stay the plain rollout's.
    cfg = config_from_dict(ARM_CONFIG)
    space, sc = cfg.space, cfg.objective.scenario
    z0 = space.unconstrained(cfg.params0)
    full = tuning.Scenario(sc.program, sc.n_steps, sc.dt, checkpoint=30, anchor=True)
    cut = tuning.Scenario(sc.program, sc.n_steps, sc.dt, checkpoint=30, anchor=True, truncate=True)
    tips = lambda s: jax.jit(lambda z: s.run(space.params(z)).traj.pos[:, -1])  # noqa: E731
    np.testing.assert_array_equal(np.asarray(tips(cut)(z0)), np.asarray(tips(sc)(z0)))
    J_full = np.asarray(jax.jit(jax.jacfwd(tips(full)))(z0))  # (T, 3, n_params)
    J_cut = np.asarray(jax.jit(jax.jacfwd(tips(cut)))(z0))
    J_rev = np.asarray(jax.jit(jax.jacrev(lambda z: tips(cut)(z)[-1]))(z0))
    np.testing.assert_allclose(J_cut[:31], J_full[:31], rtol=1e-9, atol=1e-12)  # records 0-30: the first chunk
    assert np.abs(J_cut[-1] - J_full[-1]).max() > 1e-3 * np.abs(J_full[-1]).max()
    np.testing.assert_allclose(J_rev, J_cut[-1], rtol=1e-9, atol=1e-12)
    # Record 31 is one step from the second chunk's start, which is held: a step's worth of
    # derivative (second order in dt), where record 30 carries the first chunk's 30 steps.
    assert np.abs(J_cut[31]).max() < 0.05 * np.abs(J_cut[30]).max()
    with pytest.raises(ValueError, match="truncate needs anchor and a checkpoint"):
        tuning.Scenario(sc.program, sc.n_steps, sc.dt, anchor=True, truncate=True)


def _tipping_rod_program():
    """A 1 m rod named "torso" on a hinge at its foot, 0.3 rad off vertical: it tips over
    and falls (its COM below 0.55 of its start height) at about 0.45 s."""
    import controllers as C
    import newtonjax as nj
    from bank import box_inertia
    from newtonjax import BodySpec, JointSpec, ModelSpec

    th = 0.3
    rot = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
    rod = BodySpec("torso", 1.0, box_inertia(1.0, 0.05, 0.05, 1.0), rot @ np.array([0.0, 0.0, 0.5]),
                   np.array([np.cos(th / 2), 0.0, np.sin(th / 2), 0.0]))
    hinge = JointSpec("hinge", "revolute", "world", "torso", np.zeros(3), (np.array([0.0, 1.0, 0.0]),))
    ctl = C.Controller(nj.build_model(ModelSpec("tipping_rod", (rod,), (hinge,))))
    ctl.machine("idle", initial="IDLE")
    return ctl.build()


def test_stop_at_fall_keeps_the_state_from_the_fall_on_and_the_steps_before_it():
    from tuning import metrics as M

    prog = _tipping_rod_program()
    model = prog.model
    plain = jax.jit(lambda: tuning.Scenario(prog, 700, 1e-3).run(None).traj)()
    stopped = jax.jit(lambda: tuning.Scenario(prog, 700, 1e-3, stop_at_fall=True).run(None).traj)()
    fh = M.FALL_HEIGHT_FRACTION * float(M.torso_height(model, plain)[0])
    down = np.asarray(M.fall_margin(model, plain, fh)) > 0
    k = int(np.argmax(down))  # the first record of a fallen rod
    assert 300 < k < 650 and not down[:k].any()
    pos_p, pos_s = np.asarray(plain.pos), np.asarray(stopped.pos)
    np.testing.assert_allclose(pos_s[:k + 1], pos_p[:k + 1], rtol=0, atol=1e-12)  # the rod's own fall
    assert np.abs(pos_p[-1] - pos_p[k]).max() > 0.05  # without the stop it falls on
    np.testing.assert_array_equal(pos_s[k:], np.broadcast_to(pos_s[k], pos_s[k:].shape))  # kept from there
    np.testing.assert_array_equal(np.asarray(stopped.omega)[k:], np.broadcast_to(np.asarray(stopped.omega)[k],
                                                                                 (701 - k, 1, 3)))
    np.testing.assert_allclose(np.asarray(stopped.t), np.arange(701) * 1e-3, atol=1e-12)  # the clock runs on
    assert (np.asarray(M.fall_margin(model, stopped, fh))[k:] > 0).all()  # a fallen rod, not a blow-up
    assert np.isfinite(np.asarray(stopped.constraint_error)).all()
    # The anchored, checkpointed path stops at the same record.
    ck = tuning.Scenario(prog, 700, 1e-3, checkpoint=100, stop_at_fall=True)
    anchored = jax.jit(lambda: ck.run(None, anchors=ck.anchors(None)).traj)()
    np.testing.assert_array_equal(np.asarray(anchored.pos), pos_s)
    # A figure without a torso, and a flag that is not one, are refused by name.
    arm = config_from_dict(ARM_CONFIG).objective.scenario.program
    with pytest.raises(ValueError, match="stop_at_fall needs a body named 'torso'"):
        tuning.Scenario(arm, 10, 1e-3, stop_at_fall=True)
    with pytest.raises(ValueError, match=r"\[problem\] stop_at_fall needs a body named 'torso'"):
        config_from_dict(dict(ARM_CONFIG, problem=dict(ARM_CONFIG["problem"], stop_at_fall=True)))
    with pytest.raises(ValueError, match=r"\[problem\] stop_at_fall must be true or false"):
        config_from_dict(dict(ARM_CONFIG, problem=dict(ARM_CONFIG["problem"], stop_at_fall=1)))


def test_config_errors_name_the_entry():
    bad = dict(ARM_CONFIG, params={"reach_duraton": {"lower": 0.1, "upper": 3.0}})
    with pytest.raises(ValueError, match="did you mean 'reach_duration'"):
        config_from_dict(bad)
    with pytest.raises(ValueError, match=r"\[solver\] name must be one of"):
        config_from_dict(dict(ARM_CONFIG, solver={"name": "adam"}))
    gd = config_from_dict(dict(ARM_CONFIG, solver={"name": "normalized_gd", "step": 0.3}))
    assert gd.solver == "normalized_gd" and gd.step == 0.3
    with pytest.raises(ValueError, match=r"\[solver\] step is normalized_gd's trial step; solver 'bfgs'"):
        config_from_dict(dict(ARM_CONFIG, solver={"name": "bfgs", "step": 0.3}))
    with pytest.raises(ValueError, match=r"\[solver\] step must be positive"):
        config_from_dict(dict(ARM_CONFIG, solver={"name": "normalized_gd", "step": -1.0}))


# --- vmap and sharding ----------------------------------------------------------------------

SHARD_SCRIPT = """
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
import tuning
from tuning._config import config_from_dict
from tests.test_tuning import ARM_CONFIG
assert len(jax.devices()) == 2, jax.devices()
cfg = config_from_dict(dict(ARM_CONFIG, problem=dict(ARM_CONFIG["problem"], seconds=0.05)))
z = tuning.sample_unconstrained(cfg.space, 4, jax.random.PRNGKey(0))
loss, metrics = tuning.evaluate_batch(cfg.objective, cfg.space, z)
assert len(loss.sharding.device_set) == 2, loss.sharding
single = [float(cfg.objective.loss(cfg.space.params(z[i]))[0]) for i in range(4)]
np.testing.assert_allclose(np.asarray(loss), single, rtol=1e-10)
assert np.ptp(single) > 0
print("OK", np.asarray(loss))
"""


def test_batch_loops_agree():
    """`evaluate_batch` by vmap and by lax.map: the same losses (one CPU device here, so
    "auto" is "map"); an unknown loop is refused."""
    import jax

    cfg = config_from_dict(dict(ARM_CONFIG, problem=dict(ARM_CONFIG["problem"], seconds=0.05)))
    z = tuning.sample_unconstrained(cfg.space, 3, jax.random.PRNGKey(1))
    by_vmap, m_vmap = tuning.evaluate_batch(cfg.objective, cfg.space, z, loop="vmap")
    by_map, m_map = tuning.evaluate_batch(cfg.objective, cfg.space, z)
    assert np.ptp(np.asarray(by_map)) > 0
    np.testing.assert_allclose(np.asarray(by_map), np.asarray(by_vmap), rtol=1e-12)
    for key in m_map:
        np.testing.assert_allclose(np.asarray(m_map[key]), np.asarray(m_vmap[key]), rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match="loop must be one of"):
        tuning.evaluate_batch(cfg.objective, cfg.space, z, loop="pmap")


def test_vmap_batch_is_sharded_over_two_cpu_devices_and_matches_single_rollouts():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    proc = subprocess.run([sys.executable, "-c", SHARD_SCRIPT], env=env, cwd=root, capture_output=True, text=True,
                          timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "OK" in proc.stdout


# --- Floquet multipliers of a known limit cycle -------------------------------------------

A = 0.1  # r' = A r (1 - r^2), theta' = 1: the unit circle attracts with multiplier exp(-4 pi A)
DT = 0.01


def _field(x, a=A):
    r2 = x[0] ** 2 + x[1] ** 2
    return jnp.array([a * x[0] * (1 - r2) - x[1], a * x[1] * (1 - r2) + x[0]])


def _rk4(x, args, a=A):
    k1 = _field(x, a)
    k2 = _field(x + DT / 2 * k1, a)
    k3 = _field(x + DT / 2 * k2, a)
    k4 = _field(x + DT * k3, a)
    return x + DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_floquet_multipliers_of_a_limit_cycle_match_the_analytic_value():
    # Section y = 0 crossed upwards (x > 0): the return map's radial multiplier is
    # exp(-2 A T) with T = 2 pi (the linearised r' = -2 A (r - 1) over one period).
    P = S.section_map(_rk4, lambda x: x[1], n_max=800, min_steps=10)
    x_star, result, residual = tuning.find_fixed_point(P, jnp.array([1.3, 0.0]))
    assert result == tuning._stability.optx.RESULTS.successful
    assert float(residual) < 1e-10
    # The fixed point is the unit circle's crossing, up to the section's linear interpolation
    # between RK4 steps (O(dt^2)).
    assert abs(float(x_star[0]) - 1.0) < 1e-4 and abs(float(x_star[1])) < 1e-12
    mu, J = tuning.floquet_multipliers(P, x_star)
    exact = math.exp(-4 * math.pi * A)
    assert abs(mu[0] - exact) < 1e-4 * exact  # measured: 2e-5 relative
    assert abs(mu[1]) < 1e-12  # the return lands on the section: one multiplier is 0
    # Reverse mode agrees with forward mode; central differences (h = 1e-5) with both.
    Jb = np.asarray(tuning.jacobian(P, x_star, mode="bwd"))
    np.testing.assert_allclose(Jb, J, rtol=1e-10, atol=1e-14)
    Jfd = np.asarray(tuning.fd_jacobian(P, x_star, h=1e-5))
    np.testing.assert_allclose(Jfd, J, atol=1e-7)
    # From off the cycle the periodicity residual is (1 - mu) times the offset, and the
    # offset shrinks by mu per stride (to first order: a 1% offset, O(1%) nonlinearity).
    x0 = jnp.array([1.01, 0.0])
    x1 = P(x0)[0]
    assert float(tuning.periodicity_residual(P, x0)) == pytest.approx((1 - exact) * 0.01, rel=0.05)
    assert float((x1[0] - x_star[0]) / (x0[0] - x_star[0])) == pytest.approx(exact, rel=0.05)


def test_piece_slope_reads_the_slope_between_jumps():
    # A line of slope -1.3 that jumps by 2.6e-5 at about 40% of the samples (the shape
    # of the biped's gait loss at 1e-6 spacing), with 1e-9 of noise.
    rng = np.random.default_rng(0)
    t = np.arange(-10, 11) * 1.5e-6
    jumps = rng.random(t.size) < 0.4
    v = 0.095 - 1.3 * t + 2.6e-5 * jumps + 1e-9 * rng.standard_normal(t.size)
    slope, inl = tuning.piece_slope(t, v, tol=1e-7)
    assert abs(slope + 1.3) < 1e-3
    np.testing.assert_array_equal(inl, ~jumps)  # the larger level, exactly
    # A single central quotient straddling a jump is far off: the reason for the function.
    k = int(np.flatnonzero(jumps[11:] != jumps[:10][::-1])[0])
    assert abs((v[11 + k] - v[9 - k]) / (t[11 + k] - t[9 - k]) + 1.3) > 0.5
    # Samples with no common line: the set it finds is small, and says so.
    _, inl = tuning.piece_slope(t, rng.standard_normal(t.size) * 1e-5, tol=1e-7)
    assert inl.sum() <= 3
    with pytest.raises(ValueError, match="at least 3"):
        tuning.piece_slope(t[:2], v[:2], tol=1e-7)
    with pytest.raises(ValueError, match="tol must be positive"):
        tuning.piece_slope(t, v, tol=0.0)


def test_touchdown_sections_pick_the_strikes_of_one_foot():
    import types

    import newtonjax as nj

    model = nj.load_model("biped")
    slots = S._foot_slots(model, "right")
    # Records 20 ms apart: touch-downs at 5 and 13 after 60 ms off; the one at 8 follows a
    # single record off (a lift-off blip, as the walk logs) and is not one.
    down = np.array([1, 1, 0, 0, 0, 1, 1, 0, 1, 1, 0, 0, 0, 1, 1, 0], bool)
    T, n = len(down), model.n_bodies
    mode = np.zeros((T, model.n_contacts), int)
    mode[np.ix_(down, slots)] = 1
    mode[:, ~slots] = 1  # the other foot stays down
    rng = np.random.default_rng(1)
    traj = types.SimpleNamespace(t=0.02 * jnp.arange(T), contact_mode=jnp.asarray(mode),
                                 pos=jnp.asarray(rng.normal(size=(T, n, 3))),
                                 quat=jnp.asarray(rng.normal(size=(T, n, 4))), vel=jnp.asarray(rng.normal(size=(T, n, 3))),
                                 omega=jnp.asarray(rng.normal(size=(T, n, 3))))
    foot = model.body_index("right_foot")
    for from_end in (False, True):
        x, count = S.touchdown_sections(model, traj, "right", 2, from_end=from_end)
        assert int(count) == 2
        for row, i in zip(x, (5, 13)):
            b = S.BodyState(traj.pos[i], traj.quat[i], traj.vel[i], traj.omega[i])
            np.testing.assert_array_equal(np.asarray(row), np.asarray(S.body_vector(b, traj.pos[i, foot, 0])))
    assert int(S.touchdown_sections(model, traj, "right", 2, min_air=0.0)[1]) == 3  # the blip, without the rule
    back = S.vector_bodies(x[0], n, traj.pos[5, foot, 0])
    np.testing.assert_allclose(np.asarray(back.pos), np.asarray(traj.pos[5]), rtol=0, atol=1e-15)


def test_stride_map_projection_restores_the_constraints_of_the_reference():
    """`BipedStrideMap.project`: a state stepped off the standing biped's section (joints,
    unit quaternions, joint velocities, the feet's contact gaps and velocities) comes back
    to the reference's constraint values, by a change about the size of the step's normal
    part, and a tangent step is moved only at second order."""
    import newtonjax as nj
    from controllers.walking import WalkParams, walking_program

    program = walking_program(nj.load_model("biped"))
    smap = S.BipedStrideMap(program, WalkParams(), 1e-3)
    st = program.init_state(jax.tree.map(lambda v: jnp.asarray(v, float), WalkParams()))
    ref = np.asarray(smap.section(st))
    touching = smap.touching_slots(ref)
    assert len(touching) == 8  # standing: both feet flat
    g = smap._constraints(touching)
    g_ref = np.asarray(g(jnp.asarray(ref)))
    rng = np.random.default_rng(3)
    off = ref + 1e-4 * rng.standard_normal(ref.size)
    y = smap.project(off, ref)
    assert np.max(np.abs(np.asarray(g(jnp.asarray(off))) - g_ref)) > 1e-6
    assert np.max(np.abs(np.asarray(g(jnp.asarray(y))) - g_ref)) < 1e-13
    B = smap.tangent_basis(ref)
    normal = (off - ref) - B @ (B.T @ (off - ref))
    # Gauss-Newton's least changes, one after another: near the nearest point, not on it.
    assert np.linalg.norm(normal) <= 1.1 * np.linalg.norm(y - off) <= 1.1 ** 2 * np.linalg.norm(normal)
    c = rng.standard_normal(B.shape[1])
    for h in (1e-4, 1e-3):
        step = ref + h * B @ (c / np.linalg.norm(c))
        moved = np.linalg.norm(smap.project(step, ref) - step)
        assert 0 < moved < 10 * h * h, (h, moved)


# --- a stability-margin term ----------------------------------------------------------------

class CycleParams(eqx.Module):
    a: jax.Array  # the limit cycle's attraction rate (A above)


def _cycle_map(params):
    """The section map of the limit cycle above with its rate read from the parameters."""
    return S.section_map(lambda x, args: _rk4(x, args, params.a), lambda x: x[1], n_max=800, min_steps=10)


def test_stability_margin_is_one_minus_the_analytic_multiplier_and_differentiable():
    # Started off the cycle (r = 1.3): the margin finds the fixed point itself.
    margin = tuning.StabilityMargin(_cycle_map, jnp.array([1.3, 0.0]))
    f = jax.jit(lambda a: margin(tuning.Rollout(None, None, None, None, CycleParams(a))))
    a = 0.1
    exact = math.exp(-4 * math.pi * a)
    assert float(f(a)) == pytest.approx(1 - exact, rel=1e-4 * exact)
    # d margin / da: AD against central differences of the same map, and against the
    # analytic 4 pi exp(-4 pi a) up to the RK4 and section discretisation.
    g = float(jax.jit(jax.grad(f))(a))
    h = 1e-5
    fd = (float(f(a + h)) - float(f(a - h))) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-6)
    assert g == pytest.approx(4 * math.pi * exact, rel=1e-3)
    # The smooth maximum is an upper bound within temperature * log(n).
    J, _ = margin.multipliers_matrix(CycleParams(jnp.asarray(a)))
    rho, soft = float(tuning.spectral_radius(J)), float(tuning.spectral_radius(J, temperature=0.01))
    assert rho == pytest.approx(exact, rel=1e-4) and rho <= soft <= rho + 0.01 * math.log(2)
    with pytest.raises(ValueError, match="temperature must be positive"):
        tuning.StabilityMargin(_cycle_map, [1.0, 0.0], temperature=0.0)
    with pytest.raises(ValueError, match="basis must be"):
        tuning.StabilityMargin(_cycle_map, [1.0, 0.0], basis=np.eye(3))


def test_tune_raises_a_stability_margin_to_its_target():
    # An objective on the parameters alone (no scenario): the margin of the cycle at least
    # 0.9, from a = 0.02 (margin 0.22). The exact answer: exp(-4 pi a) = 0.1, a = 0.1832.
    margin = tuning.StabilityMargin(_cycle_map, jnp.array([1.3, 0.0]))
    obj = tuning.Objective(None, [tuning.Term("margin", margin, target=0.9, scale=0.1, kind="min")])
    space = tuning.ParamSpace(CycleParams(jnp.asarray(0.02)), [tuning.Bounded("a", 0.001, 0.5)])
    res = tuning.tune(obj, space, solver="bfgs", max_steps=15, progress=False)
    first = res.history[0]["metrics"]["margin"]
    assert first == pytest.approx(1 - math.exp(-4 * math.pi * 0.02), rel=1e-3)
    assert res.history[-1]["metrics"]["margin"] >= 0.9 - 1e-3, res.history[-1]
    a = float(res.params.a)
    assert a >= math.log(10) / (4 * math.pi) * (1 - 1e-2)


class _Bump:
    """A host term: a bump in `a` centred at 0.5, recorded as `bump`; it counts its calls."""

    name = "bump"

    def __init__(self):
        self.calls = 0

    def __call__(self, params):
        self.calls += 1
        return 3.0 * math.exp(-((float(params.a) - 0.5) / 0.3) ** 2)


def test_host_terms_are_added_to_every_nelder_mead_loss_and_recorded():
    # Rosenbrock's minimum is at a = 1; the bump adds up to 3 near a = 0.5. Every history
    # entry's loss is the objective's plus the bump at its parameters, its metrics are its
    # own parameters' (until 2026-12-21 they were the last vertex tried's), and
    # `evaluate_loss` with the same terms gives the same loss again.
    from tuning._tune import evaluate_loss

    bump = _Bump()
    res = tuning.tune(Rosenbrock(bowl=True), SPACE2, solver="nelder_mead", max_steps=15, progress=False,
                      simplex=0.5, host_terms=(bump,))
    # Every evaluation is counted, shrinks' re-evaluated simplices included (until
    # 2026-12-21 the count added optimistix's cumulative shrink count at every step).
    assert res.evaluations == bump.calls == res.history[-1]["evaluations"] > 3 + 2 * 15
    for e in res.history[1:]:
        p = SPACE2.params(jnp.asarray(e["z"]))
        plain = float(evaluate_loss(Rosenbrock(bowl=True), p)[0])
        assert e["metrics"]["bump"] == pytest.approx(bump(p), rel=1e-12)  # the entry's own metrics
        assert e["loss"] == pytest.approx(plain + bump(p), rel=1e-12)
        assert e["loss"] == float(evaluate_loss(Rosenbrock(bowl=True), p, (bump,))[0])
    assert any(e["metrics"]["bump"] > 1e-3 for e in res.history[1:])  # the term did something
    with pytest.raises(ValueError, match=r"host_terms \(bump\) have no derivative: use solver .nelder_mead."):
        tuning.tune(Rosenbrock(bowl=True), SPACE2, solver="bfgs", max_steps=1, progress=False, host_terms=(bump,))
    # From a later stage only: the first stage's losses are the objective's alone.
    late = _Bump()
    late.from_stage = 1
    res = tuning.tune(Rosenbrock(bowl=True), SPACE2, solver="nelder_mead", progress=False, simplex=0.5,
                      stages=[tuning.Stage(1, 4), tuning.Stage(1, 4)], host_terms=(late,))
    assert {e["stage"] for e in res.history} == {0, 1}
    for e in res.history[1:]:
        p = SPACE2.params(jnp.asarray(e["z"]))
        plain = float(evaluate_loss(Rosenbrock(bowl=True), p)[0])
        assert ("bump" in e["metrics"]) == (e["stage"] == 1)
        assert e["loss"] == pytest.approx(plain + (bump(p) if e["stage"] == 1 else 0.0), rel=1e-12)


WALK_PROBE_CONFIG = {
    "problem": {"name": "walk", "seconds": 1.0},
    "params": {"time_in_air": {"lower": 0.2, "upper": 1.5}},
    "objective": {"fall": {"kind": "max", "target": 0.0, "scale": 0.05}},
    "solver": {"name": "nelder_mead"},
    "probe": {"strides": 2, "directions": 3, "perturb": 1e-4, "seed": 4, "weight": 0.5},
}


def test_probe_config_loads_and_its_errors_name_the_entry():
    cfg = config_from_dict(WALK_PROBE_CONFIG)
    (probe,) = cfg.host_terms
    assert isinstance(probe, tuning.ReturnProbe)
    assert (probe.strides, probe.directions, probe.perturb, probe.seed, probe.weight) == (2, 3, 1e-4, 4, 0.5)
    assert probe.from_stage == 0
    two = dict(WALK_PROBE_CONFIG, stages=[{"seconds": 0.5}, {"seconds": 1.0}],
               probe=dict(WALK_PROBE_CONFIG["probe"], from_stage=1))
    assert config_from_dict(two).host_terms[0].from_stage == 1
    with pytest.raises(ValueError, match=r"\[probe\] from_stage 2 is past the last of the 2 stage"):
        config_from_dict(dict(two, probe={"from_stage": 2}))
    assert config_from_dict({k: v for k, v in WALK_PROBE_CONFIG.items() if k != "probe"}).host_terms == ()
    for change, match in (({"solver": {"name": "bfgs"}}, r"\[probe\] the return probe has no derivative"),
                          ({"probe": {"strides": 0}}, r"\[probe\] strides must be positive"),
                          ({"probe": {"perturb": -1e-4}}, r"\[probe\] perturb must be positive"),
                          ({"probe": {"seed": -1}}, r"\[probe\] ReturnProbe: seed must be 0 or more"),
                          ({"probe": {"max_stride": 0.1}}, r"\[probe\] ReturnProbe: max_stride must be more than"),
                          ({"probe": {"stride": 2}}, r"\[probe\] unknown keys \['stride'\]"),
                          ({"problem": {"name": "walk", "pushes": [[1.0, 10.0, 0.0, 0.0, 0.1]]}},
                           r"\[probe\] the return probe's strides have no pushes")):
        with pytest.raises(ValueError, match=match):
            config_from_dict(dict(WALK_PROBE_CONFIG, **change))
    with pytest.raises(ValueError, match=r"\[probe\] .*problem 'arm' has none"):
        config_from_dict(dict(ARM_CONFIG, solver={"name": "nelder_mead"}, probe={}))
