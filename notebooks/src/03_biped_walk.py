# %% [markdown]
# # 03 · The biped walks
#
# The 14-degree-of-freedom biped (`biped`: 1.8 m, 85 kg, Winter's proportions; hips
# spherical, knees revolute, ankles universal, toes revolute; contact points at the heel
# and toe corners) driven by the walking algorithm of `controllers.walking` — the paper's
# Figure 8 with its lower-level procedures written out as named equations.
#
# The gait is statically balanced and slow (about 0.1 m/s): the COM is carried over the
# stance foot, then over the landed foot before the next swing. The short version (CI)
# walks 4 s, which covers the 2.5 s weight shift and the first step; `NEWTONJAX_NB_FULL=1`
# walks 20 s, as `newtonjax walk` does.

# %%
import dataclasses
import os
import pathlib
import tempfile

from IPython import get_ipython
from IPython.display import Image, display

from controllers.biped_run import run_walk, setup, statistics_rows, statistics_table
from controllers.walking import WalkParams
from tuning.metrics import heel_strikes

import newtonjax as nj

nj.enable_compile_cache()  # compiled programs kept on disk: a rerun skips most of XLA's work

if get_ipython() is not None:  # importing newtonjax selects matplotlib's Agg backend: draw inline again
    get_ipython().run_line_magic("matplotlib", "inline")

FULL = os.environ.get("NEWTONJAX_NB_FULL") == "1"
SECONDS = 20.0 if FULL else 4.0
OUT = pathlib.Path(tempfile.mkdtemp(prefix="newtonjax-nb03-"))
print("full version" if FULL else "short version", f"({SECONDS:g} s of walking)")

# %% [markdown]
# ## The algorithm
#
# `walking_program(model)` builds the machine `walk`: START -> LAUNCH (weight shift onto
# the first stance foot) -> SWING -> DOUBLE-SUPPORT -> SWING ..., swapping the roles
# swing/stance at each lift-off, with FALLEN when the torso drops. Each procedure is a
# named, *loose* equation (a weighted term of the quadratic Q); which foot it talks about
# is the role binding. Every number is a field of `WalkParams`, a pytree that can be
# differentiated and tuned.

# %%
model, program = setup()  # the biped on flat ground and walking_program(model), built once
print(f"{model.name}: {model.n_bodies} bodies, {model.n_joints} joints ({model.n_dof} degrees of freedom), "
      f"{model.n_contacts} contact slots")
for m in program.machines:
    print(f"machine '{m.name}': {' -> '.join(m.states)}")
print("equation slots:", ", ".join(s.name for s in program.equations.slots))
print("\nWalkParams:")
cells = [f"{f.name:<15}{f.default:>8g}" for f in dataclasses.fields(WalkParams)]
for i in range(0, len(cells), 4):
    print("  " + "   ".join(cells[i:i + 4]))

# %% [markdown]
# ## Walk
#
# `controllers.biped_run.run_walk` runs the program in compiled chunks of 1000 steps
# (1 ms each), computes the gait metrics (`tuning.metrics.gait_metrics`) and writes the
# outputs `newtonjax walk` writes: `metrics.json`, `trajectory.npz`, `params.json`,
# `summary.png` and `walk.gif`. With `report=True` it prints the end-of-run statistics:
# our version of the paper's Figure 5 "statistical output" (the model and equations, the
# gait, the physics checks, the timing).

# %%
traj, machine, metrics = run_walk(seconds=SECONDS, out=OUT, force=True, progress=False, report=True,
                                  fps=15 if FULL else 8, animation_seconds=None)

# %% [markdown]
# ## Inline animation
#
# The machine's state is shown at the top left, the simulated time at the bottom.

# %%
display(Image(filename=str(OUT / "walk.gif")))

# %% [markdown]
# ## Gait metrics
#
# Every metric is first a JAX function of the trajectory (differentiable: notebook 04);
# `gait_metrics` reduces them to numbers. The physics checks hold over the whole run:
# contacts only push (`max_tensile_contact_force` <= 0), stay inside the friction cone
# (`friction_cone_violation` <= 0) and do not slip.

# %%
keys = ["fell", "time_to_fall", "distance", "mean_speed", "steps", "step_length", "cadence", "torso_height_min",
        "torso_pitch_rms", "peak_joint_torque", "cost_of_transport", "max_tensile_contact_force",
        "friction_cone_violation", "foot_slip", "max_constraint_error", "compile_time", "run_time", "steps_per_second"]
units = metrics["units"]
for k in keys:
    v = metrics[k]
    print(f"  {k:<27} {v if not isinstance(v, float) else f'{v:.4g}'} {units.get(k, '')}")
print("time in each state (s):", metrics["time_in_state"]["walk"])
assert not metrics["fell"]
assert metrics["max_tensile_contact_force"] <= 1e-6 and metrics["friction_cone_violation"] <= 1e-6

# %% [markdown]
# ## Heel strikes and the summary plot
#
# A heel strike is a foot touching down after time in the air; the touch-down time is
# isolated inside the step. `summary.png` (`plot_gait_summary`) shows joint angles,
# vertical contact forces, torso height and pitch, and the machine's phases.

# %%
for i, t, side in heel_strikes(model, traj):
    print(f"heel strike: {side:<5} foot at t = {t:.3f} s")
display(Image(filename=str(OUT / "summary.png")))

# %% [markdown]
# ## The same from the command line
#
# ```bash
# newtonjax walk --seconds 20 --out out/walk
# newtonjax check-gait out/walk --no-fall --min-distance 1.5 --max-foot-slip 1e-3
# ```
#
# The statistics table above can also be rebuilt from a `metrics.json`:

# %%
print(statistics_table(statistics_rows(model, program, metrics)[:8]))
