"""Limit-cycle stability: a Poincare (stride) map, its fixed point and Floquet multipliers.

A gait is periodic when the state at successive touch-downs of the same foot repeats:
`x_{k+1} = P(x_k)`, with `P` the stride map (a Poincare section at the touch-down). The
periodicity residual is `|P(x) - x|`; the periodic gait is the root of `P(x) - x`
(`optimistix.root_find`); its Floquet multipliers are the eigenvalues of `dP/dx` at that
fixed point, taken by autodiff through one stride (impacts included: the simulator's
touch-down times are differentiable) and cross-checked by central differences. The gait is
stable when every multiplier lies inside the unit circle.

`section_map` builds `P` for any one-step function and section guard (used on small
systems with known multipliers); `BipedStrideMap` builds it for a walking program.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from newtonjax._contact import contact_geometry
from newtonjax._kinematics import BodyState, joint_rows, kinematics


def section_map(step, guard, n_max: int, min_steps: int = 1):
    """The Poincare map of a discrete flow.

    **Arguments:**
    - `step(x, args) -> x`: one step of the flow on a flat state vector.
    - `guard(x) -> scalar`: the section is where it crosses 0 upwards (- to +).
    - `n_max`: steps searched (a fixed count: jittable, reverse-mode friendly).
    - `min_steps`: crossings in the first `min_steps` steps are ignored (the start lies on
        the section).

    **Returns:** `P(x, args) -> (x_next, aux)`, `x_next` the state where the flow from `x`
    next crosses the section (linear interpolation between the two steps around the
    crossing, differentiable through the crossing time) and `aux = {"found", "steps"}`
    (`steps`: the crossing's fractional step count; n_max when none was found, and then
    `x_next` is the last state).
    """
    def P(x, args=None):
        def body(carry, i):
            xp, gp, found, hit, when = carry
            xn = step(xp, args)
            gn = guard(xn)
            cross = (~found) & (i + 1 >= min_steps) & (gp < 0) & (gn >= 0)
            s = gp / jnp.where(cross, gp - gn, 1.0)
            hit = jnp.where(cross, xp + s * (xn - xp), hit)
            when = jnp.where(cross, i + s, when)
            return (xn, gn, found | cross, hit, when), None

        x = jnp.asarray(x)
        init = (x, guard(x), jnp.asarray(False), x, jnp.asarray(float(n_max)))
        (xl, _, found, hit, when), _ = jax.lax.scan(body, init, jnp.arange(n_max))
        return jnp.where(found, hit, xl), {"found": found, "steps": when}
    return P


def periodicity_residual(P, x, args=None):
    """`|P(x) - x|` (2-norm)."""
    return jnp.linalg.norm(P(x, args)[0] - x)


def jacobian(P, x, args=None, mode: str = "fwd"):
    """`dP/dx` at `x` by autodiff: "fwd" (`jax.jacfwd`) or "bwd" (`jax.jacrev`)."""
    f = (lambda y: P(y, args)[0])
    if mode == "fwd":
        return jax.jacfwd(f)(jnp.asarray(x))
    if mode == "bwd":
        return jax.jacrev(f)(jnp.asarray(x))
    raise ValueError(f"mode must be 'fwd' or 'bwd', not {mode!r}")


def fd_jacobian(P, x, args=None, h: float = 1e-6, basis=None, batch: str = "vmap"):
    """`dP/dx` by central differences of step `h` (one column per `basis` column, default
    the identity: `(P(x + h e) - P(x - h e)) / 2h`).

    `batch`: "vmap" evaluates the columns side by side; "map" one after another
    (`lax.map`), which keeps the conditionals inside `P` as branches. Under `vmap` every
    branch is computed: the biped's 80 strides of one central-difference Jacobian (a while
    loop over steps whose touch-down isolation is a `lax.cond`) took 153 s one after
    another on 2 CPU cores, and had not finished after 13 minutes side by side."""
    if batch not in ("vmap", "map"):
        raise ValueError(f"batch must be 'vmap' or 'map', not {batch!r}")
    x = jnp.asarray(x)
    E = jnp.eye(x.size) if basis is None else jnp.asarray(basis)

    def column(e):
        return (P(x + h * e, args)[0] - P(x - h * e, args)[0]) / (2 * h)

    if batch == "map":
        return jax.jit(lambda E: jax.lax.map(column, E.T).T)(E)
    return jax.jit(jax.vmap(column, in_axes=1, out_axes=1))(E)


def piece_slope(t, values, tol: float):
    """The slope of a piecewise-smooth function between its jumps, from samples.

    `values[j]` is the function at `t[j]`. A loss through contact decisions jumps, and a
    difference quotient that straddles a jump measures the jump. This finds the largest
    set of samples that lie on one straight line to within `tol` (every line through two
    samples is tried, then refitted by least squares on its inliers), and returns
    `(slope, inliers)`: that set's least-squares slope and a boolean mask of the set.
    Samples on other pieces of the same slope (a constant jump between them) are not in
    the set; where the pieces have no common slope, the set is small, and the caller
    should check its size. Host-side numpy, for a few dozen samples."""
    t = np.asarray(t, float)
    v = np.asarray(values, float)
    if t.ndim != 1 or t.shape != v.shape or len(t) < 3:
        raise ValueError(f"t and values must be 1-D of one length, at least 3; got {t.shape} and {v.shape}")
    if not tol > 0:
        raise ValueError(f"tol must be positive, got {tol!r}")
    best, best_key = None, None
    for j in range(len(t)):
        for k in range(j + 1, len(t)):
            if t[k] == t[j]:
                continue
            s = (v[k] - v[j]) / (t[k] - t[j])
            r = np.abs(v - v[j] - s * (t - t[j]))
            inl = r <= tol
            key = (int(inl.sum()), -float(r[inl].sum()))
            if best_key is None or key > best_key:
                best, best_key = inl, key
    inl = best
    for _ in range(3):  # refit; the set may change once the line is the least-squares one
        A = np.stack([np.ones(int(inl.sum())), t[inl]], axis=1)
        c = np.linalg.lstsq(A, v[inl], rcond=None)[0]
        new = np.abs(v - c[0] - c[1] * t) <= tol
        if new.sum() < 2 or np.array_equal(new, inl):
            break
        inl = new
    return float(c[1]), inl


def multipliers(J):
    """Eigenvalues of a map's Jacobian, largest magnitude first (complex)."""
    ev = np.linalg.eigvals(np.asarray(J))
    return ev[np.argsort(-np.abs(ev))]


