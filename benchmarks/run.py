"""newtonjax against MuJoCo (C) and MJX on the CPU, side by side, in one process (issue 9).

Everything runs in this one process, on the CPU, dt = 1 ms, semi-implicit Euler, float64
(newtonjax turns JAX's x64 on, so MJX runs in float64 too). For every figure a callable is
called once (compilation and warm-up: compile = that first call less the median of the
later ones), then timed `repeats` times; the engines of one scene are timed round-robin,
so load from other processes falls on all alike, and every ratio is paired per round and
given as median [min, max].

Sections (`--only` picks some):

- `scenes`: steps/s and compile time of
  (a) `tree9`, the passive 9-body floating tree (no contact);
  (b) `biped`, the 14-DOF biped from its standing pose with its 8 sole points on the
      floor and no controller (passive: it sags and folds; only the feet touch the
      floor);
  (d) `bouncing_ball` and `resting_box`;
  in newtonjax (`nj.rollout`, recording the trajectory), MuJoCo C (a Python loop of
  `mj_step` and `mujoco.rollout`, the C loop that records the state) and MJX (`mjx.step`
  in a jitted `lax.scan` recording qpos). MuJoCo's contact is soft (a spring-damper,
  penetration allowed), ours hard with impacts isolated in time: the same scene, not the
  same motion.
- `walking`: (c) 20 s of the walking algorithm (`controllers.walking`), 1000-step chunks
  continuing one another as `newtonjax walk` runs them (`--quick`: the first 2 s, scaled
  to 20 s and labelled so). newtonjax only: MuJoCo has no such controller.
- `grad`: loss + gradient (all `WalkParams` leaves, reverse mode) over a 5 s walking
  rollout against the forward rollout alone (`--quick`: 1 s); and, the nearest thing MJX
  can do, the gradient of the torso's final height with respect to the initial
  velocities through the passive biped with contact, in MJX (`opt.iterations = 1`, which
  MJX needs for reverse mode: its solver's while loop does not differentiate) and in
  newtonjax.
- `vmap`: throughput (steps x batch / s) of `jax.vmap` over 1, 16 and 64 parameter sets:
  the walking chunk over `WalkParams.step_length` (newtonjax) and the passive biped with
  contact over initial velocities (MJX).

Run from the repository root (`scripts/bench_env.sh` once, for MJX):

    .venv/bin/python benchmarks/run.py [--quick | --smoke] [--only scenes,walking,grad,vmap] [--no-mjx]

It writes `benchmarks/results.json` and `benchmarks/results.md` (`--smoke` writes only where
`--json` / `--md` say).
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
_HERE = pathlib.Path(__file__).resolve().parent
_ROOT = _HERE.parent
# This folder holds benchmarks/controllers.py, which would shadow the `controllers`
# package: put the repository root first and reach _common by its path.
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != str(_HERE)]
sys.path.insert(0, str(_ROOT))
sys.path.insert(1, str(_ROOT / "tests"))

import importlib.util  # noqa: E402

_spec = importlib.util.spec_from_file_location("_bench_common", _HERE / "_common.py")
common = importlib.util.module_from_spec(_spec)
sys.modules["_bench_common"] = common
_spec.loader.exec_module(common)

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import newtonjax as nj  # noqa: E402

DT = 1e-3
SECTIONS = ("scenes", "walking", "grad", "vmap")
BATCHES = (1, 16, 64)
TARGETS = {
    "walking_20s_wall_s": ("20 s of walking in under 2 s wall after compile", 2.0),
    "walking_compile_s": ("walking compile under 15 s", 15.0),
    "tree9_vs_mujoco_c": ("passive tree within 5x of MuJoCo C per step (mj_step loop)", 5.0),
    "tree9_vs_mjx": ("passive tree ahead of MJX on CPU (newtonjax / MJX < 1)", 1.0),
    "grad_over_forward": ("loss+gradient over 5 s of walking under 10x the forward time", 10.0),
}


@dataclasses.dataclass(frozen=True)
class Config:
    """How much each section measures (`--quick`, `--smoke`, or the full run)."""

    mode: str
    repeats: int
    scene_seconds: dict
    walk_seconds: float  # measured
    walk_target_seconds: float  # reported (scaled from the measured)
    chunk: int
    grad_seconds: float
    grad_target_seconds: float
    vmap_steps: int
    sections: tuple
    mjx: bool
    vmap_loops: tuple = ("vmap", "map")  # how section vmap runs newtonjax's batches


def make_config(args) -> Config:
    """The `Config` of the command line's mode, sections and MJX choice."""
    if args.smoke:
        cfg = Config("smoke", 2, {"tree9": 0.02, "biped": 0.02, "bouncing_ball": 0.02, "resting_box": 0.02},
                     0.02, 20.0, 20, 0.02, 5.0, 5, ("scenes",), False)
    elif args.quick:
        cfg = Config("quick", 3, {"tree9": 1.0, "biped": 1.0, "bouncing_ball": 1.0, "resting_box": 1.0},
                     2.0, 20.0, 1000, 1.0, 5.0, 100, SECTIONS, True)
    else:
        cfg = Config("full", 5, {"tree9": 5.0, "biped": 2.0, "bouncing_ball": 2.0, "resting_box": 5.0},
                     20.0, 20.0, 1000, 5.0, 5.0, 1000, SECTIONS, True)
    if args.repeats:
        cfg = dataclasses.replace(cfg, repeats=max(2, args.repeats))
    loops = tuple(x.strip() for x in args.vmap_loops.split(",") if x.strip())
    if not loops or any(x not in ("vmap", "map") for x in loops):
        raise SystemExit(f"--vmap-loops: choose from vmap, map (comma-separated), not {args.vmap_loops!r}")
    cfg = dataclasses.replace(cfg, vmap_loops=loops)
    if args.only:
        only = tuple(s.strip() for s in args.only.split(",") if s.strip())
        bad = [s for s in only if s not in SECTIONS]
        if bad:
            raise SystemExit(f"--only: unknown section(s) {bad}; choose from {SECTIONS}")
        cfg = dataclasses.replace(cfg, sections=only)
    if args.no_mjx:
        cfg = dataclasses.replace(cfg, mjx=False)
    if args.with_mjx:
        cfg = dataclasses.replace(cfg, mjx=True)
    return cfg


