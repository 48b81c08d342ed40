"""Contact benchmark: newtonjax contact rollouts against MuJoCo (C), and the cost of contact.

Everything runs on the CPU, in one process, dt = 1 ms, semi-implicit Euler (the only
integrator newtonjax allows with contact), timed as in `benchmarks/core.py`: compile time
is the first call minus the median of the later ones; run time is the median (with min
and max) of `--repeats` calls after compilation.

1. The bundled `bouncing_ball` (1 kg, r = 0.1 m, dropped from 1 m, restitution 0.5) and
   `resting_box` (1 kg, 0.2 m cube on its corners) against MuJoCo on the same scene: a free
   body with the same mass and inertia over a plane, friction 0.8, MuJoCo's default contact
   solver. MuJoCo's contact is soft (a spring-damper in the constraint's reference
   acceleration, penetration allowed), ours is a hard velocity-level hinge with impacts
   resolved at the isolated touch-down time, so the two do not compute the same motion:
   the comparison is of cost on the same scene. MuJoCo has no restitution coefficient; the
   ball's `solref` damping ratio is set to zeta = -ln e / sqrt(pi^2 + ln^2 e), the damped
   oscillator's restitution, and the rebound MuJoCo actually gives is printed beside it.
2. The issue's target, "contact handling must not make the 9-body tree with 8 contact
   points slower than 3x the contact-free step": the biped-size tree of `core.py`, released
   from rest with passive joints, without contact; with 4 contact points on each foot's
   sole corners and a floor plane through the lowest corner (it collapses onto the floor);
   and, to separate the fixed cost of the contact stage from that of active contacts and
   impacts, the same 8 points with the floor 10 km below (every contact stays off: a
   5 s fall is 123 m). The soles scene runs twice: with the default `touchdown = "finish"`
   (after an impact the rest of the step is solved on its own), and with `"end"` (the
   step ends at the touch-down); the target is read on the first.

Run from the repository root:

    PYTHONPATH=. python benchmarks/contact.py [--quick] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import platform
import statistics
import sys
import time
from collections.abc import Callable

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import newtonjax as nj  # noqa: E402
from newtonjax import ModelSpec  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from core import DT, _summary, mujoco_step_overhead  # noqa: E402  (core puts tests/ on the path)
from mujoco_helpers import tree_specs  # noqa: E402

G = 9.81
TARGET_RATIO = 3.0  # contact step / contact-free step, 9-body tree, 8 contact points
FORCE_TOL = 1e-6  # N: a normal force below -FORCE_TOL is a contact pulling


# --- scenes ---------------------------------------------------------------------------

def example_spec(name) -> ModelSpec:
    return nj.load_model_spec(nj.example_path(name))


def _mj_solid(body, geom_xml):
    I = np.asarray(body.inertia, float)
    full = " ".join(repr(float(x)) for x in (I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]))
    pos = " ".join(repr(float(x)) for x in body.position)
    quat = " ".join(repr(float(x)) for x in body.orientation)
    return (f'<body name="{body.name}" pos="{pos}" quat="{quat}">\n'
            f'      <freejoint/>\n'
            f'      <inertial pos="0 0 0" mass="{float(body.mass)!r}" fullinertia="{full}"/>\n'
            f'      {geom_xml}\n'
            f'    </body>')


def mjcf_one_body_on_plane(spec: ModelSpec) -> str:
    """MJCF of a one-body contact example (a sphere or a box over a plane, at rest at t = 0)."""
    (body,), (floor,) = spec.bodies, spec.terrain
    if np.any(np.asarray(body.velocity)) or np.any(np.asarray(body.angular_velocity)):
        raise ValueError(f"spec '{spec.name}': only bodies starting at rest are translated")
    if floor.kind != "plane" or not np.allclose(floor.normal, [0, 0, 1]):
        raise ValueError(f"spec '{spec.name}': only a horizontal floor plane is translated")
    mu = float(min(floor.friction, body.friction if body.friction is not None else np.inf))
    e = body.restitution if body.restitution is not None else floor.restitution
    # Both geoms carry the same solref: MuJoCo mixes the two geoms' values.
    solref = ""
    if e > 0:
        zeta = float(-np.log(e) / np.sqrt(np.pi**2 + np.log(e) ** 2))
        solref = f' solref="0.02 {zeta!r}"'
    fric = f'friction="{mu!r} 0.005 0.0001"{solref}'
    shape = body.shape
    if shape.kind == "sphere":
        geom = f'<geom type="sphere" size="{float(shape.radius)!r}" {fric}/>'
    elif shape.kind == "box":
        half = " ".join(repr(0.5 * float(s)) for s in shape.size)
        geom = f'<geom type="box" size="{half}" {fric}/>'
    else:
        raise ValueError(f"body '{body.name}': shape '{shape.kind}' is not translated")
    g = " ".join(repr(float(x)) for x in spec.gravity)
    return f"""<mujoco model="{spec.name}">
  <compiler angle="radian" inertiafromgeom="false" balanceinertia="false"/>
  <option timestep="{DT!r}" integrator="Euler" gravity="{g}"/>
  <worldbody>
    <geom name="floor" type="plane" pos="0 0 {float(floor.offset)!r}" size="0 0 1" {fric}/>
    {_mj_solid(body, geom)}
  </worldbody>
