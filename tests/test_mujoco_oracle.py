"""newtonjax against MuJoCo (C, generalised coordinates) on the same models, field by field.

Both simulators integrate the same ODE with classic RK4 at the same step, from the same
state (MuJoCo's reference pose is our t = 0 pose, and our initial body velocities are read
back from MuJoCo's generalised velocity, see `mujoco_helpers`). What separates them:

- newtonjax integrates maximal coordinates (each body's pose and velocity) with the joints
  as acceleration-level constraint rows plus Baumgarte stabilisation (time constant
  10 ms); MuJoCo integrates joint angles, so it has no drift at all. The two RK4s
  therefore truncate different ODEs that share their exact solution: each has a local error
  O(dt^5), so their difference is O(dt^4) over a fixed horizon (checked below: observed
  order ~4), and our constraint drift is of the same order (Baumgarte keeps it there).
- Chaotic motion amplifies any difference exponentially; over the horizons used here the
  amplification is mild (measured, not assumed: the 1 s errors are 20-60x the 0.25 s
  ones, for 4x the time).

Tolerances sit 30x or more above the largest errors observed and 3-4 orders of magnitude
below what a physics bug gives: `test_tolerances_catch_physics_bugs` runs MuJoCo against
itself with a flipped sign of the inertia products, the inertia in world instead of body
axes, or the gyroscopic torque cancelled, and each moves a COM by 3-6 mm after 0.1 s,
2 cm after 0.25 s and 0.1-0.17 m after 0.5 s. The margin above the observed errors leaves
room for other correct stabilisation schemes (an interim post-step projection of ours
was 4-30x further from MuJoCo and still converged at order 4) and platforms. Observed
worst errors over all bodies (float64, CPU):

| case                                  | dt   | pos (m) | angle (rad) | vel (m/s) | omega (rad/s) |
|---------------------------------------|------|---------|-------------|-----------|---------------|
| double pendulum, 0.1 s                | 1e-4 | 2.1e-14 | 4.4e-14     | 1.4e-12   | 4.1e-12       |
|   tolerance                           |      | 1e-9    | 1e-9        | 1e-8      | 1e-8          |
| double pendulum, 1 s                  | 1e-3 | 1.4e-8  | 4.2e-8      | 1.2e-6    | 8.5e-7        |
|   tolerance                           |      | 5e-6    | 1e-5        | 5e-5      | 1e-4          |
| spherical chain (4 links), 1 s        | 5e-4 | 6.1e-8  | 1.2e-6      | 9.2e-7    | 9.6e-6        |
|   tolerance                           |      | 3e-6    | 1e-4        | 1e-4      | 1e-3          |
| biped tree (9 bodies), 0.5 s          | 1e-3 | 3.0e-8  | 6.2e-7      | 1.6e-6    | 1.3e-5        |
|   tolerance                           |      | 1e-6    | 3e-5        | 1e-4      | 5e-4          |

The difference shrinks 16x per halving of dt (observed order 4.04 on the pendulum over
0.5 s, 7.7e-9 m at 1e-3 -> 4.7e-10 m at 5e-4), so it is
discretisation, not a modelling disagreement.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import newtonjax as nj
from mujoco_helpers import (
    MujocoOracle,
    axis_angle_quat,
    biped_tree_spec,
    box_inertia,
    compare_trajectories,
    double_pendulum_spec,
    field_errors,
    format_errors,
    quat_to_matrix,
    rod_chain_spec,
)

FIELDS = ("pos", "quat", "vel", "omega")


def _ours(spec, dt, n_steps):
    model = nj.build_model(spec)
    # dt as an array leaf, so runs of one model with as many steps share one compilation.
    _, traj = nj.rollout(model, nj.init_state(model), n_steps, jnp.asarray(dt), integrator="rk4")
    traj = jax.device_get(traj)
    return dict(t=np.asarray(traj.t), pos=np.asarray(traj.pos), quat=np.asarray(traj.quat),
                vel=np.asarray(traj.vel), omega=np.asarray(traj.omega),
                constraint_error=np.asarray(traj.constraint_error))


def _compare(case, spec, ours, theirs, tolerances, until=None):
    """Assert every (body, field) within its tolerance up to time `until`; the message names
    each one that is not, with the time of its worst error."""
    np.testing.assert_allclose(ours["t"], theirs["t"], rtol=0, atol=1e-9, err_msg=f"{case}: time grids differ")
    k = len(ours["t"]) if until is None else int(np.searchsorted(ours["t"], until + 1e-12))
    cut = lambda d: {f: d[f][:k] for f in FIELDS}  # noqa: E731
    rows = compare_trajectories([b.name for b in spec.bodies], ours["t"][:k], cut(ours), cut(theirs), tolerances)
    bad = [r for r in rows if not r[3] <= r[4]]
    assert not bad, (f"{case}: newtonjax differs from MuJoCo\n{format_errors(bad)}\n"
                     f"all fields:\n{format_errors(rows)}")
    return rows


# --- double pendulum: chaotic, planar, revolute ------------------------------------

# Upper rod horizontal, lower hanging straight down: released from rest.
PENDULUM = dict(theta1=np.pi / 2, theta2=0.0)


PENDULUM_STEPS = 1000  # every pendulum run takes as many steps: one compilation


@functools.cache
def _pendulum_run(dt):
    spec = double_pendulum_spec(**PENDULUM)
    return spec, _ours(spec, dt, PENDULUM_STEPS), MujocoOracle(spec, dt).rollout(PENDULUM_STEPS)


def test_double_pendulum_short_horizon():
    spec, ours, theirs = _pendulum_run(1e-4)
    _compare("double pendulum, RK4 dt = 1e-4, 0.1 s", spec, ours, theirs,
             dict(pos=1e-9, quat=1e-9, vel=1e-8, omega=1e-8))


def test_double_pendulum_one_second():
    spec, ours, theirs = _pendulum_run(1e-3)
    # It does move: the lower rod's COM travels > 1 m (no trivially passing comparison).
    assert np.linalg.norm(theirs["pos"][-1, 1] - theirs["pos"][0, 1]) > 1.0
    _compare("double pendulum, RK4 dt = 1e-3, 1 s", spec, ours, theirs,
             dict(pos=5e-6, quat=1e-5, vel=5e-5, omega=1e-4))
    assert ours["constraint_error"].max() < 1e-6


def test_double_pendulum_converges_to_mujoco_at_fourth_order():
    # Halving dt must shrink the difference ~16x over the same 0.5 s: both RK4s converge
    # to the same solution, so what remains is discretisation, not a modelling disagreement.
    _, coarse, coarse_mj = _pendulum_run(1e-3)
    _, fine, fine_mj = _pendulum_run(5e-4)
    half = PENDULUM_STEPS // 2 + 1
    err_coarse = field_errors({"pos": coarse["pos"][:half]}, {"pos": coarse_mj["pos"][:half]}, "pos").max()
    err_fine = field_errors(fine, fine_mj, "pos").max()
    order = np.log2(err_coarse / err_fine)
    assert 3.3 < order < 4.7, f"observed order {order:.2f} (errors {err_coarse:.2e}, {err_fine:.2e} m)"


# --- spherical chain: 3D, full inertia tensors, moving from the start ----------------

def spherical_chain_spec():
    """Four box-like links on ball joints hanging from the origin, each tipped about a
    different axis, with asymmetric inertia whose principal axes are off the body axes
    (so the inertia products, frames and gyroscopic terms all matter)."""
    rots = [axis_angle_quat([1, 0.3, 0], 1.0), axis_angle_quat([0.2, 1, 0.5], -0.8),
            axis_angle_quat([0.5, -0.4, 1], 1.3), axis_angle_quat([1, 1, 0.2], 2.0)]
    masses = [1.0, 0.8, 0.6, 0.5]
    lengths = [0.5, 0.45, 0.4, 0.35]
    inertias = []
    for i, (m, length) in enumerate(zip(masses, lengths)):
        P = quat_to_matrix(axis_angle_quat([1, 2, 3], 0.4 + 0.2 * i))
        inertias.append(P @ box_inertia(m, (0.12, 0.05, length)) @ P.T)
    return rod_chain_spec("spherical_chain", "spherical", rots, masses=masses, lengths=lengths, inertias=inertias)


# Ball joint rates (rad/s, MuJoCo's child-local axes), three per joint.
CHAIN_QVEL = np.array([1.0, -2.0, 0.5, -1.5, 2.5, 1.0, 0.5, 3.0, -2.0, 2.0, -1.0, 4.0])
CHAIN_DT = 5e-4
CHAIN_TOL = dict(pos=3e-6, quat=1e-4, vel=1e-4, omega=1e-3)


@functools.cache
def _chain_run(dt, duration):
    oracle = MujocoOracle(spherical_chain_spec(), dt)
    spec = oracle.spec_with_velocities(CHAIN_QVEL)
    n = int(round(duration / dt))
    return spec, _ours(spec, dt, n), oracle.rollout(n, CHAIN_QVEL)


def test_spherical_chain_starts_identically():
    spec, ours, theirs = _chain_run(CHAIN_DT, 1.0)
    _compare("spherical chain at t = 0", spec, ours, theirs, dict(pos=1e-12, quat=1e-12, vel=1e-12, omega=1e-12),
             until=0.0)
    assert ours["constraint_error"][0] < 1e-12
    assert np.abs(theirs["omega"][0]).max() > 1.0  # it really starts moving


def test_spherical_chain_one_second():
    spec, ours, theirs = _chain_run(CHAIN_DT, 1.0)
    _compare(f"spherical chain, RK4 dt = {CHAIN_DT}, 1 s", spec, ours, theirs, CHAIN_TOL)
    assert ours["constraint_error"].max() < 1e-6


# --- biped-size tree: floating torso, universal ankles --------------------------------

def test_floating_tree_half_second():
    # The free joint and the universal joints' axis order (first fixed in the parent,
    # second in the child) are what this adds; the joints start turning at up to 3 rad/s.
    dt, n = 1e-3, 500
    oracle = MujocoOracle(biped_tree_spec(), dt)
    qvel = oracle.qvel_from_spec()
    qvel[6:] += np.random.default_rng(1).uniform(-3.0, 3.0, oracle.model.nv - 6)
    spec = oracle.spec_with_velocities(qvel)
    _compare("biped tree, RK4 dt = 1e-3, 0.5 s", spec, _ours(spec, dt, n), oracle.rollout(n, qvel),
             dict(pos=1e-6, quat=3e-5, vel=1e-4, omega=5e-4))


# --- the tolerances are sharp enough to see a physics bug ---------------------------

def _with_inertias(spec, fn):
    return dataclasses.replace(spec, bodies=tuple(dataclasses.replace(b, inertia=fn(b)) for b in spec.bodies))


def _flip_products(b):
    I = np.array(b.inertia, float)
    return np.diag(np.diag(I)) - (I - np.diag(np.diag(I)))


def _world_axes(b):
    R = quat_to_matrix(b.orientation)
    return R @ b.inertia @ R.T


def _cancel_gyroscopic(oracle):
    ids = oracle.body_ids
    inertia = [np.asarray(b.inertia, float) for b in oracle.spec.bodies]

    def before_step(m, d):
        _, omega = oracle.body_velocities()
        for i, w, I in zip(ids, omega, inertia):
            R = d.xmat[i].reshape(3, 3)
            d.xfrc_applied[i, 3:] = np.cross(w, R @ I @ R.T @ w)
    return before_step


@pytest.mark.parametrize("bug", ["inertia products of the wrong sign", "inertia in world axes",
                                 "no gyroscopic torque"])
def test_tolerances_catch_physics_bugs(bug):
    # MuJoCo against a MuJoCo with the bug: what newtonjax with that bug would show.
    dt, n = CHAIN_DT, 1000
    oracle = MujocoOracle(spherical_chain_spec(), dt)
    spec = oracle.spec_with_velocities(CHAIN_QVEL)
    good = oracle.rollout(n, CHAIN_QVEL)
    if bug == "no gyroscopic torque":
        bad = oracle.rollout(n, CHAIN_QVEL, before_step=_cancel_gyroscopic(oracle))
    else:
        fn = _flip_products if bug == "inertia products of the wrong sign" else _world_axes
        bad = MujocoOracle(_with_inertias(spec, fn), dt).rollout(n, CHAIN_QVEL)
    err = field_errors(good, bad, "pos").max()
    assert err > 100 * CHAIN_TOL["pos"], f"{bug}: only {err:.2e} m in 0.5 s"
