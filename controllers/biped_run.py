"""Running the biped (issue 5): a walk or a climb as chunked rollouts with a progress bar,
then its metrics, trajectory, animation and gait summary written into a folder.

```python
from controllers.biped_run import run_walk
traj, machine, metrics = run_walk(seconds=20, out="out/walk", force=True)
traj, machine, metrics = run_walk(seconds=10, stairs=dict(start=1.0, steps=8, rise=0.15, run=0.30),
                                  algorithm="climb", out="out/climb")
```

The rollout runs in chunks of a fixed number of steps, so that one compiled function
serves every chunk, each starting from the state the last one ended in; after each chunk
the records are checked (non-finite numbers, an exploding joint constraint error) and a
`DivergenceError` names the step, time, body and quantity. A figure that falls is not an
error: the metrics say so (`fell`, `time_to_fall`, `fall_reason`).

Outputs in `out` (each written whole or not at all; an existing file is kept unless `force`):

- `metrics.json`: `tuning.metrics.gait_metrics` plus the run's settings.
- `trajectory.npz`: what `save_trajectory` writes (every step: poses, velocities, joint
  angles `joint_q`, joint wrenches, contact forces and modes, events...) plus
  `joint_torque` (T, J, 3, the actuation components, in `joint_q`'s order),
  `contact_body_names` (K,), `machine` (T, M) with `machine_names` (M,) and
  `machine_state_names` (M, S; "" pads), `external_force` (T, N, 3: the push force acting
  during the step that ends at each record), `pushes` (P, 5: time, fx, fy, fz, duration)
  with `push_bodies` (P,), `param_names` and `param_values`.
- `params.json`: every parameter of the run (a valid `--params` file).
- `summary.png`: `plot_gait_summary` with the machines' phases.
- `walk.gif` (`climb.gif` with stairs): `animate`, the machine state as an overlay.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import pathlib
import sys
import time
from collections.abc import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

import newtonjax as nj
from newtonjax import _diagnose as core_diagnose
from newtonjax._animate import animate as draw_animation
from newtonjax._animate import frame_indices, plot_gait_summary
from newtonjax._kinematics import BodyState, kinematics
from newtonjax._output import check_writable, save_json
from newtonjax._run import DivergenceError, _chunk_size, _diagnose
from newtonjax._spec import TOUCHDOWN_MODES

from . import walking
from ._algorithm import MAX_JOINT_ERROR, MAX_SPEED, MAX_SPIN
from ._diagnose import explain_rollout

# A joint constraint error above this (m, or rad for orientation rows) is a blow-up.
EXPLODING_CONSTRAINT_ERROR = 0.1
CHUNK_STEPS = 1000
STAIRS_KEYS = ("start", "steps", "rise", "run")
STAIRS_OPTIONAL = ("width", "landing")


class ParamsError(ValueError):
    """A parameters file or dict that does not fit the algorithm's parameters."""


# --- parameters ---------------------------------------------------------------------------

# Each algorithm's program builder and parameter class.
_ALGORITHMS = {"walk": (walking.walking_program, walking.WalkParams),
               "climb": (walking.climbing_program, walking.ClimbParams),
               "route": (walking.route_program, walking.RouteParams)}
ALGORITHMS = tuple(_ALGORITHMS)


def params_class(algorithm: str = "walk"):
    """The parameter class of an algorithm: `WalkParams`, `ClimbParams` ("climb") or
    `RouteParams` ("route": walk, climb the stairs, walk on)."""
    return _ALGORITHMS.get(algorithm, _ALGORITHMS["walk"])[1]


def _fields(params) -> tuple[str, ...]:
    """Every number's name; the fields of a nested parameters module as `outer.inner`."""
    out = []
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        if dataclasses.is_dataclass(value):
            out += [f"{f.name}.{n}" for n in _fields(value)]
        else:
            out.append(f.name)
    return tuple(out)


def _get(params, name: str):
    for part in name.split("."):
        params = getattr(params, part)
    return params


def _replaced(params, values: Mapping):
    """`params` with the (possibly dotted) fields in `values` replaced."""
    top: dict = {}
    for name, v in values.items():
        head, _, rest = name.partition(".")
        top.setdefault(head, {})
        if rest:
            top[head][rest] = v
        else:
            top[head] = v
    return dataclasses.replace(params, **{k: (_replaced(getattr(params, k), v) if isinstance(v, dict) else v)
                                          for k, v in top.items()})


def params_to_dict(params) -> dict[str, float]:
    """Every field of a parameters module as `{name: float}` (nested ones as `outer.inner`)."""
    return {name: float(_get(params, name)) for name in _fields(params)}


def params_to_json(params, path=None, *, force: bool = False) -> str:
    """The parameters as JSON text (every field); with `path`, also written there atomically."""
    data = params_to_dict(params)
    if path is not None:
        save_json(path, data, force=force)
    return json.dumps(data, indent=2, sort_keys=True) + "\n"


