"""The `newtonjax` command line. It sits on top of newtonjax, controllers and tuning.

Errors in what the user gave (model files, options, existing outputs) print one clear
message and exit with status 2; a simulation that diverges (non-finite numbers, exploding
energy or constraint error) exits with status 3, one whose equations conflict (a solver
residual) with status 4, after saving the state at the fault. A Python traceback is shown
only with `--debug`.
"""

from __future__ import annotations

import argparse
import difflib
import json
import math
import pathlib
import sys
import time

EXIT_USAGE, EXIT_DIVERGED, EXIT_CONFLICT = 2, 3, 4
EXIT_OUT_OF_BOUNDS = 1


class UserError(Exception):
    """A problem with the user's input, reported without a traceback."""


class SimulationFault(Exception):
    """A rollout that went wrong (`newtonjax._diagnose.Fault`): exit 3 when it diverged,
    4 when its equations conflict."""

    def __init__(self, fault, message: str):
        super().__init__(message)
        self.fault = fault


def fault_state_path(out) -> pathlib.Path:
    """Where `simulate --out X.npz` saves the state of a fault: X.fault.npz."""
    out = pathlib.Path(out)
    return out.with_name(out.stem + ".fault.npz")


def _progress_printer(label: str):
    """A one-line progress bar on stderr (only when it is a terminal, or always in CI logs
    at 10% steps)."""
    tty = sys.stderr.isatty()
    state = {"last": -1}

    def show(done: float, total: float):
        frac = done / total if total else 1.0
        if tty:
            n = int(30 * frac)
            sys.stderr.write(f"\r{label} [{'#' * n}{'.' * (30 - n)}] {done:7.2f}/{total:.2f} s")
            if frac >= 1.0:
                sys.stderr.write("\n")
        else:
            decile = int(10 * frac)
            if decile != state["last"]:
                state["last"] = decile
                sys.stderr.write(f"{label}: {done:.2f}/{total:.2f} s simulated\n")
        sys.stderr.flush()

    return show


def statistics_table(rows: list[tuple[str, object]]) -> str:
    """The paper's Figure 5 'statistical output', as aligned text."""
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)


def _cmd_simulate(args) -> int:
    import numpy as np

    import newtonjax as nj
    from newtonjax._diagnose import save_fault_state, simulate_checked

    if not args.seconds > 0:  # NaN too
        raise UserError(f"--seconds must be positive, got {args.seconds}")
    if not args.dt > 0:
        raise UserError(f"--dt must be positive, got {args.dt}")
    # Refuse before the work, not after it (the fault file is written only on a fault).
    fault_path = fault_state_path(args.out)
    for path in (args.out, args.plot, fault_path):
        if path:
            nj._output.check_writable(path, args.force)
    model = nj.load_model(args.model)
    state = nj.init_state(model)
    t0 = time.perf_counter()
    _final, traj, stats, fault = simulate_checked(model, state, args.seconds, args.dt, integrator=args.integrator,
                                                  progress=_progress_printer(f"simulate {model.name}"))
    wall = time.perf_counter() - t0
    nj.save_trajectory(args.out, model, traj, force=args.force)
    if args.plot:
        nj.plot_trajectory(model, traj, args.plot, force=args.force)
    if fault is not None:
        save_fault_state(fault_path, model, traj, fault, force=args.force)
        raise SimulationFault(fault, f"{fault}\n  the trajectory up to it is in {args.out}, the state before and at "
                                     f"the fault in {fault_path}")
    from newtonjax._events import event_log

    events = event_log(model, traj)
    eqs = nj.empty_equations(model)
    n_rows = 6 * model.n_bodies + 6 * model.n_joints + 3 * model.n_contacts
    e = np.asarray(traj.energy)
    print(f"newtonjax simulate: {model.name}")
    print(statistics_table([
        ("bodies", model.n_bodies),
        ("joints", f"{model.n_joints} ({model.n_dof} degrees of freedom)"),
        ("unknowns", eqs.layout.n_x),
        ("equations active", (f"{n_rows} (Newton-Euler {6 * model.n_bodies}, joints {6 * model.n_joints}, "
                              f"contacts {3 * model.n_contacts})")),
        ("steps", f"{stats['n_steps']} of {args.dt:g} s ({args.integrator})"),
        ("contact slots", model.n_contacts),
        ("events", (f"{len(events)} ({sum(e['kind'] == 'touchdown' for e in events)} touch-downs, "
                    f"{sum(e['kind'] == 'release' for e in events)} releases)")),
        ("active-set passes unsettled", f"{int(np.sum(~np.asarray(traj.settled)))} steps"),
        ("max solver residual", f"{float(np.max(traj.residual)):.3e}"),
        ("max constraint error", f"{float(np.max(traj.constraint_error)):.3e}"),
        ("energy change", f"{e[-1] - e[0]:+.4e} J (max |dE| {np.max(np.abs(e - e[0])):.4e} J)"),
        ("compile time", f"{stats['compile_time']:.2f} s"),
        ("run time", f"{stats['run_time']:.2f} s ({stats['n_steps'] / max(stats['run_time'], 1e-9):,.0f} steps/s)"),
        ("wall time", f"{wall:.2f} s"),
    ]))
    print(f"wrote {args.out}" + (f" and {args.plot}" if args.plot else ""))
    return 0


