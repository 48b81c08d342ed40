"""`newtonjax tune CONFIG.toml --out DIR` and `newtonjax stability --params FILE.json` (issue 6)."""

from __future__ import annotations

import pathlib
import time

TUNE_FILES = ("params.json", "history.json", "loss.png", "summary.json")


def _table(rows):
    width = max(len(str(k)) for k, *_ in rows)
    return "\n".join(f"  {k!s:<{width}}  " + "  ".join(f"{v}" for v in vs) for k, *vs in rows)


def _fmt(v):
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _evaluate(objective, params, host_terms=()):
    from tuning._tune import evaluate_loss

    return evaluate_loss(objective, params, host_terms)


def _multi_start(cfg, quiet=False):
    """The config's `[multi_start]`: the start and the candidates drawn around it, scored in
    one compiled batch on the first stage's horizon; returns the best one's parameters and
    the record kept in summary.json."""
    import jax
    import numpy as np

    from tuning import best_finite, evaluate_batch, starts_around

    ms, space = cfg.multi_start, cfg.space
    objective = cfg.objective.with_steps(cfg.stages[0].n_steps)
    z = starts_around(space, cfg.params0, ms["candidates"], jax.random.key(ms["seed"]), ms["spread"])
    horizon = cfg.stages[0].n_steps * cfg.objective.scenario.dt
    print(f"multi-start: {ms['candidates']} candidates (the start and {ms['candidates'] - 1} drawn around it, "
          f"spread {ms['spread']:g}, seed {ms['seed']}) over {horizon:g} s, one compiled batch...", flush=True)
    t0 = time.perf_counter()
    losses, metrics = evaluate_batch(objective, space, z, loop=ms["loop"])
    losses, metrics = np.asarray(losses), {k: np.asarray(v) for k, v in metrics.items()}
    wall = time.perf_counter() - t0
    best = best_finite(losses)
    rows = []
    for i in range(z.shape[0]):
        values = space.as_dict(space.params(z[i]))
        rows.append({"params": values, "loss": float(losses[i]) if np.isfinite(losses[i]) else None,
                     "metrics": {k: float(v[i]) for k, v in metrics.items()}})
        if not quiet:
            mark = "  <- best" if i == best else ("  (the start)" if i == 0 else "")
            print(f"  candidate {i:2d}  " + "  ".join(f"{k} {v:.5g}" for k, v in values.items())
                  + f"  loss {losses[i]:.6g}{mark}", flush=True)
    print(f"multi-start: {wall:.1f} s; tuning from candidate {best} (loss {losses[best]:.6g})", flush=True)
    record = {"candidates": rows, "chosen": best, "spread": ms["spread"], "seed": ms["seed"],
              "loop": ms["loop"], "horizon": horizon, "wall_time": wall}
    return space.params(z[best]), record


