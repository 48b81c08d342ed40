"""Model files: TOML to `ModelSpec` (writing back is in `_dump`, re-exported here).

The format is shown by `newtonjax/models/*.toml`. Reading checks the structure (keys,
types, counts) here and the values in `_validate`; every error names the file, the line
where it can be found, the entry (`bodies[1] 'lower'`) and the field.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import re
import tomllib

import numpy as np

from ._dump import dumps_model_spec
from ._mass import load_mesh, mesh_mass_properties, shape_mass_properties
from ._spec import (JOINT_DOF, JOINT_N_AXES, SHAPE_KINDS, TERRAIN_KINDS, BodySpec, JointSpec,
                    ModelError, ModelSpec, ShapeSpec, SpringSpec, TerrainSpec)
from ._validate import (SHAPE_FIELDS, check_shape, check_terrain, dof_count_message,
                        entry_label, suggest, validate_spec, validate_with_lines)

__all__ = ["load_model_spec", "loads_model_spec", "dump_model_spec", "dumps_model_spec",
           "validate_spec", "DEFAULT_DENSITY"]

DEFAULT_DENSITY = 1000.0  # kg/m^3, water: the density of a body that gives none
_REQUIRED = object()

_TOP_KEYS = ("name", "gravity", "baumgarte_time", "touchdown", "max_contacts", "contact_exclude", "bodies",
             "joints", "springs", "terrain")
_BODY_KEYS = ("name", "mass", "inertia", "position", "orientation", "velocity",
              "angular_velocity", "shape", "density", "contact", "contact_points",
              "restitution", "friction")
_SURFACE_KEYS = ("name", "kind", "friction", "restitution")
_TERRAIN_KEYS = {
    "plane": _SURFACE_KEYS + ("normal", "offset", "group"),
    "box": _SURFACE_KEYS + ("center", "size", "group"),
    "stairs": _SURFACE_KEYS + ("start", "rise", "run", "count", "width", "landing", "base",
                               "center_y"),
}
_JOINT_KEYS = ("name", "kind", "parent", "child", "anchor", "axis", "axes", "actuated",
               "stiffness", "damping", "rest")
_SPRING_KEYS = ("name", "body_a", "point_a", "body_b", "point_b", "stiffness", "damping",
                "rest_length")


class _Lines:
    """Best-effort line of a field in the TOML text, for error messages (tomllib gives none)."""

    _ANY_HEADER = re.compile(r"^\s*\[\[?\s*[\w.\-\"' ]+\]\]?\s*(#.*)?$")

    def __init__(self, text: str):
        self.lines = text.splitlines()

    def __call__(self, table, index, field):
        start = 0
        if table is not None:
            header = re.compile(rf"^\s*\[\[\s*{re.escape(table)}\s*\]\]")
            starts = [n for n, line in enumerate(self.lines) if header.match(line)]
            if index is None or index >= len(starts):
                return None
            start = starts[index] + 1
        key = re.compile(rf"^\s*{re.escape(field.split('.')[0])}\s*=") if field else None
        for n in range(start, len(self.lines)):
            if self._ANY_HEADER.match(self.lines[n]):
                break
            if key is not None and key.match(self.lines[n]):
                return n + 1
        return start if table is not None else None  # the entry's header line


def _describe(value) -> str:
    kinds = {bool: "a boolean", int: "an integer", float: "a float", str: "a string",
             dict: "a table", list: "an array"}
    return f"{kinds.get(type(value), type(value).__name__)} ({value!r})"


class _Table:
    """One TOML table being read, with what its error messages need."""

    def __init__(self, data, file, lines, table=None, index=None, prefix=""):
        self.data, self.file, self.lines = data, file, lines
        self.table, self.index, self.prefix = table, index, prefix
        self.entry = None if table is None else entry_label(table, index, data.get("name"))

    def error(self, message, field=None) -> ModelError:
        field = None if field is None else self.prefix + field
        return ModelError(message, file=self.file, entry=self.entry, field=field,
                          line=self.lines(self.table, self.index, field))

    def check_keys(self, allowed, required=()):
        for key in self.data:
            if key not in allowed:
                hint = suggest(key, allowed) or f" (allowed: {', '.join(allowed)})"
                raise self.error(f"unknown key '{key}'{hint}", key)
        for key in required:
            if key not in self.data:
                raise self.error(f"missing required field '{self.prefix}{key}'", key)

    def get(self, key, default, check):
        if key not in self.data:
            if default is _REQUIRED:
                raise self.error(f"missing required field '{self.prefix}{key}'", key)
            return default
        return check(self.data[key], key)

    def parse_number(self, value, key):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(f"expected a number, got {_describe(value)}", key)
        if not math.isfinite(value):
            raise self.error(f"expected a finite number, got {value}", key)
        return float(value)

    def _array(self, value, key, n):
        if not isinstance(value, list) or len(value) != n:
            raise self.error(f"expected an array of {n} numbers, got {_describe(value)}", key)
        return np.array([self.parse_number(x, key) for x in value])

    def _typed(self, key, default, kind, what):
        def check(value, key):
            if not isinstance(value, kind):
                raise self.error(f"expected {what}, got {_describe(value)}", key)
            return value
        return self.get(key, default, check)

    def number(self, key, default=_REQUIRED):
        return self.get(key, default, self.parse_number)

    def string(self, key, default=_REQUIRED):
        return self._typed(key, default, str, "a string")

    def boolean(self, key, default=_REQUIRED):
        return self._typed(key, default, bool, "true or false")

    def integer(self, key, default=_REQUIRED):
        def check(value, key):
            if isinstance(value, bool) or not isinstance(value, int):
                raise self.error(f"expected an integer, got {_describe(value)}", key)
            return value
        return self.get(key, default, check)

    def vector(self, key, n, default=_REQUIRED):
        return self.get(key, default, lambda value, key: self._array(value, key, n))

    def matrix(self, key, n_rows, default=_REQUIRED):
        """`n_rows` arrays of 3 numbers (a universal joint's axes, a 3x3 inertia)."""
        def check(value, key):
            if not isinstance(value, list) or len(value) != n_rows:
                raise self.error(f"expected {n_rows} arrays of 3 numbers, got "
                                 f"{_describe(value)}", key)
            return tuple(self._array(row, key, 3) for row in value)
        return self.get(key, default, check)

    def points(self, key, default=_REQUIRED):
        """A (k, 3) array of points, k >= 1."""
        def check(value, key):
            if not isinstance(value, list) or not value:
                raise self.error(f"expected an array of points [[x, y, z], ...], got "
                                 f"{_describe(value)}", key)
            return np.array([self._array(row, key, 3) for row in value]).reshape(-1, 3)
        return self.get(key, default, check)

    def subtable(self, key, prefix):
        """The inline table at `key`, reporting errors as this entry's `prefix.*` fields."""
        sub = _Table(self.data[key], self.file, self.lines, self.table, self.index, prefix)
        sub.entry = self.entry
        return sub

    def tables(self, key):
        value = self.data.get(key, [])
        if not isinstance(value, list) or not all(isinstance(t, dict) for t in value):
            raise self.error(f"expected an array of tables ([[{key}]]), got {_describe(value)}",
                             key)
        return [_Table(t, self.file, self.lines, key, i) for i, t in enumerate(value)]


def _unit(vector):
    # Zero stays zero, for `validate_spec` to report with its field.
    norm = np.linalg.norm(vector)
    return vector / norm if norm > 0 else vector


def _read_shape(t: _Table, base_dir: pathlib.Path):
    value = t.data["shape"]
    if not isinstance(value, dict):
        raise t.error(f"expected a table like {{ kind = \"box\", size = [...] }}, got "
                      f"{_describe(value)}", "shape")
    s = t.subtable("shape", prefix="shape.")
    kind = s.string("kind")
    if kind not in SHAPE_KINDS:
        raise s.error(f"unsupported shape kind '{kind}'{suggest(kind, SHAPE_KINDS)} "
                      f"(supported: {', '.join(SHAPE_KINDS)})", "kind")
    allowed = ("kind",) + SHAPE_FIELDS[kind]
    for key in value:
        if key not in allowed and any(key in keys for keys in SHAPE_FIELDS.values()):
            raise s.error(f"a {kind} shape takes no '{key}' (its keys: {', '.join(allowed)})",
                          key)
    s.check_keys(allowed)
    fields = {}
    if kind == "box":
        fields["size"] = tuple(s.vector("size", 3).tolist())
    if kind in ("sphere", "capsule", "cylinder"):
        fields["radius"] = s.number("radius")
    if kind in ("capsule", "cylinder"):
        fields["length"] = s.number("length")
    offset_given = "offset" in value
    if kind == "mesh":
        fields["file"] = str((base_dir / s.string("file")).resolve())
        fields["scale"] = s.number("scale", 1.0)
        fields["offset"] = tuple(s.vector("offset", 3, np.zeros(3)).tolist())
    shape = ShapeSpec(kind=kind, **fields)
    check_shape(shape, t.error)
    return shape, offset_given


def dump_model_spec(spec: ModelSpec, path, *, force: bool = False) -> pathlib.Path:
    """Write a model file (see `dumps_model_spec`), whole or not at all.

    **Arguments:**

    - `spec`: the `ModelSpec`.
    - `path`: the `.toml` file to write (a temporary file beside it, then renamed).
    - `force`: overwrite an existing file (otherwise `OutputExistsError`).

    **Returns:** the path.
    """
    from ._output import atomic_path

    with atomic_path(path, force) as tmp:
        tmp.write_text(dumps_model_spec(spec), encoding="utf-8")
    return pathlib.Path(path)


def _check_mesh_file(file: str) -> None:
    """What makes a mesh file unusable before trimesh tries it: a folder, no permission to
    read it, a format trimesh does not know."""
    import os

    import trimesh

    path = pathlib.Path(file)
    if path.is_dir():
        raise ModelError(f"mesh file '{path}' is a folder, not a mesh file")
    if path.exists() and not os.access(path, os.R_OK):
        raise ModelError(f"mesh file '{path}' cannot be read (permission denied)")
    formats = sorted(trimesh.available_formats())
    if path.exists() and path.suffix.lower().lstrip(".") not in formats:
        shown = ", ".join(f for f in ("stl", "obj", "ply", "off", "glb", "gltf") if f in formats)
        raise ModelError(f"mesh file '{path}' has an unsupported format '{path.suffix or '(no suffix)'}' "
                         f"(supported: {shown}, ...)")


def _inertia(t: _Table):
    value = t.data["inertia"]
    if isinstance(value, list) and len(value) == 3 and all(isinstance(x, list) for x in value):
        return np.array(t.matrix("inertia", 3))
    if isinstance(value, list) and len(value) == 3:
        return np.diag(t.vector("inertia", 3))
    raise t.error("expected 3 principal moments or a 3x3 array, got "
                  f"{_describe(value)}", "inertia")


def _read_body(t: _Table, base_dir: pathlib.Path) -> BodySpec:
    t.check_keys(_BODY_KEYS, required=("name", "position"))
    name = t.string("name")
    shape, offset_given = _read_shape(t, base_dir) if "shape" in t.data else (None, False)
    density = t.number("density", None)
    mass = t.number("mass", None)
    inertia = _inertia(t) if "inertia" in t.data else None
    need_mass = mass is None or inertia is None
    if need_mass and shape is None:
        missing = "mass" if mass is None else "inertia"
        raise t.error(f"missing '{missing}': give mass and inertia, or a shape (and density) "
                      "to compute them from", missing)
    if density is not None and density <= 0:
        raise t.error(f"must be a positive number, got {density}", "density")
    rho = DEFAULT_DENSITY if density is None else density
    props = None
    try:
        if shape is not None and shape.kind == "mesh":
            _check_mesh_file(shape.file)
            mesh = load_mesh(shape.file, shape.scale)  # fails early on an unreadable file
            if need_mass or not offset_given:
                props = mesh_mass_properties(mesh, rho, f"mesh file '{shape.file}'")
                if not offset_given:
                    shape = dataclasses.replace(shape, offset=tuple(props[2].tolist()))
        elif need_mass:
            props = shape_mass_properties(shape, rho)
    except ModelError as err:
        raise t.error(str(err), "shape.file") from None
    if need_mass:
        shape_mass, shape_inertia, _ = props
        if mass is None:
            mass = shape_mass
        if inertia is None:
            # The shape fixes how the mass is distributed; the given mass, how much there is.
            inertia = shape_inertia * (mass / shape_mass)
    return BodySpec(
        name=name, mass=mass, inertia=inertia, position=t.vector("position", 3),
        orientation=_unit(t.vector("orientation", 4, np.array([1.0, 0.0, 0.0, 0.0]))),
        velocity=t.vector("velocity", 3, np.zeros(3)),
        angular_velocity=t.vector("angular_velocity", 3, np.zeros(3)),
        shape=shape, density=density, contact=t.string("contact", None),
        contact_points=t.points("contact_points", None),
        restitution=t.number("restitution", None), friction=t.number("friction", None))


def _per_dof(t: _Table, key: str, kind: str) -> tuple[float, ...]:
    if key not in t.data:
        return ()
    dof, value = JOINT_DOF[kind], t.data[key]
    if isinstance(value, list):
        if len(value) != dof:
            raise t.error(dof_count_message(kind, key, len(value)), key)
        return tuple(t.parse_number(x, key) for x in value)
    if dof == 0:
        raise t.error(dof_count_message(kind, key, 1), key)
    return (t.parse_number(value, key),) * dof  # one value for every degree of freedom


def _read_joint(t: _Table) -> JointSpec:
    t.check_keys(_JOINT_KEYS, required=("name", "kind", "parent", "child", "anchor"))
    kind = t.string("kind")
    if kind not in JOINT_DOF:
        raise t.error(f"unsupported joint kind '{kind}'{suggest(kind, JOINT_DOF)} "
                      f"(supported: {', '.join(JOINT_DOF)})", "kind")
    n_axes = JOINT_N_AXES[kind]
    wanted = {0: (), 1: ("axis",), 2: ("axes",)}[n_axes]
    for key in ("axis", "axes"):
        if key in t.data and key not in wanted:
            use = f"; use '{wanted[0]}'" if wanted else ""
            raise t.error(f"a {kind} joint takes no '{key}'{use}", key)
        if key in wanted and key not in t.data:
            raise t.error(f"missing required field '{key}' for a {kind} joint", key)
    if n_axes == 1:
        axes = (_unit(t.vector("axis", 3)),)
    elif n_axes == 2:
        axes = tuple(_unit(a) for a in t.matrix("axes", 2))
    else:
        axes = ()
    return JointSpec(
        name=t.string("name"), kind=kind, parent=t.string("parent"), child=t.string("child"),
        anchor=t.vector("anchor", 3), axes=axes, actuated=t.boolean("actuated", False),
        stiffness=_per_dof(t, "stiffness", kind), damping=_per_dof(t, "damping", kind),
        rest=_per_dof(t, "rest", kind))


def _read_spring(t: _Table) -> SpringSpec:
    t.check_keys(_SPRING_KEYS, required=("name", "body_a", "point_a", "body_b", "point_b",
                                         "stiffness"))
    return SpringSpec(
        name=t.string("name"), body_a=t.string("body_a"), point_a=t.vector("point_a", 3),
        body_b=t.string("body_b"), point_b=t.vector("point_b", 3),
        stiffness=t.number("stiffness"), damping=t.number("damping", 0.0),
        rest_length=t.number("rest_length", 0.0))


def _read_stairs(t: _Table, name: str) -> list[TerrainSpec]:
    """A staircase as its boxes: step k is (k + 1) * rise high and `run` deep, rising along +x."""
    count = t.integer("count")
    if count < 1:
        raise t.error(f"a staircase needs at least one step, got count = {count}", "count")
    sizes = {}
    for key in ("rise", "run", "width", "landing"):
        sizes[key] = t.number(key, sizes["run"] if key == "landing" else _REQUIRED)
        if sizes[key] <= 0:
            raise t.error(f"must be a positive number, got {sizes[key]!r}", key)
    start, base, center_y = t.number("start"), t.number("base", 0.0), t.number("center_y", 0.0)
    surface = dict(friction=t.number("friction", 0.8), restitution=t.number("restitution", 0.0))
    steps = []
    for k in range(count):
        depth = sizes["landing"] if k == count - 1 else sizes["run"]
        height = (k + 1) * sizes["rise"]
        x0 = start + k * sizes["run"]
        steps.append(TerrainSpec(
            name=f"{name}.step[{k}]", kind="box",
            center=np.array([x0 + 0.5 * depth, center_y, base + 0.5 * height]),
            size=np.array([depth, sizes["width"], height]), group=name, **surface))
    return steps


def _read_terrain(t: _Table, index: int) -> list[TerrainSpec]:
    kind = t.string("kind")
    if kind not in TERRAIN_KINDS:
        raise t.error(f"unsupported terrain kind '{kind}'{suggest(kind, TERRAIN_KINDS)} "
                      f"(supported: {', '.join(TERRAIN_KINDS)})", "kind")
    allowed = _TERRAIN_KEYS[kind]
    for key in t.data:
        if key not in allowed and any(key in keys for keys in _TERRAIN_KEYS.values()):
            raise t.error(f"a {kind} entry takes no '{key}' (its keys: {', '.join(allowed)})",
                          key)
    t.check_keys(allowed, required=("kind",))
    if kind == "stairs":
        items = _read_stairs(t, t.string("name", f"stairs[{index}]"))
    else:
        fields = dict(name=t.string("name", f"terrain[{index}]"), kind=kind,
                      friction=t.number("friction", 0.8),
                      restitution=t.number("restitution", 0.0), group=t.string("group", None))
        if kind == "plane":
            normal = t.vector("normal", 3, np.array([0.0, 0.0, 1.0]))
            fields.update(normal=_unit(normal), offset=t.number("offset", 0.0))
        else:
            fields.update(center=t.vector("center", 3), size=t.vector("size", 3))
        items = [TerrainSpec(**fields)]
    for item in items:
        check_terrain(item, t.error)  # here, for the entry's own line and fields
    return items


def _read_exclude(top: _Table):
    def check(value, key):
        pairs = value if isinstance(value, list) else None
        if pairs is None or not all(isinstance(p, list) and len(p) == 2 and
                                    all(isinstance(n, str) for n in p) for p in pairs):
            raise top.error(f"expected body-name pairs like [[\"a\", \"b\"]], got "
                            f"{_describe(value)}", key)
        return tuple((a, b) for a, b in pairs)
    return top.get("contact_exclude", (), check)


def loads_model_spec(text: str, source: str = "<string>") -> ModelSpec:
    """Read a model from TOML text.

    **Arguments:**

    - `text`: the TOML.
    - `source`: the file it came from, for messages; relative mesh paths are resolved
        against its folder (against the working directory for `"<string>"`).

    **Returns:** the validated `ModelSpec`. Raises `ModelError` naming the file, line,
    entry and field of the first problem.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        found = re.search(r"line (\d+)", str(err))
        raise ModelError(f"TOML syntax error: {err}", file=source,
                         line=int(found.group(1)) if found else None) from None
    is_file = not source.startswith("<")
    base_dir = pathlib.Path(source).parent if is_file else pathlib.Path.cwd()
    lines = _Lines(text)
    top = _Table(data, source, lines)
    top.check_keys(_TOP_KEYS, required=("bodies",))
    terrain, terrain_entry = [], []
    for index, t in enumerate(top.tables("terrain")):
        items = _read_terrain(t, index)
        terrain += items
        terrain_entry += [index] * len(items)
    spec = ModelSpec(
        name=top.string("name", pathlib.Path(source).stem if is_file else "model"),
        bodies=tuple(_read_body(t, base_dir) for t in top.tables("bodies")),
        joints=tuple(_read_joint(t) for t in top.tables("joints")),
        springs=tuple(_read_spring(t) for t in top.tables("springs")),
        gravity=top.vector("gravity", 3, np.array([0.0, 0.0, -9.81])),
        baumgarte_time=top.number("baumgarte_time", 0.01), terrain=tuple(terrain),
        contact_exclude=_read_exclude(top), max_contacts=top.integer("max_contacts", None),
        touchdown=top.string("touchdown", "finish"), source=source)

    def find_line(table, index, field):
        # A staircase is one entry in the file but several in the spec.
        if table == "terrain" and index is not None:
            index = terrain_entry[index]
        return lines(table, index, field)

    validate_with_lines(spec, find_line)
    return spec


def load_model_spec(path) -> ModelSpec:
    """Read a model file.

    **Arguments:**

    - `path`: the `.toml` file (str or path-like).

    **Returns:** the validated `ModelSpec`, with `source` set to `path`.
    """
    path = pathlib.Path(path)
    if path.is_dir():
        raise ModelError("is a folder, not a model file (give the .toml file in it)", file=str(path))
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise ModelError(f"cannot read the model file ({err.strerror})", file=str(path)) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        line = raw[: err.start].count(b"\n") + 1
        raise ModelError(f"not UTF-8 text (byte 0x{raw[err.start]:02x} at line {line}): TOML files are "
                         "UTF-8; re-save it as UTF-8", file=str(path), line=line) from None
    return loads_model_spec(text, source=str(path))
