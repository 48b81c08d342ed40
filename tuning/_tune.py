"""`tune`: the gain-tuning loop. An optimistix solver (BFGS by default, Levenberg-Marquardt
on the residual form, Nelder-Mead without gradients, normalised gradient descent built from
optimistix's parts) or jaxopt's L-BFGS-B, stepped one
iteration at a time so that each one is reported (loss, gradient norm, key metrics) and
recorded in a history that can be saved and resumed; horizon continuation runs stages of
growing rollouts, each starting where the last ended.

Failures do not crash the loop: a trial point whose rollout blows up has loss +inf, which
the line searches reject (the step shrinks); a non-finite gradient at an accepted point, a
solver error, or `max_rejections` rejected steps in a row stop the loop with the reason in
`TuneResult.stop_reason`, keeping the best parameters found.
"""

from __future__ import annotations

import json
import math
import pathlib
import sys
import time
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ._objective import Objective
from ._space import ParamSpace, all_fields

SOLVERS = ("bfgs", "lm", "nelder_mead", "lbfgsb", "normalized_gd")


class Stage(eqx.Module):
    """One stage of horizon continuation: `n_steps` of the scenario's dt, at most
    `max_steps` iterations; the next stage starts early once the loss is below
    `advance_below` (None: only when the solver has converged or used its iterations)."""

    n_steps: int = eqx.field(static=True)
    max_steps: int = eqx.field(static=True)
    advance_below: float | None = eqx.field(static=True, default=None)


class TuneResult(eqx.Module):
    """What `tune` found: the best `params` (the full parameter module), their
    unconstrained `z`, `loss` (on the last stage's horizon), the `history` (one dict per
    iteration), `stop_reason`, `evaluations` (rollouts: loss or loss+gradient evaluations),
    `iterations` and `wall_time` (s)."""

    params: object
    z: jax.Array
    loss: float = eqx.field(static=True)
    history: list = eqx.field(static=True)
    stop_reason: str = eqx.field(static=True)
    evaluations: int = eqx.field(static=True)
    iterations: int = eqx.field(static=True)
    wall_time: float = eqx.field(static=True)


class _DecreaseState(eqx.Module):
    step_size: jax.Array


class _Decrease(optx.AbstractSearch):
    """A trial step is accepted when the loss falls at all. The next trial after an
    accepted step is `grow` times as long (at most `step_max`), after a rejected one
    `shrink` times. Armijo's test (BFGS's line search) asks the loss to fall by a fraction
    of what the gradient predicts; through a walk's heel strikes and falls the gradient's
    size says nothing about the loss a step away (3.9e10 at the crouched problem's start,
    whose loss is 8190), so that test rejects every step the halvings reach."""

    step_init: float = 1.0
    step_max: float = 2.0
    grow: float = 2.0
    shrink: float = 0.5

    def init(self, y, f_info_struct):
        return _DecreaseState(jnp.asarray(self.step_init, float))

    def step(self, first_step, y, y_eval, f_info, f_eval_info, state):
        accept = first_step | (f_eval_info.as_min() < f_info.as_min())
        size = jnp.where(first_step, state.step_size,
                         jnp.where(accept, jnp.minimum(self.grow * state.step_size, self.step_max),
                                   self.shrink * state.step_size))
        return size, accept, optx.RESULTS.successful, _DecreaseState(size)


class NormalizedGradientDescent(optx.AbstractGradientDescent):
    """Steepest descent with steps of a set length along -grad / |grad| in the
    unconstrained coordinates (`_Decrease`: doubled after an accepted step, up to
    `step_max`, halved after a rejected one). Only the gradient's direction is used, so a
    gradient inflated by a fall or a heel strike does not shrink the step to nothing, as
    Armijo's test does."""

    rtol: float
    atol: float
    norm: Callable
    descent: optx.SteepestDescent
    search: _Decrease

    def __init__(self, rtol: float, atol: float, step: float = 1.0, step_max: float | None = None):
        if not (step > 0 and math.isfinite(step)):
            raise ValueError(f"step must be a positive number, got {step!r}")
        self.rtol, self.atol, self.norm = rtol, atol, optx.max_norm
        self.descent = optx.SteepestDescent(norm=optx.two_norm)
        self.search = _Decrease(step_init=float(step), step_max=float(2.0 * step if step_max is None else step_max))


