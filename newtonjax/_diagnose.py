"""What went wrong in a rollout, and where: faults found in a recorded `Trajectory`.

Two tiers (STYLE.md, Errors). Inside jit, `rollout_status` turns a trajectory into a
`RolloutStatus` (a fault code and the first faulty record, as arrays), so a jitted caller
keeps going and looks at it afterwards. Outside jit, `explain` turns a status into a
`Fault` that names the step, the time, the bodies, joints or equations and the quantity
that went wrong; `equation_residuals` re-assembles one instant with the public step
functions and splits the solver's KKT residual over the rows it came from (joints, contact
slots, named equations), which is how over-constrained or conflicting control equations
are named instead of being silently least-squared away. `simulate_checked` runs a model in
jitted chunks and stops at the first fault.

Faults, in the order they are looked for at a record:
- `non-finite`: NaN or Inf in a body's position, orientation, velocity or angular velocity;
- `energy`: the energy grew past `energy_growth` times the model's energy scale
  (|E(0)| + M |g| * 1 m + M * 1 (m/s)^2: exploding, not the work of sane actuators);
- `constraint`: a joint's position error above `constraint_limit` (m, or the cosine error
  of its axes); a controller's blown-up step is recorded as an infinite error;
- `residual`: the step's KKT residual (max |A x - b| over the active rows) above
  `residual_limit`: the active equations cannot all hold.
"""

from __future__ import annotations

import dataclasses
import time as _time
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Float, Int
from ._equations import Equations, empty_equations
from ._kinematics import BodyState, _row_tables, joint_rows, kinematics
from ._model import Model
from ._run import _chunk_size
from ._state import State

OK, NON_FINITE, ENERGY, CONSTRAINT, RESIDUAL = range(5)
FAULT_KINDS = ("ok", "non-finite", "energy", "constraint", "residual")

ENERGY_GROWTH = 10.0  # x the energy scale
CONSTRAINT_LIMIT = 0.1  # m: a joint coming apart (as `controllers` uses)
# Absolute: consistent rows (closed loops, flat feet) solve to 1e-10..1e-6 in the examples
# and the walking biped (the constraint-force mixing of `_solve`); a conflict between two
# targets leaves a residual of the order of the accelerations they ask for.
RESIDUAL_LIMIT = 1e-3


class RolloutStatus(eqx.Module):
    """A rollout's health, as arrays (jittable): `code` (one of `OK`, `NON_FINITE`, `ENERGY`,
    `CONSTRAINT`, `RESIDUAL`; `FAULT_KINDS[code]` names it), `record` (the first faulty record
    of the trajectory, -1 when none) and `value` (the offending number at that record)."""

    code: Int[Array, ""]
    record: Int[Array, ""]
    value: Float[Array, ""]

    @property
    def ok(self):
        """True (an array) when no fault was found."""
        return self.code == OK


def energy_scale(model: Model, energy0) -> Float[Array, ""]:
    """The energy a fault is measured against: |E(0)| + M |g| (1 m) + M (1 m/s)^2, in J."""
    mass = jnp.sum(model.mass)
    return jnp.abs(energy0) + mass * jnp.linalg.norm(model.gravity) + mass


def energy_limit(model: Model, energy0, growth: float = ENERGY_GROWTH):
    """The energy above which a rollout has exploded: E(0) + `growth` x `energy_scale` (J)."""
    return energy0 + growth * energy_scale(model, energy0)