def tangent_jacobian(P, x, basis, args=None, mode: str = "fwd"):
    """`dP/dx @ basis` (n, d): the map's derivative along the columns of `basis` only (d
    tangents in forward mode instead of n)."""
    B = jnp.asarray(basis)
    x = jnp.asarray(x)
    f = (lambda c: P(x + B @ c, args)[0])
    c0 = jnp.zeros(B.shape[1])
    if mode == "fwd":
        return jax.jacfwd(f)(c0)
    if mode == "bwd":
        return jax.jacrev(f)(c0)
    raise ValueError(f"mode must be 'fwd' or 'bwd', not {mode!r}")


def floquet_multipliers(P, x, args=None, mode: str = "fwd", basis=None):
    """The Floquet multipliers at a fixed point `x` of `P`: eigenvalues of `dP/dx`, or, for
    an orthonormal `basis` (n, d) of the invariant directions (e.g. the constraint
    manifold's tangent space, `BipedStrideMap.tangent_basis`), of `basis.T @ dP/dx @ basis`
    (d tangents only). Returns `(multipliers, J)`."""
    J = reduced_jacobian(P, x, args, mode, basis)
    return multipliers(J), np.asarray(J)


def reduced_jacobian(P, x, args=None, mode: str = "fwd", basis=None):
    """`dP/dx` at `x`, or `basis.T @ dP/dx @ basis` for a `basis` (n, d): the matrix whose
    eigenvalues are the multipliers (traceable; `floquet_multipliers` takes them)."""
    if basis is None:
        return jacobian(P, x, args, mode)
    return jnp.asarray(basis).T @ tangent_jacobian(P, x, basis, args, mode)


def find_fixed_point(P, x0, args=None, *, rtol: float = 1e-8, atol: float = 1e-8, max_steps: int = 20):
    """The fixed point of `P` by `optimistix.root_find` (Newton) on `P(x) - x`.

    **Returns:** `(x, result, residual)`: `result` an `optimistix.RESULTS` (check it;
    `throw=False`), `residual` the periodicity residual at `x`."""
    sol = _root_find(P, x0, args, rtol, atol, max_steps)
    return sol.value, sol.result, periodicity_residual(P, sol.value, args)