def _solver(name: str, rtol: float, atol: float, simplex: float | None = None, step: float | None = None):
    if name == "normalized_gd":
        return NormalizedGradientDescent(rtol, atol, 1.0 if step is None else step)
    if name == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    if name == "lm":
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    if name == "nelder_mead":
        if simplex is None:
            return optx.NelderMead(rtol=rtol, atol=atol)
        # The same step along every unconstrained coordinate. optimistix's default,
        # 5% of each coordinate plus 2.5e-4, is 2.5e-4 for a parameter at the middle of
        # its bounds (z = 0): a move of 1e-5 in the value, too small to see past a gait's
        # rounding-level jumps.
        return optx.NelderMead(rtol=rtol, atol=atol, rdelta=0.0, adelta=float(simplex))
    raise ValueError(f"solver must be one of {SOLVERS}, not {name!r}")


def _floats(tree) -> dict:
    return {k: (float(v) if np.ndim(v) == 0 else [float(x) for x in np.ravel(v)]) for k, v in tree.items()}


def _json_num(x):
    x = float(x)
    return x if math.isfinite(x) else None


def format_progress(entry: dict, key_metrics: Sequence[str] = ()) -> str:
    """One progress line for a history entry."""
    g = entry.get("grad_norm")
    mets = entry.get("metrics", {})
    keys = key_metrics or list(mets)[:4]
    shown = "  ".join(f"{k} {mets[k]:.4g}" for k in keys if k in mets and isinstance(mets[k], float))
    loss = entry["loss"]
    return (f"iter {entry['iteration']:3d}  stage {entry['stage']} ({entry['horizon']:.2f} s)  "
            f"loss {loss if loss is not None else float('nan'):.6e}  "
            f"|grad| {g if g is not None else float('nan'):.3e}  {shown}"
            + ("" if entry.get("accepted", True) else "  (step rejected: shrinking)"))


def load_history(path) -> list[dict]:
    """A history saved by `tune` (a JSON list of iteration entries). Raises `ValueError`
    naming the file when it is not one."""
    path = pathlib.Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no such history file") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON: {e.msg} at line {e.lineno}") from None
    entries = data.get("iterations") if isinstance(data, dict) else data
    if not isinstance(entries, list) or not all(isinstance(e, dict) and "z" in e for e in entries):
        raise ValueError(f"{path}: not a tuning history (a list of iterations with 'z', or "
                         "{'iterations': [...]})")
    return entries


def _grad_norm(g) -> float:
    return float(jnp.sqrt(jnp.sum(jnp.square(g)))) if g is not None else float("nan")