_SAVE = [lambda: None]  # main() sets it: writes what has been measured so far


def save_progress():
    """Write the results measured so far (a run cut short keeps every finished figure)."""
    _SAVE[0]()


def log(msg):
    """A timestamped progress line on stderr."""
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


# --- scenes ---------------------------------------------------------------------------------

def scene_spec(name):
    """The newtonjax spec of a scene; `biped` as bundled (8 sole points, floor at z = 0)."""
    return nj.load_model_spec(nj.example_path(name))


def mujoco_model(spec):
    """`(MjModel, compile seconds, initial qvel)` of a spec: `MujocoOracle` for a spec
    without contact (initial velocities fitted to the joints), else with its contact geoms."""
    from mujoco_helpers import MujocoOracle

    t0 = time.perf_counter()
    if spec.terrain:
        m = common.mujoco_spec_with_contact(spec, DT).compile()
        qvel = np.zeros(m.nv)
        if any(np.any(b.velocity) or np.any(b.angular_velocity) for b in spec.bodies):
            raise ValueError(f"spec '{spec.name}': a contact scene must start at rest to be translated")
        return m, time.perf_counter() - t0, qvel
    oracle = MujocoOracle(spec, DT, "Euler")
    m = mujoco.MjModel.from_xml_string(oracle.xml)
    compile_s = time.perf_counter() - t0
    return m, compile_s, oracle.qvel_from_spec()


def newtonjax_case(model, n_steps):
    """`nj.rollout` of `n_steps` from the model's initial state, as a `Case`; the box keeps the last output."""
    state = nj.init_state(model)
    box = {}

    def run():
        box["out"] = nj.rollout(model, state, n_steps, DT)
        return box["out"]

    call = common.timed_call(run)
    return common.Case(call, n_steps), box


def mujoco_cases(m, qvel, n_steps):
    """The `mj_step` loop and `mujoco.rollout` of `n_steps` from qpos0 and `qvel`, as `Case`s, and the loop's `MjData`."""
    d = mujoco.MjData(m)

    def reset():
        mujoco.mj_resetData(m, d)
        d.qvel[:] = qvel
        mujoco.mj_forward(m, d)

    def loop():
        reset()
        t0 = time.perf_counter()
        for _ in range(n_steps):
            mujoco.mj_step(m, d)
        return time.perf_counter() - t0

    cases = {"mujoco mj_step loop": common.Case(loop, n_steps, compile_s=0.0)}
    try:
        from mujoco import rollout
    except ImportError:
        return cases, d
    reset()
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    x0 = np.zeros(mujoco.mj_stateSize(m, full))
    mujoco.mj_getState(m, d, x0, full)
    d2 = mujoco.MjData(m)

    def roll():
        t0 = time.perf_counter()
        rollout.rollout(m, d2, x0[None], nstep=n_steps)
        return time.perf_counter() - t0

    cases["mujoco.rollout (C loop)"] = common.Case(roll, n_steps, compile_s=0.0)
    return cases, d


def mjx_rollout_fn(mjx, mx, n_steps):
    """A jitted `qvel0 -> qpos trajectory` of `n_steps` MJX steps from the model's qpos0."""
    d0 = mjx.make_data(mx)

    def run(qvel):
        d = d0.replace(qvel=qvel)

        def body(d, _):
            d = mjx.step(mx, d)
            return d, d.qpos

        d, qpos = jax.lax.scan(body, d, None, length=n_steps)
        return d, qpos

    return jax.jit(run)


