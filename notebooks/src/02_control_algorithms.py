# %% [markdown]
# # 02 · Control algorithms: Figure 1, a small state machine, masks, no retrace
#
# A *control algorithm* is a set of finite-state machines whose transitions add and
# remove equations on the motion (the paper's Figures 1 and 8). `controllers.Controller`
# compiles it once into the simulator's table of named equation slots: at run time the
# machine states are integers and the slots are switched on and off by masks in the
# `State`, so one compiled step serves every phase.
#
# Short version by default; `NEWTONJAX_NB_FULL=1` for the full one.

# %%
import inspect
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from IPython import get_ipython

import controllers as C
import controllers.examples as ex
import newtonjax as nj
from newtonjax import COM, BodyAccelerations, JointAngle, Unknown

nj.enable_compile_cache()  # compiled programs kept on disk: a rerun skips most of XLA's work

if get_ipython() is not None:  # importing newtonjax selects matplotlib's Agg backend: draw inline again
    get_ipython().run_line_magic("matplotlib", "inline")

FULL = os.environ.get("NEWTONJAX_NB_FULL") == "1"
print("full version" if FULL else "short version")

# %% [markdown]
# ## The paper's Figure 1
#
# ```
# initial-states { START }
# transition START -> CM-ACCEL when TRUE
# begin
#   new-unknown "r_cm''"
#   add-equation "r_cm'' = 1/M sum m_i r_i''"
#   add-function "r_cm'' = f(time)"
#   add-quadratic "Q = sum r_i'' + sum w_i'"
# end
# ```
#
# In Python, line for line, on a five-link chain hanging from the world
# (`controllers.examples.draped_chain5`, every joint actuated). `f(time)` is
# `ex.cm_accel`: a circle of radius `amplitude` in the y-z plane. Every number is a
# leaf of the parameter module `ex.Figure1Params`, passed to the rollout.

# %%
chain = ex.draped_chain5()
ctl = C.Controller(chain)
fig1 = ctl.machine("figure1", initial="START")
fig1.transition("START", "CM-ACCEL", when=C.TRUE, actions=[
    C.new_unknown("cm-accel", 3),
    C.add_named_equation("cm-accel-def", [(1.0, Unknown("cm-accel")), (-1.0, COM())]),
    C.add_function("cm-accel", ex.cm_accel),
    C.add_quadratic("Q", BodyAccelerations(), weight=lambda c: c.params.q_weight),
])
figure1 = ctl.build()
print(inspect.getsource(ex.cm_accel))

# %%
params = ex.Figure1Params(amplitude=0.5, frequency=1.0)
dt = 1e-3
n = 2000 if FULL else 800
final, traj, machine = figure1.rollout(figure1.init_state(), n, dt, params)
print("machine states:", [figure1.state_names("figure1")[int(s)] for s in np.unique(np.asarray(machine[:, 0]))])

m = np.asarray(chain.mass)
com = np.einsum("b,tbi->ti", m / m.sum(), np.asarray(traj.pos))
# Semi-implicit Euler: the second difference of the COM positions is each step's solved
# COM acceleration, so it must equal f(t) to solver precision.
acc = (com[2:] - 2 * com[1:-1] + com[:-2]) / dt**2
t = np.asarray(traj.t[1:-1])
w = 2 * np.pi * float(params.frequency)
want = float(params.amplitude) * np.stack([0 * t, np.cos(w * t), np.sin(w * t)], -1)
err = np.max(np.abs(acc - want))
print(f"max |r_cm'' - f(t)| = {err:.2e} m/s^2, max solver residual {float(np.max(traj.residual)):.1e}, "
      f"max joint constraint error {float(np.max(traj.constraint_error)):.1e}")
assert err < 1e-6

fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
axes[0].plot(com[:, 1], com[:, 2])
axes[0].set(xlabel="COM y (m)", ylabel="COM z (m)", title="Figure 1: the COM path", aspect="equal")
axes[1].semilogy(t, np.maximum(np.linalg.norm(acc - want, axis=1), 1e-16))
axes[1].set(xlabel="t (s)", ylabel="|r_cm'' - f(t)| (m/s^2)", title="the equation holds")
fig.tight_layout()
plt.show()

# %% [markdown]
# ## A small state machine
#
# A planar arm (two links on revolute joints about y, `planar_arm`) whose shoulder is held
# level by a PD equation while a machine swings the elbow back and forth:
#
# ```
# START  -> FLEX    when TRUE:            add ELBOW-FLEX (PD to `up`)
# FLEX   -> EXTEND  when elbow > up - m:  remove ELBOW-FLEX, add ELBOW-EXTEND (PD to `down`)
# EXTEND -> FLEX    when elbow < down + m: remove ELBOW-EXTEND, add ELBOW-FLEX
# ```
#
# The guards are plain Python functions of the context `c` (its `c.inst` is the world
# at that instant, `c.params` the parameters). A counter in the guard counts how often
# JAX *traces* it: once per compile, not once per step.

# %%
arm = nj.load_model("planar_arm")
TRACES = {"n": 0}


def elbow(c):
    TRACES["n"] += 1  # runs only while JAX traces the step
    return JointAngle("elbow").value(c.inst)[0]


class SwingParams(eqx.Module):
    """Targets, margin and PD horizon of the elbow machine (array leaves: no retrace)."""

    up: jax.Array
    down: jax.Array
    margin: jax.Array
    horizon: jax.Array


ctl = C.Controller(arm)
ctl.equation(C.set_angle_with_pd("shoulder-hold", "shoulder", [0.0], 0.2), active=True)
ctl.equation(C.set_angle_with_pd("elbow-flex", "elbow"))
ctl.equation(C.set_angle_with_pd("elbow-extend", "elbow"))
sw = ctl.machine("swing", initial="START")
sw.transition("START", "FLEX", C.TRUE, [
    C.add_equation("elbow-flex", target=lambda c: c.params.up, horizon=lambda c: c.params.horizon)])