def cmd_tune(args) -> int:
    """Run a tune config; write params.json, history.json, loss.png, summary.json into --out."""
    from newtonjax._output import check_writable, save_json
    from tuning import all_fields, load_history, tune
    from tuning._config import load_config
    from tuning._plots import plot_history

    cfg = load_config(args.config)
    out = pathlib.Path(args.out)
    files = {n: out / n for n in TUNE_FILES}
    resume = None
    if args.resume:
        if not files["history.json"].exists():
            raise ValueError(f"--resume: {files['history.json']} does not exist (nothing to resume)")
        resume = load_history(files["history.json"])
    for p in files.values():  # refuse before the work, not after it
        check_writable(p, args.force or args.resume)
    out.mkdir(parents=True, exist_ok=True)
    names = [t.name for t in cfg.objective.terms] + [t.name for t in cfg.host_terms]
    print(f"newtonjax tune: {cfg.path} ({cfg.name}; {cfg.solver}; {cfg.space.size} parameters: "
          f"{', '.join(cfg.space.names)}; horizons {', '.join(f'{s.n_steps * cfg.objective.scenario.dt:g} s' for s in cfg.stages)})",
          flush=True)
    t0 = time.perf_counter()
    start, multi = cfg.params0, None
    if cfg.multi_start and resume is None:
        start, multi = _multi_start(cfg, quiet=args.quiet)
    result = tune(cfg.objective, cfg.space, start, solver=cfg.solver, stages=cfg.stages, rtol=cfg.rtol,
                  atol=cfg.atol, autodiff=cfg.autodiff, progress=not args.quiet, key_metrics=names,
                  history_path=files["history.json"], resume=resume, simplex=cfg.simplex, step=cfg.step,
                  host_terms=cfg.host_terms)
    tune_time = time.perf_counter() - t0
    # Before and after on the final horizon (the first iterations may have run on shorter ones).
    evaluate = (lambda p: _evaluate(cfg.objective, p, cfg.host_terms))
    summary = {"config": str(cfg.path), "problem": cfg.name, "solver": cfg.solver, "autodiff": cfg.autodiff,
               "horizon": cfg.objective.scenario.seconds, "stop_reason": result.stop_reason,
               "iterations": result.iterations, "evaluations": result.evaluations, "wall_time": tune_time,
               "tuned": list(cfg.space.names)}
    if multi is not None:
        summary["multi_start"] = multi
    for label, params in (("before", cfg.params0), ("after", result.params)):
        loss, aux = evaluate(params)
        summary[label] = {"loss": float(loss), "metrics": {k: float(v) for k, v in aux["metrics"].items()},
                          "params": cfg.space.as_dict(params)}
    if cfg.verify_seconds and cfg.name == "walk":
        from controllers.biped_run import run_walk
        from newtonjax import DivergenceError

        for label, params in (("before", cfg.params0), ("after", result.params)):
            try:  # a start that blows up is what a tuning run starts from: record it, go on
                _, _, m = run_walk(seconds=cfg.verify_seconds, params=params, out=out / f"walk_{label}",
                                   animate=False, progress=False, force=True, dt=cfg.objective.scenario.dt)
            except DivergenceError as err:
                m = err.metrics
            summary[label]["walk"] = {k: m.get(k) for k in ("fell", "time_to_fall", "distance", "mean_speed", "steps",
                                                            "torso_pitch_rms", "peak_joint_torque",
                                                            "cost_of_transport", "divergence")}
            summary[label]["walk"]["diverged"] = bool(m.get("diverged", False))
    save_json(files["params.json"], all_fields(result.params), force=True)
    save_json(files["summary.json"], summary, force=True)
    plot_history(result.history, files["loss.png"], force=True, metrics=names)
    rows = [("", "before", "after"), ("loss", _fmt(summary["before"]["loss"]), _fmt(summary["after"]["loss"]))]
    rows += [(k, _fmt(summary["before"]["metrics"][k]), _fmt(summary["after"]["metrics"][k])) for k in names]
    rows += [(k, _fmt(summary["before"]["params"][k]), _fmt(summary["after"]["params"][k])) for k in cfg.space.names]
    if "walk" in summary["after"]:
        for k in summary["after"]["walk"]:
            if k == "divergence":  # the message: in summary.json
                continue
            rows.append((f"walk {cfg.verify_seconds:g} s: {k}", _fmt(summary["before"]["walk"][k]),
                         _fmt(summary["after"]["walk"][k])))
    print(_table(rows))
    print(f"  stop: {result.stop_reason}; {result.iterations} iterations, {result.evaluations} rollouts, "
          f"{tune_time:.1f} s")
    print(f"wrote {out}/: {', '.join(TUNE_FILES)}")
    return 0