def mjx_case(mjx, m, qvel, n_steps):
    """The MJX rollout of `n_steps` from qpos0 and `qvel`, as a `Case`; the box keeps the last output."""
    t0 = time.perf_counter()
    mx = mjx.put_model(m)
    put_s = time.perf_counter() - t0
    fn = mjx_rollout_fn(mjx, mx, n_steps)
    q = jnp.asarray(qvel)
    box = {}

    def run():
        box["out"] = fn(q)
        return box["out"]

    return common.Case(common.timed_call(run), n_steps, extra={"put_model_s": put_s}), box


def scene_diagnostics(name, model, nj_out, mj_data, mjx_box):
    """What the timed rollouts did, so the numbers mean something: finite, final heights."""
    final, traj = nj_out
    pos = np.asarray(traj.pos)
    out = {"newtonjax_finite": bool(np.isfinite(pos).all()),
           "newtonjax_max_constraint_error": float(np.max(traj.constraint_error)),
           "newtonjax_final_z0": float(pos[-1, 0, 2])}
    if model.n_contacts:
        mode = np.asarray(traj.contact_mode[1:])
        out.update(newtonjax_steps_with_contact=int((mode != 0).any(1).sum()),
                   newtonjax_touchdowns=int(np.asarray(traj.touchdown).sum()),
                   newtonjax_unsettled_steps=int((~np.asarray(traj.settled[1:])).sum()),
                   newtonjax_min_normal_force_N=float(np.asarray(traj.contact_force[1:, :, 2]).min()))
    if mj_data is not None:
        out["mujoco_final_z0"] = float(mj_data.qpos[2])
        out["mujoco_ncon_final"] = int(mj_data.ncon)
    if mjx_box is not None and "out" in mjx_box:
        qpos = np.asarray(mjx_box["out"][1])
        out["mjx_finite"] = bool(np.isfinite(qpos).all())
        out["mjx_final_z0"] = float(qpos[-1, 2])
    return out


def run_scenes(cfg, mjx, results):
    """Section `scenes`: every scene in every engine that can express it, round-robin."""
    for name, seconds in cfg.scene_seconds.items():
        n = max(1, int(round(seconds / DT)))
        spec = scene_spec(name)
        model = nj.build_model(spec)
        log(f"scene {name}: {n} steps")
        nj_case, nj_box = newtonjax_case(model, n)
        cases = {"newtonjax": nj_case}
        mj_data, mjx_box, notes = None, None, []
        try:
            m, mj_compile, qvel = mujoco_model(spec)
            mjc, mj_data = mujoco_cases(m, qvel, n)
            for c in mjc.values():
                c.compile_s = mj_compile  # MuJoCo's "compile": the model from the spec
            cases.update(mjc)
            if mjx is not None:
                mjx_c, mjx_box = mjx_case(mjx, m, qvel, n)
                cases["mjx (CPU)"] = mjx_c
        except ValueError as err:
            notes.append(f"MuJoCo/MJX not run: {err}")
        timed = common.interleave(cases, cfg.repeats, peer="newtonjax")
        rows = {}
        for engine, s in timed.items():
            row = {"engine": engine, "steps": n, "sim_seconds": n * DT, "compile_s": s["compile_s"],
                   "run_s": s["median_s"], "run_min_s": s["min_s"], "run_max_s": s["max_s"],
                   "steps_per_s": s["rate"], "steps_per_s_min": s["rate_min"], "steps_per_s_max": s["rate_max"],
                   "us_per_step": 1e6 * s["median_s"] / n}
            if engine != "newtonjax":  # newtonjax time / this engine's, paired per round
                row.update(newtonjax_over_this=1 / s["ratio_vs_peer"], newtonjax_over_this_min=1 / s["ratio_vs_peer_max"],
                           newtonjax_over_this_max=1 / s["ratio_vs_peer_min"])
            if "put_model_s" in s:
                row["put_model_s"] = s["put_model_s"]
            rows[engine] = row
        results["scenes"][name] = {
            "n_bodies": len(spec.bodies), "n_contacts": model.n_contacts, "engines": rows, "notes": notes,
            "checks": scene_diagnostics(name, model, nj_box["out"], mj_data, mjx_box)}
        save_progress()


# --- walking ----------------------------------------------------------------------------------

def walking_setup():
    """`(model, program, params, state)` of the walking algorithm on the `biped`, params as float64 arrays."""
    from controllers.walking import WalkParams, walking_program
    model = nj.load_model("biped")
    prog = walking_program(model)
    # Array leaves: one compiled rollout serves every value (and grad / vmap see them).
    params = jax.tree.map(lambda v: jnp.asarray(v, float), WalkParams())
    return model, prog, params, prog.init_state(params)


def walk_chunks(prog, state, params, n_chunks, chunk):
    """`n_chunks` walking rollouts of `chunk` steps, each continuing the last; returns the last's outputs."""
    for _ in range(n_chunks):
        state, traj, machine = prog.rollout(state, chunk, DT, params)
    return state, traj, machine


