"""A semi-implicit Euler step with contact: active-set passes, touch-down isolation, impact.

The step (DESIGN.md section 5):
1. solve with the contacts' modes, re-solving a fixed number of passes while the modes
   change (tensile contacts release, stick <-> slide);
2. if a contact that is off would cross the terrain during the step, isolate the crossing
   time inside the step (bisection on the sub-step, then Newton steps, so the time is a
   differentiable function of the state and parameters), advance to it,
3. resolve the impact with impulse-momentum equations (the same rows, with velocity jumps
   and impulses: `assemble(..., impulse=True)`), restitution per contact, simultaneous
   touch-downs together, friction inside the cone,
4. and finish the step from there (`touchdown = "finish"` in the model file, the
   default), or (`"end"`) end the step at the touch-down, the next step longer by the
   rest so that it ends on the time grid; only an impact at the step's start (a whole
   step left) then has the rest solved and taken at once.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._assembly import assemble, make_instant
from ._contact import (EDGE_FAR, FORCE_TOL, HOLD, OFF, SLIDE, SPEED_TOL, STICK, TOUCH_TOL, contact_geometry,
                       contact_kinematic_rows, force_selector, mode_rows, point_velocity_after, slot_centres,
                       update_modes)
from ._integrate import advance, advance_rows
from ._kinematics import BodyState, kinematics
from ._math import quat_to_matrix
from ._solve import prepare, solve_rows
from ._terrain import terrain_distance

N_PASSES = 6
N_RELEASE_ONLY = 2  # the last passes only release contacts or let them slide
N_BISECT = 14  # isolates a touch-down to dt / 2^14 before the Newton steps
N_NEWTON = 2
# A contact that leaves an impact faster than this bounces (mode OFF), else it sticks.
BOUNCE_SPEED = 1e-3
# A pass whose HOLD contacts leave a larger residual (m/s^2 on the rows) than this could
# not be held by the figure's torques: its HOLDs release.
HOLD_RESIDUAL = 1e-5
# After a touch-down's impact the rest of the step is solved and taken only if it is at
# least this fraction of the rollout's step long (an impact at the step's start); a shorter
# rest ends the step at the touch-down (`contact_step`).
REST_MIN = 0.999


def _contact_forces(model, layout, x):
    c0 = layout.contact_offset
    return x[c0: c0 + 3 * model.n_contacts].reshape(model.n_contacts, 3)


def pass_inputs(model, equations, state, params, dt, *, impulse=False, vn_target=None):
    """What every contact pass of one solve reads besides the modes: everything but the
    contact rows is the same in every pass (the kinematics, the slots' rows, the cost, the
    elimination of the accelerations, `prepare`). Returns `(inst, fixed)` with
    `fixed = (prep, kin_y, rhs_y, fsel, geom, h)`: the contact rows over y when sticking,
    their right-hand sides, the force columns' selector, the contact geometry, the step."""
    layout = equations.layout
    k, n_acc = model.n_contacts, 6 * model.n_bodies
    inst = make_instant(model, equations, state, params)
    base = assemble(model, equations, state, params, inst=inst, dt=dt, impulse=impulse, vn_target=vn_target,
                    contacts=False)
    prep = prepare(model, equations, base)
    geom = base.geom
    h = 1.0 if impulse else dt
    kin, kin_rhs = contact_kinematic_rows(model, layout, geom, h, vn_target)
    kin_y, rhs_y = prep.map_rows(kin.reshape(3 * k, -1), kin_rhs.reshape(3 * k))
    kin_y, rhs_y = kin_y.reshape(k, 3, -1), rhs_y.reshape(k, 3)
    # Contact forces are never pinned, so their columns over y are those over z.
    fsel = force_selector(model, kin_y.shape[-1], layout.contact_offset - n_acc)
    return inst, (prep, kin_y, rhs_y, fsel, geom, h)


