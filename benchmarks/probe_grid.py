"""A tune config's loss, return probe included, at given values of two tuned parameters:
where the stable gait lies among its neighbours (issue 6).

Each point is scored by `tuning._tune.evaluate_loss` with the config's objective and host
terms (`[probe]`), as Nelder-Mead's evaluations are; the other parameters are the config's
`[start]`. Prints one line per point and writes them to `--json`.

    .venv/bin/python benchmarks/probe_grid.py [--config configs/tune_walk_stable.toml] \\
        [--points 0.5,0.25 0.45,0.25 ...] [--json FILE]

Measured 2026-12-21 (README, "The return probe" in "Tuning"); the figures are in
`benchmarks/probe_grid.json`.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _here]  # benchmarks/controllers.py
sys.path.insert(0, os.path.dirname(_here))
sys.path.insert(1, _here)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

from _common import machine_info, write_json  # noqa: E402
from tuning._config import load_config  # noqa: E402
from tuning._tune import evaluate_loss  # noqa: E402

POINTS = ("0.5,0.25", "0.645,0.27", "0.45,0.25", "0.55,0.25", "0.5,0.2", "0.5,0.3", "0.6,0.25", "0.4,0.2")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/tune_walk_stable.toml")
    ap.add_argument("--points", nargs="+", default=list(POINTS), metavar="A,B",
                    help="values of the config's first two tuned parameters")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    names = cfg.space.names[:2]
    rows = []
    for point in args.points:
        a, b = (float(v) for v in point.split(","))
        params = dataclasses.replace(cfg.params0, **{names[0]: jnp.asarray(a), names[1]: jnp.asarray(b)})
        t0 = time.perf_counter()
        loss, aux = evaluate_loss(cfg.objective, params, cfg.host_terms)
        row = {names[0]: a, names[1]: b, "loss": float(loss),
               "metrics": {k: float(v) for k, v in aux["metrics"].items()}, "wall_time": time.perf_counter() - t0}
        rows.append(row)
        print(f"{names[0]} {a:g}  {names[1]} {b:g}  loss {row['loss']:.4g}  "
              + "  ".join(f"{k} {v:.4g}" for k, v in row["metrics"].items()) + f"  ({row['wall_time']:.0f} s)",
              flush=True)
    if args.json:
        write_json(args.json, {"machine": machine_info(), "config": args.config, "points": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
