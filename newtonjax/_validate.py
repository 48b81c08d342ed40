"""Checks that a `ModelSpec` describes a model that can be built, wherever it came from.

The loader (`_io`) checks the types of what a file says; these checks are on values, and
apply as much to specs written in Python. Every failure is a `ModelError` naming the
file (`spec.source`), the entry (`bodies[1] 'lower'`) and the field.
"""

from __future__ import annotations

import difflib
from typing import Callable

import numpy as np

from ._spec import (CONTACT_KINDS, JOINT_DOF, JOINT_KINDS, JOINT_N_AXES, SHAPE_KINDS, TOUCHDOWN_MODES,
                    ModelError, ModelSpec)
from ._terrain import contact_features

# Locates a field's line in the source text: (table, index, field) -> line or None.
LineFinder = Callable[[str | None, int | None, str | None], int | None]
# Makes the error for one entry: (message, field) -> ModelError.
ErrorFactory = Callable[..., ModelError]

# The fields a model file gives for each shape kind (besides `kind`).
SHAPE_FIELDS = {"box": ("size",), "sphere": ("radius",), "capsule": ("radius", "length"),
                "cylinder": ("radius", "length"), "mesh": ("file", "scale", "offset")}

_UNIT_TOL = 1e-9  # unit quaternions and axes, after the loader normalised them
_PERPENDICULAR_TOL = 1e-6  # |cos| between a universal joint's axes
_INERTIA_TOL = 1e-9  # relative, for symmetry and the triangle inequality


def entry_label(table: str, index: int, name) -> str:
    """How messages name an entry: `bodies[1] 'lower'` (or `bodies[1]` if it has no name)."""
    return f"{table}[{index}] '{name}'" if isinstance(name, str) else f"{table}[{index}]"


def suggest(name: str, choices) -> str:
    """A "; did you mean 'X'?" hint for a misspelt name, or '' when nothing is close."""
    close = difflib.get_close_matches(str(name), list(choices), n=1)
    return f"; did you mean '{close[0]}'?" if close else ""


def dof_count_message(kind: str, key: str, got: int) -> str:
    """The message for a per-degree-of-freedom list (`stiffness`, ...) of the wrong length."""
    dof = JOINT_DOF[kind]
    if dof == 0:
        return f"a {kind} joint has no degrees of freedom to give {key} to"
    plural = "s" if dof > 1 else ""
    return (f"a {kind} joint has {dof} degree{plural} of freedom, so {key} takes {dof} "
            f"value{plural}, got {got}")


def validate_spec(spec: ModelSpec) -> None:
    """Check a model spec (from a file or built in Python) before building it.

    **Arguments:**

    - `spec`: the `ModelSpec`.

    **Returns:** nothing; raises `ModelError` naming the entry and field of the first
    problem found. A valid spec has unit quaternions and unit joint axes (the loader
    normalises what files give).
    """
    validate_with_lines(spec, None)


def validate_with_lines(spec: ModelSpec, lines: LineFinder | None) -> None:
    """`validate_spec`, with line numbers in the messages when the source text is known."""

    def factory(table, index, name) -> ErrorFactory:
        entry = None if table is None else entry_label(table, index, name)

        def error(message, field=None):
            line = lines(table, index, field) if lines is not None else None
            return ModelError(message, file=spec.source, entry=entry, field=field, line=line)

        return error

    top = factory(None, None, None)
    if not isinstance(spec.name, str) or not spec.name:
        raise top("the model needs a non-empty name", "name")
    _check_vector(spec.gravity, 3, top, "gravity")
    _check_positive(spec.baumgarte_time, top, "baumgarte_time")
    if spec.touchdown not in TOUCHDOWN_MODES:
        raise top(f"touchdown must be one of {', '.join(repr(m) for m in TOUCHDOWN_MODES)}, not {spec.touchdown!r}",
                  "touchdown")
    if not spec.bodies:
        raise top("the model has no bodies; add at least one [[bodies]] entry", "bodies")
    body_names = _check_names(spec.bodies, "bodies", factory)
    if "world" in body_names:
        index = body_names.index("world")
        raise factory("bodies", index, "world")(
            "'world' is reserved for the fixed frame; rename the body", "name")
    for index, body in enumerate(spec.bodies):
        check_body(body, factory("bodies", index, body.name))
    _check_names(spec.joints, "joints", factory)
    for index, joint in enumerate(spec.joints):
        _check_joint(joint, body_names, factory("joints", index, joint.name))
    _check_names(spec.springs, "springs", factory)
    for index, spring in enumerate(spec.springs):
        _check_spring(spring, body_names, factory("springs", index, spring.name))
    _check_names(spec.terrain, "terrain", factory)
    for index, item in enumerate(spec.terrain):
        check_terrain(item, factory("terrain", index, item.name))
    _check_contact_exclude(spec.contact_exclude, body_names, top)
    _check_max_contacts(spec, top)


