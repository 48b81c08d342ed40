# %% [markdown]
# # 06 · Stairs: what the climbing algorithm does today
#
# `controllers.walking.climbing_program` is the walking machine with terrain-aware
# procedures: footholds snapped onto a tread (past its edge by `edge_margin`), a swing
# heel path (a quintic with a lift) that clears the step edges, and the COM height held
# over the support foot. `ClimbParams` are its numbers: a step of one tread, a higher,
# slower swing, the torso loosely upright.
#
# **Climbing does not work yet.** The biped gets its swing foot onto the first tread;
# later, when the rear leg has to reach (without a heel-off) and the body has to rise over
# the front foot, it falls. This notebook shows what happens, honestly: the foot path
# clearing the edge, the landing on the tread, and the fall (full version).
#
# The short version (CI) puts the staircase 0.3 m ahead, so that the first swing meets
# it, and runs 3 s. `NEWTONJAX_NB_FULL=1` uses the bundled `biped_stairs` model (the
# staircase 1.5 m ahead: a few steps of walking first) for 20 s.

# %%
import dataclasses
import os
import pathlib
import tempfile

import matplotlib.pyplot as plt
import numpy as np
from IPython import get_ipython
from IPython.display import Image, display
from matplotlib.patches import Rectangle

from controllers.biped_run import run_walk, setup
from controllers.walking import ClimbParams, WalkParams
from tuning.metrics import heel_strikes

if get_ipython() is not None:  # importing newtonjax selects matplotlib's Agg backend: draw inline again
    get_ipython().run_line_magic("matplotlib", "inline")

FULL = os.environ.get("NEWTONJAX_NB_FULL") == "1"
STAIRS = ({"start": 1.5, "steps": 8, "rise": 0.15, "run": 0.30} if FULL   # as biped_stairs.toml
          else {"start": 0.30, "steps": 3, "rise": 0.15, "run": 0.30})
SECONDS = 20.0 if FULL else 3.0
OUT = pathlib.Path(tempfile.mkdtemp(prefix="newtonjax-nb06-"))
print("full version" if FULL else "short version", STAIRS, f"{SECONDS:g} s")

# %% [markdown]
# ## The climbing parameters
#
# What `ClimbParams` changes from `WalkParams`:

# %%
walk, climb = WalkParams(), ClimbParams()
for f in dataclasses.fields(ClimbParams):
    a, b = getattr(walk, f.name), getattr(climb, f.name)
    if a != b:
        print(f"  {f.name:<15} walk {a:<6g} climb {b:g}")

# %% [markdown]
# ## Run it
#
# `run_walk(..., stairs=..., algorithm="climb")` is what `newtonjax climb` runs: the biped
# model with the staircase (`newtonjax.models._biped.biped_spec(stairs=...)`), the climbing
# program, the metrics and the animation. A fall is not an error: the metrics report it.

# %%
traj, machine, metrics = run_walk(seconds=SECONDS, stairs=STAIRS, algorithm="climb", out=OUT, force=True,
                                  progress=False, report=True, fps=15 if FULL else 8)
model, program = setup(STAIRS, "climb")
display(Image(filename=str(OUT / "climb.gif")))

# %% [markdown]
# ## The swing foot clears the step edge
#
# Side view (x-z) of the swing foot's heel and toe tip on their way onto the first tread,
# with the staircase. The heel path is planned by `move_to_target(..., clear=boxes,
# margin=0.04, reach=foot length)`: a quintic whose lift makes the whole foot pass above
# each box edge it crosses by the margin.

# %%
def rotate(q, v):
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4), wxyz."""
    w, u = q[..., :1], q[..., 1:]
    t = 2 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


pos, quat, t = np.asarray(traj.pos), np.asarray(traj.quat), np.asarray(traj.t)
body, local = np.asarray(model.contact_body), np.asarray(model.contact_local)


def point_path(body_name):
    """World path (T, 3) of the middle of a body's contact points."""
    b = model.body_index(body_name)
    mid = local[body == b].mean(0)
    return pos[:, b] + rotate(quat[:, b], np.broadcast_to(mid, (len(t), 3)))


strikes = heel_strikes(model, traj)
first_side = strikes[0][2] if strikes else "right"
heel, toe = point_path(f"{first_side}_foot"), point_path(f"{first_side}_toe")
rise, run, start = STAIRS["rise"], STAIRS["run"], STAIRS["start"]
end = strikes[0][0] + 200 if strikes else len(t)