@eqx.filter_jit
def rollout_status(model: Model, traj, *, energy_growth: float = ENERGY_GROWTH,
                   constraint_limit: float = CONSTRAINT_LIMIT,
                   residual_limit: float = RESIDUAL_LIMIT) -> RolloutStatus:
    """Scan a `Trajectory` for the first fault (see the module docstring); jittable.

    **Arguments:**
    - `model`: the model simulated.
    - `traj`: its `Trajectory` (record 0 the initial state).
    - `energy_growth`, `constraint_limit`, `residual_limit`: the thresholds (None or inf
      turns one check off).

    **Returns:** a `RolloutStatus`.
    """
    inf = jnp.inf
    lim = lambda v: inf if v is None else v  # noqa: E731
    finite = jnp.ones(traj.t.shape, bool)
    for a in (traj.pos, traj.quat, traj.vel, traj.omega):
        finite = finite & jnp.all(jnp.isfinite(a.reshape(a.shape[0], -1)), axis=1)
    e = traj.energy
    growth = e - e[0]
    err, res = traj.constraint_error, traj.residual
    # The fault of each record, by priority; NaN in a measure counts as a fault of it.
    checks = [(~finite, jnp.zeros_like(e), NON_FINITE),
              (~(e <= energy_limit(model, e[0], lim(energy_growth))), growth, ENERGY),
              (~(err <= lim(constraint_limit)), err, CONSTRAINT),
              (~(res <= lim(residual_limit)), res, RESIDUAL)]
    code = jnp.zeros(e.shape, jnp.int32)
    value = jnp.zeros_like(e)
    for bad, v, c in reversed(checks):
        code = jnp.where(bad, c, code)
        value = jnp.where(bad, v, value)
    any_bad = jnp.any(code != OK)
    k = jnp.argmax(code != OK)
    return RolloutStatus(code=jnp.where(any_bad, code[k], OK).astype(jnp.int32),
                         record=jnp.where(any_bad, k, -1).astype(jnp.int32),
                         value=jnp.where(any_bad, value[k], 0.0))


@dataclasses.dataclass(frozen=True)
class Fault:
    """A rollout fault, explained (see `explain`): `kind` (`FAULT_KINDS`), `step` (the step
    whose result is bad, = its record index), `time` (s, of that record), `quantity` and
    `value`/`limit`, the `bodies`, `joints` and `equations` involved, and `message`."""

    kind: str
    step: int
    time: float
    quantity: str
    value: float
    limit: float
    bodies: tuple[str, ...] = ()
    joints: tuple[str, ...] = ()
    equations: tuple[str, ...] = ()
    message: str = ""

    def __str__(self) -> str:
        return self.message


def _record_bodies(traj, k) -> BodyState:
    return BodyState(jnp.asarray(traj.pos[k]), jnp.asarray(traj.quat[k]), jnp.asarray(traj.vel[k]),
                     jnp.asarray(traj.omega[k]))


@eqx.filter_jit
def _row_errors(model, bodies):
    return joint_rows(model, kinematics(model, bodies))[2]


@eqx.filter_jit
def _rotations(model, bodies):
    return kinematics(model, bodies).rot[:-1]


def _joint_errors(model: Model, bodies: BodyState) -> np.ndarray:
    """Per joint, its largest position-level constraint error (m, or axis cosine)."""
    if not model.n_joints:
        return np.zeros(0)
    err = np.abs(np.asarray(_row_errors(model, bodies)))
    point, dot, line = _row_tables(model)
    owner = np.concatenate([np.repeat(point, 3), dot[:, 0], line[:, 0]]).astype(int)
    out = np.zeros(model.n_joints)
    np.maximum.at(out, owner, err)
    return out


def _kinetic_per_body(model: Model, traj, k) -> np.ndarray:
    m = np.asarray(model.mass)
    v, w = np.asarray(traj.vel[k]), np.asarray(traj.omega[k])
    r = np.asarray(_rotations(model, _record_bodies(traj, k)))
    inertia = np.einsum("bij,bjk,blk->bil", r, np.asarray(model.inertia), r)
    return 0.5 * m * np.sum(v * v, -1) + 0.5 * np.einsum("bi,bij,bj->b", w, inertia, w)