def _check_names(items, table, factory) -> list[str]:
    seen = {}
    for index, item in enumerate(items):
        error = factory(table, index, item.name)
        if not isinstance(item.name, str) or not item.name:
            raise error("needs a non-empty name", "name")
        if item.name in seen:
            raise error(f"duplicate name '{item.name}' (also {table}[{seen[item.name]}])",
                        "name")
        seen[item.name] = index
    return list(seen)


def _as_array(value, shape, error, field, what):
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise error(f"must be {what}, got {value!r}", field) from None
    if array.shape != shape:
        raise error(f"must be {what}, got shape {array.shape}", field)
    if not np.all(np.isfinite(array)):
        raise error(f"must be finite, got {array.tolist()}", field)
    return array


def _check_vector(value, n, error, field):
    return _as_array(value, (n,), error, field, f"{n} numbers")


def _check_positive(value, error, field, strict=True):
    ok = isinstance(value, (int, float, np.floating)) and not isinstance(value, bool)
    if not ok or not np.isfinite(value) or value < 0 or (strict and value == 0):
        bound = "a positive" if strict else "a non-negative"
        raise error(f"must be {bound} finite number, got {value!r}", field)


def check_shape(shape, error: ErrorFactory) -> None:
    """Check one `ShapeSpec`'s kind and dimensions (fields named `shape.*`)."""
    if shape.kind not in SHAPE_KINDS:
        raise error(f"unsupported shape kind '{shape.kind}'{suggest(shape.kind, SHAPE_KINDS)}"
                    f" (supported: {', '.join(SHAPE_KINDS)})", "shape.kind")
    if shape.kind == "box":
        size = _check_vector(shape.size, 3, error, "shape.size")
        if np.any(size <= 0):
            raise error(f"box edge lengths must be positive, got {size.tolist()}", "shape.size")
    if shape.kind in ("sphere", "capsule", "cylinder"):
        _check_positive(shape.radius, error, "shape.radius")
    if shape.kind in ("capsule", "cylinder"):
        # A capsule of zero cylindrical length is a sphere: legal; a cylinder is not.
        _check_positive(shape.length, error, "shape.length", strict=shape.kind == "cylinder")
    offset = _check_vector(shape.offset, 3, error, "shape.offset")
    if shape.kind == "mesh":
        if not isinstance(shape.file, str) or not shape.file:
            raise error("a mesh shape needs a file", "shape.file")
        _check_positive(shape.scale, error, "shape.scale")
    elif np.any(offset != 0):
        raise error("only mesh shapes take an offset (primitives are centred on the COM)",
                    "shape.offset")


def check_body(body, error: ErrorFactory) -> None:
    """Check one `BodySpec`'s values: shape, mass, inertia and initial state."""
    if body.shape is not None:
        check_shape(body.shape, error)
    if body.density is not None:
        _check_positive(body.density, error, "density")
    _check_positive(body.mass, error, "mass")
    inertia = _as_array(body.inertia, (3, 3), error, "inertia", "a 3x3 matrix")
    scale = np.max(np.abs(inertia))
    if np.max(np.abs(inertia - inertia.T)) > _INERTIA_TOL * scale:
        raise error(f"inertia must be symmetric, got {inertia.tolist()}", "inertia")
    moments = np.linalg.eigvalsh(inertia)
    if moments[0] <= 0:
        raise error(f"inertia must be positive definite; its principal moments are "
                    f"{moments.tolist()}", "inertia")
    # No rigid mass distribution has one principal moment above the sum of the others.
    if moments[0] + moments[1] < moments[2] - _INERTIA_TOL * np.sum(moments):
        raise error(f"principal moments {moments.tolist()} violate the triangle inequality "
                    "(I1 + I2 >= I3): no rigid body has them; check units and axes",
                    "inertia")
    _check_vector(body.position, 3, error, "position")
    _check_vector(body.velocity, 3, error, "velocity")
    _check_vector(body.angular_velocity, 3, error, "angular_velocity")
    _check_body_contact(body, error)
    _check_unit(body.orientation, 4, error, "orientation", "orientation quaternion (w, x, y, z) has zero norm",
                "orientation must be a unit quaternion")