def apply_overrides(overrides: Mapping, base, source: str = "parameters"):
    """`base` with the fields named in `overrides` replaced (numbers only; a nested
    module's fields as `outer.inner`, e.g. `climb.time_in_air` of `RouteParams`).

    Raises `ParamsError` naming `source` and the key for an unknown field (with the nearest
    names) or a value that is not a finite number."""
    if not isinstance(overrides, Mapping):
        raise ParamsError(f"{source}: parameters must be a JSON object of name: number, "
                          f"not {type(overrides).__name__}")
    names = _fields(base)
    values = {}
    for key, value in overrides.items():
        if key not in names:
            close = difflib.get_close_matches(str(key), names, n=3, cutoff=0.6)
            hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
            raise ParamsError(f"{source}: unknown parameter '{key}'{hint} "
                              f"({type(base).__name__} has: {', '.join(names)})")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ParamsError(f"{source}: parameter '{key}' must be a finite number, got {value!r}")
        values[key] = float(value)
    return _replaced(base, values)


def params_from_json(source, base=None):
    """Parameters from a JSON file (a path) or an already parsed dict of overrides of `base`
    (default `WalkParams()`). Raises `ParamsError` naming the file (and line, for bad JSON)."""
    base = walking.WalkParams() if base is None else base
    if isinstance(source, Mapping):
        return apply_overrides(source, base)
    path = pathlib.Path(source)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ParamsError(f"{path}: no such parameters file") from None
    except OSError as e:
        raise ParamsError(f"{path}: cannot read it ({e.strerror})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise ParamsError(f"{path}: not valid JSON: {e.msg} at line {e.lineno}, column {e.colno}") from None
    return apply_overrides(data, base, source=str(path))


def _resolve_params(params, algorithm: str):
    cls = params_class(algorithm)
    if params is None:
        return cls()
    if isinstance(params, (str, pathlib.Path)):
        return params_from_json(params, cls())
    if isinstance(params, Mapping):
        return apply_overrides(params, cls())
    return params


# --- model, program, pushes ----------------------------------------------------------------

def check_stairs(stairs) -> dict | None:
    """A stairs dict (`start`, `steps`, `rise`, `run`; optional `width`, `landing`) checked."""
    if stairs is None:
        return None
    if not isinstance(stairs, Mapping):
        raise TypeError(f"stairs must be a dict with {', '.join(STAIRS_KEYS)}, not {type(stairs).__name__}")
    unknown = set(stairs) - set(STAIRS_KEYS) - set(STAIRS_OPTIONAL)
    missing = [k for k in STAIRS_KEYS if k not in stairs]
    if unknown or missing:
        raise ValueError(f"stairs: unknown {sorted(unknown)}, missing {missing} "
                         f"(needs {', '.join(STAIRS_KEYS)}; optional {', '.join(STAIRS_OPTIONAL)})")
    out = {k: float(v) for k, v in stairs.items()}
    if out["steps"] != int(out["steps"]) or out["steps"] < 1:
        raise ValueError(f"stairs: steps must be a whole number >= 1, got {stairs['steps']!r}")
    out["steps"] = int(out["steps"])
    for k in ("rise", "run") + tuple(k for k in STAIRS_OPTIONAL if k in out):
        if not out[k] > 0:
            raise ValueError(f"stairs: {k} must be positive, got {stairs[k]!r}")
    return out


_SETUPS: dict = {}


def setup(stairs=None, algorithm: str = "walk", touchdown: str = "finish"):
    """`(model, program)` for flat ground or a staircase, built once per process.
    `touchdown`: the model's `ModelSpec.touchdown` ("finish", the model file's, or "end")."""
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm must be one of {', '.join(map(repr, ALGORITHMS))}, not {algorithm!r}")
    if touchdown not in TOUCHDOWN_MODES:
        raise ValueError(f"touchdown must be one of {', '.join(map(repr, TOUCHDOWN_MODES))}, not {touchdown!r}")
    stairs = check_stairs(stairs)
    key = (tuple(sorted(stairs.items())) if stairs else None, algorithm, touchdown)
    if key not in _SETUPS:
        if stairs is None:
            spec = nj.load_model_spec(nj.example_path("biped"))
        else:
            from newtonjax.models._biped import biped_spec

            spec = biped_spec(stairs=stairs)
        model = nj.build_model(dataclasses.replace(spec, touchdown=touchdown))
        program = _ALGORITHMS[algorithm][0](model)
        _SETUPS[key] = (model, program)
    return _SETUPS[key]


def parse_push(text: str, default_body: str = "torso") -> tuple:
    """`"TIME,FX,FY,FZ,DURATION[,BODY]"` -> `(time, fx, fy, fz, duration, body)`."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) not in (5, 6):
        raise ValueError(f"push '{text}': give TIME,FX,FY,FZ,DURATION (s, N, N, N, s), optionally ,BODY; "
                         f"got {len(parts)} fields")
    try:
        nums = [float(p) for p in parts[:5]]
    except ValueError:
        raise ValueError(f"push '{text}': TIME,FX,FY,FZ,DURATION must be numbers") from None
    return (*nums, parts[5] if len(parts) == 6 else default_body)


def check_pushes(pushes: Sequence, model) -> tuple:
    """Pushes as `(time, fx, fy, fz, duration, body)` tuples of floats and a body name."""
    out = []
    for p in pushes:
        p = parse_push(p) if isinstance(p, str) else tuple(p)
        if len(p) == 5:
            p = (*p, "torso")
        if len(p) != 6:
            raise ValueError(f"push {p!r}: give (time, fx, fy, fz, duration[, body])")
        t0, fx, fy, fz, dur = (float(v) for v in p[:5])
        if not all(math.isfinite(v) for v in (t0, fx, fy, fz, dur)):
            raise ValueError(f"push {p!r}: numbers must be finite")
        if t0 < 0 or dur <= 0:
            raise ValueError(f"push {p!r}: the time must be >= 0 and the duration > 0")
        model.body_index(str(p[5]))  # names the bodies if unknown
        out.append((t0, fx, fy, fz, dur, str(p[5])))
    return tuple(out)


def external_forces(model, t, pushes) -> np.ndarray:
    """The push force on each body during the step that ends at each record (T, N, 3), as
    `Program.step` applies it (on while `time <= t_start < time + duration`)."""
    t = np.asarray(t)
    f = np.zeros((len(t), model.n_bodies, 3))
    start = np.concatenate([[-np.inf], t[:-1]])
    for t0, fx, fy, fz, dur, body in pushes:
        on = (start >= t0 - 1e-12) & (start < t0 + dur - 1e-12)
        f[on, model.body_index(body)] += (fx, fy, fz)
    return f


# --- the chunked rollout --------------------------------------------------------------------

def _strong(tree):
    """Drop weak types, so that every chunk's start state has one signature (one compile)."""
    return jax.tree.map(lambda a: jnp.asarray(a, dtype=a.dtype) if isinstance(a, jax.Array) else a, tree)


_COMPILED: dict = {}
MAX_COMPILED = 4


def traced_params(params):
    """`params` with every leaf a float64 array, to pass into a compiled rollout as an argument.

    A rollout compiled with its parameters as constants folds them into the arithmetic, and
    rounds differently from one compiled with them as inputs, as `tuning` compiles its
    losses. The walk is sensitive to rounding at its heel strikes (README, "The gait is
    sensitive"): with the default parameters the two part from step 5 and by 1.5e-2 m
    within 5 s, and `step_length` 0.251 m walked 20 s compiled in as constants but blows up
    at 4.03 s as an input. Every
    rollout here therefore takes all parameters as inputs, so that the same values give the
    same motion in `walk`, `check-gait`, `stability` and a tuning loss, and one compile
    serves every parameter set."""
    return jax.tree.map(lambda x: jnp.asarray(x, float), params)


def _compiled_chunk(program, state, n, dt, params, pushes):
    """The compiled rollout of `n` steps, `fn(state, params)` (cached per program, size, dt,
    the parameters' structure and the pushed bodies); pass `traced_params(params)`.

    A push's time, force and duration are inputs of the compiled rollout, like the
    parameters: one compile serves every push of the same count on the same bodies (a
    bisection over the force, `benchmarks/push.py`), and the motion is the one their
    values compiled in as constants gave, to the bit."""
    bodies = tuple(p[5] for p in pushes)
    key = (id(program), n, float(dt), jax.tree.structure(params), bodies)
    values = jnp.asarray([p[:5] for p in pushes], float).reshape(len(pushes), 5)
    if key not in _COMPILED:
        while len(_COMPILED) >= MAX_COMPILED:  # a tuning loop must not pile them up
            _COMPILED.pop(next(iter(_COMPILED)))

        def run(s, p, v):
            return program.rollout(s, n, dt, p, tuple((*v[i], b) for i, b in enumerate(bodies)))

        _COMPILED[key] = (program, jax.jit(run).lower(state, params, values).compile())  # keeps what the id names alive
    compiled = _COMPILED[key][-1]
    return lambda s, p: compiled(s, p, values)


class _ProgressBar:
    """One line on stderr: steps, simulated time, steps/s, the machine's state. On a terminal
    it redraws in place; otherwise a line every 10%."""

    def __init__(self, label: str, n_steps: int, dt: float, stream=None):
        self.label, self.n, self.dt = label, n_steps, dt
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty()
        self.last = -1

    def note(self, text: str):
        self.stream.write(f"{self.label}: {text}\n")
        self.stream.flush()

    def __call__(self, done: int, rate: float, phase: str):
        frac = done / self.n if self.n else 1.0
        text = (f"{done:>{len(str(self.n))}d}/{self.n} steps  {done * self.dt:6.2f}/{self.n * self.dt:.2f} s  "
                f"{rate:8,.0f} steps/s  {phase}")
        if self.tty:
            k = int(30 * frac)
            self.stream.write(f"\r{self.label} [{'#' * k}{'.' * (30 - k)}] {text}\033[K")
            if done >= self.n:
                self.stream.write("\n")
        else:
            decile = int(10 * frac)
            if decile != self.last:
                self.last = decile
                self.stream.write(f"{self.label}: {text}\n")
        self.stream.flush()


def _first_bad(rec, limit: float, energy_limit: float = np.inf) -> int | None:
    """Index of the first record of a chunk with non-finite numbers, a joint constraint
    error above `limit` or an energy above `energy_limit` (J) (None: all good)."""
    arrays = [np.asarray(a) for a in (rec.pos, rec.quat, rec.vel, rec.omega)]
    finite = np.all([np.isfinite(a).all(axis=(1, 2)) for a in arrays], axis=0)
    err = np.asarray(rec.constraint_error)
    bad = ~finite | ~np.isfinite(err) | (err > limit) | ~(np.asarray(rec.energy) <= energy_limit)
    return int(np.argmax(bad)) if bad.any() else None


def _divergence(model, rec, k: int, done: int, dt: float, state, limit: float,
                energy_limit: float = np.inf) -> DivergenceError:
    """The error for bad record k of a chunk whose record 0 is step `done`: which step,
    time, bodies and quantities (or joint); `.fault` holds the same as a `newtonjax.Fault`."""
    step = done + k
    finite = all(np.isfinite(np.asarray(a[k])).all() for a in (rec.pos, rec.quat, rec.vel, rec.omega))
    err = float(np.asarray(rec.constraint_error[k]))
    energy = float(np.asarray(rec.energy[k]))
    bodies, joints = (), ()
    if not finite:
        kind, quantity, value, bound = "non-finite", "state", float("nan"), float("nan")
        bodies = tuple(model.body_names[b] for b in range(model.n_bodies) if not all(
            np.isfinite(np.asarray(a[k][b])).all() for a in (rec.pos, rec.quat, rec.vel, rec.omega)))
        what = f"non-finite {_diagnose(model, rec, k)}"
    elif not err > limit and not energy <= energy_limit:
        kind, quantity, value, bound = "energy", "energy", energy, energy_limit
        kinetic = core_diagnose._kinetic_per_body(model, rec, k)
        top = [int(b) for b in np.argsort(-kinetic)[:3]]
        bodies = tuple(model.body_names[b] for b in top)
        what = (f"exploding energy {energy:.4g} J (limit {energy_limit:.4g} J); "
                "largest kinetic energies: " + ", ".join(f"{model.body_names[b]} {kinetic[b]:.3g} J" for b in top))
    elif not np.isfinite(err):
        kind, quantity, value, bound = "constraint", "controllers' blow-up guard", err, limit
        what = ("the controllers' blow-up guard stopped the step (a body faster than "
                f"{MAX_SPEED:g} m/s or {MAX_SPIN:g} rad/s, or a joint apart by {MAX_JOINT_ERROR:g} m); "
                f"{_fastest(model, rec, max(k - 1, 0))}")
    else:
        kind, quantity, value, bound = "constraint", "constraint error", err, limit
        kin = kinematics(model, BodyState(rec.pos[k], rec.quat[k], rec.vel[k], rec.omega[k]))
        gap = np.linalg.norm(np.asarray(kin.point_c - kin.point_p), axis=-1)
        joint = ""
        if len(gap):
            j = int(np.argmax(gap))
            joints, bodies = (model.joint_names[j],), (model.body_names[model.joint_child[j]],)
            joint = (f"; joint '{model.joint_names[j]}' ({model.body_names[model.joint_child[j]]}) anchors "
                     f"{gap[j]:.3g} m apart")
        what = f"joint constraint error {err:.3g} (limit {limit:g}){joint}"
    message = f"the simulation diverged at step {step} (t = {step * dt:.4f} s): {what}"
    out = DivergenceError(message, step=step, time=step * dt, state=state)
    out.fault = core_diagnose.Fault(kind, step, float(np.asarray(rec.t[k])), quantity, value, bound, bodies,
                                    joints, message=message)
    return out


def _fastest(model, rec, k: int) -> str:
    """The fastest body at record k (m/s and rad/s), for a blow-up's message."""
    v = np.linalg.norm(np.asarray(rec.vel[k]), axis=-1)
    w = np.linalg.norm(np.asarray(rec.omega[k]), axis=-1)
    b = int(np.argmax(v + w))
    return f"the step before it, body '{model.body_names[b]}' moved at {v[b]:.3g} m/s, {w[b]:.3g} rad/s"


def _conflict(program, rec, state, params, dt, pushes, done: int, limit: float) -> dict | None:
    """The first record of a chunk whose solver residual is above `limit` (the active hard
    equations cannot all hold), explained with the algorithm's equation names by replaying
    the chunk from `state` (its record 0, step `done`) to that instant; None when none."""
    res = np.asarray(rec.residual)
    over = ~(res <= limit)
    over[0] = False  # record 0 is the state carried in, checked with the chunk before
    if not over.any():
        return None
    k = int(np.argmax(over))
    status = core_diagnose.RolloutStatus(code=jnp.asarray(core_diagnose.RESIDUAL, jnp.int32),
                                         record=jnp.asarray(k, jnp.int32), value=jnp.asarray(res[k]))
    fault = explain_rollout(program, state, rec, params, dt=dt, pushes=pushes, status=status, start_step=done,
                            residual_limit=limit)
    return dict(step=fault.step, time=float(np.asarray(rec.t)[k - 1]), residual=float(res[k]),
                equations=list(fault.equations), joints=list(fault.joints), message=fault.message,
                steps_over_limit=int(over.sum()))


def rollout_chunks(program, params, n_steps: int, dt: float, *, pushes: tuple = (), chunk: int = CHUNK_STEPS,
                   progress: Callable | None = None, phase_names: Sequence[str] = (),
                   constraint_limit: float = EXPLODING_CONSTRAINT_ERROR, on_compile: Callable | None = None,
                   residual_limit: float = core_diagnose.RESIDUAL_LIMIT, warn: Callable | None = None):
    """`n_steps` of `program` from its initial state in chunks of one compiled size.

    Each chunk is checked before the next runs: non-finite numbers, a joint constraint
    error above `constraint_limit` or an energy above `newtonjax.energy_scale`'s limit
    (`ENERGY_GROWTH` x the scale above E(0)) raise `DivergenceError`; the first step whose
    solver residual is above `residual_limit` (hard equations that cannot all hold) is
    explained with the algorithm's equation names (`controllers.explain_rollout`), kept in
    `stats["conflict"]` and passed to `warn(message)`; the rollout goes on.

    **Returns:** `(traj, machine, stats)`: the whole `Trajectory` (n_steps + 1 records), the
    machine states (n_steps + 1, n_machines) and `compile_time`, `run_time`, `wall_time`
    (s), `chunk`, `conflict` (None, or a dict: step, time, residual, equations, joints,
    message, steps_over_limit within its chunk). A last chunk shorter than the others runs
    whole and is cut (no second compile). `progress(done, steps_per_second, phase)` is
    called after each chunk.
    """
    c = _chunk_size(n_steps, chunk)
    t_start = time.perf_counter()
    params = traced_params(params)
    st = _strong(program.init_state(params))
    if on_compile is not None:
        on_compile()
    t0 = time.perf_counter()
    fn = _compiled_chunk(program, st, c, dt, params, pushes)
    compile_time = time.perf_counter() - t0
    trajs, machines, done, run_time = [], [], 0, 0.0
    energy_limit, conflict = np.inf, None
    while done < n_steps:
        t0 = time.perf_counter()
        new, rec, mach = fn(st, params)
        jax.block_until_ready(rec.t)
        run_time += time.perf_counter() - t0
        keep = min(c, n_steps - done)
        rec = jax.tree.map(lambda a, k=keep: a[: k + 1], rec)
        mach = np.asarray(mach)[: keep + 1]
        first = 0 if not trajs else 1
        if not trajs:
            e0 = float(np.asarray(rec.energy[0]))
            energy_limit = float(core_diagnose.energy_limit(program.model, e0))
        bad = _first_bad(rec, constraint_limit, energy_limit)
        if bad is not None:
            err = _divergence(program.model, rec, bad, done, dt, st, constraint_limit, energy_limit)
            # What went before the bad record, for the outputs of a diverged run.
            parts = trajs + [jax.tree.map(lambda a, f=first, b=bad: a[f:b], rec)]
            mparts = machines + [mach[first:bad]]
            err.trajectory = jax.tree.map(lambda *a: jnp.concatenate(a), *parts)
            # The record before the fault and the faulty one, for `fault.npz`.
            err.fault_records = jax.tree.map(lambda a, b=bad: a[max(b - 1, 0): b + 1], rec)
            err.fault_first_step = done + max(bad - 1, 0)
            err.machine = np.concatenate(mparts)
            err.stats = {"compile_time": compile_time, "run_time": run_time,
                         "wall_time": time.perf_counter() - t_start, "chunk": c, "conflict": conflict}
            raise err
        if conflict is None and residual_limit is not None:
            conflict = _conflict(program, rec, st, params, dt, pushes, done, residual_limit)
            if conflict is not None and warn is not None:
                warn(conflict["message"])
        trajs.append(jax.tree.map(lambda a, f=first: a[f:], rec))
        machines.append(mach[first:])
        st = _strong(new)
        done += keep
        if progress is not None:
            state = int(mach[-1, 0]) if mach.ndim == 2 and mach.shape[1] else 0
            phase = phase_names[state] if 0 <= state < len(phase_names) else str(state)
            progress(done, done / max(run_time, 1e-9), phase)
    traj = jax.tree.map(lambda *a: jnp.concatenate(a), *trajs) if len(trajs) > 1 else trajs[0]
    stats = {"compile_time": compile_time, "run_time": run_time, "wall_time": time.perf_counter() - t_start,
             "chunk": c, "conflict": conflict}
    return traj, np.concatenate(machines), stats


# --- statistics ------------------------------------------------------------------------------

def statistics_table(rows) -> str:
    """Aligned `name  value` lines (the paper's Figure 5 'statistical output')."""
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)


