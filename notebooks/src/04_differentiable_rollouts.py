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
# **PD horizon** (the torso orientation's `torso_horizon`), by forward-mode AD (`jax.jvp`),
# against central finite differences, over a rollout that contains the first heel strike.
# Then a sweep of the metric over the time in air with its tangent lines.
#
# Short version (CI): a 1 s rollout (weight shift shortened to 0.4 s so the strike comes
# early), a 3-point sweep. `NEWTONJAX_NB_FULL=1`: the default 1.2 s weight shift, a 2.5 s
# rollout and a 9-point sweep.

# %%
import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import newtonjax as nj
from controllers.walking import WalkParams, walking_program
from tuning import metrics as M

FULL = os.environ.get("NEWTONJAX_NB_FULL") == "1"
model = nj.load_model("biped")
program = walking_program(model)
DT = 1e-3
if FULL:
    BASE = WalkParams()
    N_STEPS, SWEEP = 2500, np.linspace(0.35, 0.65, 9)
else:
    BASE = WalkParams(launch_time=0.4, time_in_air=0.4)
    N_STEPS, SWEEP = 1000, np.array([0.35, 0.4, 0.45])
# Every field an array leaf: new values reuse the compiled function (no retrace).
BASE = jax.tree.map(jnp.asarray, BASE)
X0 = np.array([float(BASE.time_in_air), float(BASE.torso_horizon)])
NAMES = ("time_in_air", "torso_horizon")
print("full version" if FULL else "short version", f"| {N_STEPS} steps of {DT:g} s | x0 = {dict(zip(NAMES, X0))}")

# %% [markdown]
# ## The metric as a function of two parameters
#
# `metric(x)` puts `x = (time_in_air, torso_horizon)` into the parameter pytree, rolls the
# walking program out and returns the COM's forward distance; it also returns the records
# where a contact touched down, to see the heel strike. `value_and_tangent(x, v)` is its
# value and directional derivative `d metric / dx . v` in one forward-mode pass, vmapped
# over a batch of `(x, v)` pairs so that one compiled call evaluates everything below.

# %%
state0 = program.init_state(BASE)


def metric(x):
    p = dataclasses.replace(BASE, time_in_air=x[0], torso_horizon=x[1])
    _, traj, _machine = program.rollout(state0, N_STEPS, DT, p)
    return M.distance(model, traj), (traj.touchdown.any(-1), traj.touchdown_time.max(-1))


@jax.jit
@jax.vmap
def value_and_tangent(x, v):
    (value, aux), (tangent, _) = jax.jvp(metric, (x,), (v,))
    return value, tangent, aux


# %% [markdown]
# ## AD against finite differences
#
# One batch: the base point with tangents along each parameter, the central-difference
# points `x0 +- h e_i`, and the sweep points (tangent along the time in air). The finite
# difference step `h = 1e-5` is small enough not to move a machine transition across a
# step boundary (those are discrete: records at whole steps), large enough for float64
# rounding (~1e-16 / h).

# %%
h = 1e-5
E = np.eye(2)
X = [X0, X0, X0 + h * E[0], X0 - h * E[0], X0 + h * E[1], X0 - h * E[1]]
V = [E[0], E[1], E[0], E[0], E[1], E[1]]
sweep_x = [np.array([s, X0[1]]) for s in SWEEP]
X += sweep_x
V += [E[0]] * len(sweep_x)
t0 = time.perf_counter()
compiled = value_and_tangent.lower(jnp.asarray(np.stack(X)), jnp.asarray(np.stack(V))).compile()
t_compile = time.perf_counter() - t0
t0 = time.perf_counter()
values, tangents, (touched, td_time) = jax.block_until_ready(compiled(jnp.asarray(np.stack(X)), jnp.asarray(np.stack(V))))
t_run = time.perf_counter() - t0
values, tangents = np.asarray(values), np.asarray(tangents)
print(f"compile {t_compile:.1f} s, run {t_run:.1f} s ({len(X)} rollouts with their tangents)")

strike_records = np.flatnonzero(np.asarray(touched[0]))
print("touch-downs in the base rollout at t =", np.round(np.asarray(td_time[0])[strike_records], 5), "s")
assert strike_records.size > 0, "the rollout must contain a heel strike"

ad = tangents[:2]
fd = np.array([(values[2] - values[3]) / (2 * h), (values[4] - values[5]) / (2 * h)])
for name, a, f in zip(NAMES, ad, fd):
    print(f"d distance / d {name:<13}  AD {a:+.8f} m/s   FD {f:+.8f}   relative difference {abs(a - f) / abs(f):.1e}")
np.testing.assert_allclose(ad, fd, rtol=1e-4, atol=1e-9)
assert np.all(np.abs(ad) > 1e-4)  # a real dependence, not a zero gradient

# %% [markdown]
# ## A sweep with tangent lines
#
# The metric at each sweep point, and the tangent line `f(x_k) + f'(x_k) (x - x_k)`
# from the AD derivative there. Where the tangents follow the curve, the gradient is a
# faithful local model of the rollout; discrete events (a machine transition moving to
# another step, a strike on another step) show as kinks or small jumps between points.

# %%
k0 = 6
sv, st = values[k0:], tangents[k0:]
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