def run_walking(cfg, results, walk):
    """Section `walking`: 20 s (or a shorter, scaled run) of the walking algorithm."""
    model, prog, params, state = walk
    n_chunks = max(1, int(round(cfg.walk_seconds / (cfg.chunk * DT))))
    measured_s = n_chunks * cfg.chunk * DT
    log(f"walking: {n_chunks} chunk(s) of {cfg.chunk} steps")
    t0 = time.perf_counter()
    jax.block_until_ready(prog.rollout(state, cfg.chunk, DT, params)[0].t)
    first = time.perf_counter() - t0
    box = {}

    def run():
        box["out"] = walk_chunks(prog, state, params, n_chunks, cfg.chunk)
        return box["out"][0].t

    timed = common.interleave({"walking": common.Case(common.timed_call(run), n_chunks * cfg.chunk)}, cfg.repeats)
    s = timed["walking"]
    chunk_s = s["median_s"] / n_chunks
    scale = cfg.walk_target_seconds / measured_s
    final = box["out"][0]
    pos = np.asarray(final.bodies.pos)
    results["walking"] = {
        "measured_sim_seconds": measured_s, "reported_sim_seconds": cfg.walk_target_seconds,
        "scaled": scale != 1.0, "scale": scale, "chunk_steps": cfg.chunk, "chunks": n_chunks,
        "compile_s": max(0.0, first - chunk_s), "first_chunk_s": first,
        "run_s": s["median_s"], "run_min_s": s["min_s"], "run_max_s": s["max_s"],
        "wall_for_reported_s": s["median_s"] * scale, "wall_for_reported_min_s": s["min_s"] * scale,
        "wall_for_reported_max_s": s["max_s"] * scale,
        "steps_per_s": s["rate"], "us_per_step": 1e6 / s["rate"], "real_time_factor": measured_s / s["median_s"],
        "checks": {"finite": bool(np.isfinite(pos).all()), "torso_x_final_m": float(pos[0, 0]),
                   "torso_z_final_m": float(pos[0, 2]), "t_final": float(final.t),
                   "machine_state_final": [int(v) for v in np.asarray(final.control.machine)]},
    }


# --- gradients --------------------------------------------------------------------------------