# --- walk, climb, check-gait (issue 5) ---

def _walk_common(args, stairs, algorithm: str) -> int:
    from controllers.biped_run import parse_push, run_walk

    if not args.seconds > 0:  # NaN too
        raise UserError(f"--seconds must be positive, got {args.seconds}")
    if not args.dt > 0:
        raise UserError(f"--dt must be positive, got {args.dt}")
    try:
        pushes = tuple(parse_push(p) for p in (args.push or ()))
    except ValueError as e:
        raise UserError(f"--push: {e}") from None
    run_walk(seconds=args.seconds, params=args.params, out=args.out, pushes=pushes, stairs=stairs, dt=args.dt,
             progress=True, animate=not args.no_animation, force=args.force, algorithm=algorithm, fps=args.fps,
             animation_seconds=args.animation_seconds, touchdown=args.touchdown)
    return 0


def _cmd_walk(args) -> int:
    stairs = None
    given = [n for n in ("steps", "rise", "run") if getattr(args, n) is not None]
    if args.stairs_at is not None:
        stairs = {"start": args.stairs_at, "steps": 8 if args.steps is None else args.steps,
                  "rise": 0.15 if args.rise is None else args.rise, "run": 0.30 if args.run is None else args.run}
        _check_stairs_args(stairs)
    elif given:
        raise UserError(f"--{' --'.join(given)} describe a staircase: give --stairs-at X too (or use `newtonjax climb`)")
    return _walk_common(args, stairs, "route" if stairs else "walk")


def _check_stairs_args(stairs):
    if stairs["steps"] < 1:
        raise UserError(f"--steps must be at least 1, got {stairs['steps']}")
    for k in ("rise", "run"):
        if not stairs[k] > 0:
            raise UserError(f"--{k} must be positive, got {stairs[k]}")


def _cmd_climb(args) -> int:
    stairs = {"start": args.stairs_at, "steps": args.steps, "rise": args.rise, "run": args.run}
    _check_stairs_args(stairs)
    return _walk_common(args, stairs, "climb")


def split_bounds(argv: list[str]) -> tuple[list[str], list[tuple[str, str, str]]]:
    """Take check-gait's generic `--max-KEY VALUE` / `--min-KEY VALUE` (or `=VALUE`) out of
    the arguments after `check-gait`: returns (the other arguments, [(max|min, key, value)])."""
    if "check-gait" not in argv:
        return argv, []
    i = argv.index("check-gait") + 1
    rest, bounds = argv[:i], []
    tokens = argv[i:]
    k = 0
    while k < len(tokens):
        tok = tokens[k]
        kind = tok[2:5] if tok.startswith(("--max-", "--min-", "--max_", "--min_")) else None
        if kind is None:
            rest.append(tok)
            k += 1
            continue
        name, eq, value = tok[6:].partition("=")
        if not eq:
            if k + 1 >= len(tokens):
                raise UserError(f"{tok} needs a value")
            value = tokens[k + 1]
            k += 1
        if not name:
            raise UserError(f"{tok}: name a metric, e.g. --{kind}-distance 5")
        bounds.append((kind, name.replace("-", "_"), value))
        k += 1
    return rest, bounds