</mujoco>
"""


# --- timing ---------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Timer:
    """One engine on one scene: `first()` once (compilation, warm-up), then `run()` repeatedly;
    `compile_s` None: the first call less the median run; `traj()`: the last run's trajectory."""

    first: Callable[[], float]
    run: Callable[[], float]
    compile_s: float | None = None
    traj: Callable[[], object] | None = None


def newtonjax_timer(model, n_steps):
    state = nj.init_state(model)
    box = {}

    def run():
        t0 = time.perf_counter()
        box["traj"] = jax.block_until_ready(nj.rollout(model, state, n_steps, DT))[1]
        return time.perf_counter() - t0

    return Timer(run, run, traj=lambda: box["traj"])


def mujoco_timers(xml, n_steps):
    """An `mj_step` loop and, where it exists, `mujoco.rollout`, from the model's initial state."""
    t0 = time.perf_counter()
    m = mujoco.MjModel.from_xml_string(xml)
    compile_s = time.perf_counter() - t0
    d = mujoco.MjData(m)

    def loop():
        mujoco.mj_resetData(m, d)
        mujoco.mj_forward(m, d)
        t0 = time.perf_counter()
        for _ in range(n_steps):
            mujoco.mj_step(m, d)
        return time.perf_counter() - t0

    timers = {"mujoco mj_step loop": Timer(loop, loop, compile_s)}
    try:
        from mujoco import rollout
    except ImportError:
        return timers
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    mujoco.mj_resetData(m, d)
    mujoco.mj_forward(m, d)
    x0 = np.zeros(mujoco.mj_stateSize(m, full))
    mujoco.mj_getState(m, d, x0, full)

    def roll():
        t0 = time.perf_counter()
        rollout.rollout(m, d, x0[None], nstep=n_steps)
        return time.perf_counter() - t0

    timers["mujoco.rollout"] = Timer(roll, roll, compile_s)  # first call: allocations, thread pool
    return timers


def time_interleaved(timers, n_steps, repeats, peer):
    """Time every engine `repeats` times, round-robin, so load from other processes falls on
    all of them alike; ratios against `peer` are taken per round (paired) and summarised.

    **Returns:** name -> summary dict (`_summary` fields, `compile_s`, `ratio_vs_<peer>` as
    the median paired ratio with `ratio_min`/`ratio_max`).
    """
    firsts = {name: t.first() for name, t in timers.items()}
    runs = {name: [] for name in timers}
    for _ in range(repeats):
        for name, t in timers.items():
            runs[name].append(t.run())
    out = {}
    for name, t in timers.items():
        s = _summary(runs[name], n_steps)
        s["compile_s"] = t.compile_s if t.compile_s is not None else firsts[name] - s["run_s"]
        ratios = [a / b for a, b in zip(runs[name], runs[peer])]
        s.update(ratio=statistics.median(ratios), ratio_min=min(ratios), ratio_max=max(ratios), ratio_peer=peer)
        out[name] = s
    return out