def solve_contacts(model, equations, state, params, dt, *, impulse=False, vn_target=None):
    """Solve with active-set passes over the contact modes.

    **Returns:** `(sol, inst, geom, mode, sdir, settled)`: the solution with the modes it
    was solved under, the instant's kinematics, the contact geometry, the modes for the
    next step, the sliding directions, and whether the last pass changed nothing.
    """
    layout = equations.layout
    inst, fixed = pass_inputs(model, equations, state, params, dt, impulse=impulse, vn_target=vn_target)
    geom = fixed[4]
    hold = None if impulse or state.contact_hold is None else state.contact_hold

    def run(mode, sdir, engage=True):
        return _pass(model, layout, fixed, hold, mode, sdir, engage)

    # The first two passes always run (most steps settle in them: the first pass's modes
    # come back unchanged, or a HOLD retried as STICK goes back to HOLD). If they do not
    # settle, a `while_loop` finds the modes the passes settle on, without gradients (the
    # modes are discrete); its last solution is the step's, and under differentiation one
    # more solve under those modes, with the sliding directions that pass used, gives its
    # derivatives (`_settled_solve`). (A scan over the worst-case number of passes, each
    # skipped by a cond once settled, cost a copy of its carry per pass and per step,
    # which dominated the walking step.)
    # After the engaging passes, release-only passes run until nothing changes: each one
    # moves a contact one way along stick -> slide -> hold -> off (release, slide, drop a
    # HOLD the torques could not keep), so 3 n_contacts + 1 of them always suffice, and a
    # step never integrates a solution whose contacts pull.
    n_passes = N_PASSES + 3 * model.n_contacts + 1

    def engages(i):  # the update after the next-to-last passes may only take constraint away
        return i < N_PASSES - N_RELEASE_ONLY - 1

    mode0 = state.contact_mode
    sol0, nxt0, nsdir0 = run(mode0, state.contact_dir)

    def search(sol1, nxt1, nsdir1):
        frozen = jax.lax.stop_gradient(fixed)
        # The last pass whose contacts all pushed (`_sound`): where the release-only passes
        # end with nothing pushing while held points sink (`_support_lost`), the step takes it.
        sound1 = _sound(model, layout, geom, nxt0, sol1)
        good0 = jax.tree.map(lambda a, b: jnp.where(sound1, a, b), (nxt0, nsdir0, sol1),
                             (mode0, state.contact_dir, sol0))
        found0 = sound1 | _sound(model, layout, geom, mode0, sol0)

        def one(carry):
            # `mode, sdir` solved in the last pass (`s1`), `m2, d2` in the one before (`s2`).
            i, mode, sdir, nxt, nsdir, (m2, d2, s2, s1), (good, found) = carry
            # Passes that flip between two mode sets solve the same rows again two passes
            # later (same modes, same directions where a slot slides): reuse that solution.
            same = jnp.all(nxt == m2) & jnp.all((nxt != SLIDE) | jnp.all(nsdir == d2, -1))
            sol = jax.lax.cond(same, lambda _: s2, lambda _: _solve_pass(model, frozen, nxt, nsdir), None)
            n2, dn = _update_pass(model, layout, frozen, hold, nxt, nsdir, engages(i), sol)
            ok = _sound(model, layout, geom, nxt, sol)
            good = jax.tree.map(lambda a, b: jnp.where(ok, a, b), (nxt, nsdir, sol), good)
            return i + 1, nxt, nsdir, n2, dn, (mode, sdir, s1, sol), (good, found | ok)

        def unsettled(carry):
            i, mode, _, nxt, _, _, _ = carry
            return (i < n_passes) & jnp.any(nxt != mode)

        memo = (mode0, state.contact_dir, sol0, sol1)
        start = jax.lax.stop_gradient((jnp.int32(2), nxt0, nsdir0, nxt1, nsdir1, memo, (good0, found0)))
        i, mode, sdir, _, _, memo, (good, found) = jax.lax.while_loop(unsettled, one, start)
        # The pass at index 2 used the second pass's directions: keep their derivatives.
        # Later passes' directions come out of the loop without any: take their derivatives
        # from the update of the pass before the last (solved again under differentiation),
        # with that pass's own directions held (one level).
        m_prev, d_prev, _, _ = memo
        d_tangent = _direction_tangent(model, layout, fixed, hold, m_prev, d_prev, engages(i - 2))
        sdir = jnp.where(i > 3, sdir + d_tangent, sdir)
        sdir = jnp.where(i == 3, nsdir1, sdir)
        if hold is not None:  # taken with its own directions (their derivatives held)
            back = found & _support_lost(model, layout, geom, hold, mode, memo[3], fixed[5])
            mode, sdir, last = jax.tree.map(lambda a, b: jnp.where(back, a, b), good, (mode, sdir, memo[3]))
            memo = (*memo[:3], last)
        # The last pass solved under the settled modes (`memo[3]`); its derivatives come
        # from that solve differentiated again, which only runs under differentiation.
        sol = _settled_solve(model, fixed, mode, sdir, memo[3])
        nxt, nsdir = _update_pass(model, layout, fixed, hold, mode, sdir, engages(i - 1), sol)
        return sol, mode, nxt, nsdir

    def second(_):
        sol1, nxt1, nsdir1 = run(nxt0, nsdir0, engages(1))
        return jax.lax.cond(jnp.all(nxt1 == nxt0), lambda _: (sol1, nxt0, nxt1, nsdir1),
                            lambda _: search(sol1, nxt1, nsdir1), None)

    sol, mode, nxt, nsdir = jax.lax.cond(jnp.all(nxt0 == mode0), lambda _: (sol0, mode0, nxt0, nsdir0), second, None)
    settled = jnp.all(nxt == mode)
    return sol, inst, geom, jnp.where(settled, mode, nxt), nsdir, settled


