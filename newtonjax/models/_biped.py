"""The 14-degree-of-freedom biped (DESIGN.md section 7), built as a `ModelSpec` in Python.

`biped_spec` gives a torso and two legs of four bodies (thigh, shank, foot, toe) with
Winter's anthropometric proportions scaled to a height and a mass, standing on the ground
with its knees slightly bent. The bundled `biped.toml` and `biped_stairs.toml` are
written from it; regenerate them with

    python -m newtonjax.models._biped

Segment proportions (fractions of the body mass M and the height H; Winter, *Biomechanics
and Motor Control of Human Movement*):

- head-arms-trunk (the torso): 0.678 M, a box from hip height to the top of the head;
- thigh: 0.100 M, 0.245 H hip to knee, COM 0.433 of its length from the hip;
- shank: 0.0465 M, 0.246 H knee to ankle, COM 0.433 of its length from the knee;
- foot with toe: 0.0145 M, 0.152 H heel to toe tip, ankle 0.039 H above the sole,
  0.055 H wide.

Winter does not split the foot. Here the heel lies 0.2 of the foot's length behind the
ankle, the toe joint (the ball of the foot) 0.75 of it from the heel, and the toe is 0.6
of the ankle height tall; foot and toe share one density, so their masses go as their
boxes' volumes. Hips 0.2 m apart and the torso's and legs' widths are those of
`tree9.toml` at H = 1.8 m, scaled with the height.

Shapes are centred on their body's centre of mass (a primitive shape always is), so a
leg segment's capsule is centred on Winter's COM, reaches the distal joint and reaches
past the proximal one by 0.134 of the segment's length (into the torso or the thigh);
its transverse radius of gyration comes out near Winter's (thigh: 0.33 of the length,
Winter 0.323). Inertias are the shapes', scaled to the masses.
"""

from __future__ import annotations

import pathlib

import numpy as np

from .._mass import shape_mass_properties
from .._spec import BodySpec, JointSpec, ModelSpec, ShapeSpec, TerrainSpec
from .._validate import validate_spec

# Winter's proportions: mass fractions of M, lengths as fractions of H.
THIGH_MASS, SHANK_MASS, FOOT_MASS = 0.100, 0.0465, 0.0145
THIGH_LENGTH, SHANK_LENGTH, FOOT_LENGTH = 0.245, 0.246, 0.152
ANKLE_HEIGHT, FOOT_WIDTH = 0.039, 0.055
COM_FROM_PROXIMAL = 0.433  # thigh (from the hip) and shank (from the knee)
# The split of the foot (fractions of its length; the toe's height of the ankle height).
HEEL_BEHIND_ANKLE, TOE_JOINT_FROM_HEEL, TOE_HEIGHT = 0.2, 0.75, 0.6
# Sizes of tree9.toml at H = 1.8 m (m), scaled with the height.
REFERENCE_HEIGHT = 1.8
TORSO_DEPTH, TORSO_WIDTH, HIP_WIDTH = 0.2, 0.35, 0.2
THIGH_RADIUS, SHANK_RADIUS = 0.06, 0.045
# The staircase's default width and top landing depth (m).
STAIRS_WIDTH, STAIRS_LANDING = 2.0, 3.0

_EY, _EX = np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])


def _pitch(angle: float) -> np.ndarray:
    """Quaternion (wxyz) of a rotation by `angle` about world y."""
    return np.array([np.cos(angle / 2), 0.0, np.sin(angle / 2), 0.0])


def _floats(values) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


def _body(name: str, mass: float, shape: ShapeSpec, position, orientation=None, **kwargs) -> BodySpec:
    """A body whose inertia is its shape's, scaled to `mass`."""
    unit_mass, unit_inertia, _ = shape_mass_properties(shape, 1.0)
    return BodySpec(name=name, mass=float(mass), inertia=unit_inertia * (mass / unit_mass),
                    position=np.asarray(position, float),
                    orientation=np.array([1.0, 0.0, 0.0, 0.0]) if orientation is None else orientation,
                    shape=shape, **kwargs)


def stairs_terrain(start: float, steps: int, rise: float, run: float, *, width: float = STAIRS_WIDTH,
                   landing: float = STAIRS_LANDING, friction: float = 0.8,
                   name: str = "stairs") -> tuple[TerrainSpec, ...]:
    """A staircase rising along +x as terrain boxes, as a `stairs` entry of a model file gives.

    **Arguments:**

    - `start`: x of the first step's front edge (m).
    - `steps`: number of steps, the last one the top landing.
    - `rise`, `run`: each step's height and depth (m).
    - `width`: the steps' extent along y, centred on y = 0 (m).
    - `landing`: depth of the top landing (m).
    - `friction`: the steps' friction (restitution 0).
    - `name`: the staircase's name; step k is `"{name}.step[k]"`, grouped under `name`.

    **Returns:** the boxes, step k spanning z in [0, (k + 1) rise] and x from
    `start + k run` over `run` (the landing over `landing`).
    """
    if steps < 1:
        raise ValueError(f"a staircase needs at least one step, got steps = {steps}")
    for key, value in (("rise", rise), ("run", run), ("width", width), ("landing", landing)):
        if not value > 0:
            raise ValueError(f"stairs {key} must be positive, got {value!r}")
    boxes = []
    for k in range(steps):
        depth = landing if k == steps - 1 else run
        height = (k + 1) * rise
        x0 = start + k * run
        boxes.append(TerrainSpec(
            name=f"{name}.step[{k}]", kind="box", center=np.array([x0 + 0.5 * depth, 0.0, 0.5 * height]),
            size=np.array([depth, width, height]), friction=friction, restitution=0.0, group=name))
    return tuple(boxes)


