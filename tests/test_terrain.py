"""Terrain signed distances and normals, contact features, body-body sphere pairs."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from newtonjax._io import load_model_spec, loads_model_spec
from newtonjax._spec import ModelError, ShapeSpec, TerrainSpec
from newtonjax._terrain import (FAR, MAX_MESH_FEATURES, build_terrain, body_pair_distance,
                                combine_surface, contact_features, shape_features,
                                sphere_pairs, terrain_distance, terrain_trimesh)
from newtonjax.models import example_path

CONTACT_EXAMPLES = ["bouncing_ball", "resting_box", "table_push", "incline", "two_balls",
                    "stairs"]

TABLE = TerrainSpec("table", "box", center=np.array([0.0, 0.0, 0.4]),
                    size=np.array([2.0, 1.0, 0.8]), friction=0.3, restitution=0.1)
FLOOR = TerrainSpec("floor", "plane", normal=np.array([0.0, 0.0, 1.0]), offset=0.0,
                    friction=0.8, restitution=0.5)


# Jitted once: eager dispatch of every small op would dominate the test time.
_distance = jax.jit(terrain_distance)


def _one(terrain, point):
    dist, normal, friction, restitution, which = _distance(terrain, jnp.array([point]))
    return float(dist[0]), np.asarray(normal[0]), float(friction[0]), float(restitution[0]), \
        int(which[0])


# --- distances and normals against hand-computed values ---

def test_plane():
    s, c = np.sin(0.3), np.cos(0.3)
    slope = TerrainSpec("slope", "plane", normal=np.array([s, 0.0, c]), offset=0.25)
    terrain = build_terrain([slope])
    dist, normal, friction, restitution, which = _one(terrain, [1.0, 2.0, 3.0])
    assert dist == pytest.approx(s + 3 * c - 0.25, abs=1e-15)
    np.testing.assert_allclose(normal, [s, 0.0, c], atol=1e-15)
    assert (friction, restitution, which) == (0.8, 0.0, 0)
    assert _one(terrain, [0.0, 0.0, -1.0])[0] == pytest.approx(-c - 0.25)  # below: negative


@pytest.mark.parametrize("point, dist, normal", [
    ([0.3, 0.1, 0.9], 0.1, [0, 0, 1]),  # above the top face
    ([-1.2, 0.1, 0.4], 0.2, [-1, 0, 0]),  # beside the -x face
    ([0.3, 0.1, 0.75], -0.05, [0, 0, 1]),  # inside, nearest the top
    ([0.95, 0.0, 0.4], -0.05, [1, 0, 0]),  # inside, nearest the +x face
    ([0.0, -0.45, 0.1], -0.05, [0, -1, 0]),  # inside, nearest the -y face
    # Past the table's +x top edge: distance and normal from the edge, not from a face.
    ([1.03, 0.2, 0.84], 0.05, [0.6, 0, 0.8]),
    # Past the (+x, +y, top) corner.
    ([1.1, 0.6, 1.0], np.sqrt(0.01 + 0.01 + 0.04), np.array([0.1, 0.1, 0.2]) / np.sqrt(0.06)),
    ([1.0, 0.0, 0.8], 0.0, [1, 0, 0]),  # on the edge itself (the first of the tied faces)
])
def test_box(point, dist, normal):
    got = _one(build_terrain([TABLE]), point)
    assert got[0] == pytest.approx(dist, abs=1e-14)
    np.testing.assert_allclose(got[1], normal, atol=1e-14)
    assert got[2:] == (0.3, 0.1, 0)


def test_nearest_of_several():
    terrain = build_terrain([TABLE, FLOOR])
    assert terrain.names == ("floor", "table")  # planes first
    # Beside the table near the floor: the floor is nearer than the table's side.
    dist, normal, friction, restitution, which = _one(terrain, [1.5, 0.0, 0.1])
    assert (dist, which, friction, restitution) == (pytest.approx(0.1), 0, 0.8, 0.5)
    np.testing.assert_allclose(normal, [0, 0, 1])
    # Beside the table high up: its side is nearer.
    dist, normal, friction, _, which = _one(terrain, [1.2, 0.0, 0.5])
    assert (dist, which, friction) == (pytest.approx(0.2), 1, 0.3)
    np.testing.assert_allclose(normal, [1, 0, 0])
    # Many points at once, with the same answers as one by one.
    points = np.random.default_rng(0).uniform([-2, -1, -0.2], [2, 1, 1.2], (50, 3))
    batch = _distance(terrain, jnp.asarray(points))
    for i in (0, 17, 49):
        single = _one(terrain, points[i])
        assert float(batch[0][i]) == pytest.approx(single[0], abs=1e-15)
        assert int(batch[4][i]) == single[4]


def test_stairs_point_above_each_step():
    spec = load_model_spec(example_path("stairs"))
    terrain = build_terrain(spec.terrain)
    rise, run, start = 0.15, 0.30, 1.0
    for k in range(8):
        x = start + (k + 0.5) * run
        dist, normal, _, _, which = _one(terrain, [x, 0.3, (k + 1) * rise + 0.05])
        assert terrain.names[which] == f"stairs.step[{k}]"
        assert dist == pytest.approx(0.05, abs=1e-12)
        np.testing.assert_allclose(normal, [0, 0, 1])
    # In front of the first step, low down, the floor is nearest; near its riser, the riser.
    assert terrain.names[_one(terrain, [0.5, 0.0, 0.05])[4]] == "floor"
    dist, normal, _, _, which = _one(terrain, [0.97, 0.0, 0.1])
    assert terrain.names[which] == "stairs.step[0]" and dist == pytest.approx(0.03)
    np.testing.assert_allclose(normal, [-1, 0, 0])
    # The landing is 1 m deep: from x = 3.1 to 4.1 at z = 1.2.
    assert terrain.names[_one(terrain, [4.0, 0.0, 1.25])[4]] == "stairs.step[7]"


def test_empty_cases():
    terrain = build_terrain([TABLE, FLOOR])
    out = _distance(terrain, jnp.zeros((0, 3)))
    assert [o.shape for o in out] == [(0,), (0, 3), (0,), (0,), (0,)]
    nothing = build_terrain([])
    dist, normal, friction, _, which = _distance(nothing, jnp.ones((2, 3)))
    np.testing.assert_array_equal(dist, FAR)
    np.testing.assert_array_equal(which, -1)
    np.testing.assert_array_equal(normal, [[0, 0, 1]] * 2)
    # Planes only, boxes only.
    assert _one(build_terrain([FLOOR]), [0, 0, 2.0])[0] == pytest.approx(2.0)
    assert _one(build_terrain([TABLE]), [0, 0, 2.0])[0] == pytest.approx(1.2)


# --- differentiability ---

GRAD_POINTS = np.array([
    [0.3, 0.1, 0.9], [1.03, 0.2, 0.84], [1.1, 0.6, 1.0], [0.3, 0.1, 0.75],
    [0.95, 0.0, 0.4], [1.5, 0.0, 0.1], [1.0, 0.0, 0.8], [0.3, 0.2, 0.8]])


def test_gradient_is_the_normal_and_matches_finite_differences():
    terrain = build_terrain([TABLE, FLOOR])
    jitted = jax.jit(lambda p: terrain_distance(terrain, p[None])[0][0])
    for point in GRAD_POINTS:
        grad = jax.grad(jitted)(jnp.asarray(point))
        assert np.all(np.isfinite(grad)), point
        np.testing.assert_allclose(grad, _one(terrain, point)[1], atol=1e-12)
    # Central differences, away from the ties of the last two points (edge, face).
    h = 1e-6
    for point in GRAD_POINTS[:6]:
        fd = [(jitted(jnp.asarray(point + h * e)) - jitted(jnp.asarray(point - h * e))) / (2 * h)
              for e in np.eye(3)]
        np.testing.assert_allclose(jax.grad(jitted)(jnp.asarray(point)), fd, atol=1e-8)


def test_gradient_with_respect_to_terrain():
    terrain = build_terrain([TABLE, FLOOR])
    points = jnp.asarray(GRAD_POINTS)

    def total(t):
        dist, normal, *_ = terrain_distance(t, points)
        return jnp.sum(dist) + jnp.sum(normal**2)

    grads = eqx.filter_jit(eqx.filter_grad(total))(terrain)
    for leaf in jax.tree_util.tree_leaves(grads):
        assert np.all(np.isfinite(leaf))
    # Raising the table raises the top: d(dist)/d(center_z) = -1 for the point above it.
    above = eqx.filter_jit(eqx.filter_grad(lambda t: terrain_distance(t, points[:1])[0][0]))
    grad = above(terrain)
    assert grad.box_center[0, 2] == pytest.approx(-1.0)
    assert grad.box_half[0, 2] == pytest.approx(-1.0)


def test_body_pair_distance():
    p1 = jnp.array([[0.3, 0.0, 0.0], [1.0, 1.0, 1.0]])
    p2 = jnp.array([[0.0, 0.4, 0.0], [1.0, 1.0, 1.0]])  # the second pair coincides
    r = jnp.array([0.1, 0.2])
    dist, normal = jax.jit(body_pair_distance)(p1, r, p2, r)
    np.testing.assert_allclose(dist, [0.5 - 0.2, -0.4])
    np.testing.assert_allclose(normal, [[0.6, -0.8, 0.0], [0.0, 0.0, 1.0]])
    grad = jax.jit(jax.grad(lambda a: jnp.sum(body_pair_distance(a, r, p2, r)[0])))(p1)
    assert np.all(np.isfinite(grad))
    np.testing.assert_allclose(grad[0], [0.6, -0.8, 0.0])


def test_combine_surface():
    friction, restitution = jax.jit(combine_surface)(jnp.array([jnp.nan, 0.2, 0.9]),
                                            jnp.array([jnp.nan, 0.7, 0.0]),
                                            jnp.array([0.5, 0.5, 0.5]),
                                            jnp.array([0.3, 0.3, 0.3]))
    np.testing.assert_array_equal(friction, [0.5, 0.2, 0.5])
    np.testing.assert_array_equal(restitution, [0.3, 0.7, 0.0])
    grad = jax.grad(lambda f: jnp.sum(combine_surface(jnp.array([jnp.nan, 0.2]), jnp.zeros(2),
                                                      f, jnp.zeros(2))[0]))(jnp.ones(2))
    np.testing.assert_array_equal(grad, [1.0, 0.0])


# --- meshes for drawing and the build-time check ---

@pytest.mark.parametrize("name", CONTACT_EXAMPLES)
def test_example_terrain(name):
    spec = load_model_spec(example_path(name))
    terrain = build_terrain(spec.terrain)
    assert len(terrain.names) == len(spec.terrain)
    if not spec.terrain:
        return
    mesh = terrain_trimesh(spec)
    assert mesh.is_watertight
    # Planes are drawn as 20 x 20 x 0.5 slabs; the meshes are concatenated, not merged.
    expected = sum(np.prod(t.size) if t.kind == "box" else 200.0 for t in spec.terrain)
    assert mesh.volume == pytest.approx(expected, rel=1e-12)


def test_table_push_terrain_mesh():
    mesh = terrain_trimesh(load_model_spec(example_path("table_push")))
    np.testing.assert_allclose(mesh.bounds, [[-10, -10, -0.5], [10, 10, 0.8]], atol=1e-12)
    # A tilted plane's slab has its top face in the plane.
    slab = terrain_trimesh([TerrainSpec("s", "plane", normal=np.array([0.6, 0, 0.8]),
                                        offset=0.3)])
    heights = slab.vertices @ np.array([0.6, 0, 0.8])
    assert heights.max() == pytest.approx(0.3) and heights.min() == pytest.approx(-0.2)


def test_build_rejects_an_inside_out_box():
    bad = dataclasses.replace(TABLE, size=np.array([2.0, -1.0, 0.8]))  # skipped validation
    with pytest.raises(ModelError, match="terrain box 'table'.*volume"):
        build_terrain([bad])


def test_jit_compiles_once():
    terrain = build_terrain([TABLE, FLOOR])
    traces = []

    @jax.jit
    def f(t, p):
        traces.append(1)
        return terrain_distance(t, p)[0]

    f(terrain, jnp.zeros((4, 3)))
    moved = eqx.tree_at(lambda t: t.box_center, terrain, terrain.box_center + 0.1)
    f(moved, jnp.ones((4, 3)))
    assert len(traces) == 1


# --- contact features ---

def test_shape_features():
    local, radius = shape_features(ShapeSpec("sphere", radius=0.1))
    np.testing.assert_array_equal(local, [[0, 0, 0]])
    np.testing.assert_array_equal(radius, [0.1])
    local, radius = shape_features(ShapeSpec("capsule", radius=0.05, length=0.4))
    np.testing.assert_array_equal(local, [[0, 0, -0.2], [0, 0, 0.2]])
    np.testing.assert_array_equal(radius, [0.05, 0.05])
    local, radius = shape_features(ShapeSpec("capsule", radius=0.05, length=0.0))
    assert local.shape == (1, 3)  # a capsule without a cylinder is one sphere
    local, radius = shape_features(ShapeSpec("box", size=(0.2, 0.4, 0.6)))
    assert local.shape == (8, 3) and np.all(radius == 0)
    assert {tuple(p) for p in local} == {(x, y, z) for x in (-0.1, 0.1) for y in (-0.2, 0.2)
                                        for z in (-0.3, 0.3)}
    local, radius = shape_features(ShapeSpec("cylinder", radius=0.1, length=0.5))
    assert local.shape == (8, 3) and np.all(radius == 0)
    np.testing.assert_allclose(np.hypot(local[:, 0], local[:, 1]), 0.1)
    np.testing.assert_array_equal(np.sort(local[:, 2]), [-0.25] * 4 + [0.25] * 4)


def test_mesh_features(tmp_path):
    box = trimesh.creation.box(extents=(0.2, 0.4, 0.6))
    box.apply_translation([1.0, 2.0, 3.0])
    box.export(tmp_path / "box.stl")
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.5)  # 162 hull vertices
    ball.export(tmp_path / "ball.stl")
    text = "".join(f'[[bodies]]\nname = "{name}"\nposition = [0, 0, 0]\ncontact = "shape"\n'
                   f'shape = {{ kind = "mesh", file = "{name}.stl" }}\n'
                   for name in ("box", "ball"))
    (tmp_path / "m.toml").write_text(text)
    features = contact_features(load_model_spec(tmp_path / "m.toml"))
    assert features.body == (0,) * 8 + (1,) * MAX_MESH_FEATURES
    # The box's corners about its COM (the mesh's own centre); float32 STL.
    np.testing.assert_allclose(np.abs(features.local[:8]), [[0.1, 0.2, 0.3]] * 8, atol=1e-6)
    # The ball's 32 are spread over it: on the sphere, and in every octant.
    np.testing.assert_allclose(np.linalg.norm(features.local[8:], axis=1), 0.5, atol=1e-6)
    octants = {tuple(np.sign(p)) for p in features.local[8:] if np.all(np.abs(p) > 1e-6)}
    assert len(octants) == 8


def test_contact_features_of_a_model():
    spec = loads_model_spec("""
