"""How the walk's derivatives grow with the horizon, and what truncating them leaves (issue 6).

For each parameter set (`--params` JSON files over the walk's defaults; by default the
crouched tuning problem's start, which falls, and its Nelder-Mead result, which walks),
one forward-mode pass along the plain rollout (`Scenario(anchor=True)`) gives the
derivative of every body's position at every step with respect to `time_in_air` and
`height_drop` (natural units). It reports the largest |d pos / d p| over the bodies at
whole seconds, and the same with the derivative truncated to windows of `--window` steps
(`Scenario(truncate=True)`: each window's derivative from its anchor held fixed), beside
the 5 s loss of `configs/tune_walk_crouch_bfgs.toml`'s objective (its rollout not stopped at
a fall, so that the derivatives through the fall show) and its gradient both ways.

    .venv/bin/python benchmarks/grad_horizon.py [--seconds 5] [--window 500] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _here]
sys.path.insert(0, os.path.dirname(_here))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

import newtonjax as nj  # noqa: E402
from controllers.biped_run import params_from_json  # noqa: E402
from tuning._config import load_config  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "tune_walk_crouch_bfgs.toml"
NAMES = ("time_in_air", "height_drop")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--window", type=int, default=500, help="steps per truncation window (default 500)")
    ap.add_argument("--params", nargs="*", help="params JSON files (default: the config's start and "
                    "configs/walk_tuned_crouch.json)")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    nj.enable_compile_cache()
    cfg = load_config(CONFIG)
    n = int(round(args.seconds / 1e-3))
    base = dataclasses.replace(cfg.objective.scenario, n_steps=n, checkpoint=args.window, stop_at_fall=False)
    scenarios = {"full": base, "truncated": dataclasses.replace(base, truncate=True)}
    points = {"start (config)": cfg.params0}
    for f in args.params if args.params is not None else [str(ROOT / "configs" / "walk_tuned_crouch.json")]:
        points[pathlib.Path(f).name] = params_from_json(f, base=cfg.params0)
    rows = []
    for label, p0 in points.items():
        for kind, sc in scenarios.items():
            obj = dataclasses.replace(cfg.objective, scenario=sc)

            def pos(x):
                return sc.run(dataclasses.replace(p0, **dict(zip(NAMES, x)))).traj.pos

            def loss(x):
                return obj.loss(dataclasses.replace(p0, **dict(zip(NAMES, x))))[0]

            x0 = jnp.array([float(getattr(p0, k)) for k in NAMES])
            t0 = time.perf_counter()
            J = np.asarray(jax.jit(jax.jacfwd(pos))(x0))  # (T, bodies, 3, 2)
            # One forward-mode pass: the loss comes back as the primal beside its derivative.
            lg, lv = jax.jit(jax.jacfwd(lambda x: (loss(x),) * 2, has_aux=True))(x0)
            wall = time.perf_counter() - t0
            sens = np.abs(J).max(axis=(1, 2))  # (T, 2)
            at = {f"{s:g} s": [float(v) for v in sens[min(int(round(s / 1e-3)), n)]]
                  for s in np.arange(1.0, args.seconds + 1e-9, 1.0)}
            row = {"params": label, "derivative": kind, "loss": float(lv), "grad": [float(v) for v in np.asarray(lg)],
                   "max_dpos_dp": at, "wall_s": round(wall, 1)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps({"seconds": args.seconds, "window": args.window,
                                                      "names": NAMES, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