def _pushes_pulls(model, layout, geom, mode, sol):
    """Whether any contact on (stick or slide) in a pass's solution pushes, and any pulls."""
    fn = jnp.sum(_contact_forces(model, layout, sol.x) * geom.normal, -1)
    active = (mode == STICK) | (mode == SLIDE)
    return jnp.any(active & (fn > FORCE_TOL)), jnp.any(active & (fn < -FORCE_TOL))


def _sound(model, layout, geom, mode, sol):
    """Whether a pass's solution has a contact pushing and none pulling."""
    pushes, pulls = _pushes_pulls(model, layout, geom, mode, sol)
    return pushes & ~pulls


def _support_lost(model, layout, geom, hold, mode, sol, h):
    """Whether the passes ended with no contact pushing while a point the controller
    holds down touches the terrain and would sink into it over the step."""
    vn = jnp.sum(point_velocity_after(geom, sol.acc, h, model) * geom.normal, -1)
    sinks = hold & (mode == OFF) & (geom.dist < TOUCH_TOL) & (vn < -SPEED_TOL)
    return ~_pushes_pulls(model, layout, geom, mode, sol)[0] & jnp.any(sinks)


def _pass(model, layout, fixed, hold, mode, sdir, engage):
    """One active-set pass: solve under `mode` (sliding along `sdir`), then update the modes.
    `fixed` = `(prep, kin_y, rhs_y, fsel, geom, h)`, what the passes of a step share.
    Returns `(sol, new_mode, new_sdir)`."""
    sol = _solve_pass(model, fixed, mode, sdir)
    new_mode, new_sdir = _update_pass(model, layout, fixed, hold, mode, sdir, engage, sol)
    return sol, new_mode, new_sdir


def _direction_tangent(model, layout, fixed, hold, mode, sdir, engage):
    """Zeros shaped like `sdir`, whose tangent is that of the sliding directions the update
    after a pass under `(mode, sdir)` gives, `sdir` itself held. Added to directions that
    came out of the search loop without derivatives, it gives them those of their last
    update without changing their values: forward-only runs add exact zeros and skip the
    pass, and only differentiation solves it again."""

    @jax.custom_jvp
    def zero(fixed, hold, sdir, mode, engage):
        return jnp.zeros_like(sdir)

    @zero.defjvp
    def _(primals, tangents):
        fixed, hold, sdir, mode, engage = primals

        def directions(fx, hd):
            return _pass(model, layout, fx, hd, mode, sdir, engage)[2]

        _, t = jax.jvp(directions, (fixed, hold), tangents[:2])
        return jnp.zeros_like(sdir), t

    return zero(fixed, hold, sdir, mode, engage)


def _settled_solve(model, fixed, mode, sdir, found):
    """The solution `found` (no derivatives) of the rows of `(fixed, mode, sdir)`, with the
    derivatives of that solve: forward-only runs take `found` as it is, and only
    differentiation (forward or reverse) runs the solve again, for its tangents."""

    @jax.custom_jvp
    def solution(fixed, sdir, mode, found):
        return found

    @solution.defjvp
    def _(primals, tangents):
        fixed, sdir, mode, _ = primals
        return jax.jvp(lambda fx, d: _solve_pass(model, fx, mode, d), (fixed, sdir), tangents[:2])

    return solution(fixed, sdir, mode, found)