def _root_find(P, x0, args, rtol, atol, max_steps):
    return optx.root_find(lambda y, a: P(y, a)[0] - y, optx.Newton(rtol=rtol, atol=atol), jnp.asarray(x0), args,
                          max_steps=max_steps, throw=False)


def spectral_radius(J, temperature: float | None = None):
    """The largest |eigenvalue| of `J`, traceable and differentiable (`jnp.linalg.eigvals`;
    forward and reverse mode). With `temperature`, a smooth maximum instead,
    `temperature * logsumexp(|mu| / temperature)`: it is never below the plain one and
    exceeds it by at most `temperature * log(n)`, and its gradient shares out between
    multipliers of nearly equal size, where the plain maximum's jumps from one to the other."""
    _check_temperature(temperature)
    mags = jnp.abs(jnp.linalg.eigvals(jnp.asarray(J)))
    if temperature is None:
        return jnp.max(mags)
    return temperature * jax.nn.logsumexp(mags / temperature)


def _check_temperature(temperature):
    if temperature is not None and not temperature > 0:
        raise ValueError(f"temperature must be positive (or None), got {temperature!r}")


class StabilityMargin:
    """A stability-margin metric for an `Objective` term: `1 - spectral_radius(dP/dx)` at
    the fixed point of the section map of the parameters being scored (positive: stable).

    - `make_map(params) -> P(x, args) -> (x_next, aux)`: the section map for one parameter
      set (e.g. `section_map` over a flow that reads the parameters).
    - `x0`: where `find_fixed_point` starts; with `fixed_point=False` the Jacobian is taken
      at `x0` as given (a section state known to be on the cycle).
    - `basis`: as for `floquet_multipliers` (the invariant directions only).
    - `temperature`: as for `spectral_radius`.

    A call takes the `Rollout` an `Objective` passes to its metrics and reads only its
    `params`, so it also serves an `Objective` without a scenario. The margin is
    differentiable in the parameters through the map, the fixed point (optimistix's
    implicit function theorem) and the eigenvalues, so gradient solvers can tune it.

    The cost is one section map per tangent direction (forward mode), and a gradient
    differentiates that again. On the biped's stride map (20 tangent directions of a 5 s
    stride) that is a minute or more per evaluation here, and its AD multipliers follow one
    sequence of contact decisions. They called the default gait strongly attracting
    (spectral radius 0.0025) where its central differences and return map say it is not
    shown stable (README, "Tuning"), so on the biped this term is only as good as the map's
    smoothness."""

    def __init__(self, make_map, x0, *, basis=None, fixed_point: bool = True, temperature: float | None = None,
                 rtol: float = 1e-10, atol: float = 1e-10, max_steps: int = 20):
        if not callable(make_map):
            raise TypeError(f"make_map must be a function of the parameters returning a map, got {make_map!r}")
        _check_temperature(temperature)
        self.make_map, self.x0 = make_map, np.asarray(x0, float)
        self.basis = None if basis is None else np.asarray(basis, float)
        if self.basis is not None and (self.basis.ndim != 2 or self.basis.shape[0] != self.x0.size):
            raise ValueError(f"basis must be ({self.x0.size}, d) for a state of size {self.x0.size}, "
                             f"got shape {self.basis.shape}")
        self.fixed_point, self.temperature = bool(fixed_point), temperature
        self.rtol, self.atol, self.max_steps = rtol, atol, int(max_steps)

    def multipliers_matrix(self, params):
        """`(J, x)`: the map's Jacobian (reduced to `basis` if given) and the point it is taken at."""
        P = self.make_map(params)
        x = jnp.asarray(self.x0)
        if self.fixed_point:
            x = _root_find(P, x, None, self.rtol, self.atol, self.max_steps).value
        return reduced_jacobian(P, x, basis=self.basis), x

    def __call__(self, r):
        J, _ = self.multipliers_matrix(r.params)
        return 1.0 - spectral_radius(J, self.temperature)


# --- the biped ------------------------------------------------------------------------------

def _foot_slots(model, side: str) -> np.ndarray:
    on = np.asarray(model.contact_bodies[0])
    return np.array([b < model.n_bodies and model.body_names[b].startswith(side) for b in on], bool)


