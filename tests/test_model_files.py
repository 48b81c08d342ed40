"""Model files: loading, mass properties, round trips, error messages, example physics."""

import dataclasses
import pathlib

import numpy as np
import pytest
import trimesh

from newtonjax._io import (dump_model_spec, dumps_model_spec, load_model_spec,
                           loads_model_spec, validate_spec)
from newtonjax._mass import shape_mass_properties, shape_trimesh
from newtonjax._spec import ModelError, ShapeSpec, TerrainSpec
from newtonjax.models import example_path, list_examples

from helpers import assert_specs_equal, joint_velocity_residual, rotation_matrix

EXAMPLES = ["biped", "biped_stairs", "bouncing_ball", "chain5", "double_pendulum", "four_bar", "incline",
            "pendulum", "planar_arm", "resting_box", "spinning_box", "stairs", "table_push", "tree9", "two_balls"]

# The issue's example of the format, read as text to load it from a string.
ISSUE_SNIPPET = (pathlib.Path(__file__).parent / "data/issue_double_pendulum.toml").read_text()


def test_list_examples():
    assert list_examples() == EXAMPLES
    assert example_path("pendulum.toml") == example_path("pendulum")
    with pytest.raises(ValueError, match="four_bar"):
        example_path("three_bar")


@pytest.mark.parametrize("name", EXAMPLES)
def test_example_loads(name):
    spec = load_model_spec(example_path(name))
    assert spec.name == name and spec.source == str(example_path(name))
    validate_spec(spec)


def test_issue_snippet_loads():
    spec = loads_model_spec(ISSUE_SNIPPET)
    upper, lower = spec.bodies
    assert upper.name == "upper" and upper.density == 1000.0
    np.testing.assert_array_equal(upper.inertia, np.diag([0.084, 0.084, 0.0004]))
    np.testing.assert_array_equal(upper.position, [0.0, 0.0, -0.5])
    assert upper.shape == ShapeSpec(kind="box", size=(0.05, 0.05, 1.0))
    shoulder = spec.joints[0]
    assert (shoulder.kind, shoulder.parent, shoulder.child) == ("revolute", "world", "upper")
    np.testing.assert_array_equal(shoulder.axes[0], [0.0, 1.0, 0.0])
    assert shoulder.stiffness == (0.0,) and shoulder.rest == (0.0,) and not shoulder.actuated
    assert spec.joints[1].stiffness == ()  # absent: no spring
    (tendon,) = spec.springs
    assert (tendon.body_a, tendon.body_b, tendon.stiffness) == ("upper", "lower", 100.0)
    assert (tendon.damping, tendon.rest_length) == (1.0, 0.3)
    assert spec.baumgarte_time == 0.01 and spec.source == "<string>"


# --- mass properties ---

RHO = 700.0


@pytest.mark.parametrize("shape, volume, moments", [
    (ShapeSpec("box", size=(0.1, 0.2, 0.4)), 0.008, np.array([0.2, 0.17, 0.05]) / 12),
    (ShapeSpec("sphere", radius=0.3), 4 / 3 * np.pi * 0.027, np.full(3, 0.4 * 0.09)),
    # cylinder: (3 r^2 + h^2) / 12 across, r^2 / 2 along its axis
    (ShapeSpec("cylinder", radius=0.1, length=0.5), np.pi * 0.01 * 0.5,
     np.array([0.28 / 12, 0.28 / 12, 0.005]))], ids=["box", "sphere", "cylinder"])
def test_primitive_mass(shape, volume, moments):
    mass, inertia, com = shape_mass_properties(shape, RHO)
    assert mass == pytest.approx(RHO * volume, rel=1e-14)
    np.testing.assert_allclose(inertia, mass * np.diag(moments), rtol=1e-14)
    np.testing.assert_array_equal(com, 0.0)


def test_capsule_mass():
    r, h = 0.1, 0.5
    mass, inertia, _ = shape_mass_properties(ShapeSpec("capsule", radius=r, length=h), RHO)
    m_cyl, m_hemi = RHO * np.pi * r**2 * h, RHO * 2 / 3 * np.pi * r**3
    assert mass == pytest.approx(m_cyl + 2 * m_hemi)
    # Hemisphere about its own COM (83/320 m r^2), moved to the capsule centre.
    arm = h / 2 + 3 * r / 8
    transverse = m_cyl * (3 * r**2 + h**2) / 12 + 2 * m_hemi * (83 / 320 * r**2 + arm**2)
    axial = m_cyl * r**2 / 2 + 2 * 0.4 * m_hemi * r**2
    np.testing.assert_allclose(inertia, np.diag([transverse, transverse, axial]), rtol=1e-12)
    # Independently, a fine tessellation converges to the same numbers.
    mesh = trimesh.creation.capsule(height=h, radius=r, count=[256, 256])
    np.testing.assert_allclose(mesh.moment_inertia * RHO, inertia, rtol=2e-3, atol=1e-12)


@pytest.mark.parametrize("shape", [
    ShapeSpec("box", size=(0.1, 0.2, 0.4)), ShapeSpec("sphere", radius=0.2),
    ShapeSpec("capsule", radius=0.05, length=0.3),
    ShapeSpec("cylinder", radius=0.05, length=0.3)])
def test_shape_trimesh_matches_mass(shape):
    mesh = shape_trimesh(shape)
    mass, inertia, _ = shape_mass_properties(shape, 1.0)
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(mass, rel=0.02)
    np.testing.assert_allclose(mesh.center_mass, 0.0, atol=1e-9)


