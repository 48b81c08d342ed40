# %% [markdown]
# # 01 · Quickstart: load a model, simulate, check the physics, animate
#
# newtonjax is a differentiable rigid-body simulator in JAX after Stewart & Cremer's
# *Beyond Keyframing* (the *Newton* simulator). Models are TOML files
# ([docs/model_format.md](../docs/model_format.md)); a rollout is one jitted `lax.scan`.
#
# This notebook runs a short version by default (what CI executes). Set
# `NEWTONJAX_NB_FULL=1` in the environment for the full one.

# %%
import os
import pathlib
import tempfile
import time

import jax
import matplotlib.pyplot as plt
import numpy as np
from IPython import get_ipython
from IPython.display import Image, display

import newtonjax as nj
from newtonjax._animate import animate

nj.enable_compile_cache()  # compiled programs kept on disk: a rerun skips most of XLA's work

if get_ipython() is not None:  # importing newtonjax selects matplotlib's Agg backend: draw inline again
    get_ipython().run_line_magic("matplotlib", "inline")

FULL = os.environ.get("NEWTONJAX_NB_FULL") == "1"
SECONDS = 10.0 if FULL else 3.0
OUT = pathlib.Path(tempfile.mkdtemp(prefix="newtonjax-nb01-"))
print("full version" if FULL else "short version", "| jax", jax.__version__, "| float64:", jax.config.jax_enable_x64)

# %% [markdown]
# ## A bundled model
#
# `nj.list_examples()` names the model files that ship with the package;
# `nj.load_model` takes one of those names or a path to your own file.

# %%
print(nj.list_examples())
model = nj.load_model("double_pendulum")
print(model.name, "| bodies:", model.body_names, "| joints:", model.joint_names, "| degrees of freedom:", model.n_dof)
print(nj.example_path("double_pendulum").read_text())

# %% [markdown]
# ## Simulate
#
# `nj.rollout(model, state, n_steps, dt)` returns the final `State` and a `Trajectory`
# (record 0 is the initial state). Without equations the figure moves as physics alone
# says: gravity and the joints' constraint forces. Semi-implicit Euler at 1 ms is the
# default; `integrator="rk4"` is the accurate one for smooth (contact-free) models.

# %%
dt = 1e-3
n_steps = round(SECONDS / dt)
state0 = nj.init_state(model)
runs = {}
for integrator in ("euler", "rk4"):
    t0 = time.perf_counter()
    final, traj = nj.rollout(model, state0, n_steps, dt, integrator=integrator)
    jax.block_until_ready(traj.t)
    runs[integrator] = traj
    print(f"{integrator}: {n_steps} steps in {time.perf_counter() - t0:.2f} s (compile included)")

# %% [markdown]
# ## Energy and constraint error
#
# A passive double pendulum conserves energy, and its joints hold exactly in the
# continuous equations. What the integrator leaves is the numerical error: the energy
# drift and the largest joint constraint error (the distance between the two halves of
# a joint, plus the axis misalignment).

# %%
fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
for name, traj in runs.items():
    t, e = np.asarray(traj.t), np.asarray(traj.energy)
    axes[0].plot(t, e - e[0], label=name)
    axes[1].semilogy(t[1:], np.maximum(np.asarray(traj.constraint_error)[1:], 1e-16), label=name)
axes[0].set(xlabel="t (s)", ylabel="E(t) - E(0) (J)", title="energy drift")
axes[1].set(xlabel="t (s)", ylabel="max joint constraint error", title="constraint error")
for ax in axes:
    ax.legend()
fig.tight_layout()
plt.show()
for name, traj in runs.items():
    e = np.asarray(traj.energy)
    print(f"{name}: max |E - E0| = {np.max(np.abs(e - e[0])):.3e} J, "
          f"max constraint error = {float(np.max(traj.constraint_error)):.3e}")

# %% [markdown]
# ## Animate
#
# `newtonjax._animate.animate` draws the bodies' shapes in 3D and writes a GIF (or MP4
# with ffmpeg). Here it is shown inline.

# %%
gif = animate(model, runs["rk4"], OUT / "double_pendulum.gif", fps=15 if FULL else 10,
              seconds=None if FULL else 2.0, follow=False, dpi=60, title="double pendulum (RK4)")
display(Image(filename=str(gif)))

# %% [markdown]
# ## Contact: a bouncing ball
#
# Contact is a temporary hinge that only pushes and stays inside the friction cone.
# Touch-downs are isolated inside the step, and the impact is solved with impulses, so
# apex heights follow `e^(2n) h` for restitution `e`. `nj.event_log` lists the events.

# %%
ball = nj.load_model("bouncing_ball")
final, btraj = nj.rollout(ball, nj.init_state(ball), round((4.0 if FULL else 2.0) / dt), dt)
events = nj.event_log(ball, btraj)
for ev in events[:6]:
    print(f"{ev['time']:.5f} s  {ev['kind']:<9}  {' / '.join(ev['bodies'])}")
z = np.asarray(btraj.pos[:, 0, 2])
plt.figure(figsize=(6, 3))
plt.plot(np.asarray(btraj.t), z)
for ev in events:
    if ev["kind"] == "touchdown":
        plt.axvline(ev["time"], color="0.8", lw=0.8)
plt.xlabel("t (s)")
plt.ylabel("ball centre height (m)")
plt.title("bouncing ball: touch-downs isolated inside the steps")
plt.show()
# The file's comment gives the analytic bounce times: t_k = sqrt(2 h / g) (1 + 2 e + ... + 2 e^(k-1)).
# (The first five: later the bounces come less than a step apart and the ball settles.)
h, e, g = 1.0, 0.5, 9.81
strikes = [ev["time"] for ev in events if ev["kind"] == "touchdown"][:5]
analytic = [np.sqrt(2 * h / g) * (1 + 2 * sum(e**j for j in range(1, k))) for k in range(1, len(strikes) + 1)]
for k, (got, want) in enumerate(zip(strikes, analytic), 1):
    print(f"bounce {k}: simulated {got:.9f} s, analytic {want:.9f} s, difference {got - want:+.1e} s")
assert strikes and np.allclose(strikes, analytic, atol=1e-6)

# %% [markdown]
# ## The command line does the same
#
# ```bash
# newtonjax simulate double_pendulum --seconds 10 --out dp.npz --plot dp.png
# ```
#
# prints the paper's Figure 5 statistics (bodies, unknowns, equations, energy change,
# constraint error, timing) and writes the trajectory as an `.npz`.