def _num(x, fmt=".3f", unit=""):
    return "n/a" if x is None else f"{x:{fmt}}{unit}"


def statistics_rows(model, program, metrics: dict) -> list[tuple[str, object]]:
    """The end-of-run statistics: the model and equations, then the gait and the checks."""
    eqs = program.equations
    n_loose = sum(1 for i in range(len(eqs.slots)) if eqs.is_loose(i))
    m = metrics
    fall = (f"yes, at t = {m['time_to_fall']:.3f} s ({m['fall_reason']})" if m["fell"] else "no")
    machines = ", ".join(f"{mm.name} ({len(mm.states)} states: {' '.join(mm.states)})" for mm in program.machines)
    rows = [
        ("bodies", model.n_bodies),
        ("joints", f"{model.n_joints} ({model.n_dof} degrees of freedom)"),
        ("unknowns", eqs.layout.n_x),
        ("equation slots", f"{len(eqs.slots)} ({n_loose} loose), {len(eqs.costs)} cost terms"),
        ("machines", machines),
        ("contact slots", model.n_contacts),
        ("steps", f"{m['n_steps']} of {m['dt']:g} s ({m['sim_time']:.2f} s simulated)"),
        ("fell", fall),
        *([("DIVERGED", m["divergence"])] if m.get("diverged") else []),
        *([("CONFLICT", m["equation_conflict"]["message"])] if m.get("equation_conflict") else []),
        ("distance", _num(m["distance"], ".3f", " m")),
        ("mean speed", f"{_num(m['mean_speed'], '.3f', ' m/s')} (human walking: 1.2-1.4 m/s)"),
        ("heel strikes", m["steps"]),
        ("step length", _num(m["step_length"], ".3f", " m")),
        ("cadence", f"{_num(m['cadence'], '.1f', ' steps/min')} (human: 100-120)"),
        ("torso height min", _num(m["torso_height_min"], ".3f", " m")),
        ("torso pitch rms", _num(m["torso_pitch_rms"], ".2f", " deg")),
        ("peak joint torque", _num(m["peak_joint_torque"], ".1f", " N m")),
        ("cost of transport", _num(m["cost_of_transport"], ".3f")),
        ("max tensile contact force", f"{_num(m['max_tensile_contact_force'], '.3e', ' N')} (<= 0: contacts only push)"),
        ("friction cone violation", f"{_num(m['friction_cone_violation'], '.3e', ' N')} (<= 0: inside the cone)"),
        ("foot slip", _num(m["foot_slip"], ".3e", " m/s")),
        ("max penetration", f"{_num(m.get('max_penetration'), '.3e', ' m')} (contact points inside the terrain)"),
        ("max constraint error", _num(m["max_constraint_error"], ".3e")),
        ("max solver residual", _num(m["max_solver_residual"], ".3e")),
        ("active-set passes unsettled", f"{m['unsettled_steps']} steps"),
    ]
    if m["pushes"]:
        rows.append(("pushes", "; ".join(f"{p['force']} N on {p['body']} at {p['time']:g} s for {p['duration']:g} s"
                                         for p in m["pushes"])))
    cps = m.get("compile_time")
    rows += [
        ("compile time", _num(cps, ".2f", " s")),
        ("compile cache", jax.config.jax_compilation_cache_dir or "off (newtonjax.enable_compile_cache)"),
        ("run time", f"{_num(m['run_time'], '.2f', ' s')} ({_num(m['steps_per_second'], ',.0f')} steps/s)"),
        ("wall time", _num(m["wall_time"], ".2f", " s")),
    ]
    return rows


