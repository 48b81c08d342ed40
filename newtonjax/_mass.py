"""Mass properties and drawable meshes of body shapes.

Primitives (box, sphere, capsule, cylinder) use closed-form formulas: trimesh's capsule
and cylinder inertias come from a tessellation, which is off by a fraction of a percent.
Meshes go through trimesh's exact polyhedral integrals. Capsules and cylinders lie along
body z; a capsule's `length` is its cylindrical part (the hemispheres add 2 * radius).
"""

from __future__ import annotations

import pathlib

import numpy as np
import trimesh

from ._spec import ModelError, ShapeSpec


def _box(size, density):
    x, y, z = size
    mass = density * x * y * z
    inertia = mass / 12.0 * np.diag([y * y + z * z, x * x + z * z, x * x + y * y])
    return mass, inertia


def _sphere(radius, density):
    mass = density * 4.0 / 3.0 * np.pi * radius**3
    return mass, 0.4 * mass * radius**2 * np.eye(3)


def _cylinder(radius, length, density):
    mass = density * np.pi * radius**2 * length
    transverse = mass * (3.0 * radius**2 + length**2) / 12.0
    return mass, np.diag([transverse, transverse, 0.5 * mass * radius**2])


def _capsule(radius, length, density):
    m_cyl, i_cyl = _cylinder(radius, length, density)
    m_hemi = density * 2.0 / 3.0 * np.pi * radius**3
    # A hemisphere's COM sits 3r/8 from its flat face, so about the capsule's centre
    # (parallel axis from the flat face at length/2): m (2/5 r^2 + h^2/4 + 3 h r / 8).
    transverse = m_hemi * (0.4 * radius**2 + 0.25 * length**2 + 0.375 * length * radius)
    i_hemis = 2.0 * np.diag([transverse, transverse, 0.4 * m_hemi * radius**2])
    return m_cyl + 2.0 * m_hemi, i_cyl + i_hemis


def load_mesh(file: str | pathlib.Path, scale: float = 1.0) -> trimesh.Trimesh:
    """Read a mesh file as one triangle mesh, scaled.

    **Arguments:**

    - `file`: path of any format trimesh reads (STL, OBJ, PLY, ...).
    - `scale`: uniform factor applied to the vertices.

    **Returns:** the `trimesh.Trimesh`. Raises `ModelError` (without file/entry context:
    the caller adds it) when the file is missing or not a readable mesh.
    """
    path = pathlib.Path(file)
    if not path.is_file():
        raise ModelError(f"mesh file '{path}' does not exist")
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as err:  # trimesh raises many kinds for unreadable files
        raise ModelError(f"mesh file '{path}' cannot be read as a mesh ({err})") from err
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ModelError(f"mesh file '{path}' holds no triangles: it is empty or not a mesh")
    mesh.apply_scale(scale)
    return mesh


def mesh_mass_properties(mesh: trimesh.Trimesh, density: float, name: str = "mesh"):
    """Mass, inertia about the COM and COM of a closed mesh; `ModelError` if it is not closed."""
    if not mesh.is_watertight:
        raise ModelError(
            f"{name} is not watertight, so it has no volume to take mass properties "
            "from; repair it (e.g. trimesh.repair.fill_holes) or give mass, inertia and "
            "shape.offset explicitly")
    if not mesh.volume > 0.0:
        raise ModelError(
            f"{name} has volume {mesh.volume:g} <= 0; its faces may be inverted "
            "(trimesh.repair.fix_normals) or it may be flat")
    props = mesh.mass_properties
    # Mass and inertia are linear in density; rescale rather than mutate the caller's mesh.
    factor = density / props.density
    return (float(props.mass * factor), np.asarray(props.inertia, float) * factor,
            np.asarray(props.center_mass, float))


def shape_mass_properties(shape: ShapeSpec, density: float):
    """Mass properties of a uniform solid shape.

    **Arguments:**

    - `shape`: the body's `ShapeSpec` (a mesh's `file` must be resolved already).
    - `density`: kg/m^3.

    **Returns:** `(mass, inertia, com_offset)`: mass in kg, the (3, 3) inertia about the
    centre of mass in shape axes, and the centre of mass in shape coordinates (zero for
    primitives, which are centred; a mesh's own COM, which the loader stores as
    `ShapeSpec.offset`). Raises `ModelError` for an unreadable or open mesh.
    """
    if shape.kind == "box":
        mass, inertia = _box(shape.size, density)
    elif shape.kind == "sphere":
        mass, inertia = _sphere(shape.radius, density)
    elif shape.kind == "cylinder":
        mass, inertia = _cylinder(shape.radius, shape.length, density)
    elif shape.kind == "capsule":
        mass, inertia = _capsule(shape.radius, shape.length, density)
    elif shape.kind == "mesh":
        mesh = load_mesh(shape.file, shape.scale)
        return mesh_mass_properties(mesh, density, f"mesh file '{shape.file}'")
    else:
        raise ModelError(f"unknown shape kind '{shape.kind}'")
    return float(mass), inertia, np.zeros(3)


def shape_trimesh(shape: ShapeSpec) -> trimesh.Trimesh:
    """Triangle mesh of a shape in body coordinates (origin at the body's COM), for drawing.

    **Arguments:**

    - `shape`: a `ShapeSpec`.

    **Returns:** a `trimesh.Trimesh`; capsules and cylinders lie along body z.
    """
    if shape.kind == "box":
        return trimesh.creation.box(extents=shape.size)
    if shape.kind == "sphere":
        return trimesh.creation.icosphere(subdivisions=3, radius=shape.radius)
    if shape.kind == "capsule":
        return trimesh.creation.capsule(height=shape.length, radius=shape.radius)
    if shape.kind == "cylinder":
        return trimesh.creation.cylinder(radius=shape.radius, height=shape.length)
    if shape.kind == "mesh":
        mesh = load_mesh(shape.file, shape.scale)
        mesh.apply_translation(-np.asarray(shape.offset, float))
        return mesh
    raise ModelError(f"unknown shape kind '{shape.kind}'")
