# %% [markdown]
# # 05 · Tuning: an optimistix loop, its loss curve, before/after, Floquet multipliers
#
# `tuning.tune` tunes the parameters a `ParamSpace` names (bounded, by
# reparameterisation) to minimise an `Objective` (terms on metrics of a rollout), with an
# optimistix solver (BFGS by default) stepped one iteration at a time and recorded in a
# history. `tuning.floquet_multipliers` takes the eigenvalues of a Poincaré map's
# Jacobian at its fixed point: a periodic motion is stable when they all lie inside the
# unit circle.
#
# The short version (CI) tunes the planar arm (small: it compiles in seconds), takes the
# multipliers of a limit cycle whose multiplier is known in closed form, and walks the biped
# before and after a tuning run from a start that falls (the run's result read from the
# file it wrote). `NEWTONJAX_NB_FULL=1` reruns that tuning (about 20 minutes on 2 cores)
# and adds the walking gait's Floquet multipliers (the `newtonjax stability` command).

# %%
import json
import os
import pathlib
import tempfile

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from IPython import get_ipython
from IPython.display import Image, display

import controllers.examples as ex
import tuning
from newtonjax._animate import animate

import newtonjax as nj

nj.enable_compile_cache()  # compiled programs kept on disk: a rerun skips most of XLA's work

if get_ipython() is not None:  # importing newtonjax selects matplotlib's Agg backend: draw inline again
    get_ipython().run_line_magic("matplotlib", "inline")

FULL = os.environ.get("NEWTONJAX_NB_FULL") == "1"
OUT = pathlib.Path(tempfile.mkdtemp(prefix="newtonjax-nb05-"))
print("full version" if FULL else "short version")

# %% [markdown]
# ## The problem: an arm that must pass a via point on time
#
# The planar arm's algorithm (`controllers.examples.planar_arm_program`) moves its end
# point along a quintic to target A in `reach_duration`, correcting toward the path with
# horizon `tracking`. We want the end point at a via point at `T = 0.6 s`. The via point is
# where the end point is at T with `reach_duration = 0.7 s` (so a solution exists); the
# tuning starts from the defaults (1.0 s, 0.03 s) and does not know it.

# %%
program = ex.planar_arm_program()
model = program.model
DT, T = 2e-3, 0.6
N = round(T / DT)
lower = model.body_index("lower")
TIP_LOCAL = jnp.asarray(ex.TIP.local)


def rotate(q, v):
    w, u = q[..., :1], q[..., 1:]
    t = 2 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def tip_at_end(r):  # r: a tuning.Rollout
    return r.traj.pos[-1, lower] + rotate(r.traj.quat[-1, lower], TIP_LOCAL)


scenario = tuning.Scenario(program, n_steps=N, dt=DT)
secret = jax.tree.map(jnp.asarray, ex.ArmParams(reach_duration=0.7))
via = np.asarray(tip_at_end(scenario.run(secret)))
print("via point (x, z):", via[[0, 2]].round(4))

objective = tuning.Objective(scenario, [
    tuning.Term("x", lambda r: tip_at_end(r)[0], target=float(via[0]), scale=0.01),
    tuning.Term("z", lambda r: tip_at_end(r)[2], target=float(via[2]), scale=0.01),
])
space = tuning.ParamSpace(ex.ArmParams(), [tuning.Bounded("reach_duration", 0.3, 3.0),
                                           tuning.Bounded("tracking", 0.005, 0.5)])
print("tuned:", space.names, "| loss at the start:", float(objective.loss(space.params(space.unconstrained(space.base)))[0]))

# %% [markdown]
# ## The tuning run
#
# Two residuals, two parameters: a least-squares problem, so Levenberg-Marquardt
# (optimistix, on `objective.residuals`; its Jacobian by forward mode: two tangents
# through the rollout) on the unconstrained variables. Each iteration is recorded.
# (`solver="bfgs"` is the default for general losses.)

# %%
result = tuning.tune(objective, space, solver="lm", max_steps=20 if FULL else 8, progress=False)
print("stop:", result.stop_reason, f"| {result.iterations} iterations, {result.evaluations} evaluations, "
      f"{result.wall_time:.1f} s")
for e in result.history:
    print(tuning.format_progress(e, ("x", "z")))