def body_vector(bodies: BodyState, ref_x) -> jax.Array:
    """A body state as a flat section vector: positions with `ref_x` taken off x, then
    quaternions, velocities, angular velocities (13 per body)."""
    pos = bodies.pos.at[:, 0].add(-ref_x)
    return jnp.concatenate([pos.ravel(), bodies.quat.ravel(), bodies.vel.ravel(), bodies.omega.ravel()])


def vector_bodies(x, n_bodies: int, ref_x) -> BodyState:
    """The inverse of `body_vector`."""
    n = n_bodies
    pos = x[: 3 * n].reshape(n, 3).at[:, 0].add(ref_x)
    quat = x[3 * n: 7 * n].reshape(n, 4)
    vel = x[7 * n: 10 * n].reshape(n, 3)
    omega = x[10 * n: 13 * n].reshape(n, 3)
    return BodyState(pos, quat, vel, omega)


# A touch-down counts after the foot was off the ground this long (s): the walk switches a
# standing foot's contacts off for a step at lift-off and logs a touch-down as they come back.
MIN_AIR = 0.05
# Steps of a stride in which `BipedStrideMap` ignores touch-downs (its own start's).
MIN_STRIDE_STEPS = 200


def touchdown_mask(down, t, min_air: float = MIN_AIR):
    """Per record, whether a foot touched down there: `down` (T,) says whether any of its
    slots is on, `t` (T,) the records' times; a touch-down counts after the foot was off
    for at least `min_air` (s)."""
    down, t = jnp.asarray(down, bool), jnp.asarray(t)
    # The time of the last record, up to each one, with the foot down (-inf before any).
    last_down = jax.lax.associative_scan(jnp.maximum, jnp.where(down, t, -jnp.inf))
    aired = t[:-1] - last_down[:-1] >= min_air - 1e-9  # the records before each one off that long
    return jnp.concatenate([jnp.zeros(1, bool), down[1:] & ~down[:-1] & aired])


def touchdown_sections(model, traj, side: str = "right", count: int = 2, from_end: bool = False,
                       min_air: float = MIN_AIR):
    """The section vectors (`body_vector`, x relative to the foot's body) at touch-downs of
    one foot in a recorded trajectory: the first (or, `from_end`, last) `count` records where
    a slot of that foot touched down after all of them were off for at least `min_air`
    seconds (`traj.t`), the rule `BipedStrideMap` uses (a standing foot's contacts switched
    off for one step at lift-off and back on is not a touch-down). Returns `(x (count, n),
    number found)`; missing ones repeat the last record. Indices carry no gradient, the
    states do."""
    slots = _foot_slots(model, side)
    down = jnp.any(traj.contact_mode[:, slots] != 0, axis=1)
    strike = touchdown_mask(down, jax.lax.stop_gradient(jnp.asarray(traj.t)), min_air)
    T = strike.shape[0]
    idx = jnp.arange(T)
    order = jnp.where(strike, idx if not from_end else T - 1 - idx, T + idx)
    picks = jnp.sort(order)[:count]
    found = jnp.sum(strike)
    picks = jnp.where(picks < T, picks if not from_end else T - 1 - picks, T - 1)
    if from_end:
        picks = picks[::-1]
    foot = model.body_index(f"{side}_foot")

    def vec(i):
        b = BodyState(traj.pos[i], traj.quat[i], traj.vel[i], traj.omega[i])
        return body_vector(b, traj.pos[i, foot, 0])
    return jax.vmap(vec)(picks), found