def check_stability_args(args) -> None:
    """Refuse, before any work, the `stability` options no run can use (`UserError`)."""
    from newtonjax_cli import UserError
    from tuning._stability import MIN_STRIDE_STEPS

    for name, ok, want in (("dt", args.dt > 0, "positive"), ("max-stride", args.max_stride > 0, "positive"),
                           ("fd-step", args.fd_step > 0, "positive"), ("perturb", args.perturb > 0, "positive"),
                           ("strides", args.strides >= 1, "at least 1"),
                           ("newton-steps", args.newton_steps >= 1, "at least 1"),
                           ("return-strides", args.return_strides >= 1, "at least 1"),
                           ("settle", args.settle >= 0, "0 or more"),
                           ("fd-directions", args.fd_directions >= 0, "0 or more"),
                           ("return-directions", args.return_directions >= 0, "0 or more"),
                           ("show", args.show >= 0, "0 or more")):
        if not ok:
            raise UserError(f"--{name} must be {want}, got {getattr(args, name.replace('-', '_'))}")
    if round(args.max_stride / args.dt) <= MIN_STRIDE_STEPS:
        raise UserError(f"--max-stride {args.max_stride:g} s is {MIN_STRIDE_STEPS} steps of --dt {args.dt:g} s or "
                        f"fewer: the stride map skips touch-downs in a stride's first {MIN_STRIDE_STEPS} steps")


def stability_verdict(rho, fd_gains, returns, lost, perturb):
    """`(stable, why)`: the multipliers (AD, on the section's tangent space) inside the unit
    circle, and the map itself agreeing: every finite-difference quotient |P(x + h v) -
    P(x - h v)| / 2h (|v| = 1) below 1 (None: one of its two starts found no touch-down),
    and every return-map start ending closer to the cycle than it began. The multipliers
    alone follow the strides' sequence of contact modes and transitions at the fixed point;
    where a perturbation changes that sequence the map jumps, the quotients and the
    returns show it, and the gait is not shown stable."""
    if not rho < 1:
        return False, f"not stable: spectral radius {rho:.4g} >= 1"
    if not fd_gains and not returns:
        return True, "stable by the multipliers alone (no FD or return-map check run)"
    fd_gone = [k + 1 for k, g in enumerate(fd_gains) if g is None]
    bad_fd = [k + 1 for k, g in enumerate(fd_gains) if g is not None and not g < 1]
    gone = [k + 1 for k, (d, l) in enumerate(zip(returns, lost)) if l is not None or not d[-1] < perturb]
    if fd_gone or bad_fd or gone:
        parts = []
        if fd_gone:
            parts.append(f"an FD start along direction(s) {', '.join(map(str, fd_gone))} found no next touch-down "
                         "(the gait is lost to that small a perturbation)")
        if bad_fd:
            parts.append(f"the map is not smooth there: FD quotients >= 1 along direction(s) "
                         f"{', '.join(map(str, bad_fd))}")
        if gone:
            parts.append(f"perturbed start(s) {', '.join(map(str, gone))} not back closer than they began "
                         "after the strides followed")
        return False, "not shown: multipliers inside the unit circle, but " + "; ".join(parts)
    return True, "stable: all multipliers inside the unit circle, and the map's FD quotients and returns agree"