def explain(model: Model, traj, status: RolloutStatus | None = None, *, equations: Equations | None = None,
            state: State | None = None, params=None, dt=None, energy_growth: float = ENERGY_GROWTH,
            constraint_limit: float = CONSTRAINT_LIMIT, residual_limit: float = RESIDUAL_LIMIT,
            first_step: int = 0) -> Fault | None:
    """Explain a rollout's first fault with names (outside jit).

    **Arguments:**
    - `model`, `traj`: what was simulated and its record.
    - `status`: from `rollout_status` (computed here when None, with the limits given).
    - `equations`, `params`: the equation table and parameters of the rollout, to name the
      conflicting equations of a `residual` fault.
    - `state`: the rollout's initial state (or any state with its equation masks, data and
      actuation): the instant of a `residual` fault is rebuilt from it with the bodies, time
      and contact modes of the record before the fault (exact for physics alone and for
      equations that stay switched as they were; default `init_state(model, equations)`).
    - `dt`: the step (s); by default from the record times.
    - `first_step`: the step number of `traj`'s record 0, when `traj` is a window (a chunk)
      of a longer rollout: the fault's `step` and message count from the rollout's start.

    **Returns:** a `Fault`, or None when the rollout is healthy.
    """
    if status is None:
        status = rollout_status(model, traj, energy_growth=energy_growth, constraint_limit=constraint_limit,
                                residual_limit=residual_limit)
    code, k = int(status.code), int(status.record)
    if code == OK:
        return None
    t = np.asarray(traj.t)
    time = float(t[k])
    step = k + first_step
    where = f"at step {step} (t = {time:.4f} s)"
    names = model.body_names
    if code == NON_FINITE:
        bad, what = [], []
        for label, arr in (("position", traj.pos), ("orientation", traj.quat), ("velocity", traj.vel),
                           ("angular velocity", traj.omega)):
            rows = ~np.isfinite(np.asarray(arr[k])).all(axis=-1)
            for b in np.nonzero(rows)[0]:
                bad.append(names[b]) if names[b] not in bad else None
                what.append(f"{names[b]} {label}")
        before = f"; the step before: energy {float(np.asarray(traj.energy)[k - 1]):.4g} J, solver residual " \
                 f"{float(np.asarray(traj.residual)[k - 1]):.3g}" if k > 0 else ""
        return Fault("non-finite", step, time, "state", float("nan"), float("nan"), tuple(bad),
                     message=f"the simulation diverged {where}: non-finite {', '.join(what[:8])}"
                             f"{' ...' if len(what) > 8 else ''}{before}")
    if code == ENERGY:
        e = np.asarray(traj.energy)
        scale = float(energy_scale(model, e[0]))
        limit = float(energy_limit(model, e[0], energy_growth))
        gain = _kinetic_per_body(model, traj, k) - _kinetic_per_body(model, traj, 0)
        order = [int(b) for b in np.argsort(-gain) if gain[b] > 0.1 * max(gain.max(), 1e-300)][:4]
        bodies = tuple(names[b] for b in order)
        detail = ", ".join(f"{names[b]} +{gain[b]:.3g} J" for b in order)
        return Fault("energy", step, time, "energy", float(e[k]), limit, bodies,
                     message=f"the simulation diverged {where}: exploding energy, {e[k]:.4g} J from {e[0]:.4g} J "
                             f"(limit E(0) + {energy_growth:g} x {scale:.4g} J); kinetic energy gained by "
                             f"{detail or 'no body'}")
    if code == CONSTRAINT:
        value = float(np.asarray(traj.constraint_error)[k])
        joints, bodies, detail = (), (), ""
        if np.isfinite(value) and model.n_joints:
            errs = _joint_errors(model, _record_bodies(traj, k))
            j = int(np.argmax(errs))
            world = model.n_bodies
            pair = [names[i] if i < world else "world" for i in (model.joint_parent[j], model.joint_child[j])]
            joints, bodies = (model.joint_names[j],), tuple(p for p in pair if p != "world")
            detail = f"; joint '{model.joint_names[j]}' ({pair[0]} - {pair[1]}) is off by {errs[j]:.3g}"
        elif not np.isfinite(value):
            detail = " (a controller flagged the step as blown up: a body too fast or a joint apart)"
        return Fault("constraint", step, time, "constraint error", value, constraint_limit, bodies, joints,
                     message=f"the simulation diverged {where}: joint constraint error {value:.3g} "
                             f"(limit {constraint_limit:g}){detail}")
    # RESIDUAL: re-assemble the instant the step started from and split the residual.
    value = float(np.asarray(traj.residual)[k])
    eqs = equations if equations is not None else empty_equations(model)
    if value == np.inf and eqs.max_active_rows is not None:
        return Fault("residual", step, time, "solver residual", value, residual_limit,
                     message=f"too many equations on in step {step} (t = {float(t[k - 1]):.4f} s): more hard "
                             f"equation rows were on than the table's max_active_rows = {eqs.max_active_rows} "
                             "(the bound the slot table was built with), so some were cut and the step is not "
                             "a solution. Build the table with a larger max_active_rows, or None")
    gap = None
    if dt is None:
        dt = float(t[k] - t[k - 1]) if k > 0 else None
    elif model.n_contacts and model.touchdown == "end":
        h = step_length(float(t[k - 1]), dt)
        dt, gap = h, h - dt
    start = _state_from_record(model, eqs, traj, k - 1, state, gap)
    rows = equation_residuals(model, eqs, start, params=params, dt=dt)
    involved = conflicting(rows, residual_limit)
    names_eq = tuple(r[1] for r in involved if r[0] == "equation")
    joints = tuple(dict.fromkeys(r[1] for r in involved if r[0] == "joint"))
    detail = "; ".join(f"{kind} '{n}' {r:.3g}" for kind, n, r, _ in involved[:8]) or (
        "none above the limit at the re-assembled instant (pass the rollout's initial state as `state`)"
        if state is None else
        "none above the limit at the re-assembled instant, so the residual arose in a part of the step "
        "that the re-assembly does not repeat (an impact's impulse solve, or a contact pass with held "
        "contacts)")
    return Fault("residual", step, time, "solver residual", value, residual_limit, joints=joints, equations=names_eq,
                 message=f"conflicting equations in step {step} (t = {float(t[k - 1]):.4f} s): solver residual "
                         f"{value:.3g} (limit {residual_limit:g}); the active equations cannot all hold, "
                         f"residual per equation: {detail}. Remove one of them, or make it loose")