def tune(objective: Objective, space: ParamSpace, params0=None, *, solver: str = "bfgs",
         stages: Sequence[Stage] | None = None, max_steps: int = 20, rtol: float = 1e-5, atol: float = 1e-6,
         autodiff: str = "bwd", progress: bool | Callable[[dict], None] = True,
         key_metrics: Sequence[str] = (), history_path=None, resume=None, max_rejections: int = 20,
         simplex: float | None = None, host_terms: Sequence[Callable] = (), step: float | None = None) -> TuneResult:
    """Tune the parameters `space` names to minimise `objective`.

    **Arguments:**
    - `objective`: an `Objective` (its scenario's horizon is used unless `stages` are given).
    - `space`: the tuned parameters and their bounds (`ParamSpace`).
    - `params0`: the start of the tuned fields (a parameter module, or a `{name: value}`
        dict of them); default `space.base`. The untuned fields are always `space.base`'s.
    - `solver`: "bfgs" (optimistix BFGS, default), "lm" (optimistix Levenberg-Marquardt on
        `objective.residuals`), "nelder_mead" (optimistix, gradient-free), "lbfgsb"
        (jaxopt L-BFGS-B on the bounded values, `tuning._jaxopt`), "normalized_gd"
        (`NormalizedGradientDescent`: steps of length `step` along the gradient's direction).
    - `stages`: horizon continuation (`Stage`s of growing `n_steps`); default one stage of
        the scenario's horizon and `max_steps` iterations.
    - `rtol`, `atol`: the solvers' termination tolerances.
    - `autodiff`: "bwd" (reverse mode) or "fwd" (forward mode: one tangent per parameter,
        no stored tape; `_ForwardJacobian`) for the gradient of BFGS and L-BFGS-B and the
        Jacobian of Levenberg-Marquardt ("bwd": as optimistix does it).
    - `progress`: print a line per iteration on stderr (or a callable taking each history
        entry); `key_metrics`: the metric names the line shows.
    - `history_path`: save the history there (JSON) after every iteration.
    - `resume`: a history (a path, or a list of entries) to continue: it starts from its
        last entry's parameters, stage and iteration count (the solver's curvature
        estimate starts afresh).
    - `max_rejections`: rejected steps in a row after which the loop stops.
    - `simplex`: Nelder-Mead's initial simplex, one step of this size along each
        unconstrained coordinate (default None: optimistix's, 5% of each coordinate plus
        2.5e-4). 0.3-1 moves a parameter by a sizeable part of its bounds.
    - `host_terms`: loss terms computed on the host from the parameters (`term(params) ->
        float`, with a `name`; e.g. `ReturnProbe`), added to every evaluation's loss and
        recorded as metrics, from the stage a term's `from_stage` attribute names (default
        0: every stage). They have no derivative: Nelder-Mead only.
    - `step`: "normalized_gd"'s first trial step in the unconstrained coordinates (default
        1; the trial steps then double up to twice this after an accepted step and halve
        after a rejected one).

    **Returns:** a `TuneResult`.
    """
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, not {solver!r}")
    if step is not None and solver != "normalized_gd":
        raise ValueError(f"step is normalized_gd's trial step; solver {solver!r} does not take one")
    if autodiff not in ("bwd", "fwd"):
        raise ValueError(f"autodiff must be 'bwd' or 'fwd', not {autodiff!r}")
    host_terms = tuple(host_terms)
    if host_terms and solver != "nelder_mead":
        raise ValueError(f"host_terms ({', '.join(t.name for t in host_terms)}) have no derivative: "
                         f"use solver 'nelder_mead', not {solver!r}")
    if stages is None:
        stages = (Stage(1 if objective.scenario is None else objective.scenario.n_steps, max_steps),)
    stages = tuple(stages)
    if not stages:
        raise ValueError("stages: give at least one")
    history: list[dict] = []
    stage0, it0 = 0, 0
    z = space.unconstrained(space.base if params0 is None else params0)
    if resume is not None:
        history = list(load_history(resume) if isinstance(resume, (str, pathlib.Path)) else resume)
        if history:
            last = history[-1]
            z = jnp.asarray(last["z"], float)
            if z.shape != (space.size,):
                raise ValueError(f"resume: the history tunes {z.shape[0]} parameters, this space {space.size}")
            stage0, it0 = int(last["stage"]), int(last["iteration"]) + 1
            if last.get("stage_done"):
                stage0 += 1
    report = progress if callable(progress) else (
        (lambda e: print(format_progress(e, key_metrics), file=sys.stderr, flush=True)) if progress else None)
    t_start = time.perf_counter()
    evaluations, iteration, stop_reason = 0, it0, "all stages done"
    best = None
    for s_index in range(stage0, len(stages)):
        stage = stages[s_index]
        obj = objective.with_steps(stage.n_steps)
        out = _run_stage(obj, space, z, solver, stage, s_index, iteration, rtol, atol, autodiff, report,
                         history, history_path, max_rejections, t_start, simplex,
                         tuple(t for t in host_terms if s_index >= getattr(t, "from_stage", 0)), step)
        z, iteration, evals, reason, best = out
        evaluations += evals
        if reason not in ("converged", "iterations used", "loss below advance_below"):
            stop_reason = f"stage {s_index}: {reason}"
            break
    if best is None and history:  # resumed after the last stage: nothing left to do; the best of the last stage
        last = [e for e in history if e["stage"] == history[-1]["stage"] and e["loss"] is not None]
        best = min(last, key=lambda e: e["loss"]) if last else history[-1]
    best_z = jnp.asarray(best["z"], float) if best is not None else z
    params = space.params(best_z)
    if history_path is not None:
        _save_history(history_path, history)
    return TuneResult(params, best_z, best["loss"] if best is not None else float("nan"), history, stop_reason,
                      evaluations, iteration - it0, time.perf_counter() - t_start)


def _save_history(path, history):
    from newtonjax._output import save_json

    save_json(path, {"iterations": history}, force=True)


class _Fn(eqx.Module):
    """The solver's function of `z`: the loss (or residuals) of the parameters `z` maps to.
    A module, so that the compiled steps are reused from one `tune` call to the next."""

    objective: Objective
    space: ParamSpace
    residuals: bool = eqx.field(static=True)

    def __call__(self, z, args):
        params = self.space.params(z)
        return self.objective.residuals(params, args) if self.residuals else self.objective.loss(params, args)


_LOSS = eqx.filter_jit(lambda o, p: o.loss(p))