def _box_stl(tmp_path, extents=(0.2, 0.3, 0.5), centre=(1.0, 2.0, 3.0), name="box.stl"):
    mesh = trimesh.creation.box(extents=extents)
    mesh.apply_translation(centre)
    mesh.export(tmp_path / name)
    return tmp_path / name


def test_mesh_mass_from_file(tmp_path):
    _box_stl(tmp_path)
    model = tmp_path / "m.toml"
    model.write_text('[[bodies]]\nname = "b"\nposition = [0, 0, 0]\n'
                     'shape = { kind = "mesh", file = "box.stl", scale = 2.0 }\n'
                     'density = 500.0\n')
    (body,) = load_model_spec(model).bodies
    x, y, z = 0.4, 0.6, 1.0  # scaled by 2; STL stores float32, hence the tolerances
    assert body.mass == pytest.approx(500.0 * x * y * z, rel=1e-6)
    expected = body.mass / 12 * np.diag([y * y + z * z, x * x + z * z, x * x + y * y])
    np.testing.assert_allclose(body.inertia, expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(body.shape.offset, [2.0, 4.0, 6.0], rtol=1e-6)
    assert body.shape.file == str(tmp_path / "box.stl")
    # Drawn centred on the COM.
    np.testing.assert_allclose(shape_trimesh(body.shape).center_mass, 0.0, atol=1e-12)


def test_mass_rules():
    base = '[[bodies]]\nname = "b"\nposition = [0, 0, 0]\n'
    box = 'shape = { kind = "box", size = [0.1, 0.2, 0.4] }\n'
    full = shape_mass_properties(ShapeSpec("box", size=(0.1, 0.2, 0.4)), 1000.0)
    (body,) = loads_model_spec(base + box).bodies  # default density 1000
    assert body.mass == pytest.approx(full[0]) and body.density is None
    np.testing.assert_allclose(body.inertia, full[1])
    (body,) = loads_model_spec(base + box + "mass = 3.0\n").bodies  # scaled to the mass
    np.testing.assert_allclose(body.inertia, full[1] * 3.0 / full[0])
    (body,) = loads_model_spec(base + box + "inertia = [1, 1, 1]\n").bodies
    assert body.mass == pytest.approx(full[0])
    np.testing.assert_array_equal(body.inertia, np.eye(3))


# --- round trip ---

@pytest.mark.parametrize("name", EXAMPLES)
def test_round_trip(name, tmp_path):
    spec = load_model_spec(example_path(name))
    assert_specs_equal(spec, loads_model_spec(dumps_model_spec(spec)))
    dump_model_spec(spec, tmp_path / "again.toml")
    assert_specs_equal(spec, load_model_spec(tmp_path / "again.toml"))


def test_round_trip_everything(tmp_path):
    _box_stl(tmp_path)
    text = ISSUE_SNIPPET.replace('kind = "box", size = [0.05, 0.05, 1.0]',
                                 'kind = "mesh", file = "box.stl"')
    text = text.replace('name = "elbow"\nkind = "revolute"',
                        'name = "elbow"\nkind = "universal"\nstiffness = [1.0, 2.0]')
    text = text.replace("axis = [0.0, 1.0, 0.0]\n[[springs]]",
                        "axes = [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]\n[[springs]]")
    spec = load_model_spec(_write(tmp_path, text, "everything.toml"))
    assert spec.joints[1].stiffness == (1.0, 2.0) and spec.bodies[0].shape.kind == "mesh"
    assert_specs_equal(spec, loads_model_spec(dumps_model_spec(spec)))


# --- errors ---

def _write(folder, text, name="bad_model.toml"):
    (folder / name).write_text(text)
    return folder / name


BASE = """name = "bad"
[[bodies]]
name = "upper"
mass = 1.0
inertia = [0.084, 0.084, 0.0004]
position = [0.0, 0.0, -0.5]
[[bodies]]
name = "lower"
mass = 1.0
inertia = [0.084, 0.084, 0.0004]
position = [0.0, 0.0, -1.5]
[[joints]]
name = "shoulder"
kind = "revolute"
parent = "world"
child = "upper"
anchor = [0.0, 0.0, 0.0]
axis = [0.0, 1.0, 0.0]
[[joints]]
name = "elbow"
kind = "revolute"
parent = "upper"
child = "lower"
anchor = [0.0, 0.0, -1.0]
axis = [0.0, 1.0, 0.0]
"""
UPPER, LOWER = "bodies[0] 'upper'", "bodies[1] 'lower'"
SHOULDER, ELBOW = "joints[0] 'shoulder'", "joints[1] 'elbow'"
SHOULDER_LINES = BASE.split("[[joints]]")[1].split("\n", 2)[2].rstrip("\n")
ELBOW_LINES = BASE.split("[[joints]]")[2].split("\n", 2)[2].rstrip("\n")


def _as_kind(lines, kind, extra):
    """(old, new) turning a joint of BASE into `kind`, its axis line replaced by `extra`."""
    body = lines.replace('kind = "revolute"', f'kind = "{kind}"').rsplit("\n", 1)[0]
    return lines, f"{body}\n{extra}"


MESH = 'shape = { kind = "mesh", file = "%s" }\nposition = [0.0, 0.0, -0.5]'
SPRING = ('\n[[springs]]\nname = "s"\nbody_a = "upper"\npoint_a = [0, 0, 0]\n'
          'body_b = "%s"\npoint_b = [0, 0, 0]\nstiffness = 1.0\n')
STAIRS = """
[[terrain]]
name = "steps"
kind = "stairs"
start = 1.0
rise = 0.15
run = 0.3
count = 8
width = 2.0
friction = 0.8
"""
STEPS = "terrain[0] 'steps'"

# (id, (old, new) replaced once in BASE (or text appended), entry, field, message part)
BAD = [
    ("syntax", ("mass = 1.0\ninertia", "mass = = 1.0\ninertia"), None, None, ":4: TOML syntax"),
    ("mass_type", ('mass = 1.0\ninertia', 'mass = "heavy"\ninertia'), UPPER, "mass",
     "expected a number, got a string ('heavy')"),
    ("position_len", ("[0.0, 0.0, -0.5]", "[0.0, -0.5]"), UPPER, "position", "array of 3"),
    ("missing_position", ("position = [0.0, 0.0, -1.5]\n", ""), LOWER, "position",
     "missing required field 'position'"),
    ("typo", ("mass = 1.0\ninertia", "mas = 1.0\ninertia"), UPPER, "mas",
     "did you mean 'mass'?"),
    ("top_typo", ('name = "bad"', 'name = "bad"\ngravty = [0, 0, -9.81]'), None, "gravty",
     "did you mean 'gravity'?"),
    ("unknown_parent", ('parent = "upper"', 'parent = "uper"'), ELBOW, "parent",
     "unknown body 'uper'; did you mean 'upper'?"),
    ("unknown_child", ('child = "lower"', 'child = "loser"'), ELBOW, "child",
     "unknown body 'loser'"),
    ("child_world", ('child = "lower"', 'child = "world"'), ELBOW, "child", "must be a body"),
    ("duplicate_body", ('name = "lower"', 'name = "upper"'), "bodies[1] 'upper'", "name",
     "duplicate name 'upper' (also bodies[0])"),
    ("duplicate_joint", ('name = "elbow"', 'name = "shoulder"'), "joints[1] 'shoulder'",
     "name", "duplicate name"),
    ("world_body", ('name = "lower"', 'name = "world"'), "bodies[1] 'world'", "name",
     "reserved"),
    ("mass_negative", ("mass = 1.0\ninertia", "mass = -2.0\ninertia"), UPPER, "mass",
     "positive"),
    ("inertia_asymmetric", ("inertia = [0.084, 0.084, 0.0004]",
                            "inertia = [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]"), UPPER,
     "inertia", "symmetric"),
    ("inertia_indefinite", ("[0.084, 0.084, 0.0004]", "[0.084, 0.084, -0.0004]"), UPPER,
     "inertia", "positive definite"),
    ("triangle", ("[0.084, 0.084, 0.0004]", "[0.1, 0.1, 0.3]"), UPPER, "inertia",
     "triangle inequality"),
    ("zero_axis", ("axis = [0.0, 1.0, 0.0]", "axis = [0.0, 0.0, 0.0]"), SHOULDER, "axis",
     "zero"),
    ("universal_axes", _as_kind(ELBOW_LINES, "universal", "axes = [[0, 1, 0], [0, 1, 0.1]]"),
     ELBOW, "axes", "perpendicular"),
    ("axis_on_universal", ('kind = "revolute"\nparent = "upper"',
                           'kind = "universal"\nparent = "upper"'), ELBOW, "axis",
     "use 'axes'"),
    ("self_joint", ('parent = "upper"', 'parent = "lower"'), ELBOW, "child", "itself"),
    ("joint_kind", ('kind = "revolute"\nparent = "upper"', 'kind = "hinge"\nparent = "upper"'),
     ELBOW, "kind", "supported: spherical, revolute, universal, prismatic, fixed"),
    ("shape_kind", ("position = [0.0, 0.0, -0.5]",
                    'position = [0.0, 0.0, -0.5]\nshape = { kind = "cone" }'), UPPER,
     "shape.kind", "supported: box, sphere, capsule, cylinder, mesh"),
    ("shape_key", ("position = [0.0, 0.0, -0.5]",
                   'position = [0.0, 0.0, -0.5]\nshape = { kind = "sphere", size = [1, 1, 1] }'),
     UPPER, "shape.size", "takes no 'size'"),
    ("radius_negative", ("position = [0.0, 0.0, -0.5]", 'position = [0.0, 0.0, -0.5]\n'
                         'shape = { kind = "capsule", radius = -0.1, length = 1.0 }'), UPPER,
     "shape.radius", "positive"),
    ("no_mass_source", ("inertia = [0.084, 0.084, 0.0004]\nposition = [0.0, 0.0, -0.5]",
                        "position = [0.0, 0.0, -0.5]"), UPPER, "inertia",
     "give mass and inertia, or a shape"),
    ("mesh_missing", ("mass = 1.0\ninertia = [0.084, 0.084, 0.0004]\nposition = [0.0, 0.0, -0.5]",
                      MESH % "nowhere.stl"), UPPER, "shape.file", "does not exist"),
    ("mesh_garbage", ("mass = 1.0\ninertia = [0.084, 0.084, 0.0004]\nposition = [0.0, 0.0, -0.5]",
                      MESH % "garbage.stl"), UPPER, "shape.file", "no triangles"),
    ("mesh_open", ("mass = 1.0\ninertia = [0.084, 0.084, 0.0004]\nposition = [0.0, 0.0, -0.5]",
                   MESH % "open.stl"), UPPER, "shape.file", "not watertight"),
    ("stiffness_count", _as_kind(SHOULDER_LINES, "spherical", "stiffness = [1.0, 2.0]"),
     SHOULDER, "stiffness", "3 degrees of freedom, so stiffness takes 3 values, got 2"),
    ("rest_count", ("axis = [0.0, 1.0, 0.0]\n[[joints]]",
                    "axis = [0.0, 1.0, 0.0]\nrest = [0.1, 0.2]\n[[joints]]"), SHOULDER, "rest",
     "1 degree of freedom, so rest takes 1 value, got 2"),
    ("fixed_damping", _as_kind(SHOULDER_LINES, "fixed", "damping = 1.0"), SHOULDER, "damping",
     "no degrees of freedom"),
    ("nan", ("[0.0, 0.0, -1.5]", "[nan, 0.0, -1.5]"), LOWER, "position", "finite"),
    ("inf_mass", ("mass = 1.0\ninertia", "mass = inf\ninertia"), UPPER, "mass", "finite"),
    ("zero_quaternion", ("position = [0.0, 0.0, -1.5]",
                         "position = [0.0, 0.0, -1.5]\norientation = [0, 0, 0, 0]"), LOWER,
     "orientation", "zero norm"),
    ("actuated_type", ("axis = [0.0, 1.0, 0.0]\n[[joints]]",
                       'axis = [0.0, 1.0, 0.0]\nactuated = "yes"\n[[joints]]'), SHOULDER,
     "actuated", "true or false"),
    ("spring_body", ("", SPRING % "lowr"), "springs[0] 's'", "body_b", "did you mean 'lower'?"),
    # --- terrain and contact ---
    ("terrain_kind", ("", '\n[[terrain]]\nkind = "plain"\n'), "terrain[0]", "kind",
     "did you mean 'plane'?"),
    ("terrain_key", ("", '\n[[terrain]]\nkind = "plane"\nsize = [1, 1, 1]\n'), "terrain[0]",
     "size", "a plane entry takes no 'size'"),
    ("terrain_typo", ("", '\n[[terrain]]\nkind = "plane"\nfricton = 0.5\n'), "terrain[0]",
     "fricton", "did you mean 'friction'?"),
    ("plane_zero_normal", ("", '\n[[terrain]]\nname = "floor"\nkind = "plane"\n'
                               'normal = [0.0, 0.0, 0.0]\n'), "terrain[0] 'floor'", "normal",
     "plane normal is zero"),
    ("box_missing_size", ("", '\n[[terrain]]\nkind = "box"\ncenter = [0, 0, 0]\n'),
     "terrain[0]", "size", "missing required field 'size'"),
    ("box_size", ("", '\n[[terrain]]\nkind = "box"\ncenter = [0, 0, 0]\n'
                      'size = [1.0, 0.0, 1.0]\n'), "terrain[0]", "size",
     "edge lengths must be positive"),
    ("terrain_friction", ("", '\n[[terrain]]\nkind = "plane"\nfriction = -0.1\n'),
     "terrain[0]", "friction", "non-negative"),
    ("terrain_restitution", ("", '\n[[terrain]]\nkind = "plane"\nrestitution = 1.5\n'),
     "terrain[0]", "restitution", "must lie in [0, 1]"),
    ("duplicate_terrain", ("", '\n[[terrain]]\nname = "floor"\nkind = "plane"\n'
                               '[[terrain]]\nname = "floor"\nkind = "plane"\noffset = 1.0\n'),
     "terrain[1] 'floor'", "name", "duplicate name 'floor' (also terrain[0])"),
    ("stairs_count", ("", STAIRS.replace("count = 8", "count = 0")), STEPS, "count",
     "at least one step, got count = 0"),
    ("stairs_count_type", ("", STAIRS.replace("count = 8", "count = 8.5")), STEPS, "count",
     "expected an integer, got a float (8.5)"),
    ("stairs_rise", ("", STAIRS.replace("rise = 0.15", "rise = 0.0")), STEPS, "rise",
     "positive"),
    ("stairs_run", ("", STAIRS.replace("run = 0.3", "run = -0.3")), STEPS, "run", "positive"),
    ("stairs_missing", ("", STAIRS.replace("width = 2.0\n", "")), STEPS, "width",
     "missing required field 'width'"),
    ("stairs_friction", ("", STAIRS.replace("friction = 0.8", "friction = -1.0")), STEPS,
     "friction", "non-negative"),
    ("stairs_key", ("", STAIRS.replace("width = 2.0", "width = 2.0\nsize = [1, 1, 1]")), STEPS,
     "size", "a stairs entry takes no 'size'"),
    ("contact_kind", ("position = [0.0, 0.0, -0.5]",
                      'position = [0.0, 0.0, -0.5]\ncontact = "shapes"'), UPPER, "contact",
     "did you mean 'shape'?"),
    ("contact_no_shape", ("position = [0.0, 0.0, -0.5]",
                          'position = [0.0, 0.0, -0.5]\ncontact = "shape"'), UPPER, "contact",
     "the body has none; add a shape, or give contact_points"),
    ("contact_points_row", ("position = [0.0, 0.0, -0.5]",
                            "position = [0.0, 0.0, -0.5]\ncontact_points = [[0.0, 0.1]]"),
     UPPER, "contact_points", "expected an array of 3 numbers"),
    ("contact_points_flat", ("position = [0.0, 0.0, -0.5]",
                             "position = [0.0, 0.0, -0.5]\ncontact_points = [0.0, 0.1, 0.2]"),
     UPPER, "contact_points", "expected an array of 3 numbers, got a float"),
    ("contact_points_empty", ("position = [0.0, 0.0, -0.5]",
                              "position = [0.0, 0.0, -0.5]\ncontact_points = []"),
     UPPER, "contact_points", "expected an array of points"),
    ("body_restitution", ("position = [0.0, 0.0, -0.5]", "position = [0.0, 0.0, -0.5]\n"
                          "contact_points = [[0, 0, -0.5]]\nrestitution = -0.5"), UPPER,
     "restitution", "must lie in [0, 1]"),
    ("body_friction_alone", ("position = [0.0, 0.0, -0.5]",
                             "position = [0.0, 0.0, -0.5]\nfriction = 0.5"), UPPER, "friction",
     "no contact geometry"),
    ("exclude_unknown", ('name = "bad"', 'name = "bad"\ncontact_exclude = [["upper", "lowr"]]'),
     None, "contact_exclude", "unknown body 'lowr'; did you mean 'lower'?"),
    ("exclude_self", ('name = "bad"', 'name = "bad"\ncontact_exclude = [["upper", "upper"]]'),
     None, "contact_exclude", "from itself"),
    ("exclude_format", ('name = "bad"', 'name = "bad"\ncontact_exclude = ["upper", "lower"]'),
     None, "contact_exclude", "expected body-name pairs"),
    ("max_contacts_type", ('name = "bad"', 'name = "bad"\nmax_contacts = 4.0'), None,
     "max_contacts", "expected an integer"),
    # --- issue 8: more wrong types, missing fields, typos, degenerate axes, meshes ---
    ("bodies_string", (BASE, 'name = "bad"\nbodies = "upper"\n'), None, "bodies",
     "expected an array of tables ([[bodies]]), got a string ('upper')"),
    ("bodies_table", (BASE, 'name = "bad"\n[bodies]\nname = "a"\n'), None, "bodies",
     "expected an array of tables ([[bodies]]), got a table"),
    ("mass_bool", ("mass = 1.0\ninertia", "mass = true\ninertia"), UPPER, "mass",
     "expected a number, got a boolean (True)"),
    ("name_type", ('name = "upper"', "name = 3"), "bodies[0]", "name",
     "expected a string, got an integer (3)"),
    ("gravity_len", ('name = "bad"', 'name = "bad"\ngravity = [0.0, -9.81]'), None, "gravity",
     "expected an array of 3 numbers"),
    ("baumgarte_negative", ('name = "bad"', 'name = "bad"\nbaumgarte_time = -0.01'), None,
     "baumgarte_time", "must be a positive finite number"),
    ("touchdown_mode", ('name = "bad"', 'name = "bad"\ntouchdown = "stop"'), None,
     "touchdown", "must be one of 'finish', 'end', not 'stop'"),
    ("axis_string", ("axis = [0.0, 1.0, 0.0]", 'axis = "y"'), SHOULDER, "axis",
     "expected an array of 3 numbers, got a string ('y')"),
    ("joint_kind_type", ('kind = "revolute"', "kind = 1"), SHOULDER, "kind",
     "expected a string, got an integer (1)"),
    ("joint_missing_kind", ('kind = "revolute"\nparent = "world"', 'parent = "world"'), SHOULDER,
     "kind", "missing required field 'kind'"),
    ("joint_missing_parent", ('parent = "world"\n', ""), SHOULDER, "parent",
     "missing required field 'parent'"),
    ("joint_missing_anchor", ("anchor = [0.0, 0.0, 0.0]\n", ""), SHOULDER, "anchor",
     "missing required field 'anchor'"),
    ("joint_typo", ("anchor = [0.0, 0.0, 0.0]", "ancor = [0.0, 0.0, 0.0]"), SHOULDER, "ancor",
     "did you mean 'anchor'?"),
    ("spring_typo", ("", (SPRING % "lower").replace("stiffness", "stifness")), "springs[0] 's'",
     "stifness", "did you mean 'stiffness'?"),
    ("spring_missing", ("", (SPRING % "lower").replace("stiffness = 1.0\n", "")), "springs[0] 's'",
     "stiffness", "missing required field 'stiffness'"),
    ("spring_negative", ("", (SPRING % "lower").replace("1.0", "-1.0")), "springs[0] 's'",
     "stiffness", "non-negative"),
    ("shape_typo", ("position = [0.0, 0.0, -0.5]", 'position = [0.0, 0.0, -0.5]\n'
                    'shape = { kind = "sphere", radus = 0.1 }'), UPPER, "shape.radus",
     "did you mean 'radius'?"),
    ("shape_missing_kind", ("position = [0.0, 0.0, -0.5]",
                            "position = [0.0, 0.0, -0.5]\nshape = { radius = 0.1 }"), UPPER,
     "shape.kind", "missing required field 'shape.kind'"),
    ("tiny_axis", ("axis = [0.0, 1.0, 0.0]", "axis = [0.0, 1e-300, 0.0]"), SHOULDER, "axis",
     "joint axis is zero"),
    ("prismatic_zero_axis", _as_kind(SHOULDER_LINES, "prismatic", "axis = [0.0, 0.0, 0.0]"),
     SHOULDER, "axis", "joint axis is zero"),
    ("axis_on_spherical", ('kind = "revolute"\nparent = "world"', 'kind = "spherical"\nparent = "world"'),
     SHOULDER, "axis", "a spherical joint takes no 'axis'"),
    ("inertia_zero", ("[0.084, 0.084, 0.0004]", "[0.0, 0.0, 0.0]"), UPPER, "inertia",
     "positive definite"),
    ("inertia_shape", ("[0.084, 0.084, 0.0004]", "[[1, 0, 0], [0, 1, 0]]"), UPPER, "inertia",
     "expected 3 principal moments or a 3x3 array"),
    ("mass_zero", ("mass = 1.0\ninertia", "mass = 0.0\ninertia"), UPPER, "mass",
     "must be a positive finite number, got 0.0"),
    ("density_negative", ("mass = 1.0\ninertia = [0.084, 0.084, 0.0004]",
                          'shape = { kind = "sphere", radius = 0.1 }\ndensity = -5.0'), UPPER,
     "density", "must be a positive number"),
    ("duplicate_key", ("mass = 1.0\ninertia", "mass = 1.0\nmass = 2.0\ninertia"), None, None,
     ":5: TOML syntax error: Cannot overwrite a value"),
    ("mesh_folder", ("mass = 1.0\ninertia = [0.084, 0.084, 0.0004]\nposition = [0.0, 0.0, -0.5]",
                     MESH % "meshes"), UPPER, "shape.file", "is a folder, not a mesh file"),
    ("mesh_format", ("mass = 1.0\ninertia = [0.084, 0.084, 0.0004]\nposition = [0.0, 0.0, -0.5]",
                     MESH % "mesh.txt"), UPPER, "shape.file", "unsupported format '.txt'"),
    ("mesh_open_for_inertia", ("inertia = [0.084, 0.084, 0.0004]\nposition = [0.0, 0.0, -0.5]",
                               MESH % "open.stl"), UPPER, "shape.file",
     "not watertight, so it has no volume to take mass properties from"),
]


def _bad_text(case) -> str:
    """The model text of a BAD case: BASE with (old -> new) replaced once, or new appended."""
    name, (old, new) = case[0], case[1]
    if old:
        assert BASE.count(old) >= 1, f"case {name} does not apply to BASE"
        return BASE.replace(old, new, 1)
    return BASE + new


def _bad_meshes(folder):
    """The mesh files the BAD cases name: garbage, an open box, a folder, a text file."""
    (folder / "garbage.stl").write_text("this is not a mesh\n")
    open_box = trimesh.creation.box(extents=(1, 1, 1))
    open_box.update_faces(np.arange(len(open_box.faces)) > 0)  # drop one triangle
    open_box.export(folder / "open.stl")
    (folder / "meshes").mkdir(exist_ok=True)
    (folder / "mesh.txt").write_text("1 2 3\n")


@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_bad_model(case, tmp_path):
    name, (old, new), entry, field, part = case
    text = _bad_text(case)
    _bad_meshes(tmp_path)
    path = _write(tmp_path, text)
    with pytest.raises(ModelError) as info:
        load_model_spec(path)
    message = str(info.value)
    assert str(path) in message
    if entry is not None:
        assert entry in message and info.value.entry == entry
    if field is not None:
        assert f"field '{field}'" in message
    assert part in message
    if field is not None and info.value.line is not None:
        # The line of the field, or of the entry's header when the field is missing.
        line = text.splitlines()[info.value.line - 1].lstrip()
        assert line.startswith((field.split(".")[0], "[[")), message


def test_validate_python_spec():
    spec = loads_model_spec(BASE)
    upper = dataclasses.replace(spec.bodies[0], orientation=np.array([2.0, 0, 0, 0]))
    with pytest.raises(ModelError, match=r"bodies\[0\] 'upper', field 'orientation'.*unit"):
        validate_spec(dataclasses.replace(spec, bodies=(upper,) + spec.bodies[1:]))
    joint = dataclasses.replace(spec.joints[0], axes=(np.array([0.0, 2.0, 0.0]),))
    with pytest.raises(ModelError, match=r"joints\[0\] 'shoulder', field 'axis'.*unit"):
        validate_spec(dataclasses.replace(spec, joints=(joint,) + spec.joints[1:]))
    with pytest.raises(ModelError, match="no bodies"):
        validate_spec(dataclasses.replace(spec, bodies=(), joints=()))


def test_missing_file(tmp_path):
    with pytest.raises(ModelError, match="nothing.toml.*cannot read"):
        load_model_spec(tmp_path / "nothing.toml")
    with pytest.raises(ModelError, match="is a folder, not a model file"):
        load_model_spec(tmp_path)


def test_not_utf8(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(BASE.replace('"lower"', '"l\xf6wer"', 1).encode("latin-1"))
    with pytest.raises(ModelError) as info:
        load_model_spec(path)
    line = BASE.splitlines().index('name = "lower"') + 1
    assert info.value.line == line
    assert str(info.value) == f"{path}:{line}: not UTF-8 text (byte 0xf6 at line {line}): TOML files are UTF-8; " \
                              "re-save it as UTF-8"


def test_open_mesh_with_given_mass_properties_loads(tmp_path):
    """A mesh that is not watertight is fine for drawing and contact when nothing is
    computed from its volume (mass, inertia and offset given)."""
    _bad_meshes(tmp_path)
    text = BASE.replace("position = [0.0, 0.0, -0.5]", 'position = [0.0, 0.0, -0.5]\n'
                        'shape = { kind = "mesh", file = "open.stl", offset = [0.0, 0.0, 0.0] }', 1)
    (body, _) = load_model_spec(_write(tmp_path, text)).bodies
    assert body.mass == 1.0 and body.shape.file == str(tmp_path / "open.stl")


# --- the examples are consistent at t = 0 ---

@pytest.mark.parametrize("name", EXAMPLES)
def test_example_joint_velocities_consistent(name):
    spec = load_model_spec(example_path(name))
    for joint in spec.joints:
        dv, dw = joint_velocity_residual(spec, joint)
        np.testing.assert_allclose(dv, 0.0, atol=1e-12, err_msg=joint.name)
        np.testing.assert_allclose(dw, 0.0, atol=1e-12, err_msg=joint.name)


@pytest.mark.parametrize("name", EXAMPLES)
def test_example_anchors_on_bodies(name):
    # Each anchor lies on (or within 2 cm of) the shapes of both bodies it joins.
    spec = load_model_spec(example_path(name))
    bodies = {b.name: b for b in spec.bodies}
    for joint in spec.joints:
        for body in (bodies.get(joint.parent), bodies[joint.child]):
            if body is None:
                continue
            local = rotation_matrix(body.orientation).T @ (joint.anchor - body.position)
            assert _outside(body.shape, local) < 0.02, (joint.name, body.name, local)


def _outside(shape, p):
    """Distance of body point `p` outside a primitive shape (negative inside)."""
    if shape.kind == "sphere":
        return np.linalg.norm(p) - shape.radius
    if shape.kind == "capsule":
        axis_point = [0, 0, np.clip(p[2], -shape.length / 2, shape.length / 2)]
        return np.linalg.norm(p - axis_point) - shape.radius
    if shape.kind == "box":
        q = np.abs(p) - np.asarray(shape.size) / 2
    else:  # cylinder
        q = np.array([np.hypot(p[0], p[1]) - shape.radius, abs(p[2]) - shape.length / 2])
    return np.linalg.norm(np.maximum(q, 0)) + min(q.max(), 0)


def test_example_numbers():
    (rod,) = load_model_spec(example_path("pendulum")).bodies
    np.testing.assert_allclose(rod.inertia, np.diag([1.0004, 1.0004, 0.0008]) / 12)
    np.testing.assert_allclose(rotation_matrix(rod.orientation) @ [0, 0, -1],
                               [-np.sin(0.2), 0, -np.cos(0.2)])
    (box,) = load_model_spec(example_path("spinning_box")).bodies
    moments = np.diag(box.inertia)
    assert moments[2] < moments[1] < moments[0]  # body y is the intermediate axis
    tree = load_model_spec(example_path("tree9"))
    assert sum(b.mass for b in tree.bodies) == pytest.approx(84.96)
    torso = tree.bodies[0]
    for body in tree.bodies:
        np.testing.assert_allclose(body.angular_velocity, [0.5, 1.0, 0.3])
        expected = [0.5, 0, 2.0] + np.cross([0.5, 1.0, 0.3], body.position - torso.position)
        np.testing.assert_allclose(body.velocity, expected, atol=1e-12)
    assert {j.parent for j in tree.joints} <= {b.name for b in tree.bodies}  # floating
    chain = load_model_spec(example_path("chain5"))
    assert chain.bodies[0].mass == pytest.approx(1000 * np.pi * 0.03**2 * (0.3 + 0.04))


# --- terrain and contact ---

CONTACT_SNIPPET = (pathlib.Path(__file__).parent / "data/issue_contact.toml").read_text()


def test_issue_contact_snippet_loads():
    spec = loads_model_spec(CONTACT_SNIPPET)
    floor, table = spec.terrain
    assert (floor.name, floor.kind, floor.offset, floor.friction) == ("terrain[0]", "plane",
                                                                      0.0, 0.8)
    np.testing.assert_array_equal(floor.normal, [0, 0, 1])
    assert (table.name, table.kind, table.friction, table.restitution) == ("terrain[1]", "box",
                                                                           0.3, 0.0)
    np.testing.assert_array_equal(table.center, [0.0, 0.0, 0.4])
    np.testing.assert_array_equal(table.size, [2.0, 1.0, 0.8])
    (ball,) = spec.bodies
    assert ball.contact == "shape" and ball.contact_points is None
    assert ball.restitution is None and ball.friction is None
    assert spec.contact_exclude == () and spec.max_contacts is None


def test_terrain_entries():
    spec = loads_model_spec(BASE.replace('name = "upper"', 'name = "upper"\ncontact = "shape"\n'
                                         'shape = { kind = "sphere", radius = 0.1 }') + """
[[terrain]]
kind = "plane"
normal = [0.0, 3.0, 4.0]
offset = 0.5
[[terrain]]
kind = "stairs"
start = -1.0
rise = 0.2
run = 0.5
count = 3
width = 1.0
base = 0.1
center_y = 2.0
restitution = 0.25
[[terrain]]
name = "top"
kind = "stairs"
start = 0.0
rise = 0.1
run = 0.2
count = 2
width = 1.0
landing = 1.2
""")
    plane = spec.terrain[0]
    np.testing.assert_allclose(plane.normal, [0.0, 0.6, 0.8], rtol=1e-15)  # normalised
    assert plane.offset == 0.5 and plane.restitution == 0.0 and plane.group is None
    steps = spec.terrain[1:4]
    assert [s.name for s in steps] == [f"stairs[1].step[{k}]" for k in range(3)]
    assert {s.group for s in steps} == {"stairs[1]"}
    for k, step in enumerate(steps):
        # x in [start + k run, start + (k + 1) run], z in [base, base + (k + 1) rise].
        np.testing.assert_allclose(step.center, [-1.0 + (k + 0.5) * 0.5, 2.0,
                                                 0.1 + (k + 1) * 0.1])
        np.testing.assert_allclose(step.size, [0.5, 1.0, (k + 1) * 0.2])
        assert (step.friction, step.restitution) == (0.8, 0.25)
    first, landing = spec.terrain[4:]
    assert (first.name, landing.name, landing.group) == ("top.step[0]", "top.step[1]", "top")
    np.testing.assert_allclose(landing.center, [0.2 + 0.6, 0.0, 0.1])  # 1.2 m deep landing
    np.testing.assert_allclose(landing.size, [1.2, 1.0, 0.2])


def test_max_contacts():
    points = ('position = [0.0, 0.0, -1.5]\n'
              'contact_points = [[0, 0, 0.5], [0, 0, -0.5], [0, 0.1, 0]]')
    base = BASE.replace("position = [0.0, 0.0, -1.5]", points)
    for value in (3, 16):
        text = base.replace('name = "bad"', f'name = "bad"\nmax_contacts = {value}')
        spec = loads_model_spec(text)
        assert spec.max_contacts == value
        again = loads_model_spec(dumps_model_spec(spec))
        assert again.max_contacts == value and isinstance(again.max_contacts, int)
    with pytest.raises(ModelError) as info:
        loads_model_spec(base.replace('name = "bad"', 'name = "bad"\nmax_contacts = 2'))
    message = str(info.value)
    assert "field 'max_contacts'" in message and "<string>:2" in message
    assert "3 contact features (lower: 3)" in message and "max_contacts >= 3" in message


def test_round_trip_contact(tmp_path):
    text = CHAIN_WITH_TERRAIN
    spec = load_model_spec(_write(tmp_path, text, "contact.toml"))
    assert spec.contact_exclude == (("lower", "upper"),) and spec.max_contacts == 12
    assert [t.group for t in spec.terrain] == [None, None, "stairs[2]", "stairs[2]"]
    again = loads_model_spec(dumps_model_spec(spec))
    # `contact_exclude` holds names, which assert_specs_equal does not compare.
    assert again.contact_exclude == spec.contact_exclude
    assert_specs_equal(dataclasses.replace(spec, contact_exclude=()),
                       dataclasses.replace(again, contact_exclude=()))
    upper = again.bodies[0]
    assert (upper.contact, upper.restitution, upper.friction) == ("shape", 0.4, 0.6)
    np.testing.assert_array_equal(again.bodies[1].contact_points, [[0, 0, -0.5], [0, 0.1, 0]])


CHAIN_WITH_TERRAIN = BASE.replace('name = "bad"', 'name = "bad"\nmax_contacts = 12\n'
                                  'contact_exclude = [["lower", "upper"]]').replace(
    'name = "upper"', 'name = "upper"\ncontact = "shape"\nrestitution = 0.4\nfriction = 0.6\n'
    'shape = { kind = "capsule", radius = 0.05, length = 0.9 }').replace(
    "position = [0.0, 0.0, -1.5]",
    "position = [0.0, 0.0, -1.5]\ncontact_points = [[0, 0, -0.5], [0, 0.1, 0]]") + """
[[terrain]]
name = "floor"
kind = "plane"
normal = [0.0, 0.0, 1.0]
offset = -2.0
restitution = 0.3
[[terrain]]
name = "table"
kind = "box"
center = [0.5, 0.0, -1.8]
size = [0.4, 0.4, 0.4]
friction = 0.2
[[terrain]]
kind = "stairs"
start = 1.0
rise = 0.1
run = 0.25
count = 2
width = 1.0
"""


def test_validate_python_terrain():
    spec = loads_model_spec(CHAIN_WITH_TERRAIN)
    floor = dataclasses.replace(spec.terrain[0], normal=np.array([0.0, 0.0, 2.0]))
    with pytest.raises(ModelError, match=r"terrain\[0\] 'floor', field 'normal'.*unit"):
        validate_spec(dataclasses.replace(spec, terrain=(floor,)))
    stairs = TerrainSpec("steps", "stairs")
    with pytest.raises(ModelError, match=r"terrain\[0\] 'steps', field 'kind'.*expanded"):
        validate_spec(dataclasses.replace(spec, terrain=(stairs,)))
    lower = dataclasses.replace(spec.bodies[1], contact_points=np.zeros((2, 2)))
    with pytest.raises(ModelError, match=r"'lower', field 'contact_points'.*\(k, 3\)"):
        validate_spec(dataclasses.replace(spec, bodies=(spec.bodies[0], lower)))
    with pytest.raises(ModelError, match=r"field 'max_contacts'.*non-negative integer"):
        validate_spec(dataclasses.replace(spec, max_contacts=-1))
    with pytest.raises(ModelError, match=r"field 'contact_exclude'.*world.*cannot be excluded"):
        validate_spec(dataclasses.replace(spec, contact_exclude=(("upper", "world"),)))
