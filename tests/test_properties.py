"""Property-based tests (hypothesis) over random valid chains and trees (issue 8).

Each model has three bodies with random masses, inertias (of random boxes), orientations,
link vectors and joint axes, built with the Python model API (`ModelSpec`, `build_model`),
no contact, released from rest under gravity. Two structures (a chain and a tree, each
with a fixed set of joint kinds) keep the compile count at two: everything random is an
array leaf of the `Model`, so every example of a structure reuses one compiled rollout.

Properties, over 0.4 s at dt = 1 ms (semi-implicit Euler, velocity-level joint rows),
measured against the motion's own acceleration scale S = |g| + max|a| + L max|alpha| +
L max|w|^2 (L: the model's size; a, alpha, w from the recorded velocities):
- the solver's KKT residual is small: max |A x - b| <= 1e-6 S, and below the residual
  limit (1e-3) at which `rollout_status` reports conflicting equations (the rows of a
  tree are independent and consistent). Measured over 30 examples of each structure:
  up to 4.7e-10 S (chains) and 3.7e-8 S (trees), 7.8e-6 m/s^2; before the range-space
  solve refined its answer, the compliance left up to 6.9e-4 S (0.15 m/s^2), and 16 of
  the 60 would have been reported as conflicts;
- passive energy does not grow: semi-implicit Euler is symplectic for the unconstrained
  part and the velocity-level projection only removes energy, so max_t E(t) - E(0) is
  bounded by O(dt) of the model's energy scale; we require <= 10 dt M |g| L (measured:
  at most 0.5% of that bound; most examples only lose energy), which a step that pumps
  energy fails at once (`test_energy_criterion_catches_an_energy_pump`);
- joint constraint error stays bounded: <= dt^2 S, what one step's curvature can open
  before the next step's velocity-level rows remove it (measured up to 0.51 dt^2 S);
- a model round-trips through its file format (TOML text and back: an equal spec and a
  rebuilt model with the same arrays, to 1e-14: the loader normalises axes and
  quaternions again, which may move their last bit).
"""

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings, strategies as st

import newtonjax as nj
from newtonjax._diagnose import RESIDUAL_LIMIT
from newtonjax._spec import BodySpec, JointSpec, ModelSpec

from helpers import assert_specs_equal

DT = 1e-3
N_STEPS = 400
G = 9.81

# (parent of each body, joint kinds): a chain and a tree of three bodies.
STRUCTURES = {
    "chain": (("world", "b0", "b1"), ("revolute", "universal", "spherical")),
    "tree": (("world", "b0", "b0"), ("spherical", "revolute", "prismatic")),
}

unit = st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda v: np.linalg.norm(v) > 0.2).map(
    lambda v: np.asarray(v) / np.linalg.norm(v))


@st.composite
def models(draw, structure: str) -> ModelSpec:
    """A random valid model of the given structure (see the module docstring)."""
    parents, kinds = STRUCTURES[structure]
    bodies, joints, tip = [], [], {"world": np.zeros(3)}
    for i, (parent, kind) in enumerate(zip(parents, kinds)):
        anchor = tip[parent]
        link = draw(unit) * draw(st.floats(0.15, 0.5))  # joint anchor -> COM
        mass = draw(st.floats(0.2, 5.0))
        a, b, c = draw(st.tuples(*[st.floats(0.03, 0.3)] * 3))
        inertia = mass / 12 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
        q = np.asarray(draw(st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(lambda v: np.linalg.norm(v) > 0.2)))
        name = f"b{i}"
        bodies.append(BodySpec(name=name, mass=mass, inertia=inertia, position=anchor + link,
                               orientation=q / np.linalg.norm(q)))
        tip[name] = anchor + 2 * link  # the child's joint sits beyond the COM
        axes = ()
        if kind in ("revolute", "prismatic"):
            axes = (draw(unit),)
        elif kind == "universal":
            u = draw(unit)
            v = draw(unit.filter(lambda w, u=u: np.linalg.norm(np.cross(u, w)) > 0.3))
            v = v - np.dot(u, v) * u
            axes = (u, v / np.linalg.norm(v))
        joints.append(JointSpec(name=f"j{i}", kind=kind, parent=parent, child=name, anchor=anchor, axes=axes))
    return ModelSpec(name=structure, bodies=tuple(bodies), joints=tuple(joints))