def evaluate_loss(objective, params, host_terms=()):
    """`objective.loss(params)` as one compiled program of its own, the same one whoever asks:
    `tune`'s Nelder-Mead (through `_HostEvaluated`) and `newtonjax tune`'s before/after
    summary, so that a loss recorded in the history is the loss the tuned parameters score
    when evaluated again.

    `host_terms`: callables `term(params) -> float` run on the host (no derivative; e.g.
    `tuning.ReturnProbe`), added to the loss, each also recorded as a metric under its
    `name`."""
    loss, aux = _LOSS(objective, params)
    if not host_terms:
        return loss, aux
    metrics = dict(aux["metrics"])
    for term in host_terms:
        v = jnp.asarray(term(params), loss.dtype)
        metrics[term.name] = v
        loss = loss + v
    loss = jnp.where(jnp.isfinite(loss), loss, jnp.inf)
    return loss, {**aux, "loss": loss, "metrics": metrics}


class _Calls:
    """The host evaluations so far: their number `n` and each one's aux by the bytes of its
    `z` (`aux_at`), so that a Nelder-Mead history entry carries the metrics of its own
    parameters. Hashed by identity: a static field."""

    def __init__(self):
        self.n = 0
        self.aux = {}

    def aux_at(self, z):
        return self.aux.get(np.asarray(z, float).tobytes())


class _HostEvaluated(eqx.Module):
    """The loss of `fn`'s parameters, computed by `evaluate_loss` through a host callback.

    optimistix compiles the solver's step with the function inside it. A rollout compiled
    into another program rounds differently, and past a heel strike the walk turns that
    into another motion: Nelder-Mead's simplex then held losses that the same parameters
    do not score on their own (a 5 s loss of 2.1e-4 in the history, 14.9 when evaluated
    again, 2026-12-21). Nelder-Mead takes no derivatives, so its evaluations can run as
    the standalone program instead."""

    fn: _Fn
    host_terms: tuple = eqx.field(static=True, default=())
    calls: _Calls = eqx.field(static=True, default_factory=lambda: _Calls())

    def __call__(self, z, args):
        shape = jax.eval_shape(lambda y: self.fn(y, args), z)
        if self.host_terms:
            loss_s, aux_s = shape
            metric_s = {**aux_s["metrics"], **{t.name: loss_s for t in self.host_terms}}
            shape = (loss_s, {**aux_s, "metrics": metric_s})
        # The function's arrays go in as operands (inside the solver's step they are
        # tracers), the rest is put back around them on the host.
        dynamic, static = eqx.partition(self.fn, eqx.is_array)
        host_terms, calls = self.host_terms, self.calls

        def host(y, arrays):
            calls.n += 1
            fn = eqx.combine(jax.tree.map(jnp.asarray, arrays), static)
            out = evaluate_loss(fn.objective, fn.space.params(jnp.asarray(y)), host_terms)
            out = jax.tree.map(lambda v, s: np.asarray(v, dtype=s.dtype).reshape(s.shape), out, shape)
            calls.aux[np.asarray(y, float).tobytes()] = out[1]
            return out
        return jax.pure_callback(host, shape, z, dynamic, vmap_method="sequential")


class _ForwardJacobian(eqx.Module):
    """`fn` whose derivative is its forward-mode Jacobian in `z`: one tangent per parameter
    (vmapped `jax.jvp`), then a matrix product. optimistix takes gradients by
    `jax.linearize`, which keeps every step's residuals of a rollout for the linear map
    (a 5 s walk in BFGS with `autodiff_mode="fwd"` grew to 22 GB); here the only residual
    is the Jacobian itself, of size (outputs x parameters), and the rollout's memory is
    that of the forward pass."""

    fn: _Fn

    def __call__(self, z, args):
        fn = self.fn

        @jax.custom_jvp
        def f(y):
            return fn(y, args)

        @f.defjvp
        def f_jvp(primals, tangents):
            (y,), (t,) = primals, tangents
            basis = jnp.eye(y.size, dtype=y.dtype).reshape((y.size,) + y.shape)
            outs, douts = jax.vmap(lambda v: jax.jvp(lambda w: fn(w, args), (y,), (v,)))(basis)
            out = jax.tree.map(lambda o: o[0], outs)
            return out, jax.tree.map(lambda d: jnp.tensordot(t.ravel(), d, axes=1), douts)

        return f(z)


@eqx.filter_jit
def _init(solver, fn, z, options, f_struct, aux_struct):
    return solver.init(fn, z, None, options, f_struct, aux_struct, frozenset())


