# %% [markdown]
# # 04 · Differentiable rollouts: gradients of a gait metric through heel strikes
#
# A rollout is a differentiable function of the controller's parameters. Touch-downs are
# isolated inside the step (bisection, then Newton steps on a differentiable guard), so the
# derivative carries the change of the strike time: this is what makes gradients through
# walking meaningful, where a soft-contact simulator would give the derivative of a spring.
#
# Here: the derivative of a gait metric — the distance the biped's centre of mass travels
# (`tuning.metrics.distance`) — with respect to the **time in air** of the swing and a
# **PD horizon** (the COM height's `height_horizon`: the figure lowers its COM by
# `height_drop` at the start, so the horizon shapes the motion), by forward-mode AD
# (`jax.jvp`), against finite differences, over a rollout that contains the first heel strike.
# Then a sweep of the metric over the time in air with its tangent lines.
#
# Short version (CI): a 1 s rollout (weight shift shortened to 0.4 s so the strike comes
# early), a 3-point sweep. `NEWTONJAX_NB_FULL=1`: the hand-set 1.2 s weight shift, a 2.5 s
# rollout and a 9-point sweep.

# %%
import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from IPython import get_ipython

import newtonjax as nj
from controllers.walking import hand_set_params, walking_program
from tuning import metrics as M

nj.enable_compile_cache()  # compiled programs kept on disk: a rerun skips most of XLA's work

if get_ipython() is not None:  # importing newtonjax selects matplotlib's Agg backend: draw inline again
    get_ipython().run_line_magic("matplotlib", "inline")

FULL = os.environ.get("NEWTONJAX_NB_FULL") == "1"
model = nj.load_model("biped")
program = walking_program(model)
DT = 1e-3
# The hand-set parameters (the walk's defaults until 2026-12-20): their 1.2 s weight shift
# puts the first heel strike inside 2.5 s.
if FULL:
    BASE = hand_set_params()
    N_STEPS, SWEEP = 2500, np.linspace(0.35, 0.65, 9)
else:
    BASE = hand_set_params(launch_time=0.4, time_in_air=0.4)
    N_STEPS, SWEEP = 1000, np.array([0.35, 0.4, 0.45])
# Every field an array leaf: new values reuse the compiled function (no retrace).
BASE = jax.tree.map(jnp.asarray, BASE)
X0 = np.array([float(BASE.time_in_air), float(BASE.height_horizon)])
NAMES = ("time_in_air", "height_horizon")
print("full version" if FULL else "short version", f"| {N_STEPS} steps of {DT:g} s | x0 = {dict(zip(NAMES, X0.tolist()))}")

# %% [markdown]
# ## The metric as a function of two parameters
#
# `metric(x)` puts `x = (time_in_air, height_horizon)` into the parameter pytree, rolls the
# walking program out and returns the COM's forward distance; it also returns the
# touch-down times, to see the heel strike. `value_and_tangent(x, v)` is its value and
# directional derivative `d metric / dx . v` in one forward-mode pass (`jax.jvp`),
# compiled once and called for every point below. (Forward mode: two parameters, no tape
# to store. `jax.vmap` over the points would compile to one call, but under vmap every
# branch and loop of the step runs for the whole batch, which was slower here.)

# %%
state0 = program.init_state(BASE)


def metric(x):
    p = dataclasses.replace(BASE, time_in_air=x[0], height_horizon=x[1])
    _, traj, _machine = program.rollout(state0, N_STEPS, DT, p)
    return M.distance(model, traj), (traj.touchdown.any(-1), traj.touchdown_time.max(-1))


@jax.jit
def value_and_tangent(x, v):
    value, tangent, aux = jax.jvp(metric, (x,), (v,), has_aux=True)
    return value, tangent, aux


t0 = time.perf_counter()
compiled = value_and_tangent.lower(jnp.asarray(X0), jnp.asarray(X0)).compile()
print(f"compiled the rollout's jvp in {time.perf_counter() - t0:.1f} s")


def evaluate(x, v):
    """(value, directional derivative, touch-down records, touch-down times) as numpy."""
    value, tangent, (touched, when) = compiled(jnp.asarray(x, float), jnp.asarray(v, float))
    return float(value), float(tangent), np.asarray(touched), np.asarray(when)