sw.transition("FLEX", "EXTEND", C.Predicate(lambda c: elbow(c) > c.params.up - c.params.margin, "elbow up"), [
    C.remove_equation("elbow-flex"),
    C.add_equation("elbow-extend", target=lambda c: c.params.down, horizon=lambda c: c.params.horizon)])
sw.transition("EXTEND", "FLEX", C.Predicate(lambda c: elbow(c) < c.params.down + c.params.margin, "elbow down"), [
    C.remove_equation("elbow-extend"),
    C.add_equation("elbow-flex", target=lambda c: c.params.up, horizon=lambda c: c.params.horizon)])
swing = ctl.build()
print("slots:", [s.name for s in swing.equations.slots])
print("states:", swing.state_names("swing"))
# `build` also bounds the hard rows the machine can have on at once (the shoulder and one
# elbow equation): the step factorises that many slot rows, not the whole table.
print("hard rows on at once, at most:", swing.max_active_rows, "of", len(swing.equations.slots))
assert swing.max_active_rows == 2

# %% [markdown]
# ## Masks switching in the `State`
#
# `State.slot_active` holds one boolean per equation slot; `State.control.machine` the
# machines' states. A `lax.scan` over `Program.step` records both at every step (and the
# link orientations, from which the elbow angle follows: both links turn about y).

# %%
@eqx.filter_jit
def run(program, state, params, n_steps, dt):
    def body(st, _):
        st, _info = program.step(st, dt, params)
        return st, (st.t, st.control.machine, st.slot_active, st.bodies.quat)
    return jax.lax.scan(body, state, None, length=n_steps)


def pitch(q):  # rotation angle about y of a (..., 4) wxyz quaternion turning about y
    return 2 * np.arctan2(q[..., 2], q[..., 0])


p1 = SwingParams(*(jnp.asarray(v) for v in (0.8, -0.8, 0.1, 0.15)))
sdt, sn = 5e-3, (1200 if FULL else 400)
st0 = swing.init_state()
_, (ts, mach, active, quat) = run(swing, st0, p1, sn, sdt)
n_traces_first = TRACES["n"]
ts, mach, active, quat = map(np.asarray, (ts, mach, active, quat))
q_elbow = pitch(quat[:, 1]) - pitch(quat[:, 0]) - (pitch(np.asarray(st0.bodies.quat[1])) - pitch(np.asarray(st0.bodies.quat[0])))
names = [s.name for s in swing.equations.slots]

fig, axes = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
axes[0].plot(ts, q_elbow)
for v in (float(p1.up), float(p1.down)):
    axes[0].axhline(v, color="0.7", ls="--", lw=0.8)
axes[0].set(ylabel="elbow (rad)")
axes[1].step(ts, mach[:, 0], where="post")
axes[1].set(yticks=range(len(swing.state_names("swing"))), yticklabels=swing.state_names("swing"))
axes[2].imshow(active.T, aspect="auto", interpolation="nearest", cmap="Greys",
               extent=(ts[0], ts[-1], len(names) - 0.5, -0.5))
axes[2].set(yticks=range(len(names)), yticklabels=names, xlabel="t (s)")
axes[0].set_title("the machine switches equation slots on and off (black: active)")
fig.tight_layout()
plt.show()
switches = int(np.sum(np.diff(mach[:, 0]) != 0))
print(f"{switches} transitions in {ts[-1]:.1f} s; elbow range [{q_elbow.min():.2f}, {q_elbow.max():.2f}] rad")
assert switches >= 3
flex, extend = names.index("elbow-flex"), names.index("elbow-extend")
assert not np.any(active[:, flex] & active[:, extend])  # never both

# %% [markdown]
# ## No retrace
#
# Running again with other parameter values (the same shapes and dtypes) reuses the
# compiled step: the guard is not traced again. Switching phases never retraces either:
# the transitions above all ran inside one compiled `lax.scan`.
#
# (Parameters that are Python floats are *static* under `eqx.filter_jit`, so each new
# value would compile again: make tuned parameters array leaves, as `SwingParams` here
# and the `eqx.field(converter=...)` fields of `ex.Figure1Params` do.)

# %%
p2 = SwingParams(*(jnp.asarray(v) for v in (0.5, -1.0, 0.05, 0.25)))
_, (ts2, mach2, active2, quat2) = run(swing, st0, p2, sn, sdt)
print(f"traces of the guard: {n_traces_first} after the first run, {TRACES['n']} after the second")
assert n_traces_first > 0 and TRACES["n"] == n_traces_first
assert not np.array_equal(np.asarray(mach2), mach)  # ...and the new values took effect

# %% [markdown]
# ## The worked example with a user event
#
# `controllers.examples.planar_arm_program` is a two-machine algorithm: `arm` reaches a
# target with a quintic, then holds its elbow by PD while the shoulder goes limp; `counter`
# counts a user event (the end point crossing a vertical line, isolated inside the step).

# %%
print(inspect.getsource(ex.planar_arm_program))
program, final, atraj, amachine = ex.planar_arm(ex.ArmParams(), n_steps=3000 if FULL else 1300,
                                                dt=1e-3 if FULL else 2e-3)
arm_states = program.state_names("arm")
print("arm machine visited:", [arm_states[s] for s in dict.fromkeys(np.asarray(amachine[:, 0]).tolist())])
swings = float(final.control.vars[program.var_names.index("swings")])
print(f"swings counted in {float(atraj.t[-1]):.1f} s:", swings)
assert swings >= 1