# --- the run -----------------------------------------------------------------------------------

def output_files(out, *, stairs=None, animate: bool = True) -> dict[str, pathlib.Path]:
    """The files a run writes into `out`."""
    out = pathlib.Path(out)
    files = {name: out / name for name in ("metrics.json", "trajectory.npz", "params.json", "summary.png")}
    if animate:
        gif = "climb.gif" if stairs else "walk.gif"
        files[gif] = out / gif
    return files


def _name_table(names: Sequence[Sequence[str]]) -> np.ndarray:
    width = max((len(s) for s in names), default=0)
    return np.array([list(s) + [""] * (width - len(s)) for s in names], dtype=str).reshape(len(names), width)


def run_walk(seconds: float = 20.0, params=None, out=None, pushes: Sequence = (), stairs=None, dt: float = 1e-3,
             progress: bool = True, animate: bool = True, force: bool = False, *, algorithm: str = "walk",
             chunk: int = CHUNK_STEPS, fps: float = 25, animation_seconds: float | None = None,
             report: bool | None = None, touchdown: str = "finish"):
    """Run the biped's walking (or climbing) algorithm and write its outputs.

    **Arguments:**
    - `seconds`: simulated time (rounded to whole steps of `dt`).
    - `params`: `None` (the defaults), a parameters module (`WalkParams`), a dict of field
        overrides, or the path of a JSON file of them (`params_from_json`).
    - `out`: the output folder (None: write nothing).
    - `pushes`: disturbances `(time, fx, fy, fz, duration[, body])` (s, N, s; body
        default "torso"), or `"TIME,FX,FY,FZ,DURATION"` strings.
    - `stairs`: None for flat ground, or `dict(start=x0, steps=n, rise=r, run=w)`.
    - `dt`: the step (s).
    - `progress`: a progress bar on stderr (and, with `report` unset, the statistics on
        stdout at the end).
    - `animate`: also write the animation.
    - `force`: overwrite existing outputs (otherwise `OutputExistsError`, before any work).
    - `algorithm`: "walk" (`walking_program`), "climb" (`climbing_program`) or "route"
        (`route_program`: walk to the stairs, climb them, walk on along the landing; the
        hand-overs decided by the world state).
    - `chunk`: steps per compiled chunk; `fps`, `animation_seconds`: of the animation.
    - `touchdown`: "finish" (the default) or "end": what a step does after a touch-down's
        impact (`setup`, `ModelSpec.touchdown`).

    **Returns:** `(traj, machine, metrics)`: the `Trajectory`, the machine states (T,
    n_machines) and the `gait_metrics` dict (with `algorithm`, `stairs`, `params` added).
    Raises `DivergenceError` if the simulation blows up (non-finite numbers, or a joint
    constraint error above `EXPLODING_CONSTRAINT_ERROR`), after writing the outputs of the
    steps before it (`metrics.json` then has `diverged: true` and the message in
    `divergence`; the error's `metrics` holds the same dict, so a caller can tell a
    figure that fell and then blew up on the ground from one that blew up standing);
    `ParamsError` / `ValueError` for bad arguments.
    """
    from tuning.metrics import gait_metrics

    if not (isinstance(seconds, (int, float)) and seconds > 0):
        raise ValueError(f"seconds must be positive, got {seconds!r}")
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt!r}")
    n_steps = round(seconds / dt)
    if n_steps < 1:
        raise ValueError(f"seconds = {seconds} is less than one step of dt = {dt}")
    stairs = check_stairs(stairs)
    params = _resolve_params(params, algorithm)
    files = output_files(out, stairs=stairs, animate=animate) if out is not None else {}
    fault_path = pathlib.Path(out) / "fault.npz" if out is not None else None
    for path in [*files.values(), *([fault_path] if fault_path else [])]:  # refuse before the work, not after it
        check_writable(path, force)
    model, program = setup(stairs, algorithm, touchdown)
    pushes = check_pushes(pushes, model)
    names = {mm.name: tuple(mm.states) for mm in program.machines}
    first = next(iter(names.values())) if names else ()
    label = "climb" if algorithm == "climb" else "walk"
    bar = _ProgressBar(label, n_steps, dt) if progress else None
    on_compile = (lambda: bar.note(f"compiling the rollout ({_chunk_size(n_steps, chunk)} steps a chunk)...")) \
        if bar else None
    diverged = None
    try:
        warn = bar.note if bar else (lambda text: print(f"{label}: {text}", file=sys.stderr))
        traj, machine, stats = rollout_chunks(program, params, n_steps, dt, pushes=pushes, chunk=chunk,
                                              progress=bar, phase_names=first, on_compile=on_compile,
                                              warn=lambda text: warn(f"warning: {text}"))
    except DivergenceError as e:
        if getattr(e, "trajectory", None) is None or len(e.machine) < 2:
            raise
        diverged, traj, machine, stats = e, e.trajectory, e.machine, e.stats
        if bar:
            bar.stream.write("\n" if bar.tty else "")
            bar.note(f"{e}; keeping the {len(machine) - 1} steps before it")
    metrics = gait_metrics(model, traj, machine, names, stats["wall_time"], run_time=stats["run_time"],
                           compile_time=stats["compile_time"], pushes=pushes,
                           fall_height=getattr(params, "fall_height", getattr(getattr(params, "walk", None), "fall_height", None)))
    metrics.update(algorithm=algorithm, program=_ALGORITHMS[algorithm][0].__name__, touchdown=model.touchdown,
                   model=model.name, stairs=stairs, chunk=stats["chunk"], params=params_to_dict(params),
                   seconds_requested=n_steps * dt, diverged=diverged is not None,
                   divergence=str(diverged) if diverged is not None else None,
                   equation_conflict=stats.get("conflict"))
    if out is not None:
        _write_outputs(files, model, traj, machine, names, pushes, params, metrics, force=force, fps=fps,
                       animation_seconds=animation_seconds, bar=bar)
    if report if report is not None else progress:
        print(f"newtonjax {label}: {model.name}, {metrics['program']}")
        print(statistics_table(statistics_rows(model, program, metrics)))
        if out is not None:
            print(f"wrote {pathlib.Path(out)}/: {', '.join(sorted(p.name for p in files.values()))}"
                  + (" (up to the divergence)" if diverged is not None else ""))
    if out is not None and diverged is not None and getattr(diverged, "fault", None) is not None:
        core_diagnose.save_fault_state(fault_path, model, diverged.fault_records, diverged.fault, force=force,
                                       first_step=diverged.fault_first_step)
    elif fault_path is not None and fault_path.exists():  # a stale one from an earlier run (--force)
        fault_path.unlink()
    if diverged is not None:
        diverged.metrics = metrics  # what happened before it (a fall first?), for callers like benchmarks/push.py
        if out is not None:
            diverged.args = (f"{diverged.args[0]} (the outputs up to it are in {out}; the state before and at "
                             f"the fault in {fault_path})",)
        raise diverged
    return traj, machine, metrics