def step_length(t_start: float, dt: float) -> float:
    """How long a step of a rollout on the grid `dt` that starts at `t_start` is, with
    touchdown "end" (`newtonjax.step`): `dt` from a time on the grid; from a touch-down
    that ended a step at `t_start` off it, what that step left plus `dt`, so that this one
    ends on the grid."""
    q = t_start / dt
    if abs(q - round(q)) < 1e-6:
        return dt
    return (np.floor(q) + 2.0) * dt - t_start


def _state_from_record(model: Model, equations: Equations, traj, k: int, template: State | None,
                       t_gap: float | None = None) -> State:
    """The state of record `k` (`template`'s control part); `t_gap`, with touchdown "end",
    what the step from it takes beyond the grid's step (`State.t_gap`)."""
    from ._state import init_state

    st = init_state(model, equations) if template is None else template
    st = dataclasses.replace(st, t=jnp.asarray(traj.t[k]), bodies=_record_bodies(traj, k),
                             n_steps=jnp.asarray(k, jnp.int32),
                             contact_mode=jnp.asarray(traj.contact_mode[k], jnp.int32))
    if t_gap is not None and st.t_gap is not None:
        st = dataclasses.replace(st, t_gap=jnp.asarray(t_gap, float))
    return st


def _row_groups(model: Model, equations: Equations) -> list[tuple[str, int]]:
    """(name, row count) of each block of rows, in the order `assemble` stacks them."""
    groups = []
    if model.n_joints:
        point, dot, line = _row_tables(model)
        owner = np.concatenate([np.repeat(point, 3), dot[:, 0], line[:, 0]]).astype(int)
        # Rows are stacked by family (points, axes, lines); each joint's rows are named alike.
        groups += [(("joint", model.joint_names[j]), 1) for j in owner]
    a, _ = model.contact_bodies
    groups += [(("contact", f"slot {i} ({model.body_names[a[i]]})"), 3) for i in range(model.n_contacts)]
    layout = equations.layout
    for i, slot in enumerate(equations.slots):
        if not equations.is_loose(i):
            groups.append((("equation", slot.name), slot.n_rows(model, layout)))
    return groups