class BipedStrideMap:
    """The stride map of a walking program: from the body state right after a touch-down
    of `side`'s foot to the body state right after its next one. A touch-down counts when
    the foot has been off the ground for `min_air` (s) and `min_steps` have passed.

    The section vector is `body_vector` (x measured from that foot). The controller's
    discrete state (machine states, roles, contact modes, entry times) is taken from a
    `template` state at such a touch-down, found by running the walk (`find_template`);
    the continuous state replaces its bodies. The touch-down is isolated inside the step
    by the simulator; the section is the state at the end of that step, for the map's
    input (the template's bodies) and its output alike. (Carrying only the output back to
    the touch-down time, as an earlier version did, fed the next stride a foot that the
    template's contact modes do not match: `P(P(x))` then strayed 3.5 from `P(x)` on the
    biped although `P(x)` was within 3e-4 of `x`.) The stride time is from touch-down to
    touch-down, both isolated.
    """

    def __init__(self, program, params, dt: float, *, side: str = "right", n_max: int = 4000,
                 min_steps: int = MIN_STRIDE_STEPS, pushes=(), loop: str = "scan", min_air: float = MIN_AIR):
        if loop not in ("scan", "while"):
            raise ValueError(f"loop must be 'scan' (any autodiff) or 'while' (stops at the touch-down; "
                             f"forward mode only), not {loop!r}")
        self.loop = loop
        self.program, self.params, self.dt = program, params, float(dt)
        self.model = program.model
        self.side, self.n_max, self.min_steps, self.pushes = side, int(n_max), int(min_steps), tuple(pushes)
        self.min_air = float(min_air)  # s the foot is off the ground before a touch-down counts
        self._compiled = {}  # `_compiled_constraints`, by the set of touching slots
        self.slots = _foot_slots(self.model, side)
        self.foot = self.model.body_index(f"{side}_foot")

    def _scan_to_touchdown(self, state, params, n_max, min_steps):
        slots = jnp.asarray(self.slots)
        min_air = max(1, round(self.min_air / self.dt))

        def body(carry, i):
            st, found, hit_state, t_td, air = carry
            new, info = self.program.step(st, self.dt, params, self.pushes)
            # A landing: the foot had all its slots off for min_air before this step (a
            # touch-down logged as a standing foot's contacts are switched off at lift-off
            # is not one).
            td = jnp.any(info.touchdown & slots) & (i + 1 >= min_steps) & (air >= min_air) & ~found
            tt = jnp.min(jnp.where(info.touchdown & slots, info.touchdown_time, jnp.inf))
            hit_state = jax.tree.map(lambda a, b: jnp.where(td, b, a), hit_state, new)
            t_td = jnp.where(td, tt, t_td)
            air = jnp.where(jnp.any((new.contact_mode != 0) & slots), 0, air + 1)
            return (new, found | td, hit_state, t_td, air), None

        init = (state, jnp.asarray(False), state, state.t, jnp.asarray(0))
        if self.loop == "while":
            def wbody(c):
                i, carry = c
                return i + 1, body(carry, i)[0]
            _, (_, found, hit, t_td, _) = jax.lax.while_loop(
                lambda c: (c[0] < n_max) & ~c[1][1], wbody, (jnp.asarray(0), init))
            return hit, found, t_td
        (_, found, hit, t_td, _), _ = jax.lax.scan(body, init, jnp.arange(n_max))
        return hit, found, t_td

    def find_template(self, n_strides: int = 1, params=None):
        """Run the walk (with `params`, default the map's own) from its initial state to the
        `n_strides`-th touch-down of the foot; returns `(template state, found)`."""
        params = self.params if params is None else params
        st = self.program.init_state(params)
        found = True
        for k in range(n_strides):
            st, f, t_td = eqx.filter_jit(self._scan_to_touchdown)(st, params, self.n_max,
                                                                  1 if k == 0 else self.min_steps)
            found = found and bool(f)
        self.template, self.template_touchdown = st, t_td
        return st, found

    def section(self, state):
        """The section vector of a state at the end of a touch-down step."""
        return body_vector(state.bodies, state.bodies.pos[self.foot, 0])

    def __call__(self, x, params=None):
        """`P(x, params) -> (x_next, aux)` (`aux`: found, stride time)."""
        params = self.params if params is None else params
        return self.stride_from(self.template, self.template_touchdown, x, params)

    def stride_from(self, template, template_touchdown, x, params):
        """`P(x, params)` from a given template state and its touch-down time (those of
        `find_template` in `__call__`): as arguments, one compile serves every template."""
        bodies = vector_bodies(x, self.model.n_bodies, template.bodies.pos[self.foot, 0])
        st = dataclasses.replace(template, bodies=bodies)
        hit, found, t_td = self._scan_to_touchdown(st, params, self.n_max, self.min_steps)
        return self.section(hit), {"found": found, "stride_time": t_td - template_touchdown}

    def touching_slots(self, x, touch: float = 1e-4) -> np.ndarray:
        """The contact slots whose points are within `touch` (m) of the ground at section
        vector `x` (the standing feet's, right after a touch-down)."""
        if not self.model.n_contacts:
            return np.zeros(0, int)
        b = vector_bodies(jnp.asarray(x), self.model.n_bodies, 0.0)
        gap = np.asarray(contact_geometry(self.model, kinematics(self.model, b)).dist)
        return np.flatnonzero(gap < touch)

    def tangent_basis(self, x, contacts: bool = True, touch: float = 1e-4, compiled: bool = False) -> np.ndarray:
        """An orthonormal basis (n, d) of the directions in which a section vector can move
        while the joints stay together, the quaternions unit and the joint velocity
        constraints hold: the null space of the constraints' Jacobian at `x`. The map's
        multipliers along the other directions are the constraint stabilisation's, not the
        gait's.

        With `contacts` (the default), the contact points within `touch` (m) of the ground
        at `x` also keep their gap and their velocity: the section is taken right after a
        plastic touch-down, where both feet stand, so a perturbation the gait can meet
        there (a push, a different speed or posture) leaves the feet where they stand. A
        direction that lifts a standing foot or sinks it into the floor changes which
        contacts are on, which the template's contact state does not follow. Those points
        are `touching_slots(x, touch)`."""
        touching = self.touching_slots(x, touch) if contacts else np.zeros(0, int)
        # `compiled`: the Jacobian from one compiled program per set of touching slots
        # (`ReturnProbe`, called once a loss evaluation); it rounds differently, and the
        # null space's basis (many zero singular values) turns with the last digits.
        jac = self._compiled_constraints(touching)[1] if compiled else jax.jacfwd(self._constraints(touching))
        G = np.asarray(jac(jnp.asarray(x)))
        _, s, vt = np.linalg.svd(G)
        rank = int(np.sum(s > 1e-8 * s[0]))
        return vt[rank:].T

    def _compiled_constraints(self, touching):
        """`_constraints(touching)` and its Jacobian, compiled once per set of slots."""
        key = tuple(int(i) for i in touching)
        if key not in self._compiled:
            g = self._constraints(np.asarray(key, int))
            self._compiled[key] = (jax.jit(g), jax.jit(jax.jacfwd(g)))
        return self._compiled[key]

    def _constraints(self, touching):
        """The constraint values of a section vector that `tangent_basis` keeps: the joints'
        errors, |q|^2 - 1, the joint velocity rows, and the gaps and velocities of the
        `touching` contact slots."""
        model, n = self.model, self.model.n_bodies

        def g(y):
            b = vector_bodies(y, n, 0.0)
            kin = kinematics(model, b)
            A, _, err = joint_rows(model, kin)
            v6 = jnp.concatenate([b.vel, b.omega], axis=1).ravel()  # (a, alpha) per body
            rows = [err, jnp.sum(b.quat * b.quat, -1) - 1.0, A @ v6]
            if touching.size:
                geom = contact_geometry(model, kin)
                rows += [geom.dist[touching], geom.vel[touching].ravel()]
            return jnp.concatenate(rows)
        return g

    def project(self, x, ref, contacts: bool = True, touch: float = 1e-4, iters: int = 4) -> np.ndarray:
        """`x` moved, by the least change (Gauss-Newton), to where the constraints of
        `tangent_basis` have the values they have at `ref`. A step along a tangent
        direction keeps them only to first order, and the rest matters: off that
        manifold the double-support rows (both feet flat, the joints, hard control rows)
        disagree, and the KKT residual they leave grows with the square of the step (5.9e4
        h^2 on the tuned gait), past the threshold at which a held contact is let go
        (`_events.HOLD_RESIDUAL`) from h of about 1e-5. A real disturbance (a push) keeps
        them; so do the FD and return-map checks of `newtonjax stability`, through this."""
        touching = self.touching_slots(ref, touch) if contacts else np.zeros(0, int)
        g, jac = self._compiled_constraints(touching)
        target = np.asarray(g(jnp.asarray(ref)))
        y = np.asarray(x, float)
        for _ in range(iters):
            r = np.asarray(g(jnp.asarray(y))) - target
            y = y - np.linalg.lstsq(np.asarray(jac(jnp.asarray(y))), r, rcond=1e-10)[0]
        return y


__all__ = [
    "BipedStrideMap",
    "body_vector",
    "fd_jacobian",
    "find_fixed_point",
    "floquet_multipliers",
    "jacobian",
    "multipliers",
    "periodicity_residual",
    "section_map",
    "tangent_jacobian",
    "touchdown_sections",
    "vector_bodies",
]