fig, ax = plt.subplots(figsize=(9, 4))
for k in range(min(STAIRS["steps"], 3)):
    ax.add_patch(Rectangle((start + k * run, 0), run if k < STAIRS["steps"] - 1 else 1.0, (k + 1) * rise,
                           color="0.8", zorder=0))
ax.plot(heel[:end, 0], heel[:end, 2], label=f"{first_side} heel")
ax.plot(toe[:end, 0], toe[:end, 2], label=f"{first_side} toe tip")
ax.plot([start], [rise], "kx", label="the first step's edge")
if strikes:
    i = strikes[0][0]
    ax.plot(heel[i, 0], heel[i, 2], "o", color="C0", label=f"strike at t = {t[i]:.2f} s")
ax.set(xlabel="x (m)", ylabel="z (m)", title="swing foot over the first step edge (side view)", aspect="equal")
ax.set_xlim(min(heel[:end, 0].min(), toe[:end, 0].min()) - 0.1, start + 2 * run)
ax.set_ylim(-0.02, 3 * rise + 0.05)
ax.legend(loc="upper left", fontsize=8)
plt.show()

# Clearance over the swing: from the last record with the foot on the ground before the
# strike, to the strike. At the record where a point's x crosses the edge, how far above
# the edge it is; and the closest any of the foot's contact points came to the edge.
slot_body = np.asarray(model.contact_bodies[0])
side_slots = np.isin(slot_body, [model.body_index(f"{first_side}_foot"), model.body_index(f"{first_side}_toe")])
down = (np.asarray(traj.contact_mode)[:, side_slots] != 0).any(1)  # mode 0: off
i_strike = strikes[0][0] if strikes else len(t) - 1
i_lift = int(np.flatnonzero(down[:i_strike])[-1]) + 1 if down[:i_strike].any() else 0
print(f"swing of the {first_side} foot: lift-off t = {t[i_lift]:.3f} s, strike t = {t[i_strike]:.3f} s")
for name, path in (("heel", heel), ("toe tip", toe)):
    seg = path[i_lift:i_strike + 1]
    cross = np.flatnonzero((seg[:-1, 0] < start) & (seg[1:, 0] >= start))
    if cross.size:
        k = cross[0]
        u = (start - seg[k, 0]) / (seg[k + 1, 0] - seg[k, 0])
        z_at = seg[k, 2] + u * (seg[k + 1, 2] - seg[k, 2])
        print(f"  {name:<8} crosses x = {start} m (the edge) {z_at - rise:+.3f} m above the edge")
    else:
        print(f"  {name:<8} does not cross the edge's x during the swing (ends at x = {seg[-1, 0]:.3f} m)")
corner = np.array([start, rise])
pts = [model.body_index(f"{first_side}_foot"), model.body_index(f"{first_side}_toe")]
closest = np.inf
for k in np.flatnonzero(np.isin(body, pts)):
    b = body[k]
    world = pos[i_lift:i_strike + 1, b] + rotate(quat[i_lift:i_strike + 1, b], np.broadcast_to(local[k], (i_strike + 1 - i_lift, 3)))
    closest = min(closest, float(np.min(np.linalg.norm(world[:, [0, 2]] - corner, axis=1))))
print(f"  closest approach of the foot's contact points to the edge: {closest:.3f} m (planned margin 0.04 m)")
landed = [s for s in strikes if s[0] < len(t)]
if landed:
    i, ts, side = landed[0]
    x_heel = heel[i, 0]
    print(f"first strike: {side} foot at t = {ts:.3f} s, heel at x = {x_heel:.3f} m, z = {heel[i, 2]:.3f} m "
          f"(tread from x = {start} m at z = {rise} m)")

# %% [markdown]
# ## What happened
#
# The metrics tell the rest: whether (and why) it fell, how far it got, how much its COM
# rose. Contacts stay honest throughout: they only push, inside the friction cone.

# %%
for k in ("fell", "time_to_fall", "fall_reason", "distance", "height_gained", "steps", "torso_height_min",
          "max_tensile_contact_force", "friction_cone_violation"):
    print(f"  {k:<27} {metrics[k]}")
print("states:", metrics["time_in_state"]["walk"])
assert metrics["max_tensile_contact_force"] <= 1e-6
display(Image(filename=str(OUT / "summary.png")))