def equation_residuals(model: Model, equations: Equations, state: State, *, params=None, dt=None):
    """The KKT residual of one instant, per block of rows (outside jit).

    Re-assembles and solves the instant of `state` with `newtonjax.accelerations` (with
    `dt`, velocity-level rows as the Euler step uses) and splits max |A x - b| over the
    active rows by where they came from.

    **Arguments:**
    - `model`, `equations`, `state`, `params`: the instant.
    - `dt`: the step (s), or None for acceleration-level rows (RK4).

    **Returns:** a list of `(kind, name, residual, relative)` sorted by residual, largest
    first: `kind` is "joint", "contact" or "equation", `name` the joint's or equation's name
    (a contact's slot and body), `residual` the largest |A x - b| of its active rows,
    `relative` that over (1 + |A||x| + |b|).
    """
    A, b, x, active = (np.asarray(a) for a in _instant_rows(model, equations, state, params, dt))
    r = np.abs(A @ x - b) * active
    scale = 1.0 + np.abs(A) @ np.abs(x) + np.abs(b)
    groups = _row_groups(model, equations)
    if sum(n for _, n in groups) != len(r):  # the assembly's row order changed
        raise RuntimeError(f"equation_residuals: {len(r)} rows assembled, {sum(n for _, n in groups)} expected")
    out, i = {}, 0
    for name, n in groups:
        if n:
            res, rel = float(np.max(r[i: i + n])), float(np.max(r[i: i + n] / scale[i: i + n]))
            old = out.get(name, (0.0, 0.0))
            out[name] = (max(old[0], res), max(old[1], rel))
        i += n
    return sorted(((kind, name, v[0], v[1]) for (kind, name), v in out.items()), key=lambda row: -row[2])


@eqx.filter_jit
def _instant_rows(model, equations, state, params, dt):
    from ._step import accelerations

    sol, system = accelerations(model, equations, state, params, dt)
    return system.A, system.b, sol.x, system.active


def conflicting(residuals, limit: float = RESIDUAL_LIMIT):
    """The rows of `equation_residuals` that take part in a conflict: residual above `limit`
    and at least 1% of the largest (a least-squares compromise spreads the residual over
    every equation of the conflicting set)."""
    if not residuals:
        return []
    top = residuals[0][2]
    return [row for row in residuals if row[2] > limit and row[2] >= 0.01 * top]


def save_fault_state(path, model: Model, traj, fault: Fault, *, force: bool = False, first_step: int = 0):
    """Write the records around a fault as an npz, atomically, for inspection.

    **Arguments:**
    - `path`: the `.npz` file.
    - `model`, `traj`: what was simulated and its record.
    - `fault`: from `explain`.
    - `force`: overwrite an existing file.
    - `first_step`: the step number of `traj`'s record 0, when `traj` is a window of a
      longer rollout (`fault.step` counts from the rollout's start).

    **Returns:** the path. Fields: `t`, `pos`, `quat`, `vel`, `omega`, `energy`,
    `constraint_error`, `residual`, `contact_mode` of the record before the fault and of the
    faulty one (leading axis 2; one when the fault is at record 0), `body_names`,
    `joint_names`, `fault_kind`, `fault_step`, `fault_time`, `fault_message`,
    `fault_bodies`, `fault_joints`, `fault_equations`.
    """
    from ._output import atomic_path

    k = fault.step - first_step
    if not 0 <= k < len(np.asarray(traj.t)):
        raise ValueError(f"save_fault_state: the fault's step {fault.step} is not in the records given "
                         f"(steps {first_step}..{first_step + len(np.asarray(traj.t)) - 1})")
    sel = slice(max(k - 1, 0), k + 1)
    arrays = {name: np.asarray(getattr(traj, name))[sel] for name in
              ("t", "pos", "quat", "vel", "omega", "energy", "constraint_error", "residual", "contact_mode")}
    arrays.update(
        body_names=np.array(model.body_names), joint_names=np.array(model.joint_names),
        fault_kind=np.array(fault.kind), fault_step=np.array(fault.step), fault_time=np.array(fault.time),
        fault_message=np.array(fault.message), fault_bodies=np.array(fault.bodies, dtype=str),
        fault_joints=np.array(fault.joints, dtype=str), fault_equations=np.array(fault.equations, dtype=str))
    with atomic_path(path, force) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
    return path


