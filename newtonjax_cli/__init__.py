"""The `newtonjax` command line. It sits on top of newtonjax, controllers and tuning.

Errors in what the user gave (model files, options, existing outputs) print one clear
message and exit with status 2; a simulation that diverges exits with status 3. A Python
traceback is shown only with `--debug`.
"""

from __future__ import annotations

import argparse
import sys
import time

EXIT_USAGE, EXIT_DIVERGED = 2, 3


class UserError(Exception):
    """A problem with the user's input, reported without a traceback."""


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
    from newtonjax._run import simulate

    if args.seconds <= 0:
        raise UserError(f"--seconds must be positive, got {args.seconds}")
    if args.dt <= 0:
        raise UserError(f"--dt must be positive, got {args.dt}")
    # Refuse before the work, not after it.
    nj._output.check_writable(args.out, args.force)
    if args.plot:
        nj._output.check_writable(args.plot, args.force)
    model = nj.load_model(args.model)
    state = nj.init_state(model)
    t0 = time.perf_counter()
    final, traj, stats = simulate(model, state, args.seconds, args.dt, integrator=args.integrator,
                                  progress=_progress_printer(f"simulate {model.name}"))
    wall = time.perf_counter() - t0
    nj.save_trajectory(args.out, model, traj, force=args.force)
    if args.plot:
        nj.plot_trajectory(model, traj, args.plot)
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
        ("equations active", f"{n_rows} (Newton-Euler {6 * model.n_bodies}, joints {6 * model.n_joints}, "
                             f"contacts {3 * model.n_contacts})"),
        ("steps", f"{stats['n_steps']} of {args.dt:g} s ({args.integrator})"),
        ("contact slots", model.n_contacts),
        ("events", f"{len(events)} ({sum(e['kind'] == 'touchdown' for e in events)} touch-downs, "
                   f"{sum(e['kind'] == 'release' for e in events)} releases)"),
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


def _cmd_examples(args) -> int:
    import newtonjax as nj

    for name in nj.list_examples():
        print(f"{name:18s} {nj.example_path(name)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="newtonjax", description="Differentiable rigid-body simulation driven by control algorithms.")
    p.add_argument("--debug", action="store_true", help="show Python tracebacks")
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
    return p


def main(argv=None) -> int:
    """Entry point of the `newtonjax` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except Exception as err:  # noqa: BLE001 - every failure gets a readable line
        if args.debug:
            raise
        from newtonjax import ModelError, OutputExistsError
        from newtonjax._run import DivergenceError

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