before = space.params(space.unconstrained(space.base))
after = result.params
print(f"reach_duration {float(before.reach_duration):.4f} -> {float(after.reach_duration):.4f} s, "
      f"tracking {float(before.tracking):.4f} -> {float(after.tracking):.4f} s; loss {result.history[0]['loss']:.3e} "
      f"-> {result.loss:.3e}")
assert result.loss < 1e-2 * result.history[0]["loss"]

# %% [markdown]
# ## Loss curve

# %%
it = np.array([e["iteration"] for e in result.history])
loss = np.array([e["loss"] for e in result.history], float)
plt.figure(figsize=(6, 3.2))
plt.semilogy(it, loss, "k.-")
plt.xlabel("iteration")
plt.ylabel("loss")
plt.title("Levenberg-Marquardt on the arm's via-point objective")
plt.show()

# %% [markdown]
# ## Before and after
#
# The end point's path with the starting and the tuned parameters (the via point marked),
# and both as animations.

# %%
runs = {}
for label, p in (("before", before), ("after", after)):
    _, traj, _ = program.rollout(program.init_state(), round(1.2 / DT), DT, p)
    runs[label] = traj
fig, ax = plt.subplots(figsize=(5, 4))
for label, traj in runs.items():
    tip = np.asarray(traj.pos[:, lower] + rotate(traj.quat[:, lower], TIP_LOCAL))
    ax.plot(tip[:, 0], tip[:, 2], label=label)
    ax.plot(tip[N, 0], tip[N, 2], "o", color=ax.lines[-1].get_color())
ax.plot(via[0], via[2], "k+", ms=14, label=f"via point (t = {T} s)")
ax.set(xlabel="x (m)", ylabel="z (m)", aspect="equal", title="end point (dots: at t = T)")
ax.legend(fontsize=8)
plt.show()
for label, traj in runs.items():
    gif = animate(model, traj, OUT / f"arm_{label}.gif", fps=10, seconds=1.2, follow=False, dpi=50,
                  title=f"{label} tuning")
    display(Image(filename=str(gif)))

# %% [markdown]
# ## Floquet multipliers against the unit circle
#
# A limit cycle with a known answer: `r' = A r (1 - r^2), theta' = 1` attracts to the unit
# circle; the Poincaré map on the section `y = 0` (crossed upwards) has the radial
# multiplier `exp(-4 pi A)` and a zero one (the return lands on the section).
# `tuning.section_map` builds the map from an RK4 step, `find_fixed_point` finds the
# cycle by Newton's method (optimistix), `floquet_multipliers` differentiates through one
# period (the crossing time included).

# %%
A, H = 0.1, 0.01


def field(x):
    r2 = x[0] ** 2 + x[1] ** 2
    return jnp.array([A * x[0] * (1 - r2) - x[1], A * x[1] * (1 - r2) + x[0]])


def rk4(x, args):
    k1 = field(x)
    k2 = field(x + H / 2 * k1)
    k3 = field(x + H / 2 * k2)
    k4 = field(x + H * k3)
    return x + H / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


P = tuning.section_map(rk4, lambda x: x[1], n_max=800, min_steps=10)
x_star, res, residual = tuning.find_fixed_point(P, jnp.array([1.3, 0.0]))
mu, J = tuning.floquet_multipliers(P, x_star)
exact = np.exp(-4 * np.pi * A)
print(f"fixed point {np.asarray(x_star).round(6)}, periodicity residual {float(residual):.1e}")
print(f"multipliers {np.round(mu, 6)}; exp(-4 pi A) = {exact:.6f}")
assert abs(abs(mu[0]) - exact) < 1e-3 * exact


def unit_circle_plot(mu, title):
    th = np.linspace(0, 2 * np.pi, 400)
    _, ax = plt.subplots(figsize=(4.2, 4.2))
    ax.plot(np.cos(th), np.sin(th), "k-", lw=1, label="unit circle")
    ax.plot(np.real(mu), np.imag(mu), "bo", label="multipliers")
    r = max(1.1, 1.1 * float(np.max(np.abs(mu))))
    ax.set(xlim=(-r, r), ylim=(-r, r), aspect="equal", xlabel="Re", ylabel="Im",
           title=f"{title}\nmax |mu| = {np.max(np.abs(mu)):.4f}")
    ax.legend(loc="lower left", fontsize=8)
    plt.show()