def run_grad(cfg, mjx, results, walk):
    """Section `grad`: loss + gradient against the forward, walking (newtonjax) and the passive biped (newtonjax, MJX)."""
    model, prog, params, state = walk
    n_steps = max(1, int(round(cfg.grad_seconds / DT)))
    seconds = n_steps * DT
    x_goal = 0.5

    def loss(p):
        # The walking program's own step in a scan of the whole horizon, rematerialised per
        # step (`jax.checkpoint`): reverse mode then keeps only each step's state, not the
        # step's intermediates (a run without it died, most likely out of memory, on a 23 GB machine). Jitted as a
        # whole with its gradient: two compiles, each reused by every later call.
        z0 = state.bodies.pos[0, 2]

        @jax.checkpoint
        def body(carry, _):
            st, acc = carry
            st, _ = prog.step(st, DT, p)
            return (st, acc + (st.bodies.pos[0, 2] - z0) ** 2), None

        (final, acc), _ = jax.lax.scan(body, (state, jnp.zeros(())), None, length=n_steps)
        return (final.bodies.pos[0, 0] - x_goal) ** 2 + acc / n_steps

    fwd_fn = eqx.filter_jit(loss)
    vg = eqx.filter_jit(eqx.filter_value_and_grad(loss))
    box = {}

    def fwd():
        box["f"] = fwd_fn(params)
        return box["f"]

    def grad():
        box["g"] = vg(params)
        return box["g"]

    log(f"grad: walking, {n_steps} steps, forward and loss+gradient")
    timed = common.interleave({"forward": common.Case(common.timed_call(fwd), 1),
                               "loss+gradient": common.Case(common.timed_call(grad), 1)},
                              cfg.repeats, peer="forward")
    value, g = box["g"]
    leaves = np.array([float(x) for x in jax.tree.leaves(g)])
    names = [f.name for f in dataclasses.fields(type(params))]
    gd = {n: float(v) for n, v in zip(names, jax.tree.leaves(g))}
    out = {"walking": {
        "sim_seconds": seconds, "reported_sim_seconds": cfg.grad_target_seconds, "scaled": seconds != cfg.grad_target_seconds,
        "loss": f"(torso x(T) - {x_goal})^2 + mean_t (torso z - z(0))^2, gradient over all {len(leaves)} WalkParams "
                "(one scan of `Program.step`, each step rematerialised in the reverse pass: jax.checkpoint)",
        "forward": _timing_row(timed["forward"]), "loss_and_grad": _timing_row(timed["loss+gradient"]),
        "grad_over_forward": timed["loss+gradient"]["ratio_vs_peer"],
        "grad_over_forward_min": timed["loss+gradient"]["ratio_vs_peer_min"],
        "grad_over_forward_max": timed["loss+gradient"]["ratio_vs_peer_max"],
        "checks": {"loss": float(value), "forward_loss": float(box["f"]), "grad_finite": bool(np.isfinite(leaves).all()),
                   "grad_norm": float(np.linalg.norm(leaves)),
                   "dloss_dstep_length": gd.get("step_length"), "dloss_dtime_in_air": gd.get("time_in_air")},
    }}
    results["grad"] = out
    save_progress()

    # Nearest equivalent in both engines: d(final torso height)/d(initial velocities),
    # through the passive biped with contact.
    spec = scene_spec("biped")
    nmodel = nj.build_model(spec)
    pn = max(1, int(round(cfg.grad_seconds / DT)))
    st0 = nj.init_state(nmodel)

    def nj_height(vel):
        st = dataclasses.replace(st0, bodies=dataclasses.replace(st0.bodies, vel=vel))

        @jax.checkpoint  # as for walking, and as for MJX below
        def body(s, _):
            return nj.step(nmodel, s, DT)[0], None

        return jax.lax.scan(body, st, None, length=pn)[0].bodies.pos[0, 2]

    nj_f, nj_vg = jax.jit(nj_height), jax.jit(jax.value_and_grad(nj_height))
    v0 = st0.bodies.vel
    cases = {"newtonjax forward": common.Case(common.timed_call(lambda: nj_f(v0)), 1),
             "newtonjax value+gradient": common.Case(common.timed_call(lambda: nj_vg(v0)), 1)}
    mjx_note = None
    if mjx is not None:
        m, _, qvel = mujoco_model(spec)
        m.opt.iterations = 1  # reverse mode needs MJX's single-iteration solver (no while loop)
        mx = mjx.put_model(m)
        d0 = mjx.make_data(mx)

        def mjx_height(qv):
            @jax.checkpoint
            def body(d, _):
                return mjx.step(mx, d), None

            return jax.lax.scan(body, d0.replace(qvel=qv), None, length=pn)[0].qpos[2]

        mjx_f, mjx_vg = jax.jit(mjx_height), jax.jit(jax.value_and_grad(mjx_height))
        q0 = jnp.asarray(qvel)
        cases["mjx forward (iterations=1)"] = common.Case(common.timed_call(lambda: mjx_f(q0)), 1)
        cases["mjx value+gradient (iterations=1)"] = common.Case(common.timed_call(lambda: mjx_vg(q0)), 1)
    else:
        mjx_note = "MJX not available"
    log(f"grad: passive biped with contact, {pn} steps, newtonjax{' and MJX' if mjx is not None else ''}")
    timed = common.interleave(cases, cfg.repeats, peer="newtonjax forward")
    rows = {k: _timing_row(v) for k, v in timed.items()}
    passive = {"sim_seconds": pn * DT, "quantity": "torso height at T w.r.t. the initial velocities", "engines": rows,
               "newtonjax_grad_over_forward": timed["newtonjax value+gradient"]["ratio_vs_peer"]}
    gn = nj_vg(v0)
    passive["checks"] = {"newtonjax_value": float(gn[0]), "newtonjax_grad_finite": bool(np.isfinite(np.asarray(gn[1])).all())}
    if mjx is not None:
        f = timed["mjx forward (iterations=1)"]["median_s"]
        passive["mjx_grad_over_forward"] = timed["mjx value+gradient (iterations=1)"]["median_s"] / f
        passive["newtonjax_grad_over_mjx_grad"] = (timed["newtonjax value+gradient"]["median_s"]
                                                   / timed["mjx value+gradient (iterations=1)"]["median_s"])
        gm = mjx_vg(q0)
        passive["checks"].update(mjx_value=float(gm[0]), mjx_grad_finite=bool(np.isfinite(np.asarray(gm[1])).all()))
    passive["notes"] = [mjx_note] if mjx_note else []
    out["passive_biped"] = passive
    results["grad"] = out


def _timing_row(s):
    return {"compile_s": s["compile_s"], "run_s": s["median_s"], "run_min_s": s["min_s"], "run_max_s": s["max_s"]}


# --- vmap --------------------------------------------------------------------------------------

