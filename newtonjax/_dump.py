"""Writing a `ModelSpec` as a model file: a small TOML emitter for exactly what a spec holds."""

from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np

from ._spec import ModelSpec, ShapeSpec
from ._validate import SHAPE_FIELDS


def _toml(value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)  # JSON strings are valid TOML basic strings
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + " }"
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(float(value))  # repr round-trips a float exactly


def _shape_table(shape: ShapeSpec) -> dict:
    table = {"kind": shape.kind}
    for key in SHAPE_FIELDS[shape.kind]:
        value = getattr(shape, key)
        table[key] = str(pathlib.Path(value).absolute()) if key == "file" else value
    return table


def dumps_model_spec(spec: ModelSpec) -> str:
    """Write a model as TOML that `loads_model_spec` reads back to an equal spec.

    **Arguments:**

    - `spec`: the `ModelSpec`.

    **Returns:** the TOML text (inertias as 3x3 arrays, mesh paths absolute).
    """
    out = [f"# Model '{spec.name}', written by newtonjax.", ""]

    def put(key, value):
        out.append(f"{key} = {_toml(value)}")

    put("name", spec.name)
    put("gravity", spec.gravity)
    put("baumgarte_time", spec.baumgarte_time)
    if spec.touchdown != "finish":
        put("touchdown", spec.touchdown)
    if spec.max_contacts is not None:
        out.append(f"max_contacts = {int(spec.max_contacts)}")  # an integer, not a float
    if spec.contact_exclude:
        put("contact_exclude", [list(pair) for pair in spec.contact_exclude])
    for body in spec.bodies:
        out += ["", "[[bodies]]"]
        put("name", body.name)
        put("mass", body.mass)
        put("inertia", np.asarray(body.inertia))
        for key in ("position", "orientation", "velocity", "angular_velocity"):
            put(key, getattr(body, key))
        if body.shape is not None:
            put("shape", _shape_table(body.shape))
        if body.density is not None:
            put("density", body.density)
        for key in ("contact", "contact_points", "restitution", "friction"):
            if getattr(body, key) is not None:
                put(key, getattr(body, key))
    for joint in spec.joints:
        out += ["", "[[joints]]"]
        for key in ("name", "kind", "parent", "child", "anchor"):
            put(key, getattr(joint, key))
        if len(joint.axes) == 1:
            put("axis", joint.axes[0])
        elif len(joint.axes) == 2:
            put("axes", joint.axes)
        put("actuated", joint.actuated)
        for key in ("stiffness", "damping", "rest"):
            if getattr(joint, key):
                put(key, getattr(joint, key))
    for spring in spec.springs:
        out += ["", "[[springs]]"]
        for field in dataclasses.fields(spring):
            put(field.name, getattr(spring, field.name))
    # A staircase goes back as its boxes, each keeping the staircase's name as `group`.
    for item in spec.terrain:
        out += ["", "[[terrain]]"]
        put("name", item.name)
        put("kind", item.kind)
        keys = ("normal", "offset") if item.kind == "plane" else ("center", "size")
        for key in keys + ("friction", "restitution"):
            put(key, getattr(item, key))
        if item.group is not None:
            put("group", item.group)
    return "\n".join(out) + "\n"