unit_circle_plot(mu, "limit cycle of r' = A r (1 - r^2)")

# %% [markdown]
# ## The biped: a tuning run from a start that falls
#
# `configs/tune_walk_time_in_air.toml` starts the walk with `time_in_air` 0.25 s (the
# hand-set value is 0.5 s) and a 2.5 s launch: the figure falls at 3.7 s and the simulation
# blows up on the ground at 3.9 s. Nelder-Mead (optimistix's gradient-free solver: a fall
# is a cliff in the loss) tunes `time_in_air` and `step_length` on a 5 s horizon, for
# 0.10 m/s, upright and without falling. That run takes about 20 minutes on 2 cores, so the
# short version reads the `params.json` it wrote, committed as
# `configs/walk_tuned_time_in_air.json`; the full version reruns it (`newtonjax tune`) and
# shows its loss curve.

# %%
import tomllib

import controllers
from controllers.biped_run import params_from_json, run_walk

ROOT = pathlib.Path(controllers.__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "tune_walk_time_in_air.toml"
start = tomllib.loads(CONFIG.read_text())["start"]
if FULL:
    from newtonjax_cli import main as cli

    assert cli(["tune", str(CONFIG), "--out", str(OUT / "tune_tia"), "--force"]) == 0
    tuned = params_from_json(OUT / "tune_tia" / "params.json")
    display(Image(filename=str(OUT / "tune_tia" / "loss.png")))
else:
    tuned = params_from_json(ROOT / "configs" / "walk_tuned_time_in_air.json")
print("start:", start)
print("tuned:", {k: round(float(getattr(tuned, k)), 4) for k in start})

# %% [markdown]
# ### Before and after
#
# Both walks with `run_walk` (what `newtonjax walk --params` runs), 5 s in the short
# version, 20 s in the full one. A walk that blows up raises `nj.DivergenceError` after
# writing its outputs up to the blow-up; its `metrics` say whether the figure fell first.
# (The start's failure depends on rounding: this compile may blow it up a little before
# its torso is low enough to count as a fall, at 3.7 s in the tuning run's verify walk.)

# %%
WALK_S = 20.0 if FULL else 5.0
walks = {}
for label, p in (("start", start), ("tuned", tuned)):
    try:
        _, _, m = run_walk(seconds=WALK_S, params=p, out=OUT / f"walk_{label}", progress=False, force=True,
                           fps=8, animation_seconds=None)
    except nj.DivergenceError as err:
        m = err.metrics
    walks[label] = m
    print(f"{label}: fell {m['fell']} (at {m['time_to_fall']} s), blew up {m['diverged']}, "
          f"{m['distance']:.2f} m in {m['sim_time']:.2f} s, {m['steps']} steps")
    display(Image(filename=str(OUT / f"walk_{label}" / "walk.gif")))
failed = {k: m["fell"] or m["diverged"] for k, m in walks.items()}
assert failed["start"] and not failed["tuned"], failed

# %% [markdown]
# ## The walk's Floquet multipliers (full version only)
#
# With `NEWTONJAX_NB_FULL=1`: the hand-set walk's Floquet multipliers by `newtonjax
# stability` (`configs/walk_hand_set.json`: the walk's defaults until they became the tuned
# gait's; the stride map between touch-downs of the right foot, its Jacobian by forward
# mode on the tangent space that keeps the joints and the standing feet; about 3 minutes).
# `--check` fails unless the verdict is stable: the multipliers inside the unit circle, and
# the map itself agreeing (its central-difference quotients below 1, perturbed starts
# coming back). The README's "Tuning" section has the figures, and why the tuned gait
# above is not shown stable: its multipliers are tiny, but a 1e-4 perturbation changes
# its contact sequence and it falls.

# %%
if FULL:
    assert cli(["stability", "--check", "--params", str(ROOT / "configs" / "walk_hand_set.json"),
                "--out", str(OUT / "stability"), "--force"]) == 0
    print(json.loads((OUT / "stability" / "stability.json").read_text())["verdict"])
    display(Image(filename=str(OUT / "stability" / "multipliers.png")))
else:
    print("skipped in the short version (set NEWTONJAX_NB_FULL=1)")
