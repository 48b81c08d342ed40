"""Terrain and contact geometry (DESIGN.md section 5).

Terrain is a union of fixed primitives, planes and axis-aligned boxes (tables, stair
steps), read from the model file, checked with trimesh when built, and evaluated here
as jittable signed distances. A body touches the terrain through contact features:
points or spheres fixed in the body (explicit points, sphere and capsule-end spheres,
box corners, cylinder rims, a mesh's hull vertices); sphere features on different
bodies may also touch each other.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import trimesh

from ._custom_types import Array, Float
from ._mass import load_mesh
from ._spec import ModelError, ModelSpec, TerrainSpec

# Distance reported where there is no terrain at all: far, but finite so that products
# with zero masks stay zero (inf * 0 is NaN).
FAR = 1e10
MAX_MESH_FEATURES = 32
# Drawing only: planes are shown as square slabs this wide and this thick.
PLANE_EXTENT = 20.0
PLANE_THICKNESS = 0.5
_VOLUME_RTOL = 1e-9


class Terrain(eqx.Module):
    """Terrain primitives as arrays: planes first, then boxes (the order of `names`)."""

    plane_normal: Float[Array, "n_planes 3"]
    plane_offset: Float[Array, " n_planes"]
    plane_friction: Float[Array, " n_planes"]
    plane_restitution: Float[Array, " n_planes"]
    box_center: Float[Array, "n_boxes 3"]
    box_half: Float[Array, "n_boxes 3"]
    box_friction: Float[Array, " n_boxes"]
    box_restitution: Float[Array, " n_boxes"]
    names: tuple[str, ...] = eqx.field(static=True)

    @property
    def n_planes(self) -> int:
        return self.plane_offset.shape[0]

    @property
    def n_boxes(self) -> int:
        return self.box_center.shape[0]


def _box_mesh(center, size) -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents=np.asarray(size, float))
    mesh.apply_translation(np.asarray(center, float))
    return mesh


def _check_box_mesh(spec: TerrainSpec) -> trimesh.Trimesh:
    mesh = _box_mesh(spec.center, spec.size)
    expected = float(np.prod(spec.size))
    closed = mesh.is_watertight and mesh.volume > 0  # an inside-out box has negative volume
    if not closed or not np.isclose(mesh.volume, expected, rtol=_VOLUME_RTOL):
        raise ModelError(f"terrain box '{spec.name}' does not make a closed box of volume "
                         f"{expected:g} (trimesh: watertight={mesh.is_watertight}, volume "
                         f"{mesh.volume:g}); check its size {np.asarray(spec.size).tolist()}")
    return mesh


def build_terrain(specs: Sequence[TerrainSpec]) -> Terrain:
    """Turn terrain specs into the arrays the simulator evaluates.

    **Arguments:**

    - `specs`: the `TerrainSpec`s (`ModelSpec.terrain`), validated.

    **Returns:** a `Terrain`. Each box is first built as a trimesh box and checked to be
    watertight with the volume its size says (`ModelError` otherwise).
    """
    planes = [s for s in specs if s.kind == "plane"]
    boxes = [s for s in specs if s.kind == "box"]
    for box in boxes:
        _check_box_mesh(box)

    def column(items, get, width=None):
        shape = (len(items),) if width is None else (len(items), width)
        return jnp.asarray(np.array([get(s) for s in items], float).reshape(shape))

    return Terrain(
        plane_normal=column(planes, lambda s: s.normal, 3),
        plane_offset=column(planes, lambda s: s.offset),
        plane_friction=column(planes, lambda s: s.friction),
        plane_restitution=column(planes, lambda s: s.restitution),
        box_center=column(boxes, lambda s: s.center, 3),
        box_half=column(boxes, lambda s: 0.5 * np.asarray(s.size, float), 3),
        box_friction=column(boxes, lambda s: s.friction),
        box_restitution=column(boxes, lambda s: s.restitution),
        names=tuple(s.name for s in planes + boxes))


def terrain_trimesh(spec: ModelSpec | Sequence[TerrainSpec]) -> trimesh.Trimesh:
    """One triangle mesh of all the terrain, for drawing.

    **Arguments:**

    - `spec`: a `ModelSpec`, or its terrain specs.

    **Returns:** a `trimesh.Trimesh` combining every box and, for each plane, a finite
    slab `PLANE_EXTENT` wide and `PLANE_THICKNESS` deep whose top face lies in the plane,
    centred on the point of the plane nearest the origin. Empty when there is no terrain.
    """
    specs = spec.terrain if isinstance(spec, ModelSpec) else tuple(spec)
    meshes = []
    for item in specs:
        if item.kind == "box":
            meshes.append(_check_box_mesh(item))
            continue
        normal = np.asarray(item.normal, float)
        # Any rotation taking z to the normal: the slab is square, so its spin is irrelevant.
        transform = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], normal)
        transform[:3, 3] = normal * (item.offset - 0.5 * PLANE_THICKNESS)
        meshes.append(trimesh.creation.box(
            extents=(PLANE_EXTENT, PLANE_EXTENT, PLANE_THICKNESS), transform=transform))
    if not meshes:
        return trimesh.Trimesh()
    return trimesh.util.concatenate(meshes)


def _safe_norm(v):
    # |v| with a finite gradient at v = 0 (where sqrt's derivative is infinite).
    sq = jnp.sum(v * v, -1)
    ok = sq > 0.0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0), ok


def _box_distance(center, half, points):
    """Signed distance (K, B) of points to boxes and the outward normals (K, B, 3)."""
    d = points[:, None, :] - center[None]
    side = jnp.where(d >= 0.0, 1.0, -1.0)  # never 0, so a normal always has a direction
    q = jnp.abs(d) - half[None]
    above = jnp.maximum(q, 0.0)
    outer, outside = _safe_norm(above)
    # Inside, the nearest face; picked by argmax (not max, which splits its gradient
    # between tied faces) so that the distance's gradient is the normal returned.
    face = (jnp.arange(3) == jnp.argmax(q, -1)[..., None]).astype(points.dtype)
    deepest = jnp.sum(face * q, -1)
    dist = jnp.where(outside, outer, deepest)
    # Outside, the gradient points from the nearest box point (on a face, an edge or a
    # corner) to the point: near an edge it is the edge's normal, not a face's.
    toward = above / jnp.where(outside, outer, 1.0)[..., None]
    normal = side * jnp.where(outside[..., None], toward, face)
    return dist, normal


def terrain_distance(terrain: Terrain, points: Float[Array, "k 3"]):
    """Signed distance of points to the terrain (the union of its primitives).

    **Arguments:**

    - `terrain`: the `Terrain`.
    - `points`: (K, 3) world points.

    **Returns:** `(dist, normal, friction, restitution, which)`, each over the K points:
    the signed distance to the nearest primitive (min over primitives; negative inside;
    exact outside the union), that primitive's outward unit normal at its closest point
    (its distance's gradient: at a box edge or corner, the direction from the edge or
    corner to the point), its friction and restitution, and its index into `names`.
    Without terrain: distance `FAR`, normal +z, friction and restitution 0, `which` -1.
    Differentiable everywhere, faces and edges included.
    """
    points = jnp.asarray(points)
    k = points.shape[0]
    if terrain.n_planes + terrain.n_boxes == 0:
        return (jnp.full((k,), FAR), jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), (k, 3)),
                jnp.zeros(k), jnp.zeros(k), jnp.full((k,), -1, dtype=jnp.int32))
    plane_dist = points @ terrain.plane_normal.T - terrain.plane_offset
    plane_normal = jnp.broadcast_to(terrain.plane_normal, (k,) + terrain.plane_normal.shape)
    box_dist, box_normal = _box_distance(terrain.box_center, terrain.box_half, points)
    dist = jnp.concatenate([plane_dist, box_dist], 1)
    normal = jnp.concatenate([plane_normal, box_normal], 1)
    friction = jnp.concatenate([terrain.plane_friction, terrain.box_friction])
    restitution = jnp.concatenate([terrain.plane_restitution, terrain.box_restitution])
    which = jnp.argmin(dist, 1)
    nearest = jnp.take_along_axis(dist, which[:, None], 1)[:, 0]
    nearest_normal = jnp.take_along_axis(normal, which[:, None, None], 1)[:, 0]
    return nearest, nearest_normal, friction[which], restitution[which], which.astype(jnp.int32)


def combine_surface(feature_friction, feature_restitution, surface_friction,
                    surface_restitution):
    """Friction and restitution of a contact from its feature's and its surface's.

    **Arguments:**

    - `feature_friction`, `feature_restitution`: the feature's (`ContactFeatures`), NaN
        where the body gives none.
    - `surface_friction`, `surface_restitution`: the surface's (`terrain_distance`).

    **Returns:** `(friction, restitution)`: the surface's where the body gives none;
    otherwise the smaller friction of the two and the body's restitution.
    """
    own_friction = jnp.where(jnp.isnan(feature_friction), surface_friction, feature_friction)
    restitution = jnp.where(jnp.isnan(feature_restitution), surface_restitution,
                            feature_restitution)
    return jnp.minimum(own_friction, surface_friction), restitution


def body_pair_distance(p1, r1, p2, r2):
    """Signed distance between pairs of spheres, and the normal from the second to the first.

    **Arguments:**

    - `p1`, `p2`: (..., 3) centres.
    - `r1`, `r2`: (...) radii.

    **Returns:** `(dist, normal)`: `|p1 - p2| - r1 - r2` (negative when they overlap) and
    the unit vector from `p2` to `p1`; at coincident centres +z, with finite gradients.
    """
    gap = p1 - p2
    length, ok = _safe_norm(gap)
    normal = jnp.where(ok[..., None], gap / jnp.where(ok, length, 1.0)[..., None],
                       jnp.array([0.0, 0.0, 1.0]))
    return length - r1 - r2, normal


@dataclasses.dataclass(frozen=True)
class ContactFeatures:
    """The contact features of a model: points (radius 0) or spheres fixed in bodies.

    `body` holds each feature's body index (static structure); `local` its position in
    body coordinates about the COM, `radius` its radius, `friction` and `restitution` the
    body's (NaN: take the surface's). Numpy: computed once, from the spec.
    """

    body: tuple[int, ...]
    local: np.ndarray  # (K, 3)
    radius: np.ndarray  # (K,)
    friction: np.ndarray  # (K,)
    restitution: np.ndarray  # (K,)

    def __len__(self) -> int:
        return len(self.body)


def _spread(points: np.ndarray, n: int) -> np.ndarray:
    """`n` of the points, spread out: farthest-point sampling from the one farthest out."""
    chosen = [int(np.argmax(np.linalg.norm(points, axis=1)))]
    gap = np.linalg.norm(points - points[chosen[0]], axis=1)
    while len(chosen) < n:
        chosen.append(int(np.argmax(gap)))
        gap = np.minimum(gap, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return points[np.sort(chosen)]


def shape_features(shape) -> tuple[np.ndarray, np.ndarray]:
    """Contact points `(local (k, 3), radius (k,))` a shape gives, in body coordinates.

    **Arguments:**

    - `shape`: a `ShapeSpec` (a mesh's file resolved).

    **Returns:** a sphere: its centre with its radius; a capsule: spheres at the two ends
    of its segment (body z, +-length/2; one when the length is zero); a box: its 8
    corners; a cylinder: 4 points on each rim (body x and y directions); a mesh: its
    convex hull's vertices about the COM (at most `MAX_MESH_FEATURES`, spread out).
    """
    if shape.kind == "sphere":
        return np.zeros((1, 3)), np.array([shape.radius], float)
    if shape.kind == "capsule":
        ends = [-0.5 * shape.length, 0.5 * shape.length] if shape.length > 0 else [0.0]
        local = np.array([[0.0, 0.0, z] for z in ends])
        return local, np.full(len(ends), float(shape.radius))
    if shape.kind == "box":
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        return 0.5 * signs * np.asarray(shape.size, float), np.zeros(8)
    if shape.kind == "cylinder":
        rim = shape.radius * np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
        local = np.array([[x, y, z] for z in (-0.5 * shape.length, 0.5 * shape.length)
                          for x, y in rim])
        return local, np.zeros(8)
    if shape.kind == "mesh":
        mesh = load_mesh(shape.file, shape.scale)
        hull = np.asarray(mesh.convex_hull.vertices, float) - np.asarray(shape.offset, float)
        if len(hull) > MAX_MESH_FEATURES:
            hull = _spread(hull, MAX_MESH_FEATURES)
        return hull, np.zeros(len(hull))
    raise ModelError(f"unknown shape kind '{shape.kind}'")


def contact_features(spec: ModelSpec) -> ContactFeatures:
    """The contact features of every body, in body order.

    **Arguments:**

    - `spec`: the `ModelSpec`.

    **Returns:** `ContactFeatures`: per body, the features of its shape when
    `contact = "shape"` (see `shape_features`), then its explicit `contact_points`
    (radius 0).
    """
    body, local, radius, friction, restitution = [], [], [], [], []
    for index, spec_body in enumerate(spec.bodies):
        parts = []
        if spec_body.contact == "shape":
            parts.append(shape_features(spec_body.shape))
        if spec_body.contact_points is not None:
            points = np.asarray(spec_body.contact_points, float).reshape(-1, 3)
            parts.append((points, np.zeros(len(points))))
        for points, radii in parts:
            n = len(points)
            body += [index] * n
            local.append(points)
            radius.append(radii)
            own = lambda value: np.full(n, np.nan if value is None else float(value))  # noqa: E731
            friction.append(own(spec_body.friction))
            restitution.append(own(spec_body.restitution))

    def join(arrays, width=None):
        empty = np.zeros((0, 3) if width else (0,))
        return np.concatenate(arrays) if arrays else empty

    return ContactFeatures(body=tuple(body), local=join(local, 3), radius=join(radius),
                           friction=join(friction), restitution=join(restitution))


def sphere_pairs(spec: ModelSpec, features: ContactFeatures) -> tuple[tuple[int, int], ...]:
    """Pairs of sphere features that may touch each other (body-body contact).

    **Arguments:**

    - `spec`: the `ModelSpec`.
    - `features`: its `contact_features(spec)`.

    **Returns:** `(i, j)` feature indices, i < j, of spheres (radius > 0) on different
    bodies, leaving out body pairs in `spec.contact_exclude` and bodies joined directly
    by a joint (whose shapes overlap at the joint by design).
    """
    names = [b.name for b in spec.bodies]
    skip = {frozenset(pair) for pair in spec.contact_exclude}
    skip |= {frozenset((j.parent, j.child)) for j in spec.joints}
    spheres = [i for i in range(len(features)) if features.radius[i] > 0]
    pairs = []
    for a, i in enumerate(spheres):
        for j in spheres[a + 1:]:
            bi, bj = features.body[i], features.body[j]
            if bi != bj and frozenset((names[bi], names[bj])) not in skip:
                pairs.append((i, j))
    return tuple(pairs)