def _solve_pass(model, fixed, mode, sdir):
    """The solve of a pass (`_pass`)."""
    prep, kin_y, rhs_y, fsel, geom, h = fixed
    k = model.n_contacts
    A, b = mode_rows(geom, mode, sdir, kin_y, rhs_y, fsel)
    held = jnp.einsum("k,kjy->y", (mode == HOLD).astype(A.dtype), fsel)
    return solve_rows(prep, A.reshape(3 * k, -1), b.reshape(3 * k), jnp.ones(3 * k), free=1.0 - held)


def _update_pass(model, layout, fixed, hold, mode, sdir, engage, sol):
    """The modes after a pass that solved `sol` under `mode` (`_pass`)."""
    _, _, _, _, geom, h = fixed
    v_after = point_velocity_after(geom, sol.acc, h, model)
    new_mode, new_sdir = update_modes(geom, mode, sdir, _contact_forces(model, layout, sol.x), v_after, engage, hold)
    if hold is not None:
        failed = (mode == HOLD) & (sol.residual > HOLD_RESIDUAL)
        new_mode = jnp.where(failed, OFF, new_mode)
    return new_mode, new_sdir


def _distances(model, bodies):
    return contact_geometry(model, kinematics(model, bodies)).dist


def isolate(g, g0, n, n_bisect, n_newton=1):
    """Fractions s in [0, 1] of a step at which each of the n functions g(s)_k leaves the
    sign it had at s = 0: bisection, then Newton steps on g, so that s is a differentiable
    function of what g depends on (the implicit function theorem at the root)."""

    def bisect(carry, _):
        lo, hi = carry
        mid = 0.5 * (lo + hi)
        same = jnp.sign(g(mid)) == jnp.sign(g0)
        return (jnp.where(same, mid, lo), jnp.where(same, hi, mid)), None

    (lo, hi), _ = jax.lax.scan(bisect, (jnp.zeros(n), jnp.ones(n)), None, length=n_bisect)
    s = hi
    for _ in range(n_newton):
        val, slope = jax.jvp(g, (s,), (jnp.ones(n),))
        s = jnp.clip(s - val / jnp.where(jnp.abs(slope) > 1e-300, slope, 1.0), lo, hi)
    return s


def _isolate(model, bodies, acc, dt, crossing, g0):
    """Per contact, the fraction s of the step at which its gap reaches zero (1 if none)."""
    if model.contact_pairs or model.edge_body:
        def gap(s):  # per-slot gaps, each at its own s: the whole figure moved to it
            return jax.vmap(lambda sk, k: _distances(model, advance(model, bodies, acc, sk * dt))[k])(
                s, jnp.arange(model.n_contacts))
    else:
        gap = _terrain_gaps(model, bodies, acc, dt)
    return jnp.where(crossing, isolate(gap, g0, model.n_contacts, N_BISECT, N_NEWTON), 1.0)


def _terrain_gaps(model, bodies, acc, dt):
    """`gap(s)`: each slot's gap to the terrain with its own body moved to its own fraction
    s of the step, the same arithmetic as `advance` and `contact_geometry` for that body
    and point alone (`advance_rows`, `slot_centres`; the general path moves the whole
    figure for every slot and takes the slot's own entry)."""
    fb = np.array(model.contact_body, dtype=int)
    own, a = jax.tree.map(lambda x: x[fb], bodies), acc[fb]
    free = jnp.asarray(np.asarray(model.unjointed)[fb])[:, None]

    def gap(s):
        moved = advance_rows(own, a, (s * dt)[:, None], free)
        centre = slot_centres(model, moved.pos, quat_to_matrix(moved.quat))
        return terrain_distance(model.terrain, centre)[0] - model.contact_radius

    return gap


def _control_part(state):
    return (state.actuated, state.slot_active, state.slot_data, state.cost_weight, state.slot_weight, state.control,
            state.contact_hold, state.contact_lift)


def _retry(model, state, dist=None):
    """The modes a step's passes start from: every HOLD retried as STICK (the point may
    push again); a held point that touches the terrain (a support foot an impact unloaded)
    tried as STICK; a point the controller wants lifted tried OFF."""
    mode = jnp.where(state.contact_mode == HOLD, STICK, state.contact_mode)
    if state.contact_hold is not None:
        if dist is None:
            dist = _distances(model, state.bodies)
        mode = jnp.where(state.contact_hold & (mode == OFF) & (dist <= TOUCH_TOL), STICK, mode)
    if state.contact_lift is not None:
        mode = jnp.where(state.contact_lift, OFF, mode)
    return eqx.tree_at(lambda s: s.contact_mode, state, mode)


