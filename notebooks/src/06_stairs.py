# %% [markdown]
# # 06 · Stairs: the climbing algorithm
#
# `controllers.walking.climbing_program` is the walking machine built with
# `walking_controller(model, climb=True)`: the same states and procedures, with these
# terrain-aware changes, all of them on the control side:
#
# - **Footholds** snap onto a tread (past its edge by `edge_margin`), and the swing heel's
#   quintic path has a lift that clears every step edge it crosses.
# - **The swing foot rises before it moves forward** (`lift_first` of the swing): the
#   rear foot's toe stands a centimetre from the next riser, so a path that went up and
#   forward at once would kick it.
# - **In double support the COM travels along the line** from the rear support point to
#   the front one: its sideways target follows its forward progress, so it stays inside
#   the support polygon even when the forward motion is slow.
# - **The rise is split**: `rise_in_double` of a step's rise is made in double support,
#   blended by the same progress (the rear leg still reaches the lower tread); the rest is
#   made on the front leg after lift-off, its height target ramped by a smooth step over
#   `rise_time` (a jump in the target launched the figure off its stance foot).
#
# `ClimbParams` are its numbers. The gait is statically balanced like the walk, and slow:
# a step of one tread about every 4.3 s.
#
# The short version (CI) puts a 3-step staircase 0.4 m ahead, so that the first swing
# meets it, and climbs for 11 s (two treads). `NEWTONJAX_NB_FULL=1` climbs all 8 steps
# of `newtonjax climb`'s default staircase (1 m ahead) in 60 s.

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

import newtonjax as nj

nj.enable_compile_cache()  # compiled programs kept on disk: a rerun skips most of XLA's work

if get_ipython() is not None:  # importing newtonjax selects matplotlib's Agg backend: draw inline again
    get_ipython().run_line_magic("matplotlib", "inline")

FULL = os.environ.get("NEWTONJAX_NB_FULL") == "1"
STAIRS = ({"start": 1.0, "steps": 8, "rise": 0.15, "run": 0.30} if FULL   # `newtonjax climb`'s default
          else {"start": 0.4, "steps": 3, "rise": 0.15, "run": 0.30})
SECONDS = 60.0 if FULL else 11.0
OUT = pathlib.Path(tempfile.mkdtemp(prefix="newtonjax-nb06-"))
print("full version" if FULL else "short version", STAIRS, f"{SECONDS:g} s")

# %% [markdown]
# ## The climbing parameters
#
# What `ClimbParams` changes from `WalkParams`:

# %%
walk, climb = WalkParams(), ClimbParams()
for f in dataclasses.fields(WalkParams):
    a, b = getattr(walk, f.name), getattr(climb, f.name)
    if a != b:
        print(f"  {f.name:<15} walk {a:<6g} climb {b:g}")
for f in sorted(set(f.name for f in dataclasses.fields(ClimbParams)) - set(f.name for f in dataclasses.fields(WalkParams))):
    print(f"  {f:<15} (climbing only)   {getattr(climb, f):g}")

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
# ## Up the stairs
#
# The heights of both heels and of the COM over time, against the treads' heights; and
# the COM's path over the staircase (side view). Each heel sits on a tread between swings
# and goes up one tread per swing; the COM rises partly in double support and the rest on
# the front leg.

# %%
com = np.einsum("tbi,b->ti", pos, np.asarray(model.mass)) / float(np.sum(model.mass))
fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4))
for k in range(STAIRS["steps"] + 1):
    a1.axhline(k * rise, color="0.85", lw=0.8, zorder=0)
for side in ("left", "right"):
    a1.plot(t, point_path(f"{side}_foot")[:, 2], label=f"{side} heel")
a1.plot(t, com[:, 2] - com[0, 2], "k", label="COM height gained")
for i, ts, side in strikes:
    a1.axvline(ts, color="0.6", ls=":", lw=0.8)
a1.set(xlabel="t (s)", ylabel="z (m)", title="heels and COM (dotted: heel strikes)")
a1.legend(fontsize=8)
for k in range(STAIRS["steps"]):
    a2.add_patch(Rectangle((start + k * run, 0), run if k < STAIRS["steps"] - 1 else 1.0, (k + 1) * rise,
                           color="0.8", zorder=0))
a2.plot(com[:, 0], com[:, 2], "k", lw=1, label="COM")
for side in ("left", "right"):
    h = point_path(f"{side}_foot")
    a2.plot(h[:, 0], h[:, 2], lw=0.8, label=f"{side} heel")
a2.set(xlabel="x (m)", ylabel="z (m)", title="side view", aspect="equal")
a2.legend(fontsize=8)
plt.show()

# %% [markdown]
# ## What happened
#
# The metrics: whether it fell, how far it got, how much its COM rose. Contacts stay
# honest throughout: they only push, inside the friction cone.

# %%
for k in ("fell", "time_to_fall", "fall_reason", "distance", "height_gained", "steps", "torso_height_min",
          "max_tensile_contact_force", "friction_cone_violation", "foot_slip"):
    print(f"  {k:<27} {metrics[k]}")
print("states:", metrics["time_in_state"]["walk"])
assert metrics["max_tensile_contact_force"] <= 1e-6 and metrics["friction_cone_violation"] <= 1e-6
assert not metrics["fell"] and not metrics["diverged"]
# Both heels end on a tread: the second (short version) or the top of the staircase (full).
heels_end = [point_path(f"{side}_foot")[-1, 2] for side in ("left", "right")]
print("heels end at z =", np.round(heels_end, 3), "m")
assert min(heels_end) > (STAIRS["steps"] if FULL else 2) * rise - 0.01
display(Image(filename=str(OUT / "summary.png")))

# %% [markdown]
# ## Walking to the stairs, climbing, walking on
#
# The climbing algorithm above starts at the foot of the staircase. To combine it with the
# walking algorithm, `controllers.walking.route_program` includes both under a
# higher-level machine `route` (`Controller.include`), each reading its own part of
# `RouteParams`. The walk ends when its next step would land on a step. The climb runs
# from there and ends once both feet stand on the top. Then the walk takes over again.
# Every hand-over is decided by the world state. Run it from the command line (it takes
# several minutes on 2 cores):
#
# ```bash
# newtonjax walk --stairs-at 1.5 --steps 8 --seconds 85 --out out/route
# ```
#
# Its machines are listed here without running it:

# %%
from controllers.walking import route_program  # noqa: E402

route = route_program(model)
for m in route.machines:
    print(f"{m.name:<12} active in {m.active_in}  states {m.states}")