# %% [markdown]
# ## AD against finite differences
#
# At `x0`: the derivative along each parameter by AD, and forward differences
# `(f(x0 + h e_i) - f(x0)) / h` for several steps `h`.
#
# **What this shows (measured, not hidden):** the two do not agree tightly, and the finite
# differences scatter with `h`. The metric is smooth only between discrete decisions
# that the simulator takes at whole steps: contact-mode changes of the active-set passes
# (stick, slide, hold, release) and machine transitions on predicates of the state. When a
# parameter change moves one of them to the next step, the metric jumps, by up to about
# (a body's speed) x dt ~ 1e-4 m. A finite difference across a jump is off by the jump
# over `h`; AD differentiates the smooth piece the rollout is on (the isolated impact
# times included, but not the step-quantised decisions). The sweep below compares the
# tangents with the metric at a coarser scale. The README ("Tuning", "AD against central
# differences through heel strikes") tabulates the same comparison over three heel strikes
# of the default gait: at h = 1e-5 the quotients of three parameters agree with AD to
# 0.26-0.42%, and at the other steps they scatter.

# %%
STEPS_H = (1e-3, 1e-4, 1e-5, 1e-6) if FULL else (1e-3, 1e-5)
E = np.eye(2)
t0 = time.perf_counter()
f0, d_air, touched, when = evaluate(X0, E[0])
_, d_horizon, _, _ = evaluate(X0, E[1])
fd = np.array([[(evaluate(X0 + h * e, e)[0] - f0) / h for h in STEPS_H] for e in E])
print(f"{2 + fd.size} rollouts with their tangents in {time.perf_counter() - t0:.1f} s")

strikes = np.flatnonzero(touched)
print("touch-downs in the base rollout at t =", np.round(when[strikes], 5), "s")
assert strikes.size > 0, "the rollout must contain a heel strike"

ad = np.array([d_air, d_horizon])
print(f"distance at x0: {f0:.6f} m")
for name, a, row in zip(NAMES, ad, fd):
    print(f"d distance / d {name}: AD {a:+.8f}")
    for h, f in zip(STEPS_H, row):
        print(f"    FD h = {h:.0e}: {f:+.8f}   relative difference {abs(f - a) / abs(a):.1e}")
assert np.all(np.isfinite(ad)) and np.all(np.abs(ad) > 1e-4)  # a real dependence, not a zero gradient

# %% [markdown]
# ## A sweep with tangent lines
#
# The metric at each sweep point, and the tangent line `f(x_k) + f'(x_k) (x - x_k)`
# from the AD derivative there. Where the tangents follow the curve, the gradient is a
# faithful local model of the rollout; discrete events (a machine transition moving to
# another step, a strike on another step) show as kinks or small jumps between points.

# %%
sweep = [(f0, d_air) if np.isclose(x, X0[0]) else evaluate([x, X0[1]], E[0])[:2] for x in SWEEP]
sv, st = np.array([v for v, _ in sweep]), np.array([d for _, d in sweep])
fig, ax = plt.subplots(figsize=(7, 4))
ax.plot(SWEEP, sv, "o-", color="C0", label="distance (rollout)")
half = 0.4 * (SWEEP[1] - SWEEP[0]) if len(SWEEP) > 1 else 0.02
for x, y, d in zip(SWEEP, sv, st):
    xs = np.array([x - half, x + half])
    ax.plot(xs, y + d * (xs - x), color="C3", lw=2)
ax.plot([], [], color="C3", lw=2, label="AD tangent")
ax.set(xlabel="time_in_air (s)", ylabel="COM distance over the rollout (m)",
       title=f"{N_STEPS * DT:g} s rollout through the first heel strike")
ax.legend()
plt.show()
for x, y, d in zip(SWEEP, sv, st):
    print(f"time_in_air {x:.3f} s: distance {y:.6f} m, d/d time_in_air {d:+.6f} m/s")
secant = np.diff(sv) / np.diff(SWEEP)
mid_tangent = 0.5 * (st[1:] + st[:-1])
for k, (sc, tg) in enumerate(zip(secant, mid_tangent)):
    print(f"[{SWEEP[k]:.3f}, {SWEEP[k + 1]:.3f}]: secant {sc:+.5f} m/s, mean of the two tangents {tg:+.5f} m/s")
