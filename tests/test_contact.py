"""Contact, impact and events against analytic answers (issue 3)."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import newtonjax as nj
from newtonjax._contact import SLIDE, STICK
from newtonjax._events import event_log
from helpers import G, ball_spec, bounce_height


def test_ball_bounce_times_and_apex_heights():
    h, e = 1.0, 0.5
    model = nj.build_model(ball_spec(h, e))
    final, tr = nj.rollout(model, nj.init_state(model), 1500, 1e-3)
    ev = [x for x in event_log(model, tr) if x["kind"] == "touchdown"]
    t1 = np.sqrt(2 * h / G)
    want = [t1 * (1 + 2 * sum(e**j for j in range(1, k))) for k in range(1, 4)]
    got = [x["time"] for x in ev[:3]]
    print("bounce times", got, "analytic", want)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    # Apex heights: the upward speed right after bounce k is e^k sqrt(2 g h), and the flight
    # in between is exact, so the apex is e^(2k) h.
    vz = np.asarray(tr.vel[:, 0, 2])
    z = np.asarray(tr.pos[:, 0, 2]) - 0.1
    t = np.asarray(tr.t)
    for k, tb in enumerate(want[:2], start=1):
        i = np.searchsorted(t, tb) + 1  # first record after the bounce
        apex = z[i] + vz[i] ** 2 / (2 * G)
        assert abs(apex - e ** (2 * k) * h) < 1e-9, (k, apex)
    assert np.all(np.asarray(tr.settled))


def test_ball_comes_to_rest_with_normal_force_mg():
    model = nj.build_model(ball_spec(0.3, 0.3))
    final, tr = nj.rollout(model, nj.init_state(model), 3000, 1e-3)
    assert int(final.contact_mode[0]) == STICK
    np.testing.assert_allclose(np.asarray(tr.contact_force[-1, 0]), [0, 0, 1.0 * G], atol=1e-8)
    assert abs(float(final.bodies.pos[0, 2]) - 0.1) < 1e-5
    # Contacts only push.
    assert np.asarray(tr.contact_force[..., 2]).min() >= -1e-9


def test_resting_box_10s_no_drift_and_carries_its_weight():
    model = nj.load_model("resting_box")
    final, tr = nj.rollout(model, nj.init_state(model), 10_000, 1e-3)
    pos = np.asarray(tr.pos[:, 0])
    print(f"resting box, 10 s: max |dx| {np.abs(pos - pos[0]).max():.2e} m")
    assert np.abs(pos - pos[0]).max() < 1e-5
    assert np.abs(np.asarray(tr.vel[-1000:])).max() < 1e-6  # no jitter once settled
    total = np.asarray(tr.contact_force[-1]).sum(0)
    np.testing.assert_allclose(total, [0, 0, float(model.mass[0]) * G], atol=1e-7)
    assert np.asarray(tr.contact_force[..., 2]).min() >= -1e-9
    assert np.all(np.asarray(tr.settled)[10:])


@pytest.mark.parametrize("mu", [0.5, 0.2])
def test_box_on_incline_sticks_or_slides(mu):
    spec = nj.load_model_spec(nj.example_path("incline"))
    spec = dataclasses.replace(spec, terrain=(dataclasses.replace(spec.terrain[0], friction=mu),))
    model = nj.build_model(spec)
    final, tr = nj.rollout(model, nj.init_state(model), 1000, 1e-3)
    th = np.radians(20)
    down = np.array([np.cos(th), 0, -np.sin(th)])  # down the slope (normal (sin, 0, cos))
    s = (np.asarray(tr.pos[:, 0]) - np.asarray(tr.pos[0, 0])) @ down
    t = np.asarray(tr.t)
    if mu > np.tan(th):
        # It stays put, held by friction inside the cone: the corners together carry
        # m g cos(th) along the normal and m g sin(th) up the slope.
        assert np.abs(s).max() < 1e-5
        f = np.asarray(tr.contact_force[-1]).sum(0)
        normal = np.array([np.sin(th), 0, np.cos(th)])
        np.testing.assert_allclose([f @ normal, -(f @ down)], [G * np.cos(th), G * np.sin(th)], atol=1e-7)
        fk = np.asarray(tr.contact_force[-1])
        fn = fk @ normal
        ft = np.linalg.norm(fk - fn[:, None] * normal, axis=-1)
        assert np.all(ft <= mu * fn + 1e-7) and np.all(fn >= -1e-9)
    else:
        a = G * (np.sin(th) - mu * np.cos(th))
        late = t > 0.1
        fit = np.polyfit(t[late], s[late], 2)
        print(f"incline mu={mu}: acceleration {2 * fit[0]:.6f}, analytic {a:.6f}")
        assert abs(2 * fit[0] - a) < 1e-3 * a
        assert np.any(np.asarray(tr.contact_mode[-1]) == SLIDE)


def test_bouncing_ball_height_gradient_matches_analytic():
    # After the first bounce: z(T) = e v1 (T - t1) - g/2 (T - t1)^2 with v1 = sqrt(2 g h),
    # t1 = sqrt(2 h / g).  (z of the lowest point.)
    T, dt = 0.6, 1e-3
    base = nj.build_model(ball_spec(1.0, 0.5))
    st0 = nj.init_state(base)

    def height(h, e):
        m = eqx.tree_at(lambda mm: mm.contact_restitution, base, jnp.array([e]))
        st = eqx.tree_at(lambda s: s.bodies.pos, st0, st0.bodies.pos.at[0, 2].set(h + 0.1))
        fin, _ = nj.rollout(m, st, int(round(T / dt)), dt)
        return fin.bodies.pos[0, 2] - 0.1

    h, e = 1.0, 0.5
    z_want, dz_dh, dz_de = bounce_height(h, e, T)
    z = height(h, e)
    assert abs(float(z) - z_want) < 1e-9
    gh, ge = jax.grad(height, argnums=(0, 1))(h, e)
    eps = 1e-6
    fd_h = (height(h + eps, e) - height(h - eps, e)) / (2 * eps)
    fd_e = (height(h, e + eps) - height(h, e - eps)) / (2 * eps)
    print(f"dz/dh AD {float(gh):.10f} analytic {dz_dh:.10f} FD {float(fd_h):.10f}; dz/de AD {float(ge):.10f} analytic {dz_de:.10f}")
    assert abs(float(gh) - dz_dh) < 1e-6 * abs(dz_dh)
    assert abs(float(ge) - dz_de) < 1e-6 * abs(dz_de)
    assert abs(float(fd_h) - dz_dh) < 1e-5 * abs(dz_dh)
    assert abs(float(fd_e) - dz_de) < 1e-5 * abs(dz_de)


def test_two_balls_exchange_velocities_and_the_jacobian_is_a_swap():
    model = nj.load_model("two_balls")
    st0 = nj.init_state(model)

    def final_velocities(v):
        vel = st0.bodies.vel.at[:, 0].set(v)
        st = eqx.tree_at(lambda s: s.bodies.vel, st0, vel)
        fin, _ = nj.rollout(model, st, 700, 1e-3)
        return fin.bodies.vel[:, 0]

    v0 = jnp.array([1.0, -1.0])
    v1 = final_velocities(v0)
    np.testing.assert_allclose(np.asarray(v1), [-1.0, 1.0], atol=1e-12)
    swap = np.array([[0.0, 1.0], [1.0, 0.0]])
    Jf = jax.jacfwd(final_velocities)(v0)
    Jr = jax.jacrev(final_velocities)(v0)
    print("jacfwd", np.asarray(Jf).tolist(), "jacrev", np.asarray(Jr).tolist())
    np.testing.assert_allclose(np.asarray(Jf), swap, atol=1e-6)
    np.testing.assert_allclose(np.asarray(Jr), swap, atol=1e-6)
    # Momentum along the line is conserved through the impact.
    _, tr = nj.rollout(model, st0, 700, 1e-3)
    p = np.asarray(tr.vel[:, :, 0]).sum(1)
    np.testing.assert_allclose(p, 0.0, atol=1e-12)


def test_box_pushed_off_a_table_pivots_on_the_table_edge():
    # The paper's Figure 2: a box slides on a table (mu = 0.3), decelerating at mu g; once
    # its front passes the edge it rests on its back corners and on the table's edge under
    # its face; it tips only as its centre of mass passes the edge, pivoting on that edge,
    # then falls and comes to rest on the floor.
    model = nj.load_model("table_push")
    final, tr = nj.rollout(model, nj.init_state(model), 2000, 1e-3)
    t = np.asarray(tr.t)
    x, z = np.asarray(tr.pos[:, 0, 0]), np.asarray(tr.pos[:, 0, 2])
    mu, x0, v0 = 0.3, 0.7, 1.5
    early = t < 0.15  # all four bottom corners on the table
    fit = np.polyfit(t[early], x[early], 2)
    assert abs(2 * fit[0] + mu * G) < 1e-6 * mu * G
    # The centre of mass reaches the edge (x = 1) when x0 + v0 t - mu g t^2 / 2 = 1.
    a = mu * G
    t_edge = (v0 - np.sqrt(v0**2 - 2 * a * (1.0 - x0))) / a
    t_cross = t[np.argmax(x >= 1.0)]
    print(f"table: centre of mass at the edge at {t_cross:.3f} s, formula {t_edge:.4f} s")
    assert abs(t_cross - t_edge) < 3e-3
    K = len(model.contact_body)
    fn_edge = np.linalg.norm(np.asarray(tr.contact_force[:, K:]), axis=-1).sum(1)
    fn_corner = np.linalg.norm(np.asarray(tr.contact_force[:, :K]), axis=-1).sum(1)
    pitch = np.asarray(tr.omega[:, 0, 1])
    # Front over the edge, centre of mass still on the table: no tipping, the edge carries load.
    between = (x > 0.91) & (x < 0.96)
    assert np.all(np.abs(pitch[between]) < 1e-6)
    assert np.all(fn_edge[between] > 1.0) and np.all(fn_corner[between] > 0.1)
    # Past the edge it turns about the edge alone: the corners are off the table.
    pivot = (x > 1.01) & (x < 1.06)
    assert np.all(pitch[pivot] > 0.5) and np.all(fn_edge[pivot] > 1.0) and np.all(fn_corner[pivot] < 1e-9)
    # It lands on the floor beyond the table and comes to rest on a face.
    assert float(final.bodies.pos[0, 0]) > 1.1
    assert abs(float(final.bodies.pos[0, 2]) - 0.1) < 1e-4
    assert np.abs(np.asarray(final.bodies.vel)).max() < 1e-6
    assert z.min() > 0.1 - 1e-4  # never through the floor


def test_the_settled_solve_returns_what_the_search_found_and_the_solves_derivatives():
    # After the search loop, a step takes the loop's last solution as it is; only
    # differentiation solves again, for the tangents (`_settled_solve`). A deliberately
    # wrong `found` shows which is which: the value is `found`, the tangent the solve's.
    from newtonjax._events import _settled_solve, _solve_pass, pass_inputs

    model = nj.load_model("resting_box")
    state, _ = nj.rollout(model, nj.init_state(model), 50, 1e-3)
    eqs = nj.empty_equations(model)
    mode, sdir = state.contact_mode, state.contact_dir
    assert np.sum(np.asarray(mode) == STICK) == 4  # the four bottom corners

    def fixed_at(v):  # the passes' inputs with the box moving sideways at v
        st = eqx.tree_at(lambda s: s.bodies.vel, state, state.bodies.vel.at[0, 0].set(v))
        return pass_inputs(model, eqs, st, None, 1e-3)[1]

    def solved(v):
        return _solve_pass(model, fixed_at(v), mode, sdir).x

    wrong = jax.tree.map(lambda a: 2.0 * a + 1.0, _solve_pass(model, fixed_at(0.01), mode, sdir))

    def settled(v):
        return _settled_solve(model, fixed_at(v), mode, sdir, wrong).x

    np.testing.assert_array_equal(np.asarray(jax.jit(settled)(0.01)), np.asarray(wrong.x))
    x, dx = jax.jvp(settled, (0.01,), (1.0,))
    x_ref, dx_ref = jax.jvp(solved, (0.01,), (1.0,))
    np.testing.assert_array_equal(np.asarray(x), np.asarray(x_ref))
    np.testing.assert_allclose(np.asarray(dx), np.asarray(dx_ref), rtol=1e-12, atol=1e-12)
    assert np.abs(np.asarray(dx_ref)).max() > 1.0  # the friction forces do depend on v
    g = jax.grad(lambda v: jnp.sum(settled(v)[-3:]))(0.01)
    g_ref = jax.grad(lambda v: jnp.sum(solved(v)[-3:]))(0.01)
    np.testing.assert_allclose(float(g), float(g_ref), rtol=1e-12)


def test_the_direction_tangent_is_zero_with_the_sliding_directions_derivatives():
    # Directions that come out of the search loop carry no derivatives; `_direction_tangent`
    # adds zeros whose tangent is that of the directions' last update (the pass solved
    # again under differentiation). The resting box moving at (v, 6 mm/s): its sticking
    # corners cannot stop within the step, and two of them break into sliding along a
    # direction that turns with v.
    from newtonjax._events import _direction_tangent, _pass, pass_inputs

    model = nj.load_model("resting_box")
    state, _ = nj.rollout(model, nj.init_state(model), 50, 1e-3)
    eqs = nj.empty_equations(model)
    mode, sdir, hold, engage = state.contact_mode, state.contact_dir, state.contact_hold, jnp.bool_(True)

    def fixed_at(v):
        vel = state.bodies.vel.at[0, :2].set(jnp.stack([v, 0.006]))
        return pass_inputs(model, eqs, eqx.tree_at(lambda s: s.bodies.vel, state, vel), None, 1e-3)[1]

    def updated(v):  # the directions after one pass, derivatives and all
        return _pass(model, eqs.layout, fixed_at(v), hold, mode, sdir, engage)[2]

    def tangent(v):
        return _direction_tangent(model, eqs.layout, fixed_at(v), hold, mode, sdir, engage)

    assert np.sum(np.asarray(updated(0.01))[:, 0] != 0) == 2  # two corners slide
    np.testing.assert_array_equal(np.asarray(jax.jit(tangent)(0.01)), np.zeros(sdir.shape))
    _, dz = jax.jvp(tangent, (0.01,), (1.0,))
    _, dref = jax.jvp(updated, (0.01,), (1.0,))
    np.testing.assert_allclose(np.asarray(dz), np.asarray(dref), rtol=1e-12, atol=1e-12)
    assert np.abs(np.asarray(dref)).max() > 1.0  # the sliding direction does turn with v
    h = 1e-7  # and it is the directions' true derivative
    fd = (np.asarray(updated(0.01 + h)) - np.asarray(updated(0.01 - h))) / (2 * h)
    np.testing.assert_allclose(np.asarray(dref), fd, rtol=1e-5, atol=1e-5)
    w = jnp.arange(1.0, 1.0 + sdir.size).reshape(sdir.shape)
    g = jax.grad(lambda v: jnp.sum(w * tangent(v)))(0.01)
    g_ref = jax.grad(lambda v: jnp.sum(w * updated(v)))(0.01)
    np.testing.assert_allclose(float(g), float(g_ref), rtol=1e-12)


def test_penetration_metric_reads_the_depth_and_hard_contact_pushes_it_out():
    from tuning.metrics import penetration

    # A ball started 2 mm inside the floor: the metric reads the depth at the start, and the
    # contact rows push the ball out to the touch tolerance.
    model = nj.build_model(ball_spec(-0.002, 0.0))
    _, tr = nj.rollout(model, nj.init_state(model), 300, 1e-3)
    pen = np.asarray(penetration(model, tr))[:, 0]
    print(f"ball 2 mm in: penetration {pen[0]:.3e} m at the start, {pen[-1]:.2e} m after 0.3 s")
    assert abs(pen[0] - 0.002) < 1e-12
    assert pen[-1] < 1e-6
    # A bouncing ball: touch-downs are isolated at the surface, so no record is inside it.
    model = nj.build_model(ball_spec(1.0, 0.5))
    _, tr = nj.rollout(model, nj.init_state(model), 1500, 1e-3)
    deepest = float(np.max(np.asarray(penetration(model, tr))))
    print(f"bouncing ball, 1.5 s: deepest {deepest:.2e} m")
    assert deepest < 1e-6


def test_a_sliding_point_does_not_turn_back_on_a_drift_the_release_only_passes_see():
    # A corner sliding at the edge of its cone while the rest of its body holds it (a toe
    # corner of a flat foot whose heel corners stick) moves only by the constraints' drift,
    # about 1e-6 m/s. Where the last, release-only passes see that drift point against the
    # sliding direction, the direction stays: the next step's engaging passes sort it out
    # (stick, or break along the sticking force). Following the drift instead reversed the
    # corner's friction from one step to the next, which moved the tuned crouched gait's
    # section by 2.6e-3 from a start 1e-5 off (README, "Where the stride map jumped"). A
    # reversal faster than DRIFT_SPEED is followed, so friction does not go on pushing a
    # point along its motion.
    from newtonjax._contact import ContactGeom, update_modes

    z3 = jnp.zeros((1, 3))
    geom = ContactGeom(point=z3, arm=z3, arm_b=z3, dist=jnp.zeros(1), normal=jnp.array([[0.0, 0.0, 1.0]]),
                       t1=jnp.array([[1.0, 0.0, 0.0]]), t2=jnp.array([[0.0, 1.0, 0.0]]), vel=z3,
                       mu=jnp.array([0.8]), e=jnp.zeros(1))
    mode, sdir = jnp.array([SLIDE]), jnp.array([[1.0, 0.0, 0.0]])
    force = jnp.array([[-80.0, 0.0, 100.0]])  # f_t = -mu f_n s: on the cone, against +x

    def after(v, engage):
        m, d = update_modes(geom, mode, sdir, force, jnp.array([v]), engage)
        return int(m[0]), np.asarray(d[0])

    m, d = after([-2e-6, 0.0, 0.0], False)  # drifting back: keeps sliding along +x
    assert m == SLIDE
    np.testing.assert_array_equal(d, [1.0, 0.0, 0.0])
    m, d = after([-2e-3, 0.0, 0.0], False)  # a real reversal (faster than DRIFT_SPEED) is followed
    np.testing.assert_array_equal(d, [-1.0, 0.0, 0.0])
    m, d = after([2e-6, 1e-6, 0.0], False)  # moving on: the direction follows the motion
    assert m == SLIDE
    np.testing.assert_allclose(d, np.array([2.0, 1.0, 0.0]) / np.sqrt(5.0), rtol=1e-12)
    m, _ = after([-2e-6, 0.0, 0.0], True)  # an engaging pass tries to stick it
    assert m == STICK