def stability_report(data: dict, show: int = 12) -> str:
    """The terminal report of `newtonjax stability`, from what it writes to stability.json."""
    import numpy as np

    mu = np.asarray(data["multipliers_real"]) + 1j * np.asarray(data["multipliers_imag"])
    rho, kept, ret = data["spectral_radius"], data["contacts_kept"], data["return_map"]

    def one_return(dist, lost):
        text = " -> ".join(f"{d:.2e}" for d in dist)
        return text + (f" -> no touch-down at stride {lost}" if lost else "")
    returns = "; ".join(one_return(d, l) for d, l in zip(ret["distances"], ret["lost"]))
    fd_lost = data.get("fd_lost") or [None] * len(data["fd_gains"])  # records before 2026-12-24 have none

    def fd_text(values):
        return ", ".join(f"{v:.2e}" if v is not None else f"no touch-down from {side or 'a start'}"
                         for v, side in zip(values, fd_lost)) or "not run"
    lines = [f"newtonjax stability: {data['params'] or 'default parameters'} ({data['side']} foot touch-downs)",
             _table([("stride time", f"{data['stride_time']:.3f} s"),
                     ("periodicity residual |P(x) - x|", " -> ".join(f"{r:.3e}" for r in data["settle_residuals"])),
                     ("fixed point", data["fixed_point"]),
                     ("tangent space", f"{data['tangent_dimension']} directions (of {data['section_dimension']}: "
                                       "joints, unit quaternions"
                                       + (f", {len(kept)} contact points kept)" if kept else ")")),
                     ("spectral radius",
                      f"{rho:.4f} ({'inside the unit circle' if rho < 1 else 'NOT inside the unit circle'})"),
                     ("off the tangent space", f"{data['off_tangent']:.2e} of |dP/dx B|"),
                     (f"FD check (rel. error of J v, h {data['fd_step']:g})", fd_text(data["fd_relative_errors"])),
                     ("FD quotients |dP v| (|v| = 1)", fd_text(data["fd_gains"])),
                     (f"return map (start {ret['perturbation']:g} off)", returns or "not run"),
                     ("wall time", f"{data['wall_time']:.1f} s"),
                     ("verdict", data["verdict"])]),
             "  multipliers (|mu|, largest first):"]
    lines += [f"    {m.real:+.5f} {m.imag:+.5f}i   |mu| = {abs(m):.5f}" for m in mu[:show]]
    return "\n".join(lines)