def _check_unit(value, n, error, field, zero_message, unit_message):
    """An n-vector of unit length (a quaternion, a normal): the loader normalises file
    values, so a non-unit one here comes from a spec built in Python."""
    vec = _check_vector(value, n, error, field)
    norm = np.linalg.norm(vec)
    if norm == 0:
        raise error(zero_message, field)
    if abs(norm - 1.0) > _UNIT_TOL:
        raise error(f"{unit_message}, got norm {norm:.12g}; normalise it", field)
    return vec


def _check_body_ref(name, body_names, error, field, allow_world=True):
    if name == "world" and allow_world:
        return
    if name not in body_names:
        known = ", ".join(body_names)
        choices = body_names + (["world"] if allow_world else [])
        raise error(f"unknown body '{name}'{suggest(name, choices)} (bodies: {known}"
                    f"{', or world' if allow_world else ''})", field)


def _check_joint(joint, body_names, error: ErrorFactory) -> None:
    if joint.kind not in JOINT_KINDS:
        raise error(f"unsupported joint kind '{joint.kind}'{suggest(joint.kind, JOINT_KINDS)}"
                    f" (supported: {', '.join(JOINT_KINDS)})", "kind")
    _check_body_ref(joint.parent, body_names, error, "parent")
    if joint.child == "world":
        raise error("the child must be a body; make 'world' the parent instead", "child")
    _check_body_ref(joint.child, body_names, error, "child", allow_world=False)
    if joint.parent == joint.child:
        raise error(f"joint connects body '{joint.child}' to itself", "child")
    _check_vector(joint.anchor, 3, error, "anchor")
    n_axes = JOINT_N_AXES[joint.kind]
    field = "axes" if n_axes == 2 else "axis"
    if len(joint.axes) != n_axes:
        raise error(f"a {joint.kind} joint takes {n_axes} axes, got {len(joint.axes)}",
                    field if n_axes else "axis")
    axes = [_check_unit(axis, 3, error, field, "joint axis is zero", "joint axis must be a unit vector")
            for axis in joint.axes]
    if n_axes == 2 and abs(np.dot(axes[0], axes[1])) > _PERPENDICULAR_TOL:
        raise error(f"a universal joint's axes must be perpendicular; their cosine is "
                    f"{np.dot(axes[0], axes[1]):.6g}", field)
    if not isinstance(joint.actuated, (bool, np.bool_)):
        raise error(f"must be true or false, got {joint.actuated!r}", "actuated")
    dof = JOINT_DOF[joint.kind]
    for name in ("stiffness", "damping", "rest"):
        values = getattr(joint, name)
        if len(values) not in (0, dof):
            raise error(dof_count_message(joint.kind, name, len(values)), name)
        for value in values:
            if name == "rest":
                _check_vector([value], 1, error, name)
            else:
                _check_positive(value, error, name, strict=False)


def _check_spring(spring, body_names, error: ErrorFactory) -> None:
    _check_body_ref(spring.body_a, body_names, error, "body_a")
    _check_body_ref(spring.body_b, body_names, error, "body_b")
    if spring.body_a == spring.body_b:
        raise error(f"spring connects '{spring.body_a}' to itself: it exerts no net force",
                    "body_b")
    _check_vector(spring.point_a, 3, error, "point_a")
    _check_vector(spring.point_b, 3, error, "point_b")
    _check_positive(spring.stiffness, error, "stiffness", strict=False)
    _check_positive(spring.damping, error, "damping", strict=False)
    _check_positive(spring.rest_length, error, "rest_length", strict=False)


def _check_surface(item, error: ErrorFactory) -> None:
    """Friction (>= 0) and restitution (in [0, 1]) of a surface or a body; None: not given."""
    if item.friction is not None:
        _check_positive(item.friction, error, "friction", strict=False)
    value = item.restitution
    if value is not None:
        number = isinstance(value, (int, float, np.floating)) and not isinstance(value, bool)
        if not number or not 0.0 <= value <= 1.0:  # NaN fails this too
            raise error(f"restitution must lie in [0, 1] (0: plastic, 1: elastic), got "
                        f"{value!r}", "restitution")


