"""Soak (issue 8): continuous walking for minutes, checking that nothing drifts or leaks.

The biped's walking program (`controllers.walking`, as `newtonjax walk` runs it) is rolled
out in compiled chunks of 1000 steps, each carried on from the last state of the one
before, for `--minutes` of wall-clock time (10 by default). Only per-chunk summaries are
kept (no trajectory piles up), so what is measured is the simulator and JAX, not this
script:

- constraint error: the largest joint constraint error of each chunk; drift is the ratio
  of its maximum over the last third of the chunks to that over the first third (after
  the first chunk, whose launch is not steady walking). PASS when every chunk stays below
  1e-4 m and the ratio below 10;
- solver residual: the largest of each chunk (the walking equations are loose, so this is
  the joints' and contacts' rows);
- memory: the process's resident set size after each chunk; PASS when its growth from
  the end of the first chunk (compile done) to the end stays below 100 MB;
- the walk itself: distance, torso height, the machine's state, faults found by
  `newtonjax._diagnose.rollout_status` (a fall or a divergence is reported, not hidden).

Run from the repository root:

    .venv/bin/python benchmarks/soak.py --minutes 2 [--json out/soak.json --force]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# benchmarks/controllers.py would shadow the `controllers` package: drop this folder.
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _here]
sys.path.insert(0, os.path.dirname(_here))

import jax  # noqa: E402
import numpy as np  # noqa: E402
import psutil  # noqa: E402

from controllers.biped_run import _resolve_params, _strong, setup  # noqa: E402
from newtonjax._diagnose import FAULT_KINDS, OK, rollout_status  # noqa: E402
from newtonjax._output import check_writable, save_json  # noqa: E402

CONSTRAINT_BOUND = 1e-4  # m
DRIFT_BOUND = 10.0
RSS_GROWTH_BOUND = 100.0  # MB


def _rss_mb() -> float:
    return psutil.Process().memory_info().rss / 2**20


def soak(minutes: float, chunk: int = 1000, dt: float = 1e-3, log=print) -> dict:
    """Walk for `minutes` of wall-clock time in chunks; returns the summary (see module doc)."""
    model, program = setup(None, "walk")
    params = _resolve_params(None, "walk")
    torso = model.body_index("torso")
    state = _strong(program.init_state(params))
    t0 = time.perf_counter()
    fn = jax.jit(lambda s: program.rollout(s, chunk, dt, params)).lower(state).compile()
    compile_time = time.perf_counter() - t0
    status_fn = jax.jit(lambda tr: rollout_status(model, tr))
    log(f"soak: compiled a {chunk}-step chunk in {compile_time:.1f} s; walking for {minutes:g} min")
    names = program.machines[0].states
    rows = []
    start = time.perf_counter()
    x0 = float(np.asarray(state.bodies.pos)[torso, 0])
    fault = None
    while time.perf_counter() - start < 60.0 * minutes:
        c0 = time.perf_counter()
        state, traj, machine = fn(state)
        jax.block_until_ready(traj.t)
        wall = time.perf_counter() - c0
        status = status_fn(traj)
        pos = np.asarray(traj.pos)
        row = dict(t=float(traj.t[-1]), wall=wall, constraint=float(np.max(traj.constraint_error)),
                   residual=float(np.max(traj.residual)), energy=float(traj.energy[-1]),
                   x=float(pos[-1, torso, 0]), torso_z_min=float(np.min(pos[:, torso, 2])),
                   phase=names[int(np.asarray(machine)[-1, 0])], rss=_rss_mb(), fault=int(status.code))
        rows.append(row)
        del traj, machine, pos  # nothing of a chunk is kept but its summary
        log(f"  t = {row['t']:7.1f} s  {chunk / wall:6.0f} steps/s  constraint {row['constraint']:.2e}  "
            f"residual {row['residual']:.2e}  x {row['x'] - x0:6.2f} m  torso z >= {row['torso_z_min']:.3f}  "
            f"{row['phase']:<14s} RSS {row['rss']:7.1f} MB")
        if row["fault"] != OK:
            fault = FAULT_KINDS[row["fault"]]
            log(f"soak: stopped, fault '{fault}' in the chunk ending at t = {row['t']:.1f} s")
            break
        if bool(np.asarray(state.control.diverged)) or row["phase"] == "FALLEN":
            fault = "fell" if row["phase"] == "FALLEN" else "diverged"
            log(f"soak: stopped, the biped {fault} by t = {row['t']:.1f} s")
            break
    return summarize(rows, compile_time, fault, x0)


def summarize(rows, compile_time, fault, x0) -> dict:
    """Verdicts on drift and memory from the per-chunk rows."""
    cons = np.array([r["constraint"] for r in rows])
    rss = np.array([r["rss"] for r in rows])
    steady = cons[1:] if len(cons) > 2 else cons
    # Thirds, so that each side spans whole strides (a swing chunk's error is 30x a
    # double-support one's): drift, not the gait's phase.
    third = max(1, len(steady) // 3)
    first, last = float(np.max(steady[:third])), float(np.max(steady[-third:]))
    drift = last / max(first, 1e-300)
    growth = float(rss[-1] - rss[0])
    out = dict(
        chunks=len(rows), simulated_seconds=rows[-1]["t"] if rows else 0.0,
        wall_seconds=float(sum(r["wall"] for r in rows)), compile_seconds=compile_time,
        steps_per_second=float(len(rows) * 1000 / max(sum(r["wall"] for r in rows), 1e-9)),
        max_constraint_error=float(cons.max()), constraint_first_third=first, constraint_last_third=last,
        constraint_drift_ratio=drift, max_residual=float(max(r["residual"] for r in rows)),
        distance=rows[-1]["x"] - x0 if rows else 0.0, torso_z_min=float(min(r["torso_z_min"] for r in rows)),
        rss_first_mb=float(rss[0]), rss_last_mb=float(rss[-1]), rss_max_mb=float(rss.max()),
        rss_growth_mb=growth, fault=fault,
        constraint_ok=bool(cons.max() < CONSTRAINT_BOUND and drift < DRIFT_BOUND),
        memory_ok=bool(growth < RSS_GROWTH_BOUND), rows=rows)
    out["passed"] = bool(out["constraint_ok"] and out["memory_ok"] and fault is None)
    return out


def main(argv=None) -> int:
    """Command line: `--minutes M` (10), `--chunk N` (1000 steps), `--json FILE`, `--force`."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=10.0, help="wall-clock minutes of walking (default 10)")
    p.add_argument("--chunk", type=int, default=1000, help="steps per compiled chunk (default 1000)")
    p.add_argument("--json", metavar="FILE", help="also write the summary and per-chunk rows here")
    p.add_argument("--force", action="store_true", help="overwrite --json")
    args = p.parse_args(argv)
    if not args.minutes > 0:
        p.error(f"--minutes must be positive, got {args.minutes}")
    if args.json:
        check_writable(args.json, args.force)
    out = soak(args.minutes, args.chunk)
    print(f"soak: {out['chunks']} chunks, {out['simulated_seconds']:.1f} s simulated in {out['wall_seconds']:.0f} s "
          f"({out['steps_per_second']:.0f} steps/s; compile {out['compile_seconds']:.0f} s), walked "
          f"{out['distance']:.2f} m, torso z >= {out['torso_z_min']:.3f} m")
    print(f"  constraint error: max {out['max_constraint_error']:.2e} m, first third {out['constraint_first_third']:.2e}, "
          f"last third {out['constraint_last_third']:.2e} (drift x{out['constraint_drift_ratio']:.2f}): "
          f"{'PASS' if out['constraint_ok'] else 'FAIL'}")
    print(f"  solver residual: max {out['max_residual']:.2e}")
    print(f"  memory (RSS): {out['rss_first_mb']:.0f} MB after the first chunk, {out['rss_last_mb']:.0f} MB at the end "
          f"(max {out['rss_max_mb']:.0f}, growth {out['rss_growth_mb']:+.1f} MB): {'PASS' if out['memory_ok'] else 'FAIL'}")
    if out["fault"]:
        print(f"  stopped early: {out['fault']}")
    if args.json:
        save_json(args.json, out, force=args.force)
        print(f"wrote {args.json}")
    return 0 if out["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