def contact_step(model, equations, state, params, dt, on_impact=None, grid_dt=None):
    """One semi-implicit Euler step of `dt` with contact. Returns (bodies, mode, sdir, sol,
    inst, events, control, span): `inst` the kinematics at the start of the step, `control`
    the switchable part of the state the step ended with (`_control_part`), `span` the time
    the step covered.

    After a touch-down's impact, with `model.touchdown` "finish" (the default) the rest of
    the step is solved on its own and taken. With "end" it is only if it is about a whole
    `grid_dt` (the rollout's step; default `dt`) long (`REST_MIN`): an impact at the start
    of the step. Otherwise the step ends at the touch-down (`span` < `dt`) and the caller
    lengthens the next step by the rest. Velocity-level rows stop every
    velocity error within the step they are solved for, so over a rest of a few
    microseconds the forces would grow as 1 / its length; and a crossing during a rest
    solved on its own would go unseen, its penetration pushed out later by the rows'
    position correction, which adds energy.

    `on_impact(state, hits) -> state`, if given, runs at the isolated time of a touch-down,
    right after the impact (`hits`: the contacts that struck); what it switches (equations,
    the control state) governs the motion after. It must keep the state's structure.
    """
    grid_dt = dt if grid_dt is None else grid_dt
    # Every HOLD is retried as STICK first: the point may push again.
    state = _retry(model, state)
    sol, inst0, geom0, mode, sdir, settled = solve_contacts(model, equations, state, params, dt)
    b0 = state.bodies
    end = advance(model, b0, sol.acc, dt)
    g0 = geom0.dist
    off = state.contact_mode == OFF
    # A slot that was out of reach (an edge slot not under a face) cannot cross by
    # coming into reach: it starts from a gap of EDGE_FAR.
    crossing = off & (g0 > 0.0) & (g0 < 0.5 * EDGE_FAR) & (_distances(model, end) < 0.0)
    # An off contact already touching and closing fast: an impact at the start of the step.
    vn0 = jnp.sum(geom0.vel * geom0.normal, -1)
    immediate = off & (g0 <= TOUCH_TOL) & (vn0 < -BOUNCE_SPEED)
    any_event = jnp.any(crossing | immediate)

    def no_event(_):
        return (end, mode, sdir, sol, jnp.zeros(model.n_contacts, bool), jnp.ones(model.n_contacts), settled,
                _control_part(state), jnp.asarray(dt, float))

    def event(_):
        s = jnp.where(immediate, 0.0, _isolate(model, b0, sol.acc, dt, crossing, g0))
        s_star = jnp.min(jnp.where(crossing | immediate, s, 1.0))
        mid = advance(model, b0, sol.acc, s_star * dt)
        st_mid = eqx.tree_at(lambda st: (st.bodies, st.t), state, (mid, state.t + s_star * dt))
        geom = contact_geometry(model, kinematics(model, mid))
        vn = jnp.sum(geom.vel * geom.normal, -1)
        hits = (crossing | immediate) & (geom.dist <= 1e-5) & (vn < 0.0)
        hits = hits | (off & (geom.dist <= 1e-5) & (vn < -SPEED_TOL))
        impact_mode = jnp.where(hits, STICK, state.contact_mode)
        vn_target = jnp.where(hits, -geom.e * vn, 0.0)  # contacts already on stay on
        st_imp = eqx.tree_at(lambda st: st.contact_mode, st_mid, impact_mode)
        isol, _, _, imode, isdir, isettled = solve_contacts(model, equations, st_imp, params, dt, impulse=True,
                                                            vn_target=vn_target)
        dv = isol.acc
        after = BodyState(mid.pos, mid.quat, mid.vel + dv[:, :3], mid.omega + dv[:, 3:])
        bounce = hits & (geom.e * jnp.abs(vn) > BOUNCE_SPEED)
        post_mode = jnp.where(bounce, OFF, imode)
        st_after = eqx.tree_at(lambda st: (st.bodies, st.t, st.contact_mode, st.contact_dir),
                               st_mid, (after, st_mid.t, post_mode, isdir))
        if on_impact is not None:
            st_after = on_impact(st_after, hits)
        frac = jnp.where(hits, s_star, 1.0)
        rest = (1.0 - s_star) * dt

        def finish(_):  # the rest of the step, solved on its own
            h = jnp.maximum(rest, 1e-6 * dt)
            st_rest = _retry(model, st_after, geom.dist)
            rsol, _, _, rmode, rsdir, rsettled = solve_contacts(model, equations, st_rest, params, h)
            return (advance(model, after, rsol.acc, h), rmode, rsdir, rsol, hits, frac, rsettled,
                    _control_part(st_rest), jnp.asarray(dt, float))

        def stop(_):  # the step ends at the touch-down
            return (after, post_mode, isdir, sol, hits, frac, settled & isettled, _control_part(st_after),
                    s_star * dt)

        if model.touchdown == "finish":
            return finish(None)
        return jax.lax.cond(rest >= REST_MIN * grid_dt, finish, stop, None)

    bodies, mode, sdir, sol, touchdown, frac, settled, control, span = jax.lax.cond(any_event, event, no_event, None)
    released = (state.contact_mode != OFF) & (mode == OFF)
    events = dict(touchdown=touchdown, touchdown_time=state.t + frac * dt, release=released, settled=settled)
    return bodies, mode, sdir, sol, inst0, events, control, span


