"""Shared pieces of `benchmarks/run.py`: timing, the machine's description, MJCF of our
contact scenes, and finding MJX.

Timing convention (as in the other benchmarks): a callable is called once (compilation,
warm-up; `compile_s` is that first call less the median of the later ones), then timed
`repeats` times. Engines compared on one scene are timed round-robin, so load from other
processes falls on all of them alike, and every ratio is taken per round (paired) and
summarised as median [min, max].
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.metadata
import os
import pathlib
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
#: Where `scripts/bench_env.sh` installs MJX (outside the project's dependencies).
MJX_DIR = pathlib.Path(os.environ.get("NEWTONJAX_MJX_PATH", ROOT / "benchmarks" / ".mjx"))


# --- timing ---------------------------------------------------------------------------

def block(x):
    """Wait for every JAX array in `x` (a no-op for other values); returns `x`."""
    import jax
    return jax.block_until_ready(x)


def timed_call(fn: Callable[[], object]) -> Callable[[], float]:
    """A callable that runs `fn()`, waits for its JAX results and returns the seconds taken."""

    def call():
        t0 = time.perf_counter()
        block(fn())
        return time.perf_counter() - t0

    return call


def summarize(runs: list[float], work: float = 1.0) -> dict:
    """Median, min and max of run times (s) and the median rate `work / median` (steps/s,
    say, with `work` the steps per run)."""
    med = statistics.median(runs)
    return dict(median_s=med, min_s=min(runs), max_s=max(runs), runs=len(runs),
                rate=work / med, rate_min=work / max(runs), rate_max=work / min(runs))


@dataclasses.dataclass
class Case:
    """One engine on one scene: `call()` runs it once and returns the seconds taken;
    `work` the units of work per call (steps, or steps x batch); `compile_s` if the engine
    compiles outside `call` (MuJoCo's XML compile), else the first call less the median."""

    call: Callable[[], float]
    work: float
    compile_s: float | None = None
    extra: dict = dataclasses.field(default_factory=dict)


def interleave(cases: dict[str, Case], repeats: int, peer: str | None = None) -> dict[str, dict]:
    """Time every case once (compile, warm-up), then `repeats` rounds of all of them in turn.

    **Returns:** name -> dict with `summarize` fields, `compile_s`, `first_s`, and if `peer`
    is given `ratio_vs_peer` (this case's time per unit of work over the peer's, paired per
    round) as median / min / max.
    """
    first = {}
    for name, c in cases.items():
        first[name] = c.call()
    runs = {name: [] for name in cases}
    for _ in range(repeats):
        for name, c in cases.items():
            runs[name].append(c.call())
    out = {}
    for name, c in cases.items():
        s = summarize(runs[name], c.work)
        s["first_s"] = first[name]
        s["compile_s"] = c.compile_s if c.compile_s is not None else max(0.0, first[name] - s["median_s"])
        s["work"] = c.work
        if peer is not None and peer in cases:
            w = cases[peer].work
            ratios = [(a / c.work) / (b / w) for a, b in zip(runs[name], runs[peer])]
            s.update(ratio_vs_peer=statistics.median(ratios), ratio_vs_peer_min=min(ratios),
                     ratio_vs_peer_max=max(ratios), peer=peer)
        s.update(c.extra)
        out[name] = s
    return out


# --- the machine ----------------------------------------------------------------------

def cpu_model() -> str:
    """The CPU model name from /proc/cpuinfo ('unknown' where there is none)."""
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def _git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                             timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return out.stdout.strip() + ("+dirty" if dirty else "") if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def write_json(path, obj) -> None:
    """`obj` as indented JSON at `path`, whole or not at all (written beside it, then renamed)."""
    import json
    tmp = f"{path}.tmp"
    with open(tmp, "w") as fh:
        json.dump(obj, fh, indent=1)
    os.replace(tmp, path)


def machine_info(mjx_version: str | None = None) -> dict:
    """Date, machine (cores, CPU model, load), package versions and the commit measured."""
    import jax
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return dict(
        date=time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        cpu_model=cpu_model(), cpu_count=os.cpu_count(), usable_cores=usable,
        machine=platform.machine(), system=f"{platform.system()} {platform.release()}",
        python=platform.python_version(), jax_device=str(jax.devices()[0]),
        jax_x64=bool(jax.config.jax_enable_x64),
        versions={k: _version(k) for k in ("newtonjax", "jax", "jaxlib", "equinox", "numpy", "mujoco")}
        | {"mujoco-mjx": mjx_version},
        git_commit=_git_commit(),
        load_average=list(os.getloadavg()),
    )


# --- MJX --------------------------------------------------------------------------------

def load_mjx():
    """`(module, version, None)` for `mujoco.mjx`, or `(None, None, reason)`.

    MJX is not a dependency of newtonjax. It is found either installed next to `mujoco`
    (`pip install mujoco-mjx`) or in `MJX_DIR` (what `scripts/bench_env.sh` sets up: the
    `mujoco-mjx` wheel unpacked beside the project's venv, added to `mujoco`'s package
    path here, so nothing of the project's environment changes).
    """
    import mujoco
    try:
        mjx = importlib.import_module("mujoco.mjx")
        return mjx, _version("mujoco-mjx"), None
    except ImportError as err:
        first = err
    overlay = MJX_DIR / "mujoco" / "mjx"
    if not overlay.is_dir():
        return None, None, (f"mujoco.mjx is not importable ({first}) and {overlay} does not exist: "
                            "run scripts/bench_env.sh")
    if str(MJX_DIR) not in sys.path:
        sys.path.append(str(MJX_DIR))  # after the venv: its packages win
    if str(MJX_DIR / "mujoco") not in list(mujoco.__path__):
        mujoco.__path__.append(str(MJX_DIR / "mujoco"))
    import logging
    logging.getLogger().setLevel(logging.ERROR)  # MJX logs that it found no warp: expected on CPU
    try:
        mjx = importlib.import_module("mujoco.mjx")
    except Exception as err:  # noqa: BLE001 - any failure to import is reported, not raised
        return None, None, f"mujoco.mjx from {MJX_DIR} failed to import: {type(err).__name__}: {err}"
    version = None
    for d in MJX_DIR.glob("mujoco_mjx-*.dist-info"):
        version = d.name[len("mujoco_mjx-"):-len(".dist-info")]
    return mjx, version, None


# --- MuJoCo models of our contact scenes -----------------------------------------------------------

POINT_RADIUS = 1e-3  # m: a contact point becomes a sphere this small, its bottom at the point


def mujoco_spec_with_contact(spec, dt: float, point_radius: float = POINT_RADIUS):
    """A `mujoco.MjSpec` (semi-implicit Euler, MuJoCo's default soft contact) of a newtonjax spec with
    contact: the bodies and joints as `tests/mujoco_helpers.spec_to_mjcf` writes them, plus

    - each horizontal terrain plane as a plane geom;
    - `contact = "shape"` on a sphere or box body as that geom; every contact point as a
      sphere of `point_radius` whose lowest point (along the floor normal at t = 0) is the
      point;
    - friction the lesser of the body's and the floor's; a restitution e > 0 as the
      `solref` damping ratio zeta = -ln e / sqrt(pi^2 + ln^2 e) (MuJoCo has no restitution
      coefficient: a damped spring of that ratio bounces back about e);
    - collisions only between a body's contact geoms and the floor (not between bodies).

    MuJoCo's contact is soft (penetration allowed, a spring-damper in the constraint),
    ours hard with isolated impacts: the same scene, not the same motion.
    Compile it with `.compile()` (its `to_xml()` rounds numbers to 6 digits: for a record,
    not to rebuild the model from). Raises `ValueError` (naming the body or terrain) for
    what is not translated.
    """
    import mujoco
    sys.path.insert(0, str(ROOT / "tests"))
    from mujoco_helpers import quat_to_matrix, spec_to_mjcf

    floors = [t for t in spec.terrain if t.kind == "plane"]
    if len(floors) != len(spec.terrain) or len(floors) > 1:
        raise ValueError(f"spec '{spec.name}': only one plane terrain is translated "
                         f"(has {[t.kind for t in spec.terrain]})")
    bodies = [dataclasses.replace(b, contact=None, contact_points=None) for b in spec.bodies]
    ms = mujoco.MjSpec.from_string(spec_to_mjcf(dataclasses.replace(spec, bodies=tuple(bodies), terrain=()), dt,
                                                "Euler"))
    if not floors:
        return ms
    ms.option.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    floor = floors[0]
    normal = np.asarray(floor.normal, float) / np.linalg.norm(floor.normal)
    if not np.allclose(normal, [0, 0, 1]):
        raise ValueError(f"terrain '{floor.name}': only a horizontal floor (normal +z) is translated")
    restitutions = []
    for b in spec.bodies:
        mu = float(min(floor.friction, b.friction if b.friction is not None else np.inf))
        e = b.restitution if b.restitution is not None else (floor.restitution or 0.0)
        solref = [0.02, 1.0]
        if e and e > 0:
            solref = [0.02, float(-np.log(e) / np.sqrt(np.pi**2 + np.log(e) ** 2))]
            restitutions.append(solref)
        common = dict(contype=1, conaffinity=0, friction=[mu, 0.005, 0.0001], solref=solref)
        mb = ms.body(b.name)
        if b.contact == "shape":
            shape = b.shape
            if shape is None or shape.kind not in ("sphere", "box"):
                raise ValueError(f"body '{b.name}': contact shape "
                                 f"'{None if shape is None else shape.kind}' is not translated")
            if shape.kind == "sphere":
                mb.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[float(shape.radius), 0, 0], **common)
            else:
                mb.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.5 * float(s) for s in shape.size], **common)
        elif b.contact is not None:
            raise ValueError(f"body '{b.name}': contact '{b.contact}' is not translated")
        if b.contact_points is not None:
            up = quat_to_matrix(b.orientation).T @ normal  # the floor normal in body axes at t = 0
            for p in np.atleast_2d(np.asarray(b.contact_points, float)):
                mb.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[point_radius, 0, 0],
                            pos=(p + point_radius * up).tolist(), **common)
    # MuJoCo mixes the two geoms' solref: give the floor the (one) bouncing body's.
    solref = restitutions[0] if len(restitutions) == 1 else [0.02, 1.0]
    ms.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1], pos=[0, 0, float(floor.offset)],
                          contype=0, conaffinity=1, friction=[float(floor.friction), 0.005, 0.0001], solref=solref)
    return ms