@eqx.filter_jit
def _step(solver, fn, z, state, options):
    return solver.step(fn, z, None, options, state, frozenset())


def _nm_consistent(state):
    """A Nelder-Mead state whose best and worst vertices are the simplex's own.

    optimistix 0.1.0's step takes `state.best` and `state.worst` as the new simplex's best
    and worst values but the vertices at those indices in the simplex before the step. The
    next step then reflects the wrong vertex and shrinks toward the wrong one, so the best
    value can get worse (3.356 -> 3.409 on the Rosenbrock test), and a history recorded
    from `state.best` paired each loss with other parameters: the biped's run recorded
    0.004 at (0.469 s, 0.262 m), which score 0.018 and blow up at 8.6 s of a 20 s walk, and
    `tune` returned them. Rebuilt here from `simplex` and `f_simplex` after every step."""
    f = state.f_simplex
    order = jnp.argsort(f)
    ib, iw, i2 = order[0], order[-1], order[-2]
    vertex = lambda i: jax.tree.map(lambda x: x[i], state.simplex)  # noqa: E731
    return eqx.tree_at(lambda s: (s.best, s.worst, s.second_worst_val), state,
                       ((f[ib], vertex(ib), ib.astype(state.best[2].dtype)),
                        (f[iw], vertex(iw), iw.astype(state.worst[2].dtype)), f[i2]))


def _run_stage(obj, space, z, solver_name, stage, s_index, iteration, rtol, atol, autodiff, report, history,
               history_path, max_rejections, t_start, simplex=None, host_terms=(), step=None):
    """One horizon stage. Returns `(z, next iteration, evaluations, reason, best entry)`."""
    horizon = 0.0 if obj.scenario is None else obj.scenario.seconds
    evals = 0
    best = None
    counter = {"it": iteration}

    def record(z_acc, loss, grad_norm, aux, accepted, done=False, start=False):
        nonlocal best
        entry = {
            "iteration": counter["it"], "stage": s_index, "horizon": horizon, "loss": _json_num(loss),
            "grad_norm": _json_num(grad_norm), "accepted": bool(accepted),
            "metrics": _floats(aux["metrics"]) if aux is not None else {},
            "params": space.as_dict(space.params(z_acc)), "z": [float(v) for v in np.asarray(z_acc)],
            "evaluations": evals, "wall_time": time.perf_counter() - t_start, "stage_done": done,
            "start": start,
        }
        counter["it"] += 1
        history.append(entry)
        if best is None or (entry["loss"] is not None and (best["loss"] is None or entry["loss"] <= best["loss"])):
            best = entry
        if report:
            report(entry)
        if history_path is not None:
            _save_history(history_path, history)
        return entry

    if solver_name == "lbfgsb":
        return _run_lbfgsb(obj, space, z, stage, autodiff, record, counter, rtol)

    use_residuals = solver_name == "lm"
    fn = _Fn(obj, space, use_residuals)
    if solver_name == "nelder_mead":
        fn = _HostEvaluated(fn, host_terms)
    if autodiff == "fwd" and solver_name in ("bfgs", "lm", "normalized_gd"):
        fn = _ForwardJacobian(fn)
    solver = _solver(solver_name, rtol, atol, simplex, step)
    options = {"autodiff_mode": autodiff} if solver_name in ("bfgs", "normalized_gd") else {}
    f_struct, aux_struct = jax.eval_shape(lambda zz: fn(zz, None), z)
    tags = frozenset()

    def init(zz):
        return _init(solver, fn, zz, options, f_struct, aux_struct)

    def step(zz, st):
        return _step(solver, fn, zz, st, options)

    state = init(z)
    n_rejected, reason = 0, "iterations used"
    accepted_before = 0
    for k in range(stage.max_steps + 1):  # the first step only evaluates the start
        z_new, state, _ = step(z, state)
        if solver_name == "nelder_mead":
            state = _nm_consistent(state)
            z_new = state.best[1]
            # Counted as they run: optimistix's step evaluates two points, then the whole
            # simplex again when it shrinks (`state.stats` counts shrinks cumulatively).
            evals = fn.calls.n
            f_best, z_best, _ = state.best  # made consistent by `_nm_consistent`
            loss, gnorm = float(f_best), float("nan")
            accepted = True
            aux = fn.calls.aux_at(z_best)  # the best vertex's own metrics
            z_rec = z_best
        else:
            evals += 1
            if hasattr(state, "num_accepted_steps"):
                n_acc = int(state.num_accepted_steps)
                accepted = n_acc > accepted_before or k == 0
                accepted_before = n_acc
            else:  # gradient descent's state keeps no count: the point moves when a step is taken
                accepted = k == 0 or not np.array_equal(np.asarray(z_new), np.asarray(z))
            if use_residuals:
                res = state.f_info.residual
                loss = float(jnp.sum(res * res))
                g = state.f_info.jac.transpose().mv(res)
            else:
                loss = float(state.f_info.f)
                g = state.f_info.grad
            gnorm = _grad_norm(g)
            aux = state.aux
            z_rec = z_new
        z = z_new
        if k == 0 and not math.isfinite(loss):
            raise ValueError(f"stage {s_index}: the starting parameters give a non-finite loss ({loss}); "
                             f"start from parameters whose rollout does not blow up ({space.as_dict(space.params(z))})")
        if k == 0:
            # optimistix's first step evaluates the start; the iterations are the steps after it.
            record(z_rec, loss, gnorm, aux, True, start=True)
            if not math.isfinite(gnorm) and solver_name != "nelder_mead":
                reason = ("non-finite gradient at the start (a NaN in the derivative of the rollout or of a "
                          "metric): stopped")
                break
            continue
        n_rejected = 0 if accepted else n_rejected + 1
        terminate, result = solver.terminate(fn, z, None, options, state, tags)
        done = bool(terminate) or k == stage.max_steps
        entry = record(z_rec, loss, gnorm, aux, accepted, done=done)
        if not math.isfinite(gnorm) and solver_name != "nelder_mead":
            reason = "non-finite gradient at the accepted parameters (stopped; the best so far is kept)"
            break
        if result != optx.RESULTS.successful:
            reason = f"solver error: {optx.RESULTS[result]}"
            break
        if n_rejected >= max_rejections:
            reason = f"line search failed: {n_rejected} trial steps in a row did not lower the loss"
            break
        if bool(terminate):
            reason = "converged"
            break
        if stage.advance_below is not None and entry["loss"] is not None and entry["loss"] < stage.advance_below:
            reason = "loss below advance_below"
            break
    if history and history[-1]["stage"] == s_index:
        history[-1]["stage_done"] = True
    return (jnp.asarray(best["z"], float) if best is not None else z), counter["it"], evals, reason, best