def biped_spec(height: float = 1.8, mass: float = 85.0, *, knee_bend: float = 0.1, stairs: dict | None = None,
               friction: float = 0.8) -> ModelSpec:
    """The 14-DOF biped standing on the ground, at rest, facing +x.

    Bodies `torso` and, per side, `{side}_thigh`, `{side}_shank`, `{side}_foot`,
    `{side}_toe`; joints `{side}_hip` (spherical), `{side}_knee` (revolute about y),
    `{side}_ankle` (universal: pitch about y fixed in the shank, then roll about x) and
    `{side}_toe` (revolute about y), every one actuated. See the module docstring for the
    proportions.

    **Arguments:**

    - `height`, `mass`: the body's height H (m) and mass M (kg).
    - `knee_bend`: knee flexion of the standing pose (rad), split between the thigh
        leaning forward and the shank leaning back by half each, so that the ankle stays
        under the hip.
    - `stairs`: `None` for flat ground, or `dict(start=x0, steps=n, rise=r, run=w)`
        (optionally `width`, `landing`; see `stairs_terrain`) for a staircase on it.
    - `friction`: the ground's (and the stairs') friction coefficient; contacts are
        plastic (restitution 0).

    **Returns:** the validated `ModelSpec`, named `"biped"` (`"biped_stairs"` with
    stairs). The hips are at x = 0, y = +-0.1 H / 1.8, the soles at z = 0, the left leg
    on +y. Contact comes from 8 explicit points: the bottom back corners of each foot
    (heel) and the bottom front corners of each toe (toe tip); no body has shape contact,
    so there is no body-body contact.
    """
    if not (height > 0 and mass > 0):
        raise ValueError(f"height and mass must be positive, got {height!r} and {mass!r}")
    s = height / REFERENCE_HEIGHT
    thigh_len, shank_len = THIGH_LENGTH * height, SHANK_LENGTH * height
    ankle_h, foot_len, foot_w = ANKLE_HEIGHT * height, FOOT_LENGTH * height, FOOT_WIDTH * height
    heel = HEEL_BEHIND_ANKLE * foot_len  # behind the ankle
    foot_box = np.array([TOE_JOINT_FROM_HEEL * foot_len, foot_w, ankle_h])
    toe_box = np.array([(1.0 - TOE_JOINT_FROM_HEEL) * foot_len, foot_w, TOE_HEIGHT * ankle_h])
    # One density for foot and toe: the foot segment's mass goes as the boxes' volumes.
    foot_total = FOOT_MASS * mass
    toe_mass = foot_total * np.prod(toe_box) / (np.prod(foot_box) + np.prod(toe_box))
    foot_mass = foot_total - toe_mass
    thigh_mass, shank_mass = THIGH_MASS * mass, SHANK_MASS * mass
    torso_mass = mass - 2 * (thigh_mass + shank_mass + foot_total)  # 0.678 M, summing exactly

    # Capsules centred on the COM, reaching the distal joint (length = cylindrical part).
    def capsule(length, radius):
        reach = (1.0 - COM_FROM_PROXIMAL) * length
        return ShapeSpec(kind="capsule", radius=float(radius), length=float(2.0 * (reach - radius)))

    # Body z points up each leg segment: the thigh leans forward (knee ahead of the hip),
    # the shank back by as much.
    half = 0.5 * knee_bend
    thigh_q, shank_q = _pitch(-half), _pitch(half)
    thigh_up = np.array([-np.sin(half), 0.0, np.cos(half)])
    shank_up = np.array([np.sin(half), 0.0, np.cos(half)])
    ankle_x = (thigh_len - shank_len) * np.sin(half)  # puts the hips at x = 0
    hip_z = ankle_h + (thigh_len + shank_len) * np.cos(half)
    torso_h = height * (1.0 - ANKLE_HEIGHT - THIGH_LENGTH - SHANK_LENGTH)  # hip to head, upright
    torso_box = np.array([TORSO_DEPTH * s, TORSO_WIDTH * s, torso_h])

    bodies = [_body("torso", torso_mass, ShapeSpec(kind="box", size=_floats(torso_box)),
                    [0.0, 0.0, hip_z + 0.5 * torso_h])]
    joints = []
    for side, y in (("left", 0.5 * HIP_WIDTH * s), ("right", -0.5 * HIP_WIDTH * s)):
        ankle = np.array([ankle_x, y, ankle_h])
        knee = ankle + shank_len * shank_up
        hip = knee + thigh_len * thigh_up
        hip[2] = hip_z  # the same hip height on both sides, to the last bit
        toe_joint = np.array([ankle_x - heel + foot_box[0], y, 0.5 * toe_box[2]])
        half_foot, half_toe = 0.5 * foot_box, 0.5 * toe_box
        heel_points = np.array([[-half_foot[0], sy * half_foot[1], -half_foot[2]] for sy in (1, -1)])
        tip_points = np.array([[half_toe[0], sy * half_toe[1], -half_toe[2]] for sy in (1, -1)])
        bodies += [
            _body(f"{side}_thigh", thigh_mass, capsule(thigh_len, THIGH_RADIUS * s),
                  hip - COM_FROM_PROXIMAL * thigh_len * thigh_up, thigh_q),
            _body(f"{side}_shank", shank_mass, capsule(shank_len, SHANK_RADIUS * s),
                  knee - COM_FROM_PROXIMAL * shank_len * shank_up, shank_q),
            _body(f"{side}_foot", foot_mass, ShapeSpec(kind="box", size=_floats(foot_box)),
                  [ankle_x - heel + half_foot[0], y, half_foot[2]], contact_points=heel_points),
            _body(f"{side}_toe", toe_mass, ShapeSpec(kind="box", size=_floats(toe_box)),
                  [toe_joint[0] + half_toe[0], y, half_toe[2]], contact_points=tip_points),
        ]
        joints += [
            JointSpec(name=f"{side}_hip", kind="spherical", parent="torso", child=f"{side}_thigh",
                      anchor=hip, actuated=True),
            JointSpec(name=f"{side}_knee", kind="revolute", parent=f"{side}_thigh", child=f"{side}_shank",
                      anchor=knee, axes=(_EY,), actuated=True),
            JointSpec(name=f"{side}_ankle", kind="universal", parent=f"{side}_shank", child=f"{side}_foot",
                      anchor=ankle, axes=(_EY, _EX), actuated=True),
            JointSpec(name=f"{side}_toe", kind="revolute", parent=f"{side}_foot", child=f"{side}_toe",
                      anchor=toe_joint, axes=(_EY,), actuated=True),
        ]

    terrain = (TerrainSpec(name="ground", kind="plane", normal=np.array([0.0, 0.0, 1.0]), offset=0.0,
                           friction=friction, restitution=0.0),)
    if stairs is not None:
        unknown = set(stairs) - {"start", "steps", "rise", "run", "width", "landing"}
        if unknown:
            raise ValueError(f"unknown stairs keys {sorted(unknown)} (keys: start, steps, rise, run, "
                             "width, landing)")
        terrain += stairs_terrain(friction=friction, **stairs)
    spec = ModelSpec(name="biped" if stairs is None else "biped_stairs", bodies=tuple(bodies),
                     joints=tuple(joints), terrain=terrain)
    validate_spec(spec)
    return spec