def cmd_stability(args) -> int:
    """Floquet multipliers of the walk with a params file, printed and drawn against the unit circle."""
    check_stability_args(args)
    import jax.numpy as jnp
    import numpy as np

    from controllers.biped_run import params_from_json, setup
    from newtonjax._output import check_writable, save_json
    from tuning import BipedStrideMap, find_fixed_point, multipliers, tangent_jacobian
    from tuning._plots import plot_multipliers

    out = pathlib.Path(args.out)
    png, js = out / "multipliers.png", out / "stability.json"
    for p in (png, js):
        check_writable(p, args.force)
    params = params_from_json(args.params) if args.params else None
    _, program = setup()
    if params is None:
        from controllers.walking import WalkParams

        params = WalkParams()
    import jax

    params = jax.tree.map(lambda x: jnp.asarray(x, float), params)
    # Forward mode only here: the stride's loop may stop at the touch-down (a while loop).
    smap = BipedStrideMap(program, params, args.dt, side=args.side, n_max=round(args.max_stride / args.dt),
                          loop="while")
    t0 = time.perf_counter()
    tmpl, found = smap.find_template(args.strides)
    if not found:
        raise ValueError(f"no touch-down of the {args.side} foot within {args.max_stride:g} s per stride: "
                         "the gait does not step (or falls); see `newtonjax walk --params ...`")
    x0 = smap.section(tmpl)
    # The parameters go in as arguments (never folded into the compiled map as constants),
    # so that the strides are the walk's own (`controllers.biped_run.traced_params`).
    Pj = jax.jit(lambda x, p: smap(x, p))

    def P(x):
        return Pj(x, params)

    class NoTouchdown(ValueError):
        pass

    def stride(x, what):
        y, aux = P(x)
        if not bool(aux["found"]):
            raise NoTouchdown(f"{what}: no next touch-down of the {args.side} foot within {args.max_stride:g} s "
                              "(the gait does not repeat from that state)")
        return y, aux

    # The walk's own touch-down, then `--settle` strides of the map: a contracting gait
    # closes in on its fixed point, and the residuals show how fast.
    x1, aux = stride(x0, "the stride from the walk's touch-down")
    residuals = [float(jnp.linalg.norm(x1 - x0))]
    for k in range(args.settle):
        x0, (x1, aux) = x1, stride(x1, f"settling stride {k + 1} of {args.settle}")
        residuals.append(float(jnp.linalg.norm(x1 - x0)))
    residual = residuals[-1]
    result = "not run (--fixed-point finds it)"
    x_star = x0
    if args.fixed_point:
        x_star, res, r = find_fixed_point(lambda x, a: smap(x, a), x0, params, max_steps=args.newton_steps)
        import optimistix as optx

        result = "converged" if res == optx.RESULTS.successful else f"not converged: {optx.RESULTS[res]}"
        residual = float(r)
    B = smap.tangent_basis(x_star, contacts=not args.free_contacts)
    kept = [] if args.free_contacts else [int(i) for i in smap.touching_slots(x_star)]
    JB = np.asarray(jax.jit(lambda x, p: tangent_jacobian(smap, x, B, p))(x_star, params))  # dP/dx @ B
    J = B.T @ JB
    mu = multipliers(J)
    off_tangent = float(np.linalg.norm(JB - B @ J) / max(np.linalg.norm(JB), 1e-300))
    rng = np.random.default_rng(0)
    y_star = np.asarray(stride(x_star, "the stride from the fixed point")[0])

    # A step along a tangent direction keeps the constraints only to first order; the
    # perturbed starts are moved back onto them (`BipedStrideMap.project`), as a real
    # disturbance would leave them.
    def on_manifold(y):
        return smap.project(y, x_star, contacts=not args.free_contacts)
    # An FD start from which a stride finds no touch-down is a result too: a gait lost to a
    # perturbation of `--fd-step` is not stable. Its quotient and error are recorded as None
    # and `fd_lost` says which side was lost.
    fd_rows, fd_gains, fd_lost = [], [], []
    for k in range(args.fd_directions):
        c = rng.standard_normal(B.shape[1])
        c /= np.linalg.norm(c)
        v, h = B @ c, args.fd_step
        ends = {}
        for side, sign in (("+h", 1.0), ("-h", -1.0)):
            try:
                ends[side] = np.asarray(stride(on_manifold(x_star + sign * h * v),
                                               f"FD check, direction {k + 1}, {side}")[0])
            except NoTouchdown:
                break
        fd_lost.append(None if len(ends) == 2 else ("+h" if not ends else "-h"))
        if fd_lost[-1] is not None:
            fd_rows.append(None)
            fd_gains.append(None)
            continue
        fd = (ends["+h"] - ends["-h"]) / (2 * h)
        ad = JB @ c
        fd_rows.append(float(np.linalg.norm(fd - ad) / max(np.linalg.norm(ad), 1e-300)))
        fd_gains.append(float(np.linalg.norm(fd)))  # |v| = 1
    # The nonlinear check: start `--perturb` off the fixed point along random tangent
    # directions and follow the strides; a stable gait comes back.
    # A perturbed start from which a stride finds no touch-down (the figure falls or
    # stands still) is a result, not an error: its stride number is recorded in `lost`.
    returns, lost = [], []
    for k in range(args.return_directions):
        c = rng.standard_normal(B.shape[1])
        x = on_manifold(x_star + args.perturb * (B @ c) / np.linalg.norm(c))
        dist, lost_at = [args.perturb], None
        for j in range(args.return_strides):
            try:
                x = np.asarray(stride(x, f"return-map check, direction {k + 1}, stride {j + 1}")[0])
            except NoTouchdown:
                lost_at = j + 1
                break
            dist.append(float(np.linalg.norm(x - y_star)))
        returns.append(dist)
        lost.append(lost_at)
    wall = time.perf_counter() - t0
    rho = float(np.max(np.abs(mu)))
    verdict = stability_verdict(rho, fd_gains, returns, lost, args.perturb)
    data = {"params": args.params, "side": args.side, "dt": args.dt, "strides_before": args.strides,
            "stride_time": float(aux["stride_time"]), "periodicity_residual": residual,
            "settle_residuals": residuals, "fixed_point": result,
            "section_dimension": int(x0.size), "tangent_dimension": int(B.shape[1]), "contacts_kept": kept,
            "off_tangent": off_tangent,
            "multipliers_real": [float(m.real) for m in mu],
            "multipliers_imag": [float(m.imag) for m in mu], "spectral_radius": rho,
            "linear_stable": rho < 1, "stable": verdict[0], "verdict": verdict[1],
            "fd_relative_errors": fd_rows, "fd_gains": fd_gains, "fd_step": args.fd_step, "fd_lost": fd_lost,
            "return_map": {"perturbation": args.perturb, "distances": returns, "lost": lost}, "wall_time": wall}
    save_json(js, data, force=args.force)
    plot_multipliers(mu, png, force=args.force)
    print(stability_report(data, show=args.show))
    print(f"wrote {png} and {js}")
    return 1 if args.check and not data["stable"] else 0