def run_vmap(cfg, mjx, results, walk):
    """Section `vmap`: throughput at 1, 16 and 64 parameter sets."""
    model, prog, params, state = walk
    n = cfg.vmap_steps
    rows = results["vmap"] = {}
    def one(p):
        return prog.rollout(state, n, DT, p)[0].bodies.pos

    for b in BATCHES:
        sl = jnp.linspace(0.2, 0.3, b) if b > 1 else jnp.array([0.25])
        batch = jax.tree.map(lambda v: jnp.broadcast_to(v, (b,)), params)
        batch = dataclasses.replace(batch, step_length=sl)
        # vmap runs both branches of every lax.cond of the step for every member; lax.map
        # (what tuning.evaluate_batch uses on one CPU device) runs the members in turn.
        for loop in cfg.vmap_loops:
            fn = jax.jit(jax.vmap(one)) if loop == "vmap" else jax.jit(lambda bt: jax.lax.map(one, bt))
            log(f"vmap: walking, batch {b}, {n} steps, {loop}")
            s = common.interleave({"w": common.Case(common.timed_call(lambda fn=fn, batch=batch: fn(batch)), n * b)},
                                  cfg.repeats)["w"]
            key = f"newtonjax walking x{b}" + ("" if loop == "vmap" else " (lax.map)")
            rows[key] = {"engine": "newtonjax" if loop == "vmap" else "newtonjax, lax.map", "scene": "walking",
                         "batch": b, "steps": n, **_timing_row(s), "steps_x_batch_per_s": s["rate"]}
            save_progress()
    if mjx is not None:
        spec = scene_spec("biped")
        m, _, qvel = mujoco_model(spec)
        mx = mjx.put_model(m)
        roll = mjx_rollout_fn(mjx, mx, n)
        rng = np.random.default_rng(0)
        for b in BATCHES:
            qv = jnp.asarray(qvel[None] + 0.01 * rng.standard_normal((b, m.nv)) * (np.arange(b) > 0)[:, None])
            fn = jax.jit(jax.vmap(lambda q: roll(q)[0].qpos))
            log(f"vmap: mjx passive biped, batch {b}, {n} steps")
            s = common.interleave({"m": common.Case(common.timed_call(lambda fn=fn, qv=qv: fn(qv)), n * b)},
                                  cfg.repeats)["m"]
            rows[f"mjx passive biped x{b}"] = {"engine": "mjx (CPU)", "scene": "biped passive, contact", "batch": b,
                                               "steps": n, **_timing_row(s), "steps_x_batch_per_s": s["rate"]}
            save_progress()


# --- report ------------------------------------------------------------------------------------

def targets(results):
    """Each of the issue's targets: the measured figure and whether it is met."""
    out = {}
    w = results.get("walking")
    if w:
        out["walking_20s_wall_s"] = (w["wall_for_reported_s"], w["scaled"])
        out["walking_compile_s"] = (w["compile_s"], False)
    t = results.get("scenes", {}).get("tree9", {}).get("engines", {})
    if "mujoco mj_step loop" in t:
        out["tree9_vs_mujoco_c"] = (t["mujoco mj_step loop"]["newtonjax_over_this"], False)
    if "mjx (CPU)" in t:
        out["tree9_vs_mjx"] = (t["mjx (CPU)"]["newtonjax_over_this"], False)
    g = results.get("grad", {}).get("walking")
    if g:
        out["grad_over_forward"] = (g["grad_over_forward"], g["scaled"])
    rows = {}
    for key, (value, scaled) in out.items():
        text, limit = TARGETS[key]
        rows[key] = {"target": text, "limit": limit, "measured": value, "met": bool(value < limit),
                     "from_shorter_run": scaled}
    return rows


def _f(x, nd=3):
    if x is None:
        return ""
    if abs(x) >= 1e4:
        return f"{x:,.0f}"
    if abs(x) >= 100:
        return f"{x:.0f}"
    return f"{x:.{nd}g}"