def event_log(model, traj, equations=None) -> list[dict]:
    """The events of a recorded rollout, in time order: dicts with `time`, `kind`
    ("touchdown", "release", or a user event's name, given `equations`), `bodies` (the
    body and what it touches: another body or "terrain"; empty for user events) and the
    contact `slot` (-1 for user events)."""
    a, b = model.contact_bodies
    names = model.body_names + ("terrain",)
    td, rel = np.asarray(traj.touchdown), np.asarray(traj.release)
    tt, t = np.asarray(traj.touchdown_time), np.asarray(traj.t)
    out = []
    for kind, mask, times in (("touchdown", td, lambda i, k: tt[i, k]), ("release", rel, lambda i, k: t[i])):
        for i, k in zip(*np.nonzero(mask)):
            out.append({"time": float(times(i, k)), "kind": kind, "bodies": [names[a[k]], names[b[k]]], "slot": int(k)})
    if equations is not None and equations.events:
        fired, et = np.asarray(traj.event_fired), np.asarray(traj.event_time)
        for i, k in zip(*np.nonzero(fired)):
            out.append({"time": float(et[i, k]), "kind": equations.events[k].name, "bodies": [], "slot": -1})
    return sorted(out, key=lambda e: e["time"])


def _bisections(events) -> int:
    """Bisection count reaching each event's time tolerance for steps up to 10 ms."""
    return int(np.clip(max(np.ceil(np.log2(1e-2 / e.tolerance)) for e in events), 8, 40))


def user_events(model, equations, state, new_state, acc, dt, params):
    """Which user events (guards changing sign, `EquationSystem.add_event`) fired during the
    step from `state` to `new_state`, and when: each crossing is isolated on the step's
    motion (bisection to the event's tolerance, then a Newton step, so the time is
    differentiable). In a step that also resolved an impact, the motion used is the one
    after the impact. Returns `(fired (n_events,), time (n_events,))`."""
    evs = equations.events

    def guards_at(bodies_list, times):
        out = []
        for e, bodies, t in zip(evs, bodies_list, times):
            st = eqx.tree_at(lambda s: (s.bodies, s.t), state, (bodies, t))
            out.append(jnp.asarray(e.guard(make_instant(model, equations, st, params)), float).reshape(()))
        return jnp.stack(out)

    n = len(evs)
    g0 = guards_at([state.bodies] * n, [state.t] * n)
    g1 = guards_at([new_state.bodies] * n, [new_state.t] * n)
    d = np.array([e.direction for e in evs])
    up, down = (g0 < 0) & (g1 >= 0), (g0 > 0) & (g1 <= 0)
    fired = jnp.where(d > 0, up, jnp.where(d < 0, down, up | down))

    def g(s):  # each guard at its own fraction of the step
        return guards_at([advance(model, state.bodies, acc, s[k] * dt) for k in range(n)],
                         [state.t + s[k] * dt for k in range(n)])

    def when(_):
        return jnp.where(fired, isolate(g, g0, n, _bisections(evs)), 1.0)

    s = jax.lax.cond(jnp.any(fired), when, lambda _: jnp.ones(n), None)
    return fired, state.t + s * dt