[[bodies]]
name = "ball"
mass = 1.0
inertia = [1, 1, 1]
position = [0, 0, 1]
shape = { kind = "sphere", radius = 0.1 }
contact = "shape"
restitution = 0.5
[[bodies]]
name = "plain"
mass = 1.0
inertia = [1, 1, 1]
position = [0, 0, 2]
[[bodies]]
name = "foot"
mass = 1.0
inertia = [1, 1, 1]
position = [0, 0, 3]
shape = { kind = "box", size = [0.2, 0.1, 0.05] }
contact = "shape"
contact_points = [[0.3, 0.0, -0.025], [0.0, 0.0, -0.5]]
friction = 0.6
""")
    features = contact_features(spec)
    assert features.body == (0,) + (2,) * 10
    np.testing.assert_array_equal(features.local[-2:], [[0.3, 0.0, -0.025], [0.0, 0.0, -0.5]])
    np.testing.assert_array_equal(features.radius, [0.1] + [0.0] * 10)
    np.testing.assert_array_equal(features.restitution[0], 0.5)
    assert np.all(np.isnan(features.restitution[1:])) and np.isnan(features.friction[0])
    np.testing.assert_array_equal(features.friction[1:], 0.6)
    empty = contact_features(dataclasses.replace(spec, bodies=spec.bodies[1:2]))
    assert len(empty) == 0 and empty.local.shape == (0, 3)


CHAIN = """
contact_exclude = [["c", "a"]]
[[bodies]]
name = "a"
mass = 1.0
inertia = [1, 1, 1]
position = [0, 0, 0]
shape = { kind = "capsule", radius = 0.05, length = 0.2 }
contact = "shape"
[[bodies]]
name = "b"
mass = 1.0
inertia = [1, 1, 1]
position = [0, 0, -0.3]
shape = { kind = "sphere", radius = 0.05 }
contact = "shape"
[[bodies]]
name = "c"
mass = 1.0
inertia = [1, 1, 1]
position = [0, 0, -0.6]
shape = { kind = "sphere", radius = 0.05 }
contact = "shape"
contact_points = [[0, 0, -0.1]]
[[bodies]]
name = "d"
mass = 1.0
inertia = [1, 1, 1]
position = [1, 0, 0]
shape = { kind = "box", size = [0.1, 0.1, 0.1] }
contact = "shape"
[[joints]]
name = "ab"
kind = "spherical"
parent = "a"
child = "b"
anchor = [0, 0, -0.15]
"""


def test_sphere_pairs():
    spec = loads_model_spec(CHAIN)
    features = contact_features(spec)
    assert features.body == (0, 0, 1, 2, 2) + (3,) * 8
    # a-b joined, a-c excluded, c's explicit point and d's corners are not spheres: b-c.
    assert sphere_pairs(spec, features) == ((2, 3),)
    everything = dataclasses.replace(spec, contact_exclude=(), joints=())
    assert sphere_pairs(everything, features) == ((0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
    pairs = sphere_pairs(dataclasses.replace(spec, contact_exclude=()), features)
    assert pairs == ((0, 3), (1, 3), (2, 3))


def test_two_balls_pair():
    spec = load_model_spec(example_path("two_balls"))
    features = contact_features(spec)
    (pair,) = sphere_pairs(spec, features)
    positions = np.array([b.position for b in spec.bodies])
    i, j = pair
    dist, normal = body_pair_distance(positions[i], features.radius[i], positions[j],
                                      features.radius[j])
    assert float(dist) == pytest.approx(0.8)
    np.testing.assert_allclose(normal, [-1, 0, 0])