def _write_outputs(files, model, traj, machine, names, pushes, params, metrics, *, force, fps,
                   animation_seconds, bar):
    from tuning.metrics import joint_torques

    t = np.asarray(traj.t)
    pd = params_to_dict(params)
    extra = {
        "joint_torque": np.asarray(joint_torques(model, traj)),
        "contact_body_names": np.array([model.body_names[b] for b in model.contact_bodies[0]], dtype=str),
        "machine": np.asarray(machine),
        "machine_names": np.array(list(names), dtype=str),
        "machine_state_names": _name_table(list(names.values())),
        "external_force": external_forces(model, t, pushes),
        "pushes": np.array([p[:5] for p in pushes], float).reshape(len(pushes), 5),
        "push_bodies": np.array([p[5] for p in pushes], dtype=str),
        "param_names": np.array(list(pd), dtype=str),
        "param_values": np.array(list(pd.values()), float),
    }
    nj.save_trajectory(files["trajectory.npz"], model, traj, force=force, **extra)
    save_json(files["metrics.json"], metrics, force=force)
    params_to_json(params, files["params.json"], force=force)
    phase_names = dict(names)
    phases = {m: np.asarray(machine)[:, c] for c, m in enumerate(names)}
    plot_gait_summary(model, traj, files["summary.png"], phases=phases, phase_names=phase_names,
                                  force=force)
    gif = next((p for k, p in files.items() if k.endswith(".gif")), None)
    if gif is not None:
        first = next(iter(names.items()), None)
        states = np.asarray(machine)[:, 0] if first else None
        f_ext = extra["external_force"]

        def overlay(i: int, _t: float) -> str:
            text = ""
            if first:
                s = int(states[i])
                text = f"{first[0]}: {first[1][s] if 0 <= s < len(first[1]) else s}"
            push = f_ext[min(i + 1, len(f_ext) - 1)].sum(0)
            if np.any(push != 0):
                text += f"\npush {np.linalg.norm(push):.0f} N"
            return text

        n_frames = len(frame_indices(t, fps, 1.0, animation_seconds)[0])
        if bar:
            bar.note(f"drawing {gif.name} ({n_frames} frames)...")
        draw_animation(model, traj, gif, fps=fps, seconds=animation_seconds, overlay=overlay, force=force,
                            title=f"{model.name}: {metrics['program']}")


__all__ = [
    "ParamsError", "apply_overrides", "check_pushes", "check_stairs", "output_files", "params_class",
    "params_from_json", "params_to_dict", "params_to_json", "parse_push", "rollout_chunks", "run_walk",
    "setup", "statistics_rows", "statistics_table",
]