def markdown(res) -> str:
    """The results as the markdown tables of `results.md`."""
    meta, cfg = res["meta"], res["config"]
    lines = []
    label = {"quick": "**--quick run** (short horizons, few repeats: indicative only)",
             "smoke": "**--smoke run** (plumbing check only: the numbers mean nothing)",
             "full": "full run"}[cfg["mode"]]
    lines += [f"# newtonjax benchmarks ({cfg['mode']}{'' if res.get('complete', True) else ', INCOMPLETE: still running or cut short'})", "",
              f"{label}. {meta['date']}; {meta['cpu_model']}, {meta['cpu_count']} cores "
              f"({meta['usable_cores']} usable), load average {meta['load_average'][0]:.2f} at the start, "
              f"{res['load_average_end'][0]:.2f} at the end; " + ", ".join(f"{k} {v}" for k, v in meta["versions"].items() if v)
              + f"; commit {meta['git_commit']}. CPU only, float64, dt = 1 ms, semi-implicit Euler; "
              f"median [min, max] of {cfg['repeats']} runs after compilation; ratios paired per round.", ""]
    for p in res.get("provenance", []):
        lines += [f"- sections {', '.join(p['sections'])}: a separate {cfg['mode']} process started {p['date']}, "
                  f"load average {p['load_average'][0]:.2f}" + ("" if p["complete"] else " (cut short)")]
    if res.get("provenance"):
        lines += ["", "(Measured in separate processes to fit the time available: the ratios are each paired "
                      "inside one process, so they still compare like with like.)", ""]
    if "targets" in res and res["targets"]:
        lines += ["## The issue's targets", "", "| target | measured | met |", "|---|---|---|"]
        for t in res["targets"].values():
            note = " (scaled from a shorter run)" if t["from_shorter_run"] else ""
            lines.append(f"| {t['target']} | {_f(t['measured'])}{note} | {'yes' if t['met'] else 'no'} |")
        lines.append("")
    if res.get("scenes"):
        lines += ["## Scenes: steps/s after compile", "",
                  "MuJoCo's contact is soft, ours hard with isolated impacts: the same scene, not the same motion. "
                  "`biped`: the standing pose with no controller, 8 sole points on the floor (it folds). "
                  "MuJoCo's compile is `MjModel` from the spec; MJX's is the jit of the rollout.", "",
                  "| scene | bodies | contacts | steps | engine | compile (s) | steps/s median [min, max] | us/step "
                  "| newtonjax time / this |", "|---|---|---|---|---|---|---|---|---|"]
        for name, sc in res["scenes"].items():
            for eng, r in sc["engines"].items():
                ratio = (f"{_f(r['newtonjax_over_this'])}x [{_f(r['newtonjax_over_this_min'])}, "
                         f"{_f(r['newtonjax_over_this_max'])}]") if "newtonjax_over_this" in r else ""
                lines.append(f"| {name} | {sc['n_bodies']} | {sc['n_contacts']} | {r['steps']} | {eng} "
                             f"| {_f(r['compile_s'])} | {_f(r['steps_per_s'])} [{_f(r['steps_per_s_min'])}, "
                             f"{_f(r['steps_per_s_max'])}] | {_f(r['us_per_step'])} | {ratio} |")
        lines.append("")
    w = res.get("walking")
    if w:
        scaled = (f" (measured {w['measured_sim_seconds']:g} s, the first {w['chunks']} chunk(s), scaled x{w['scale']:g}: "
                  "the first seconds are the weight shift, not steady walking)") if w["scaled"] else ""
        lines += ["## Walking (controllers.walking, biped, 8 contact points)", "",
                  "| what | value |", "|---|---|",
                  f"| wall for {w['reported_sim_seconds']:g} s of walking{scaled} | {_f(w['wall_for_reported_s'])} s "
                  f"[{_f(w['wall_for_reported_min_s'])}, {_f(w['wall_for_reported_max_s'])}] |",
                  f"| compile ({w['chunk_steps']}-step chunk) | {_f(w['compile_s'])} s |",
                  f"| steps/s | {_f(w['steps_per_s'])} ({_f(w['us_per_step'])} us/step, "
                  f"{_f(w['real_time_factor'])}x real time) |",
                  f"| where it got | torso x {w['checks']['torso_x_final_m']:.3f} m, z {w['checks']['torso_z_final_m']:.3f} m "
                  f"at t = {w['checks']['t_final']:.2f} s |", ""]
    g = res.get("grad")
    if g:
        gw = g["walking"]
        scaled = f" (measured over {gw['sim_seconds']:g} s)" if gw["scaled"] else ""
        lines += ["## Loss + gradient", "",
                  f"Walking, {gw['sim_seconds']:g} s{scaled}: loss {gw['loss']}.", "",
                  "| what | compile (s) | run (s) median [min, max] |", "|---|---|---|"]
        for k in ("forward", "loss_and_grad"):
            r = gw[k]
            lines.append(f"| walking {k.replace('_', ' ')} | {_f(r['compile_s'])} | {_f(r['run_s'])} "
                         f"[{_f(r['run_min_s'])}, {_f(r['run_max_s'])}] |")
        gp = g.get("passive_biped", {"engines": {}, "sim_seconds": 0, "quantity": ""})
        for k, r in gp["engines"].items():
            lines.append(f"| passive biped {gp['sim_seconds']:g} s, {k} | {_f(r['compile_s'])} | {_f(r['run_s'])} "
                         f"[{_f(r['run_min_s'])}, {_f(r['run_max_s'])}] |")
        lines += ["", f"Walking loss+gradient / forward: {_f(gw['grad_over_forward'])}x "
                      f"[{_f(gw['grad_over_forward_min'])}, {_f(gw['grad_over_forward_max'])}] "
                      f"(gradient finite: {gw['checks']['grad_finite']}).",
                  "" if "newtonjax_grad_over_forward" not in gp else
                  f"Passive biped ({gp['quantity']}): newtonjax gradient / forward "
                  f"{_f(gp['newtonjax_grad_over_forward'])}x"
                  + (f"; MJX gradient / forward {_f(gp['mjx_grad_over_forward'])}x; newtonjax gradient / MJX gradient "
                     f"{_f(gp['newtonjax_grad_over_mjx_grad'])}x (MJX with `opt.iterations = 1`, as reverse mode "
                     "needs)." if "mjx_grad_over_forward" in gp else "."), ""]
    v = res.get("vmap")
    if v:
        lines += ["## vmap throughput", "",
                  "| engine | scene | batch | steps | compile (s) | run (s) median | steps x batch / s |",
                  "|---|---|---|---|---|---|---|"]
        for r in v.values():
            lines.append(f"| {r['engine']} | {r['scene']} | {r['batch']} | {r['steps']} | {_f(r['compile_s'])} "
                         f"| {_f(r['run_s'])} | {_f(r['steps_x_batch_per_s'])} |")
        lines.append("")
    if res.get("mjx_note"):
        lines += [f"MJX: {res['mjx_note']}", ""]
    for section, err in res.get("errors", {}).items():
        lines += [f"**Section `{section}` failed:** {err}", ""]
    for section, why in res.get("not_measured", {}).items():
        lines += [f"**Section `{section}` not measured:** {why}", ""]
    if res.get("section_wall_s"):
        lines += ["Wall time per section (s, compiles included): "
                  + ", ".join(f"{k} {v:.0f}" for k, v in res["section_wall_s"].items()), ""]
    return "\n".join(lines)


