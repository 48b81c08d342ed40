"""Where a stride map's jump comes from (issue 6): the first step at which the strides from
`x* + h v` and `x* - h v` part from the one from `x*`.

`x*` and the direction `v` are those of `newtonjax stability --params FILE` (the section
after its `--strides` and `--settle` strides; `v` the first of its FD check's random
tangent directions, seed 0; the starts moved back onto the constraints). Each stride is
rolled out step by step (one compiled `Program.rollout` for all three) and recorded; the
script reports, for each side, the first step at which a machine's state or a contact
slot's mode differs from the unperturbed stride's, what differs there, and how far the
section vectors are apart at whole seconds.

    .venv/bin/python benchmarks/stride_jump.py --params configs/walk_tuned_crouch.json [--h 1e-5] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _here]
sys.path.insert(0, os.path.dirname(_here))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

import newtonjax as nj  # noqa: E402
from controllers.biped_run import params_from_json, setup  # noqa: E402
from tuning import BipedStrideMap  # noqa: E402
from tuning._stability import body_vector, vector_bodies  # noqa: E402

MODES = {0: "OFF", 1: "STICK", 2: "SLIDE"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", required=True)
    ap.add_argument("--h", type=float, default=1e-5)
    ap.add_argument("--strides", type=int, default=3)
    ap.add_argument("--settle", type=int, default=2)
    ap.add_argument("--max-stride", type=float, default=8.0)
    ap.add_argument("--seconds", type=float, default=5.5, help="how long each stride is followed (default 5.5 s)")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--npz", metavar="FILE", help="also save the three strides' records, step by step")
    args = ap.parse_args(argv)
    nj.enable_compile_cache()
    dt = 1e-3
    params = jax.tree.map(lambda x: jnp.asarray(x, float), params_from_json(args.params))
    _, program = setup()
    smap = BipedStrideMap(program, params, dt, n_max=round(args.max_stride / dt), loop="while")
    tmpl, found = smap.find_template(args.strides)
    assert found, "no template touch-down"
    Pj = jax.jit(lambda x, p: smap(x, p))
    x0 = smap.section(tmpl)
    x1 = Pj(x0, params)[0]
    for _ in range(args.settle):
        x0, x1 = x1, Pj(x1, params)[0]
    x_star = np.asarray(x0)
    B = smap.tangent_basis(x_star)
    c = np.random.default_rng(0).standard_normal(B.shape[1])
    v = B @ (c / np.linalg.norm(c))
    starts = {"x*": x_star, "+h": smap.project(x_star + args.h * v, x_star),
              "-h": smap.project(x_star - args.h * v, x_star)}
    n = round(args.seconds / dt)
    foot_x = tmpl.bodies.pos[smap.foot, 0]
    run = jax.jit(lambda st, p: program.rollout(st, n, dt, p))
    recs = {}
    for k, x in starts.items():
        st = dataclasses.replace(tmpl, bodies=vector_bodies(jnp.asarray(x), program.model.n_bodies, foot_x))
        _, traj, machine = run(st, params)
        sec = np.asarray(jax.vmap(lambda p, q, vv, w: body_vector(nj.BodyState(p, q, vv, w), foot_x))(
            traj.pos, traj.quat, traj.vel, traj.omega))
        recs[k] = dict(t=np.asarray(traj.t), mode=np.asarray(traj.contact_mode), machine=np.asarray(machine), sec=sec,
                       contact_force=np.asarray(traj.contact_force), settled=np.asarray(traj.settled),
                       residual=np.asarray(traj.residual), energy=np.asarray(traj.energy),
                       touchdown=np.asarray(traj.touchdown), release=np.asarray(traj.release))
    names = [m.name for m in program.machines]
    state_names = [list(m.states) for m in program.machines]
    base = recs["x*"]
    rows = []
    for k in ("+h", "-h"):
        r = recs[k]
        dm = np.flatnonzero((r["machine"] != base["machine"]).any(1))
        dc = np.flatnonzero((r["mode"] != base["mode"]).any(1))
        row = {"side": k, "h": args.h}
        if dm.size:
            i = int(dm[0])
            j = int(np.flatnonzero(r["machine"][i] != base["machine"][i])[0])
            row["first_machine_difference"] = {
                "t": float(base["t"][i]), "machine": names[j],
                "unperturbed": state_names[j][int(base["machine"][i, j])],
                "perturbed": state_names[j][int(r["machine"][i, j])]}
        if dc.size:
            i = int(dc[0])
            slots = np.flatnonzero(r["mode"][i] != base["mode"][i])
            row["first_contact_difference"] = {
                "t": float(base["t"][i]), "slots": [int(s) for s in slots],
                "unperturbed": [MODES.get(int(base["mode"][i, s]), str(int(base["mode"][i, s]))) for s in slots],
                "perturbed": [MODES.get(int(r["mode"][i, s]), str(int(r["mode"][i, s]))) for s in slots]}
        d = np.linalg.norm(r["sec"] - base["sec"], axis=1)
        row["distance_from_unperturbed"] = {f"{s:g} s": float(d[min(round(s / dt), n)])
                                            for s in np.arange(0.0, args.seconds + 1e-9, 0.5)}
        row["steps_machines_differ"] = int(dm.size)
        row["steps_contacts_differ"] = int(dc.size)
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.npz:
        np.savez(args.npz, **{f"{k}/{f}": a for k, r in recs.items() for f, a in r.items()})
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps({"params": args.params, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