def simulate_checked(model: Model, state: State, seconds: float, dt: float, *, equations: Equations | None = None,
                     params=None, integrator: str = "euler", control: Callable | None = None,
                     progress: Callable[[float, float], None] | None = None, chunk: int = 2000,
                     energy_growth: float = ENERGY_GROWTH, constraint_limit: float = CONSTRAINT_LIMIT,
                     residual_limit: float = RESIDUAL_LIMIT):
    """Simulate in jitted chunks of `newtonjax.rollout` and stop at the first fault.

    **Arguments:**
    - `model`, `state`, `dt`, `equations`, `params`, `integrator`, `control`: as for `rollout`.
    - `seconds`: simulated time, rounded to a whole number of steps.
    - `progress`: called as `progress(t_done, t_total)` after each chunk.
    - `chunk`: steps per compiled chunk (a divisor of the step count when one is near).
    - `energy_growth`, `constraint_limit`, `residual_limit`: as for `rollout_status`.

    **Returns:** `(final_state, traj, stats, fault)`: the state after the last good chunk
    (or the whole run), the trajectory up to and including the faulty record, `stats`
    (`compile_time`, `run_time`, `n_steps` run) and the `Fault` (None when healthy).
    """
    n = int(round(seconds / dt))
    if n < 1:
        raise ValueError(f"seconds={seconds} is less than one step of dt={dt}")
    eqs = equations if equations is not None else empty_equations(model)
    c = _chunk_size(n, chunk)
    dt_arr = jnp.asarray(dt, float)  # traced: another dt does not recompile
    kw = dict(equations=eqs, params=params, integrator=integrator, control=control)
    limits = dict(energy_growth=energy_growth, constraint_limit=constraint_limit, residual_limit=residual_limit)
    parts, done, st = [], 0, state
    run_time = 0.0
    e0 = None
    fault = None
    t0 = _time.perf_counter()
    fn = _compiled_chunk(model, st, c, dt_arr, kw)
    compile_time = _time.perf_counter() - t0
    while done < n:
        t0 = _time.perf_counter()
        new, rec = fn(model, st, dt_arr)
        jax.block_until_ready(rec.t)
        run_time += _time.perf_counter() - t0
        keep = min(c, n - done)
        rec = jax.tree.map(lambda a, k=keep: a[: k + 1], rec)
        if e0 is not None:  # energy relative to the start of the whole run, not of the chunk
            rec = eqx.tree_at(lambda r: r.energy, rec, rec.energy.at[0].set(e0))
        status = rollout_status(model, rec, **limits)
        if int(status.code) != OK:
            k = int(status.record)
            full = _concat(parts + [rec])
            record = done + k
            status = RolloutStatus(code=status.code, record=jnp.asarray(record, jnp.int32), value=status.value)
            fault = explain(model, full, status, equations=eqs, state=st, params=params,
                            dt=dt if integrator == "euler" else None, **limits)
            traj = jax.tree.map(lambda a: a[: record + 1], full)
            return st, traj, {"compile_time": compile_time, "run_time": run_time, "n_steps": record}, fault
        if e0 is None:
            e0 = rec.energy[0]
        parts.append(rec)
        st = new
        done += keep
        if progress is not None:
            progress(done * dt, n * dt)
    return st, _concat(parts), {"compile_time": compile_time, "run_time": run_time, "n_steps": n}, None


_COMPILED: dict = {}
MAX_COMPILED = 4


def _compiled_chunk(model, state, n, dt, kw):
    """`rollout` of n steps compiled ahead of time (so compile and run time are told apart),
    kept for the next run of the same model, state layout, table and options."""
    from ._step import rollout

    def signature(tree):
        leaves, treedef = jax.tree.flatten(tree)
        return treedef, tuple((jnp.shape(a), str(jnp.result_type(a)), getattr(a, "weak_type", False))
                              if isinstance(a, (jax.Array, np.ndarray)) else a for a in leaves)

    # Arrays are arguments of the compiled rollout, so any model of the same structure (the
    # same file loaded again) reuses it.
    key = (signature((model, state, kw["equations"], kw["params"])), id(kw["control"]), kw["integrator"], n)
    if key not in _COMPILED:
        while len(_COMPILED) >= MAX_COMPILED:
            _COMPILED.pop(next(iter(_COMPILED)))
        fn = rollout.lower(model, state, n, dt, **kw).compile()
        # The entry keeps the control alive, so its id is not reused while it is cached.
        _COMPILED[key] = (kw["control"], lambda m, s, h, e, p, _f=fn: _f(m, s, n, h, equations=e, params=p,
                                                                         integrator=kw["integrator"],
                                                                         control=kw["control"]))
    fn = _COMPILED[key][-1]
    return lambda m, s, h: fn(m, s, h, kw["equations"], kw["params"])


def _concat(parts):
    """Chunks of records (each starting with the last record of the one before) as one."""
    if len(parts) == 1:
        return parts[0]
    return jax.tree.map(lambda *a: jnp.concatenate([a[0]] + [x[1:] for x in a[1:]]), *parts)