# --- what the timed rollouts did (so the numbers mean something) ---------------------

def _rotations(quat):
    """(..., 4) wxyz -> (..., 3, 3)."""
    q = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def contact_diagnostics(model, traj, floor_offset):
    """Contact activity, forces and heights of a recorded rollout against a horizontal floor."""
    pos, quat = np.asarray(traj.pos), np.asarray(traj.quat)
    finite = bool(np.isfinite(pos).all())
    energy = np.asarray(traj.energy)
    out = dict(finite=finite, max_constraint_error=float(np.max(traj.constraint_error)),
               max_residual=float(np.max(traj.residual)),
               # Passive physics with inelastic contact never gains energy; a push-out of a
               # penetration or a bad solve does.
               energy_above_initial_J=float(energy.max() - energy[0]),
               max_energy_gain_per_step_J=float(np.max(np.diff(energy), initial=0.0)))
    if not model.n_contacts:
        return out
    mode = np.asarray(traj.contact_mode[1:])  # T rows after the initial record: one per step
    fn = np.asarray(traj.contact_force[1:, :, 2])  # floor normal is +z
    settled = np.asarray(traj.settled[1:])
    # Height of every contact feature's lowest point above the floor (a point's own height,
    # a sphere's centre height less its radius).
    body = np.array(model.contact_body, dtype=int)
    local, radius = np.asarray(model.contact_local), np.asarray(model.contact_radius)
    world = pos[:, body] + np.einsum("tkij,kj->tki", _rotations(quat[:, body]), local)
    height = world[..., 2] - radius - floor_offset
    n_steps = mode.shape[0]
    out.update(
        steps=n_steps,
        steps_with_contact=int((mode != 0).any(1).sum()),
        mean_active_contacts=float((mode != 0).sum(1).mean()),
        touchdowns=int(np.asarray(traj.touchdown).sum()),
        releases=int(np.asarray(traj.release).sum()),
        unsettled_steps=int((~settled).sum()),
        min_normal_force_N=float(fn.min()),
        tensile_entries=int((fn < -FORCE_TOL).sum()),
        tensile_steps=int((fn < -FORCE_TOL).any(1).sum()),
        tensile_steps_unsettled=int(((fn < -FORCE_TOL).any(1) & ~settled).sum()),
        final_normal_force_N=float(fn[-1].sum()),
        min_feature_height_m=float(height.min()),
        min_feature_height_t=float(np.asarray(traj.t)[np.unravel_index(height.argmin(), height.shape)[0]]),
    )
    return out


def ball_checks(traj, e, h):
    z = np.asarray(traj.pos[:, 0, 2]) - 0.1
    vz = np.asarray(traj.vel[:, 0, 2])
    i = int(np.argmax(vz > 0))  # first record moving up: after the first bounce
    apex = float(np.max(z[i:i + int(2 * e * np.sqrt(2 * h / G) / DT)]))
    return dict(apex_after_first_bounce_m=apex, apex_ratio=apex / h, apex_ratio_want=e * e)


def mujoco_ball_checks(xml, n_steps, h):
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    z, vz = np.zeros(n_steps), np.zeros(n_steps)
    for k in range(n_steps):
        mujoco.mj_step(m, d)
        z[k], vz[k] = d.qpos[2] - 0.1, d.qvel[2]
    i = int(np.argmax(vz > 0))
    j = i + int(np.argmax(vz[i:] < 0))
    return dict(apex_after_first_bounce_m=float(z[j]), apex_ratio=float(z[j]) / h,
                min_height_m=float(z.min()), final_height_m=float(z[-1]))


def mujoco_box_checks(xml, n_steps):
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    p0 = d.qpos[:3].copy()
    drift = 0.0
    for _ in range(n_steps):
        mujoco.mj_step(m, d)
        drift = max(drift, float(np.linalg.norm(d.qpos[:2] - p0[:2])))
    return dict(final_sink_m=float(p0[2] - d.qpos[2]), max_horizontal_drift_m=drift, ncon=int(d.ncon))