def _metrics_path(target) -> pathlib.Path:
    path = pathlib.Path(target)
    return path / "metrics.json" if path.is_dir() or path.suffix != ".json" else path


def load_metrics(target) -> tuple[pathlib.Path, dict]:
    """metrics.json of a run folder (or the file itself); UserError naming it if missing or invalid."""
    path = _metrics_path(target)
    if not path.exists():
        raise UserError(f"{path}: no such file (write it with `newtonjax walk --out {path.parent}`)")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise UserError(f"{path}: not valid JSON: {e.msg} at line {e.lineno}, column {e.colno}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"{path}: cannot read it ({e})") from None
    if not isinstance(data, dict):
        raise UserError(f"{path}: not a metrics file (a JSON object of metric: value), but a JSON {type(data).__name__}")
    return path, data


def _metric_value(path, data, key):
    """The number a bound compares: bools as 0/1, a missing time_to_fall (no fall) as +inf,
    None for a metric without a value."""
    numeric = sorted(k for k, v in data.items() if isinstance(v, (int, float)) or v is None)
    if key not in data:
        close = difflib.get_close_matches(key, numeric, n=3, cutoff=0.6)
        hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
        raise UserError(f"{path}: no metric '{key}'{hint} (numeric metrics: {', '.join(numeric)})")
    v = data[key]
    if v is None:
        return math.inf if key == "time_to_fall" else None
    if isinstance(v, bool):
        return int(v)
    if not isinstance(v, (int, float)):
        raise UserError(f"{path}: metric '{key}' is not a number ({type(v).__name__}): it cannot take a bound")
    return v


def _fmt(v, unit=""):
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        text = "inf" if math.isinf(v) else f"{v:.6g}"
    else:
        text = str(v)
    return f"{text} {unit}".strip()


def _cmd_check_gait(args) -> int:
    path, data = load_metrics(args.dir)
    units = data.get("units") if isinstance(data.get("units"), dict) else {}
    checks = []  # (metric, shown value, bound text, ok)
    if data.get("diverged"):  # a run that blew up never passes
        checks.append(("diverged", "true", "== false (always checked)", False))
    if args.no_fall:
        if "fell" not in data:
            raise UserError(f"{path}: no metric 'fell' (needed by --no-fall)")
        fell = data["fell"]
        note = f" (at t = {_fmt(data.get('time_to_fall'))} s)" if fell and data.get("time_to_fall") is not None else ""
        checks.append(("fell", _fmt(fell) + note, "== false", fell is False or fell == 0))
    for kind, key, raw in args.bounds:
        try:
            bound = float(raw)
        except ValueError:
            raise UserError(f"--{kind}-{key.replace('_', '-')}: the bound must be a number, got {raw!r}") from None
        value = _metric_value(path, data, key)
        unit = units.get(key, "") if isinstance(units.get(key, ""), str) else ""
        op = "<=" if kind == "max" else ">="
        ok = value is not None and (value <= bound if kind == "max" else value >= bound)
        shown = _fmt(data[key], unit) if value is not None else "n/a (no value)"
        if key == "time_to_fall" and data[key] is None:
            shown = "none (no fall)"
        checks.append((key, shown, f"{op} {bound:g}", ok))
    print(f"check-gait {path}")
    if not checks:
        numeric = {k: v for k, v in data.items() if isinstance(v, (int, float, bool)) or v is None}
        width = max((len(k) for k in numeric), default=6)
        for k, v in numeric.items():
            print(f"  {k:<{width}}  {_fmt(v, units.get(k, '') if isinstance(units.get(k, ''), str) else '')}")
        print("no bounds given (--no-fall, --min-KEY VALUE, --max-KEY VALUE): nothing to check")
        return 0
    w = [max(len(c[i]) for c in checks + [("metric", "value", "bound", True)]) for i in range(3)]
    print(f"  {'metric':<{w[0]}}  {'value':<{w[1]}}  {'bound':<{w[2]}}  verdict")
    for name, shown, bound, ok in checks:
        print(f"  {name:<{w[0]}}  {shown:<{w[1]}}  {bound:<{w[2]}}  {'ok' if ok else 'OUT OF BOUNDS'}")
    failed = [c[0] for c in checks if not c[3]]
    if failed:
        print(f"{len(failed)} of {len(checks)} checks failed: {', '.join(failed)}")
        return EXIT_OUT_OF_BOUNDS
    print(f"all {len(checks)} checks passed")
    return 0


def _add_run_options(s, out_default: str):
    s.add_argument("--seconds", type=float, default=20.0, help="simulated time (s), default 20")
    s.add_argument("--dt", type=float, default=1e-3, help="step (s), default 0.001")
    s.add_argument("--params", metavar="FILE.json",
                   help="JSON object of parameter overrides (names of controllers.walking.WalkParams)")
    s.add_argument("--out", default=out_default, metavar="DIR",
                   help=f"output folder (default {out_default}): metrics.json, trajectory.npz, params.json, "
                        "summary.png and the animation")
    s.add_argument("--push", action="append", metavar="TIME,FX,FY,FZ,DURATION",
                   help="an external force (N) on the torso from TIME for DURATION (s), e.g. 5,0,300,0,0.2; "
                        "repeatable; add ,BODY for another body")
    s.add_argument("--no-animation", action="store_true", help="do not draw the animation (faster)")
    s.add_argument("--fps", type=float, default=25, help="animation frames per second (default 25)")
    s.add_argument("--animation-seconds", type=float, metavar="S", help="animate only the first S seconds")
    s.add_argument("--force", action="store_true", help="overwrite existing outputs")
    s.add_argument("--touchdown", choices=("finish", "end"), default="finish",  # newtonjax._spec.TOUCHDOWN_MODES
                   help="after a touch-down's impact, finish the step from there (default, what the shipped "
                        "gaits were tuned and checked with), or end it there and lengthen the next one "
                        "(no 1/h forces over a short rest; README \"Modes and the step\")")


def _cmd_cache(args) -> int:
    """`newtonjax cache [info|clear]`: the compilation cache's folder, entries and size, or
    empty it."""
    import shutil

    from newtonjax._cache import cache_disabled_by_env, default_cache_dir

    folder = default_cache_dir()
    entries = sorted(p for p in folder.iterdir() if p.is_file()) if folder.is_dir() else []
    size = sum(p.stat().st_size for p in entries)
    if args.action == "clear":
        if folder.is_dir():
            shutil.rmtree(folder)
        print(f"removed {len(entries)} entries ({size / 2**20:.1f} MiB) from {folder}")
        return 0
    state = "off (NEWTONJAX_COMPILE_CACHE)" if cache_disabled_by_env() else "on"
    print(f"compile cache: {folder}\n  state     {state}\n  entries   {len(entries)}\n"
          f"  size      {size / 2**20:.1f} MiB")
    return 0


def _cmd_examples(args) -> int:
    import newtonjax as nj

    for name in nj.list_examples():
        print(f"{name:18s} {nj.example_path(name)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="newtonjax", description="Differentiable rigid-body simulation driven by control algorithms.")
    p.add_argument("--debug", action="store_true", help="show Python tracebacks")
    p.add_argument("--no-compile-cache", action="store_true",
                   help="do not keep compiled programs on disk (default: kept in $NEWTONJAX_CACHE_DIR or "
                        "~/.cache/newtonjax/jax, so a second run skips most of the compile; "
                        "NEWTONJAX_COMPILE_CACHE=0 also turns it off)")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="simulate a model file (or a bundled example) without a controller")
    s.add_argument("model", help="model TOML file, or the name of a bundled example (see `newtonjax examples`)")
    s.add_argument("--seconds", type=float, required=True, help="simulated time (s)")
    s.add_argument("--dt", type=float, default=1e-3, help="step (s), default 0.001")
    s.add_argument("--integrator", choices=("euler", "rk4"), default="euler")
    s.add_argument("--out", required=True, help="output .npz")
    s.add_argument("--plot", help="also draw the trajectories into this PNG")
    s.add_argument("--force", action="store_true", help="overwrite existing outputs")
    s.set_defaults(func=_cmd_simulate)

    e = sub.add_parser("examples", help="list the bundled example models")
    e.set_defaults(func=_cmd_examples)

    k = sub.add_parser("cache", help="the compilation cache: its folder, entries and size (info), or empty it (clear)")
    k.add_argument("action", nargs="?", choices=("info", "clear"), default="info")
    k.set_defaults(func=_cmd_cache)

    w = sub.add_parser("walk", help="the biped's walking algorithm: run it and write metrics, trajectory, animation; "
                                    "with --stairs-at, walk to a staircase, climb it and walk on along its landing")
    _add_run_options(w, "out/walk")
    w.add_argument("--stairs-at", type=float, metavar="X", help="put a staircase with its first step's edge at x = X (m): the walk hands over to the "
                   "climbing algorithm before it and back to walking on the top landing")
    w.add_argument("--steps", type=int, help="stairs: number of steps (default 8)")
    w.add_argument("--rise", type=float, help="stairs: step height (m, default 0.15)")
    w.add_argument("--run", type=float, help="stairs: step depth (m, default 0.30)")
    w.set_defaults(func=_cmd_walk)

    c = sub.add_parser("climb", help="the biped on a staircase starting 1 m ahead (the climbing algorithm)")
    _add_run_options(c, "out/climb")
    c.add_argument("--steps", type=int, default=8, help="number of steps (default 8)")
    c.add_argument("--rise", type=float, default=0.15, help="step height (m, default 0.15)")
    c.add_argument("--run", type=float, default=0.30, help="step depth (m, default 0.30)")
    c.add_argument("--stairs-at", type=float, default=1.0, metavar="X", help="x of the first step's edge (m, default 1.0)")
    c.set_defaults(func=_cmd_climb)

    g = sub.add_parser("check-gait", help="check a run's metrics.json against bounds (exit 1 when out of bounds)",
                       usage="newtonjax check-gait DIR [--no-fall] [--min-KEY VALUE] [--max-KEY VALUE] ...",
                       description="Check DIR/metrics.json against bounds. Any numeric metric takes "
                                   "--min-KEY VALUE and --max-KEY VALUE (dashes or underscores), e.g. "
                                   "--min-distance 5 --max-foot-slip 1e-3 --max-max-tensile-contact-force 1e-6. "
                                   "A run that diverged (diverged: true) always fails. "
                                   "Exit 0 when every check passes, 1 when one is out of bounds, 2 for a "
                                   "missing or invalid metrics.json or an unknown metric.")
    g.add_argument("dir", metavar="DIR", help="a run's output folder (or its metrics.json)")
    g.add_argument("--no-fall", action="store_true", help="require fell == false")
    g.set_defaults(func=_cmd_check_gait, bounds=[])

    from ._tune import add_parsers as _add_tune_parsers  # tune, stability (issue 6)

    _add_tune_parsers(sub)
    return p


def main(argv=None) -> int:
    """Entry point of the `newtonjax` console script."""
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        argv, bounds = split_bounds(argv)
    except UserError as err:
        print(f"newtonjax: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    args = parser.parse_args(argv)
    if bounds:
        args.bounds = bounds
    try:
        if not args.no_compile_cache and args.command not in ("examples", "check-gait", "cache"):
            from newtonjax import enable_compile_cache

            enable_compile_cache()
        return args.func(args)
    except Exception as err:  # every failure gets a readable line
        if args.debug:
            raise
        from newtonjax import ModelError, OutputExistsError
        from newtonjax._run import DivergenceError

        if isinstance(err, SimulationFault):
            print(f"newtonjax: error: {err}", file=sys.stderr)
            return EXIT_CONFLICT if err.fault.kind == "residual" else EXIT_DIVERGED
        if isinstance(err, DivergenceError):
            print(f"newtonjax: error: {err}", file=sys.stderr)
            return EXIT_DIVERGED
        if isinstance(err, (UserError, ModelError, OutputExistsError, ValueError, FileNotFoundError)):
            print(f"newtonjax: error: {err}", file=sys.stderr)
            return EXIT_USAGE
        print(f"newtonjax: internal error: {type(err).__name__}: {err} (run with --debug for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
