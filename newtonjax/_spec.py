"""Plain-Python description of a model: what a model file says, validated.

This is the paper's "definition module": model files (or Python code) become these
specs, and `newtonjax._model.build_model` turns a spec into the array-valued `Model`
the simulator runs. Specs are numpy, not JAX: they are read once, before tracing.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

JOINT_KINDS = ("spherical", "revolute", "universal", "prismatic", "fixed")
SHAPE_KINDS = ("box", "sphere", "capsule", "cylinder", "mesh")
# What a [[terrain]] entry may be; a staircase is expanded into boxes when it is read.
TERRAIN_KINDS = ("plane", "box", "stairs")
# Where a body's contact geometry can come from besides explicit points.
CONTACT_KINDS = ("shape",)
# After a touch-down's impact, a contact step is finished from there, or ends there (`contact_step`).
TOUCHDOWN_MODES = ("finish", "end")

# Degrees of freedom of each joint kind (DESIGN.md section 2).
JOINT_DOF = {"spherical": 3, "revolute": 1, "universal": 2, "prismatic": 1, "fixed": 0}
# How many axes a joint entry takes in its file (`axis` for one, `axes` for two).
JOINT_N_AXES = {"spherical": 0, "revolute": 1, "universal": 2, "prismatic": 1, "fixed": 0}


class ModelError(ValueError):
    """A model (file or Python spec) that cannot be built: names the file, entry and field."""

    def __init__(self, message: str, *, file: str | None = None, entry: str | None = None,
                 field: str | None = None, line: int | None = None):
        self.file, self.entry, self.field, self.line = file, entry, field, line
        where = []
        if file is not None:
            where.append(f"{file}:{line}" if line is not None else str(file))
        if entry is not None:
            where.append(entry)
        if field is not None:
            where.append(f"field '{field}'")
        prefix = ", ".join(where)
        super().__init__(f"{prefix}: {message}" if prefix else message)


@dataclasses.dataclass(frozen=True)
class ShapeSpec:
    """Geometry of a body, in body coordinates centred on its centre of mass.

    `box`: `size` = full edge lengths (x, y, z). `sphere`: `radius`. `capsule` and
    `cylinder`: `radius` and `length` (length of the cylindrical part, along body z).
    `mesh`: `file` (absolute path once loaded), `scale`; `offset` is the mesh point that
    sits at the body's centre of mass (the mesh's own COM when mass properties come from it).
    """

    kind: Literal["box", "sphere", "capsule", "cylinder", "mesh"]
    size: tuple[float, float, float] | None = None
    radius: float | None = None
    length: float | None = None
    file: str | None = None
    scale: float = 1.0
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclasses.dataclass(frozen=True)
class BodySpec:
    """A rigid body: mass, inertia about its COM (body axes), its state at t = 0 (COM
    position, wxyz orientation, velocity, world angular velocity), an optional shape,
    and its contact geometry and surface (a `[[bodies]]` entry of a model file)."""

    name: str
    mass: float
    inertia: np.ndarray  # (3, 3) about the COM, body axes
    position: np.ndarray  # (3,) COM, world, t = 0
    orientation: np.ndarray = dataclasses.field(default_factory=lambda: np.array([1.0, 0, 0, 0]))
    velocity: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    angular_velocity: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    shape: ShapeSpec | None = None
    density: float | None = None
    # Contact geometry: "shape" takes it from the shape (sphere, capsule ends, box corners,
    # ...), `contact_points` adds explicit (k, 3) points in body coordinates about the COM.
    contact: str | None = None
    contact_points: np.ndarray | None = None
    # None: take the surface's. Given: restitution replaces the surface's, friction is the
    # smaller of the body's and the surface's.
    restitution: float | None = None
    friction: float | None = None


@dataclasses.dataclass(frozen=True)
class JointSpec:
    """A joint between `parent` ("world" or a body) and `child`.

    `axes` holds the joint's axes in world coordinates at t = 0: one for revolute and
    prismatic, two (perpendicular) for universal (first fixed in the parent, second in the
    child), none otherwise. `stiffness`, `damping` and `rest` give the passive
    spring-damper law per degree of freedom (rest angles in radians, rest offsets in m;
    a spherical joint's spring acts on the rotation vector).
    """

    name: str
    kind: Literal["spherical", "revolute", "universal", "prismatic", "fixed"]
    parent: str
    child: str
    anchor: np.ndarray  # (3,) world, t = 0
    axes: tuple[np.ndarray, ...] = ()
    actuated: bool = False
    stiffness: tuple[float, ...] = ()
    damping: tuple[float, ...] = ()
    rest: tuple[float, ...] = ()


@dataclasses.dataclass(frozen=True)
class SpringSpec:
    """A spring-damper force element between two body points (body coordinates).

    `body_a`/`body_b` may be "world" (then the point is in world coordinates).
    Force magnitude along the line: stiffness * (length - rest_length) + damping * rate.
    """

    name: str
    body_a: str
    point_a: np.ndarray
    body_b: str
    point_b: np.ndarray
    stiffness: float
    damping: float = 0.0
    rest_length: float = 0.0


@dataclasses.dataclass(frozen=True)
class TerrainSpec:
    """One fixed terrain primitive (DESIGN.md section 5), in world coordinates.

    `plane`: the half-space below `normal . x = offset` (`normal` a unit vector, so
    `offset` is the plane's signed distance from the origin). `box`: an axis-aligned
    solid box with `center` and full edge lengths `size`. `group` names the [[terrain]]
    entry a primitive came from when one entry made several (the steps of a staircase).
    """

    name: str
    kind: Literal["plane", "box"]
    normal: np.ndarray | None = None
    offset: float = 0.0
    center: np.ndarray | None = None
    size: np.ndarray | None = None
    friction: float = 0.8
    restitution: float = 0.0
    group: str | None = None


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """A whole model as a model file describes it: bodies, joints, springs, gravity, the
    Baumgarte time, terrain and contact settings; `build_model` turns it into a `Model`."""

    name: str
    bodies: tuple[BodySpec, ...]
    joints: tuple[JointSpec, ...] = ()
    springs: tuple[SpringSpec, ...] = ()
    gravity: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.0, 0.0, -9.81]))
    # Baumgarte time constant for joint drift (DESIGN.md section 2), seconds.
    baumgarte_time: float = 0.01
    terrain: tuple[TerrainSpec, ...] = ()
    # Body pairs without body-body contact; bodies joined by a joint never collide.
    contact_exclude: tuple[tuple[str, str], ...] = ()
    # Contact slots, fixed at build time; None: one per contact feature.
    max_contacts: int | None = None
    # What a step does after a touch-down's impact (`TOUCHDOWN_MODES`, `contact_step`):
    # "finish" the step from there, or "end" it there and lengthen the next one.
    touchdown: str = "finish"
    source: str | None = None  # file the spec was read from, for error messages