def _check_body_contact(body, error: ErrorFactory) -> None:
    if body.contact is not None and body.contact not in CONTACT_KINDS:
        raise error(f"unsupported contact '{body.contact}'{suggest(body.contact, CONTACT_KINDS)}"
                    " (supported: \"shape\"; for explicit points use contact_points)",
                    "contact")
    if body.contact == "shape" and body.shape is None:
        raise error('contact = "shape" takes the contact geometry from the shape, but the '
                    "body has none; add a shape, or give contact_points instead", "contact")
    if body.contact_points is not None:
        points = np.asarray(body.contact_points, dtype=float) if _is_numeric(
            body.contact_points) else None
        if points is None or points.ndim != 2 or points.shape[1:] != (3,) or len(points) == 0:
            got = "not numbers" if points is None else f"shape {points.shape}"
            raise error(f"contact_points must be a (k, 3) array of body points, k >= 1, got "
                        f"{got}", "contact_points")
        if not np.all(np.isfinite(points)):
            raise error("contact_points must be finite", "contact_points")
    has_contact = body.contact is not None or body.contact_points is not None
    for name in ("friction", "restitution"):
        if getattr(body, name) is not None and not has_contact:
            raise error(f"the body gives a {name} but has no contact geometry; add "
                        'contact = "shape" or contact_points', name)
    _check_surface(body, error)


def _is_numeric(value) -> bool:
    try:
        np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return True


def check_terrain(item, error: ErrorFactory) -> None:
    """Check one `TerrainSpec`: kind, geometry (unit plane normal, positive box size), surface."""
    if item.kind not in ("plane", "box"):
        hint = (" (staircases are expanded into boxes when a file is read; give the boxes)"
                if item.kind == "stairs" else suggest(item.kind, ("plane", "box")))
        raise error(f"unsupported terrain kind '{item.kind}'{hint}", "kind")
    if item.group is not None and not isinstance(item.group, str):
        raise error(f"must be a string, got {item.group!r}", "group")
    if item.kind == "plane":
        _check_unit(item.normal, 3, error, "normal", "plane normal is zero; give the direction the plane faces",
                    "plane normal must be a unit vector")
        _check_vector([item.offset], 1, error, "offset")
    else:
        _check_vector(item.center, 3, error, "center")
        size = _check_vector(item.size, 3, error, "size")
        if np.any(size <= 0):
            raise error(f"box edge lengths must be positive, got {size.tolist()}", "size")
    for name in ("friction", "restitution"):
        if getattr(item, name) is None:  # unlike a body's, a surface's are not optional
            raise error(f"a terrain surface needs a {name}", name)
    _check_surface(item, error)


def _check_contact_exclude(pairs, body_names, error: ErrorFactory) -> None:
    for pair in pairs:
        if len(pair) != 2:
            raise error(f"each excluded pair names two bodies, got {list(pair)!r}",
                        "contact_exclude")
        for name in pair:
            if name not in body_names:
                hint = (" (terrain contact cannot be excluded)" if name == "world"
                        else suggest(name, body_names))
                raise error(f"unknown body '{name}'{hint} (bodies: {', '.join(body_names)})",
                            "contact_exclude")
        if pair[0] == pair[1]:
            raise error(f"pair excludes body '{pair[0]}' from itself", "contact_exclude")


def _check_max_contacts(spec: ModelSpec, error: ErrorFactory) -> None:
    if spec.max_contacts is None:
        return
    value = spec.max_contacts
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) \
            or value < 0:
        raise error(f"must be a non-negative integer, got {value!r}", "max_contacts")
    features = contact_features(spec)
    needed = len(features)
    if value < needed:
        per_body = {}
        for index in features.body:
            per_body[spec.bodies[index].name] = per_body.get(spec.bodies[index].name, 0) + 1
        detail = ", ".join(f"{name}: {n}" for name, n in per_body.items())
        raise error(f"{value} contact slots are too few: the model has {needed} contact "
                    f"features ({detail}), so it needs max_contacts >= {needed}",
                    "max_contacts")