def _size(spec: ModelSpec) -> float:
    points = np.array([b.position for b in spec.bodies] + [j.anchor for j in spec.joints])
    return float(np.max(np.linalg.norm(points, axis=-1)))


PROPERTY_SETTINGS = settings(max_examples=5, deadline=None, derandomize=True,
                             suppress_health_check=[HealthCheck.too_slow])


def _check_passive_rollout(spec: ModelSpec):
    nj.validate_spec(spec)
    model = nj.build_model(spec)
    _, traj = nj.rollout(model, nj.init_state(model), N_STEPS, jnp.asarray(DT))
    v, w = np.asarray(traj.vel), np.asarray(traj.omega)
    # A figure released in an equilibrium pose (every COM plumb below or above its joint)
    # rightly stays put; such examples say nothing here.
    assume(np.max(np.abs(v)) > 0.05)
    mass, size = sum(b.mass for b in spec.bodies), _size(spec)
    scale = (G + np.max(np.abs(np.diff(v, axis=0))) / DT + size * np.max(np.abs(np.diff(w, axis=0))) / DT
             + size * np.max(np.abs(w)) ** 2)
    residual = float(jnp.max(traj.residual))
    assert residual <= 1e-6 * scale, f"solver residual {residual:.3g} (scale {scale:.3g} m/s^2)"
    assert residual < RESIDUAL_LIMIT, f"a passive model would be reported as conflicting ({residual:.3g})"
    e = np.asarray(traj.energy)
    growth = float(np.max(e - e[0]))
    bound = 10 * DT * mass * G * size
    assert growth <= bound, f"energy grew by {growth:.3g} J (bound {bound:.3g} J)"
    err = float(jnp.max(traj.constraint_error))
    assert err <= DT**2 * scale, f"joint constraint error {err:.3g} (bound {DT**2 * scale:.3g})"


@PROPERTY_SETTINGS
@given(models("chain"))
def test_random_chain_passive_rollout(spec):
    _check_passive_rollout(spec)


@PROPERTY_SETTINGS
@given(models("tree"))
def test_random_tree_passive_rollout(spec):
    _check_passive_rollout(spec)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.sampled_from(sorted(STRUCTURES)).flatmap(models))
def test_random_model_round_trips_through_the_file_format(spec):
    text = nj.dumps_model_spec(spec)
    again = nj.loads_model_spec(text)
    assert_specs_equal(spec, again)
    a, b = nj.build_model(spec), nj.build_model(again)
    for name in ("mass", "inertia", "init_pos", "init_quat", "anchor_parent", "anchor_child", "frame_parent",
                 "frame_child"):
        np.testing.assert_allclose(np.asarray(getattr(b, name)), np.asarray(getattr(a, name)), rtol=0,
                                   atol=1e-14, err_msg=name)
    assert (a.joint_kinds, a.joint_parent, a.joint_child) == (b.joint_kinds, b.joint_parent, b.joint_child)


@settings(max_examples=2, deadline=None, derandomize=True)
@given(models("chain"))
def test_energy_criterion_catches_an_energy_pump(spec):
    """The energy bound above is not vacuous: the same criterion fails on a chain whose
    first hinge has a spring far too stiff for the step (semi-implicit Euler amplifies
    it), so passing it says something. Same structure: the compiled rollout is reused."""
    import dataclasses

    stiff = dataclasses.replace(spec.joints[0], stiffness=(1e9,))
    spec = dataclasses.replace(spec, joints=(stiff,) + spec.joints[1:])
    model = nj.build_model(spec)
    _, traj = nj.rollout(model, nj.init_state(model), N_STEPS, jnp.asarray(DT))
    e = np.asarray(traj.energy)
    mass = sum(b.mass for b in spec.bodies)
    assert not np.isfinite(e).all() or np.max(e - e[0]) > 10 * DT * mass * G * _size(spec)


pytestmark = pytest.mark.filterwarnings("ignore::hypothesis.errors.NonInteractiveExampleWarning")