def main(argv=None):
    """Run the benchmark from command-line arguments; returns the results dict."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="short horizons, 3 repeats (walking scaled from 2 s)")
    mode.add_argument("--smoke", action="store_true", help="plumbing check: scenes only, 20 steps, no MJX")
    ap.add_argument("--repeats", type=int, help="timed runs after compilation (>= 2)")
    ap.add_argument("--only", help=f"comma-separated sections of {','.join(SECTIONS)}")
    ap.add_argument("--vmap-loops", default="vmap,map",
                    help="how section vmap runs newtonjax's batches: vmap, map (jax.lax.map) or both (default)")
    ap.add_argument("--scenes", help="comma-separated scene names (default: tree9,biped,bouncing_ball,resting_box)")
    ap.add_argument("--no-mjx", action="store_true", help="skip MJX")
    ap.add_argument("--with-mjx", action="store_true", help="run MJX in --smoke too")
    ap.add_argument("--json", help="results JSON (default benchmarks/results.json; --smoke: none)")
    ap.add_argument("--md", help="markdown table (default benchmarks/results.md; --smoke: none)")
    args = ap.parse_args(argv)
    cfg = make_config(args)
    if args.scenes:
        names = [s.strip() for s in args.scenes.split(",") if s.strip()]
        bad = [s for s in names if s not in cfg.scene_seconds]
        if bad:
            raise SystemExit(f"--scenes: unknown scene(s) {bad}; choose from {list(cfg.scene_seconds)}")
        cfg = dataclasses.replace(cfg, scene_seconds={k: cfg.scene_seconds[k] for k in names})
    json_path = args.json or (None if args.smoke else str(_HERE / "results.json"))
    md_path = args.md or (None if args.smoke else str(_HERE / "results.md"))

    mjx, mjx_version, mjx_note = (None, None, "skipped (--no-mjx or --smoke)")
    if cfg.mjx:
        mjx, mjx_version, mjx_note = common.load_mjx()
        if mjx is None:
            log(f"MJX not available: {mjx_note}")
    res = {"meta": common.machine_info(mjx_version), "config": dataclasses.asdict(cfg), "mjx_note": mjx_note,
           "scenes": {}}
    t_start = time.perf_counter()
    _SAVE[0] = lambda: _write(res, json_path, md_path, t_start, final=False)
    res["errors"] = {}
    walk = None
    for section in SECTIONS:
        if section not in cfg.sections:
            continue
        t0 = time.perf_counter()
        try:  # a section that fails is reported, and the others still run
            if section == "scenes":
                run_scenes(cfg, mjx, res)
            else:
                walk = walk or walking_setup()
                {"walking": run_walking, "grad": run_grad, "vmap": run_vmap}[section](
                    cfg, *((mjx,) if section != "walking" else ()), res, walk)
        except Exception as err:  # noqa: BLE001
            import traceback
            res["errors"][section] = f"{type(err).__name__}: {err}"
            log(f"section {section} FAILED:\n{traceback.format_exc()}")
        res.setdefault("section_wall_s", {})[section] = time.perf_counter() - t0
        _write(res, json_path, md_path, t_start, final=False)  # a run cut short keeps what it measured
    md = _write(res, json_path, md_path, t_start, final=True)
    print(md)
    return res


def _write(res, json_path, md_path, t_start, final):
    """Targets, totals and both files from what has been measured so far; returns the markdown."""
    res["targets"] = targets(res)
    res["total_wall_s"] = time.perf_counter() - t_start
    res["load_average_end"] = list(os.getloadavg())
    res["complete"] = final
    md = markdown(res)
    if json_path:
        pathlib.Path(json_path).write_text(json.dumps(res, indent=2) + "\n")
    if md_path:
        pathlib.Path(md_path).write_text(md + "\n")
    if final and (json_path or md_path):
        log(f"wrote {json_path or ''} {md_path or ''}")
    return md


if __name__ == "__main__":
    main()