# The bundled files: the default biped, and the same in front of 8 steps.
BUNDLED = {
    "biped": {},
    "biped_stairs": {"stairs": {"start": 1.5, "steps": 8, "rise": 0.15, "run": 0.30}},
}


def _header(kwargs: dict) -> str:
    call = ", ".join(f"{k}={v!r}" for k, v in kwargs.items())
    extra = ""
    if "stairs" in kwargs:
        st = kwargs["stairs"]
        extra = (f"# In front of a staircase of {st['steps']} steps (rise {st['rise']} m, run {st['run']} m)\n"
                 f"# rising along +x from x = {st['start']} m, its top landing {STAIRS_LANDING} m deep\n"
                 "# (the steps are written as their terrain boxes).\n")
    return ("# The 14-DOF biped of DESIGN.md section 7 (H = 1.8 m, M = 85 kg, Winter's proportions),\n"
            "# standing at rest with its knees bent 0.1 rad, soles on the ground at z = 0, facing +x;\n"
            "# 8 contact points (heel and toe-tip corners), every joint actuated.\n"
            f"{extra}"
            "# Generated by newtonjax.models._biped as\n"
            f"#     biped_spec({call})\n"
            "# and written with newtonjax.dump_model_spec. Do not edit by hand; regenerate with\n"
            "#     python -m newtonjax.models._biped\n")


def write_bundled(folder=None) -> list[pathlib.Path]:
    """Write the bundled biped model files (default: next to this module).

    **Arguments:**

    - `folder`: where to write `biped.toml` and `biped_stairs.toml`.

    **Returns:** the paths written.
    """
    from .._dump import dumps_model_spec
    from .._output import atomic_path

    folder = pathlib.Path(__file__).parent if folder is None else pathlib.Path(folder)
    paths = []
    for name, kwargs in BUNDLED.items():
        path = folder / f"{name}.toml"
        with atomic_path(path, force=True) as tmp:  # regenerating them replaces them
            tmp.write_text(_header(kwargs) + "\n" + dumps_model_spec(biped_spec(**kwargs)), encoding="utf-8")
        paths.append(path)
    return paths


if __name__ == "__main__":
    for written in write_bundled():
        print(f"wrote {written}")