def add_parsers(sub) -> None:
    """Register the `tune` and `stability` subcommands on an argparse subparsers object."""
    t = sub.add_parser("tune", help="tune controller parameters by gradient (a TOML config) and write the results",
                       description="Tune the parameters a TOML config names (see tuning/_config.py and "
                                   "configs/*.toml); write DIR/params.json (readable by `newtonjax walk --params`), "
                                   "history.json, loss.png and summary.json (before/after).")
    t.add_argument("config", metavar="CONFIG.toml")
    t.add_argument("--out", required=True, metavar="DIR")
    t.add_argument("--resume", action="store_true", help="continue from DIR/history.json")
    t.add_argument("--quiet", action="store_true", help="no per-iteration progress lines")
    t.add_argument("--force", action="store_true", help="overwrite existing outputs")
    t.set_defaults(func=cmd_tune)

    s = sub.add_parser("stability", help="Floquet multipliers of the walk (stride map at touch-downs)",
                       description="The stride map (state at successive touch-downs of one foot) of the walk with "
                                   "the given parameters, its Jacobian by forward-mode autodiff on the constraint "
                                   "manifold's tangent space, the multipliers printed and drawn against the unit "
                                   "circle, and a finite-difference check of Jacobian-vector products.")
    s.add_argument("--params", metavar="FILE.json", help="parameters (default: the walk defaults)")
    s.add_argument("--dt", type=float, default=1e-3)
    s.add_argument("--side", choices=("right", "left"), default="right")
    s.add_argument("--strides", type=int, default=3,
                   help="touch-downs of the foot to walk to before the sampled one (default 3: the first two are the "
                        "start's, before the gait settles)")
    s.add_argument("--max-stride", type=float, default=6.0, help="longest stride searched (s)")
    s.add_argument("--fixed-point", action="store_true", help="find the fixed point (optimistix Newton) first")
    s.add_argument("--newton-steps", type=int, default=5)
    s.add_argument("--fd-directions", type=int, default=2, help="random directions of the FD check (0: none)")
    s.add_argument("--fd-step", type=float, default=1e-5,
                   help="central-difference step (default 1e-5: the map's rounding-level jumps, about 5e-7 on "
                        "the walk, swamp smaller steps)")
    s.add_argument("--settle", type=int, default=2, help="strides of the map taken before the Jacobian (default 2)")
    s.add_argument("--free-contacts", action="store_true",
                   help="perturb the standing feet too (default: the contact points on the ground keep their gap "
                        "and velocity)")
    s.add_argument("--perturb", type=float, default=1e-4, help="start of the return-map check, off the fixed point")
    s.add_argument("--return-directions", type=int, default=2, help="random directions of the return-map check")
    s.add_argument("--return-strides", type=int, default=2, help="strides followed in the return-map check")
    s.add_argument("--show", type=int, default=12, help="multipliers printed")
    s.add_argument("--check", action="store_true",
                   help="exit with status 1 unless the verdict is stable (multipliers, FD quotients and returns)")
    s.add_argument("--out", default="out/stability", metavar="DIR")
    s.add_argument("--force", action="store_true")
    s.set_defaults(func=cmd_stability)


__all__ = ["add_parsers", "check_stability_args", "cmd_stability", "cmd_tune", "stability_report", "stability_verdict"]
