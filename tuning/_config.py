"""Tune configs (TOML): which program, which parameters within which bounds, the objective's
terms, the solver and the horizon schedule. `load_config` checks everything at load time
and names the file and the entry that is wrong.

```toml
[problem]
name = "walk"          # "walk": the biped's walking program; "arm": the planar arm (quick checks)
dt = 0.001
seconds = 2.0          # the horizon (the last stage's, when [[stages]] are given)
checkpoint = 100       # steps per reverse-mode checkpoint chunk (optional)
anchor = false         # differentiate along a plain forward run (`Scenario.anchor`; optional)
stop_at_fall = false   # the loss's rollout stops at a fall (`Scenario.stop_at_fall`; optional)
truncate = false       # with anchor and checkpoint: no derivative from one chunk into the next (optional)
pushes = [[1.0, 0.0, 150.0, 0.0, 0.2]]   # optional: (time, fx, fy, fz, duration)

[start]                # parameter values to start from (the rest: the defaults)
time_in_air = 1.4

[params]               # the tuned parameters and their bounds
time_in_air = { lower = 0.2, upper = 2.0 }
stance_knee = { lower = -0.4, upper = 0.4 }

[objective]            # terms: metric (default: the name), target, scale, weight, kind
speed = { target = 0.2, scale = 0.05 }
fall = { kind = "max", target = 0.0, scale = 0.1, weight = 10.0 }

[solver]
name = "bfgs"          # bfgs | lm | nelder_mead | lbfgsb | normalized_gd
max_steps = 20
rtol = 1e-5
atol = 1e-6
autodiff = "bwd"       # bwd | fwd
simplex = 0.5          # nelder_mead only: initial step along each unconstrained coordinate
# step = 1.0           # normalized_gd only: its first trial step's length (unconstrained coordinates)

# [probe]              # optional, walk with nelder_mead only: the return probe (`tuning.ReturnProbe`)
# strides = 2          # probe the state at the foot's 2nd touch-down
# directions = 2       # random tangent directions, each `perturb` long, one stride followed
# perturb = 1e-4
# seed = 1
# weight = 1.0         # adds weight * mean log(1 + |P(x + d) - P(x)| / perturb) to the loss
# from_stage = 0       # the first stage it is added in (0: all)

# [multi_start]        # optional: before tuning, one compiled batch (`tuning.evaluate_batch`) scores
# candidates = 16      # the start and 15 starts drawn around it (`tuning.starts_around`) on the first
# spread = 1.0         # stage's horizon; the tuning starts from the best. spread: the draws' standard
# seed = 0             # deviation in the unconstrained coordinates
# loop = "auto"        # auto | vmap | map (`evaluate_batch`'s)

[[stages]]             # horizon continuation (optional)
seconds = 1.0
max_steps = 5
advance_below = 0.5
```
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import tomllib
from collections.abc import Mapping

import jax.numpy as jnp

from ._objective import METRICS, Objective, Term
from ._rollout import Rollout, Scenario
from ._space import Bounded, ParamSpace
from ._tune import SOLVERS, Stage

SECTIONS = ("problem", "start", "params", "objective", "solver", "stages", "verify", "probe", "multi_start")
MULTI_START_KEYS = ("candidates", "spread", "seed", "loop")
PROBE_KEYS = ("side", "strides", "directions", "perturb", "max_stride", "seed", "weight", "from_stage")


def tip_x(r: Rollout):
    """The planar arm's lower link: its COM's final x (m)."""
    return r.traj.pos[-1, r.model.body_index("lower"), 0]


def tip_z(r: Rollout):
    """The planar arm's lower link: its COM's final z (m)."""
    return r.traj.pos[-1, r.model.body_index("lower"), 2]


ARM_METRICS = {"tip_x": tip_x, "tip_z": tip_z}


def problem(name: str):
    """`(program, default params, metrics)` of a named problem: "walk" (the biped's walking
    program, `WalkParams`, `METRICS`) or "arm" (the planar arm's two-state program,
    `ArmParams`, `tip_x`/`tip_z`: small and quick to compile, for checking the machinery)."""
    if name == "walk":
        from controllers.biped_run import setup
        from controllers.walking import WalkParams

        _, program = setup()
        return program, WalkParams(), METRICS
    if name == "arm":
        import controllers.examples as ex

        return _arm_program(), ex.ArmParams(), ARM_METRICS
    raise ValueError(f"unknown problem {name!r} (problems: walk, arm)")


_ARM: list = []


def _arm_program():
    import controllers.examples as ex

    if not _ARM:
        _ARM.append(ex.planar_arm_program())
    return _ARM[0]


@dataclasses.dataclass
class TuneConfig:
    """A loaded tune config: the `objective`, the `space`, the start `params0`, the solver
    settings (`solver`, `max_steps`, `rtol`, `atol`, `autodiff`), the `stages`, the
    problem's `name`, `verify_seconds` (a full walk after tuning; None: none) and the raw
    `data`."""

    path: pathlib.Path
    name: str
    objective: Objective
    space: ParamSpace
    params0: object
    solver: str
    max_steps: int
    rtol: float
    atol: float
    autodiff: str
    stages: tuple
    verify_seconds: float | None
    data: dict
    simplex: float | None = None
    host_terms: tuple = ()
    step: float | None = None
    multi_start: dict | None = None


def _err(path, where, msg):
    return ValueError(f"{path}: [{where}] {msg}")


def _number(path, where, key, value, positive=False, integer=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _err(path, where, f"{key} must be a finite number, got {value!r}")
    if positive and not value > 0:
        raise _err(path, where, f"{key} must be positive, got {value!r}")
    if integer and int(value) != value:
        raise _err(path, where, f"{key} must be a whole number, got {value!r}")
    return int(value) if integer else float(value)


def load_config(path) -> TuneConfig:
    """Read and check a tune config (see the module docstring). Raises `ValueError` naming
    the file and the entry."""
    path = pathlib.Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no such config file") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not valid TOML: {e}") from None
    return config_from_dict(data, path)


def config_from_dict(data: Mapping, path="<config>") -> TuneConfig:
    """`load_config` on an already parsed dict."""
    unknown = set(data) - set(SECTIONS)
    if unknown:
        raise ValueError(f"{path}: unknown sections {sorted(unknown)} (allowed: {', '.join(SECTIONS)})")
    for need in ("params", "objective"):
        if need not in data or not data[need]:
            raise ValueError(f"{path}: missing [{need}] (see tuning._config for an example)")
    prob = dict(data.get("problem", {}))
    keys = ("name", "dt", "seconds", "checkpoint", "anchor", "stop_at_fall", "truncate", "pushes")
    bad = set(prob) - set(keys)
    if bad:
        raise _err(path, "problem", f"unknown keys {sorted(bad)} (allowed: {', '.join(keys)})")
    anchor, stop_at_fall, truncate = (prob.get(k, False) for k in ("anchor", "stop_at_fall", "truncate"))
    for key, flag in (("anchor", anchor), ("stop_at_fall", stop_at_fall), ("truncate", truncate)):
        if not isinstance(flag, bool):
            raise _err(path, "problem", f"{key} must be true or false, got {flag!r}")
    name = str(prob.get("name", "walk"))
    try:
        program, defaults, metrics = problem(name)
    except ValueError as e:
        raise _err(path, "problem", str(e)) from None
    dt = _number(path, "problem", "dt", prob.get("dt", 1e-3), positive=True)
    seconds = _number(path, "problem", "seconds", prob.get("seconds", 1.0), positive=True)
    ck = prob.get("checkpoint")
    ck = None if ck is None else _number(path, "problem", "checkpoint", ck, positive=True, integer=True)
    pushes = []
    for p in prob.get("pushes", []):
        if not isinstance(p, list) or len(p) not in (5, 6):
            raise _err(path, "problem", f"a push is [time, fx, fy, fz, duration(, body)], got {p!r}")
        nums = [_number(path, "problem", "push", v) for v in p[:5]]
        pushes.append((*nums, str(p[5]) if len(p) == 6 else "torso"))

    from controllers.biped_run import ParamsError, apply_overrides

    try:
        params0 = apply_overrides(data.get("start", {}), defaults, source=f"{path}: [start]")
    except ParamsError as e:
        raise ValueError(str(e)) from None
    params0 = _as_arrays(params0)
    bounded = []
    for pname, b in data["params"].items():
        if not isinstance(b, Mapping):
            raise _err(path, "params", f"{pname} must be a table {{ lower = ..., upper = ... }}, got {b!r}")
        extra = set(b) - {"lower", "upper", "scale"}
        if extra:
            raise _err(path, "params", f"{pname}: unknown keys {sorted(extra)} (allowed: lower, upper, scale)")
        lo = _number(path, "params", f"{pname}.lower", b.get("lower", -math.inf)) if "lower" in b else -math.inf
        hi = _number(path, "params", f"{pname}.upper", b.get("upper", math.inf)) if "upper" in b else math.inf
        sc = _number(path, "params", f"{pname}.scale", b.get("scale", 1.0), positive=True)
        try:
            bounded.append(Bounded(pname, lo, hi, sc))
        except ValueError as e:
            raise _err(path, "params", str(e)) from None
    try:
        space = ParamSpace(params0, bounded)
        space.unconstrained(params0)
    except ValueError as e:
        raise _err(path, "params", str(e)) from None
    terms = []
    for tname, t in data["objective"].items():
        if not isinstance(t, Mapping):
            raise _err(path, "objective", f"{tname} must be a table (metric, target, scale, weight, kind)")
        extra = set(t) - {"metric", "target", "scale", "weight", "kind"}
        if extra:
            raise _err(path, "objective", f"{tname}: unknown keys {sorted(extra)} "
                                         "(allowed: metric, target, scale, weight, kind)")
        metric = str(t.get("metric", tname))
        if metric not in metrics:
            raise _err(path, "objective", f"{tname}: unknown metric '{metric}' for problem '{name}' "
                                         f"(metrics: {', '.join(metrics)})")
        try:
            terms.append(Term(tname, metrics[metric], _number(path, "objective", f"{tname}.target", t.get("target", 0.0)),
                              _number(path, "objective", f"{tname}.scale", t.get("scale", 1.0), positive=True),
                              _number(path, "objective", f"{tname}.weight", t.get("weight", 1.0)),
                              str(t.get("kind", "target"))))
        except ValueError as e:
            raise _err(path, "objective", str(e)) from None
    sol = dict(data.get("solver", {}))
    extra = set(sol) - {"name", "max_steps", "rtol", "atol", "autodiff", "simplex", "step"}
    if extra:
        raise _err(path, "solver", f"unknown keys {sorted(extra)} (allowed: name, max_steps, rtol, atol, autodiff, "
                                   "simplex, step)")
    simplex = None if "simplex" not in sol else _number(path, "solver", "simplex", sol["simplex"], positive=True)
    solver = str(sol.get("name", "bfgs"))
    if solver not in SOLVERS:
        raise _err(path, "solver", f"name must be one of {', '.join(SOLVERS)}, not {solver!r}")
    step = None if "step" not in sol else _number(path, "solver", "step", sol["step"], positive=True)
    if step is not None and solver != "normalized_gd":
        raise _err(path, "solver", f"step is normalized_gd's trial step; solver {solver!r} does not take one")
    autodiff = str(sol.get("autodiff", "bwd"))
    if autodiff not in ("bwd", "fwd"):
        raise _err(path, "solver", f"autodiff must be 'bwd' or 'fwd', not {autodiff!r}")
    max_steps = _number(path, "solver", "max_steps", sol.get("max_steps", 20), positive=True, integer=True)
    stages = []
    for i, st in enumerate(data.get("stages", [])):
        where = f"stages {i}"
        extra = set(st) - {"seconds", "max_steps", "advance_below"}
        if extra:
            raise _err(path, where, f"unknown keys {sorted(extra)} (allowed: seconds, max_steps, advance_below)")
        s = _number(path, where, "seconds", st.get("seconds", seconds), positive=True)
        adv = st.get("advance_below")
        stages.append(Stage(max(1, round(s / dt)), _number(path, where, "max_steps", st.get("max_steps", max_steps),
                                                             positive=True, integer=True),
                            None if adv is None else _number(path, where, "advance_below", adv)))
    if not stages:
        stages = [Stage(max(1, round(seconds / dt)), max_steps)]
    verify = data.get("verify", {})
    vs = verify.get("seconds")
    vs = None if vs is None else _number(path, "verify", "seconds", vs, positive=True)
    try:
        scenario = Scenario(program, stages[-1].n_steps, dt, tuple(pushes), ck, anchor, stop_at_fall, truncate)
    except ValueError as e:
        raise _err(path, "problem", str(e)) from None
    host_terms = () if "probe" not in data else (_probe(path, data["probe"], name, solver, program, dt, pushes),)
    if host_terms and host_terms[0].from_stage >= len(stages):
        raise _err(path, "probe", f"from_stage {host_terms[0].from_stage} is past the last of the "
                                  f"{len(stages)} stage(s)")
    ms = None if "multi_start" not in data else _multi_start(path, data["multi_start"])
    return TuneConfig(pathlib.Path(path), name, Objective(scenario, terms), space, params0, solver, max_steps,
                      _number(path, "solver", "rtol", sol.get("rtol", 1e-5), positive=True),
                      _number(path, "solver", "atol", sol.get("atol", 1e-6), positive=True), autodiff, tuple(stages),
                      vs, dict(data), simplex, host_terms, step, ms)


def _multi_start(path, spec):
    """The `[multi_start]` section: `{candidates, spread, seed, loop}`, checked."""
    from ._batch import LOOPS

    if not isinstance(spec, Mapping):
        raise _err(path, "multi_start", f"must be a table, got {spec!r}")
    extra = set(spec) - set(MULTI_START_KEYS)
    if extra:
        raise _err(path, "multi_start", f"unknown keys {sorted(extra)} (allowed: {', '.join(MULTI_START_KEYS)})")
    loop = spec.get("loop", "auto")
    if loop not in LOOPS:
        raise _err(path, "multi_start", f"loop must be one of {', '.join(LOOPS)}, not {loop!r}")
    seed = spec.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _err(path, "multi_start", f"seed must be a whole number 0 or more, got {seed!r}")
    return {"candidates": _number(path, "multi_start", "candidates", spec.get("candidates", 16), positive=True,
                                  integer=True),
            "spread": _number(path, "multi_start", "spread", spec.get("spread", 1.0), positive=True),
            "seed": seed, "loop": loop}


def _probe(path, spec, name, solver, program, dt, pushes):
    """The `[probe]` section: a `ReturnProbe` on the walk, for Nelder-Mead."""
    from ._probe import ReturnProbe

    if not isinstance(spec, Mapping):
        raise _err(path, "probe", f"must be a table, got {spec!r}")
    extra = set(spec) - set(PROBE_KEYS)
    if extra:
        raise _err(path, "probe", f"unknown keys {sorted(extra)} (allowed: {', '.join(PROBE_KEYS)})")
    if name != "walk":
        raise _err(path, "probe", f"the return probe follows the walk's strides; problem '{name}' has none")
    if solver != "nelder_mead":
        raise _err(path, "probe", f"the return probe has no derivative: it needs solver 'nelder_mead', not {solver!r}")
    if pushes:
        raise _err(path, "probe", "the return probe's strides have no pushes: leave [problem] pushes out with it")
    kw = {}
    for key in ("strides", "directions", "seed", "from_stage"):
        if key in spec:
            kw[key] = _number(path, "probe", key, spec[key], positive=key in ("strides", "directions"), integer=True)
    for key in ("perturb", "max_stride", "weight"):
        if key in spec:
            kw[key] = _number(path, "probe", key, spec[key], positive=True)
    if "side" in spec:
        kw["side"] = str(spec["side"])
    try:
        return ReturnProbe(program, dt, **kw)
    except ValueError as e:
        raise _err(path, "probe", str(e)) from None


def _as_arrays(params):
    import jax

    return jax.tree.map(lambda x: jnp.asarray(x, float), params)


__all__ = ["ARM_METRICS", "TuneConfig", "config_from_dict", "load_config", "problem", "tip_x", "tip_z"]