def _run_lbfgsb(obj, space, z, stage, autodiff, record, counter, tol):
    from ._jaxopt import LBFGSBStepper

    lower, upper = space.lower(), space.upper()

    def fn(x, args):
        return obj.loss(space.with_values(x), args)

    stepper = LBFGSBStepper(fn, lower, upper, tol=tol, autodiff=autodiff)
    x, state = stepper.init(space.values(z))
    entries = []

    def rec(x, state, accepted, done=False, start=False):
        # the record stores z; bounded values inside the box map back exactly when interior.
        xi = np.clip(np.asarray(x), np.nextafter(lower, np.inf), np.nextafter(upper, -np.inf))
        zz = space.unconstrained(dict(zip(space.names, xi)))
        e = record(zz, float(state.value), LBFGSBStepper.projected_grad_norm(x, state, lower, upper),
                   state.aux, accepted, done, start)
        entries.append(e)
        return e

    if not math.isfinite(float(state.value)) or float(state.value) >= 1e30:
        raise ValueError("the starting parameters give a non-finite loss; start from parameters whose rollout "
                         "does not blow up")
    rec(x, state, True, start=True)
    evals = 1
    reason = "iterations used"
    for k in range(stage.max_steps):
        prev = float(state.value)
        x, state = stepper.step(x, state)
        evals += 1 + int(getattr(state, "num_linesearch_iter", 0))
        e = rec(x, state, float(state.value) <= prev, done=k == stage.max_steps - 1)
        if float(state.error) <= tol:
            reason = "converged"
            break
        if stage.advance_below is not None and e["loss"] is not None and e["loss"] < stage.advance_below:
            reason = "loss below advance_below"
            break
    best = min((e for e in entries if e["loss"] is not None), key=lambda e: e["loss"], default=None)
    return (jnp.asarray(best["z"], float) if best else z), counter["it"], evals, reason, best


def params_json(params) -> dict[str, float]:
    """Every field of the parameter module, as the `--params` file of `newtonjax walk` reads it."""
    return all_fields(params)


__all__ = ["NormalizedGradientDescent", "SOLVERS", "Stage", "TuneResult", "format_progress", "load_history",
           "params_json", "tune"]