# --- main -----------------------------------------------------------------------------

def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="short horizons, 3 repeats")
    parser.add_argument("--repeats", type=int, default=None, help="timed runs after compilation (>= 3)")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args(argv)
    repeats = max(3, args.repeats or (3 if args.quick else 5))
    steps = lambda seconds: int(round(seconds / DT))  # noqa: E731
    load_before = os.getloadavg()
    rows, checks = [], {}

    # 1. One body on a plane, newtonjax vs MuJoCo (ratios: newtonjax over each MuJoCo entry).
    for name, seconds in (("bouncing_ball", 2.0), ("resting_box", 2.0 if args.quick else 10.0)):
        spec = example_spec(name)
        model, n = nj.build_model(spec), steps(seconds)
        xml = mjcf_one_body_on_plane(spec)
        ours = newtonjax_timer(model, n)
        timers = {"newtonjax": ours, **mujoco_timers(xml, n)}
        timed = time_interleaved(timers, n, repeats, peer="newtonjax")
        diag = contact_diagnostics(model, ours.traj(), spec.terrain[0].offset)
        base = dict(scene=name, n_bodies=len(spec.bodies), n_contacts=model.n_contacts, n_steps=n,
                    sim_seconds=seconds)
        for engine, t in timed.items():
            row = {**base, "engine": engine, **{k: v for k, v in t.items() if not k.startswith("ratio")}}
            if engine == "newtonjax":
                row.update(diag)
            else:  # newtonjax / this engine, paired per round
                row.update(newtonjax_over_this=1 / t["ratio"], newtonjax_over_this_min=1 / t["ratio_max"],
                           newtonjax_over_this_max=1 / t["ratio_min"])
            rows.append(row)
        traj = ours.traj()
        if name == "bouncing_ball":
            h = float(spec.bodies[0].position[2]) - 0.1
            checks[name] = dict(newtonjax={**ball_checks(traj, spec.bodies[0].restitution, h),
                                           "min_height_m": diag["min_feature_height_m"]},
                                mujoco=mujoco_ball_checks(xml, n, h))
        else:
            p = np.asarray(traj.pos[:, 0])
            checks[name] = dict(newtonjax=dict(final_sink_m=float(p[0, 2] - p[-1, 2]),
                                               max_horizontal_drift_m=float(np.abs(p[:, :2] - p[0, :2]).max()),
                                               final_normal_force_over_mg=diag["final_normal_force_N"] / G),
                                mujoco=mujoco_box_checks(xml, n))
        print(f"  done {name}", file=sys.stderr, flush=True)

    # 2. The tree: contact-free step vs the same tree with 8 sole points (ratios over no contact).
    free, on_floor, out_of_reach = tree_specs()
    n = steps(2.0 if args.quick else 5.0)
    ends = dataclasses.replace(on_floor, name="tree9_soles_on_floor_end", touchdown="end")
    cases = {"no contact": free, "8 points, floor out of reach": out_of_reach, "8 points, soles on floor": on_floor,
             "8 points, soles on floor, touchdown end": ends}
    models = {label: nj.build_model(spec) for label, spec in cases.items()}
    timers = {label: newtonjax_timer(m, n) for label, m in models.items()}
    timed = time_interleaved(timers, n, repeats, peer="no contact")
    tree_rows = {}
    for label, spec in cases.items():
        model, traj = models[label], timers[label].traj()
        offset = spec.terrain[0].offset if spec.terrain else 0.0
        diag = contact_diagnostics(model, traj, offset)
        if spec in (on_floor, ends):
            torso_z = np.asarray(traj.pos[:, 0, 2]) - offset
            below = np.nonzero(torso_z < 0)[0]
            feet = [i for i, b in enumerate(spec.bodies) if b.contact_points is not None]
            travel = np.linalg.norm(np.asarray(traj.pos[-1, feet, :2] - traj.pos[0, feet, :2]), axis=-1)
            diag.update(torso_min_height_m=float(torso_z.min()),
                        torso_below_floor_from_t=None if not len(below) else float(np.asarray(traj.t)[below[0]]),
                        feet_horizontal_travel_m=[float(v) for v in travel])
        t = timed[label]
        tree_rows[label] = dict(scene=spec.name, case=label, n_bodies=len(spec.bodies), n_contacts=model.n_contacts,
                                n_steps=n, sim_seconds=n * DT, engine="newtonjax",
                                **{k: v for k, v in t.items() if not k.startswith("ratio")},
                                ratio_vs_no_contact=t["ratio"], ratio_vs_no_contact_min=t["ratio_min"],
                                ratio_vs_no_contact_max=t["ratio_max"], **diag)
    print("  done tree9", file=sys.stderr, flush=True)
    on = tree_rows["8 points, soles on floor"]
    verdict = dict(target=f"contact step <= {TARGET_RATIO:g}x the contact-free step (9-body tree, 8 points)",
                   ratio=on["ratio_vs_no_contact"], ratio_min=on["ratio_vs_no_contact_min"],
                   ratio_max=on["ratio_vs_no_contact_max"], meets=bool(on["ratio_vs_no_contact"] <= TARGET_RATIO))

    meta = dict(jax=jax.__version__, mujoco=mujoco.__version__, device=str(jax.devices()[0]),
                cpu_count=os.cpu_count(), python=platform.python_version(), machine=platform.machine(),
                quick=args.quick, repeats=repeats, dt=DT, mj_step_empty_model_us=1e6 * mujoco_step_overhead(),
                load_average_before=load_before, load_average_after=os.getloadavg())

    print(f"\nnewtonjax contact benchmark, CPU ({meta['cpu_count']} cores, load average "
          f"{load_before[0]:.2f} before, {meta['load_average_after'][0]:.2f} after), jax {meta['jax']}, "
          f"mujoco {meta['mujoco']}, dt = {DT * 1e3:g} ms, semi-implicit Euler, median of {repeats} runs "
          f"after compilation, engines interleaved; mj_step of an empty model: {meta['mj_step_empty_model_us']:.2f} us\n")
    print("MuJoCo's soft contact is a different model from newtonjax's hard contact and impacts: "
          "same scene, not the same motion.\n")
    print("| scene | contacts | steps | engine | compile (s) | run (s) median [min, max] | steps/s | us/step "
          "| newtonjax / this, paired median [min, max] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        ratio = "" if "newtonjax_over_this" not in r else (
            f"{r['newtonjax_over_this']:.1f}x [{r['newtonjax_over_this_min']:.1f}, {r['newtonjax_over_this_max']:.1f}]")
        print(f"| {r['scene']} | {r['n_contacts']} | {r['n_steps']} | {r['engine']} | {r['compile_s']:.3f} "
              f"| {r['run_s']:.4f} [{r['run_min_s']:.4f}, {r['run_max_s']:.4f}] | {r['steps_per_s']:,.0f} "
              f"| {r['us_per_step']:.2f} | {ratio} |")
    b, x = checks["bouncing_ball"], checks["resting_box"]
    box_s = next(r["sim_seconds"] for r in rows if r["scene"] == "resting_box")
    print(f"\nball apex after the first bounce / drop height: newtonjax {b['newtonjax']['apex_ratio']:.4f}, "
          f"MuJoCo {b['mujoco']['apex_ratio']:.4f} (e^2 = {b['newtonjax']['apex_ratio_want']:.4f}); deepest "
          f"penetration: newtonjax {max(0.0, -b['newtonjax']['min_height_m']) * 1e3:.3f} mm, "
          f"MuJoCo {max(0.0, -b['mujoco']['min_height_m']) * 1e3:.1f} mm")
    print(f"box after {box_s:g} s: newtonjax sinks {x['newtonjax']['final_sink_m']:.2e} m, drifts "
          f"{x['newtonjax']['max_horizontal_drift_m']:.2e} m, normal force "
          f"{x['newtonjax']['final_normal_force_over_mg']:.6f} mg; MuJoCo sinks {x['mujoco']['final_sink_m']:.2e} m, "
          f"drifts {x['mujoco']['max_horizontal_drift_m']:.2e} m")

    print(f"\n9-body tree from rest, passive joints, {n} steps:\n")
    print("| case | contacts | compile (s) | run (s) median [min, max] | steps/s | us/step "
          "| / no contact, paired median [min, max] | steps with contact | touch-downs | unsettled steps |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for label, r in tree_rows.items():
        active = "" if not r["n_contacts"] else f"{r['steps_with_contact']} ({r['mean_active_contacts']:.1f} on avg)"
        print(f"| {label} | {r['n_contacts']} | {r['compile_s']:.3f} | {r['run_s']:.4f} [{r['run_min_s']:.4f}, "
              f"{r['run_max_s']:.4f}] | {r['steps_per_s']:,.0f} | {r['us_per_step']:.2f} "
              f"| {r['ratio_vs_no_contact']:.2f}x [{r['ratio_vs_no_contact_min']:.2f}, "
              f"{r['ratio_vs_no_contact_max']:.2f}] | {active} | {r.get('touchdowns', '')} "
              f"| {r.get('unsettled_steps', '')} |")
    print(f"\ntarget: {verdict['target']}: {verdict['ratio']:.2f}x [{verdict['ratio_min']:.2f}, "
          f"{verdict['ratio_max']:.2f}] -> {'MET' if verdict['meets'] else 'NOT MET'}")
    e = tree_rows["8 points, soles on floor, touchdown end"]
    print(f"  with touchdown = \"end\": {e['ratio_vs_no_contact']:.2f}x [{e['ratio_vs_no_contact_min']:.2f}, "
          f"{e['ratio_vs_no_contact_max']:.2f}]")
    print("\nWhat the timed newtonjax rollouts did (a pulling contact: normal force < "
          f"-{FORCE_TOL:g} N; energy: passive physics with inelastic contact should never gain any):\n")
    print("| scene | finite | max KKT residual | max joint error (m) | lowest contact point (mm) "
          "| min normal force (N) | steps pulling (unsettled) | unsettled steps | energy above t=0 (J) "
          "| largest one-step energy gain (J) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in [r for r in rows if r["engine"] == "newtonjax"] + list(tree_rows.values()):
        c = r["n_contacts"] > 0
        lowest = f"{1e3 * r['min_feature_height_m']:.3f}" if c else ""
        fmin = f"{r['min_normal_force_N']:.3g}" if c else ""
        pulling = f"{r['tensile_steps']} ({r['tensile_steps_unsettled']})" if c else ""
        unsettled = f"{r['unsettled_steps']}" if c else ""
        print(f"| {r['scene']} | {r['finite']} | {r['max_residual']:.2e} | {r['max_constraint_error']:.2e} "
              f"| {lowest} | {fmin} | {pulling} | {unsettled} "
              f"| {r['energy_above_initial_J']:.3g} | {r['max_energy_gain_per_step_J']:.3g} |")
    for label in ("8 points, soles on floor", "8 points, soles on floor, touchdown end"):
        on = tree_rows[label]
        below = on["torso_below_floor_from_t"]
        print(f"\n{label[10:]}: the deepest sole corner at t = {on['min_feature_height_t']:.3f} s; the feet slide "
              f"{', '.join(f'{v:.3f}' for v in on['feet_horizontal_travel_m'])} m (friction 0.8); the torso COM "
              f"reaches {on['torso_min_height_m']:.3f} m"
              + ("" if below is None else f", below the floor from t = {below:.3f} s")
              + " (only the feet have contact points: the rest of the figure may fall through the floor)")
    for r in list(rows) + list(tree_rows.values()):
        if r.get("finite") is False:
            print(f"WARNING: newtonjax {r['scene']} produced non-finite positions", file=sys.stderr)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dict(meta=meta, results=rows, tree=list(tree_rows.values()), target=verdict, checks=checks),
                      f, indent=2)
        print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()
