"""Control algorithms as finite-state machines compiled to the core's slot table
(DESIGN.md section 4; the paper's Figures 1 and 8).

An algorithm is a `Controller`: machines running side by side, each with an initial state
and transitions `A -> B when predicate`, each transition with actions. Building it
(`Controller.build`) collects every equation, unknown, cost term and event named in any
action into one static `Equations` table, and returns a `Program`. At run time the
machine states, the role binding, the logical masks and the algorithm's variables live in
`State.control` (a `ControlState`); a transition that fires is applied with `jnp.where`,
so one compiled step serves every phase and switching phases never retraces.

Roles (swing/stance) are data: an equation, cost term or predicate written as a function
of the roles (`lambda r: Point(f"{r.swing}_foot", HEEL)`) is built once per binding, and
the binding in the state picks which copy is live. `swap_roles()` moves to the next binding.

When predicates are evaluated:
- at the start of every step, on the state and the events of the step before
  (`leaves_ground`, user events, which the simulator isolates inside that step);
- and at the isolated time of a touch-down, right after the impact (`hits_ground`), so a
  transition on an impact acts at the impact time and governs the rest of that step.
Each machine fires at most one transition per evaluation (the first that holds, in the
order they were declared); machines are evaluated in the order they were declared.
"""

from __future__ import annotations

import copy
import dataclasses
import types
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from newtonjax import Equation, EquationSystem, LinearEquation, Model, PDEquation, Quantity, Unknown
from newtonjax._assembly import make_instant
from newtonjax._contact import OFF, STICK, TOUCH_TOL, contact_geometry
from newtonjax._kinematics import kinematics
from newtonjax._state import init_state as _core_init_state
from newtonjax._step import Trajectory, _record, step as _core_step

from ._compose import unwrap
from ._lowlevel import Loose

# A step past these has blown up (see `Program.step`).
MAX_SPEED = 100.0  # m/s
MAX_SPIN = 1000.0  # rad/s
MAX_JOINT_ERROR = 0.1  # m

# --- the context predicates and data callables see --------------------------------------


class Context:
    """What predicates and action data read at an evaluation.

    - `inst`: the instant (`newtonjax.Instant`: time, bodies, kinematics, joint angles,
      `inst.params`); `t`; `params`; `state` (the simulator `State`).
    - `roles`: the role binding this copy is built for (attributes `roles.swing` ...), or
      the live binding in predicates written without roles.
    - `time_in_state`, `machine_state`: of the machine being evaluated.
    - `var(name)`: an algorithm variable (`set_var`).
    - events: `touchdown` (per contact slot), `released`, `fired` (user events).
    """

    def __init__(self, program, state, inst, params, machine, roles, touchdown, released, fired):
        self._program, self.state, self.inst, self.params = program, state, inst, params
        self._machine, self.roles = machine, roles
        self.touchdown, self.released, self.fired = touchdown, released, fired

    @property
    def t(self):
        return self.inst.t

    @property
    def control(self) -> "ControlState":
        return self.state.control

    @property
    def time_in_state(self):
        return self.inst.t - self.control.entered[self._machine]

    @property
    def machine_state(self):
        return self.control.machine[self._machine]

    def var(self, name: str):
        return self.control.vars[self._program._var_index(name)]

    def in_state(self, machine: str, state: str):
        m = self._program._machine_index(machine)
        return self.control.machine[m] == self._program.machines[m].state_index(state)

    def event_index(self, name: str) -> int:
        return self._program.equations_event_index(name)


class Predicate:
    """A condition of a transition: `fn(ctx) -> bool` (jittable); combine with `&`, `|`, `~`."""

    def __init__(self, fn: Callable, label: str = "predicate", bodies: tuple = (), states: tuple = ()):
        # `bodies` and `states` ((machine, state) pairs) are checked when the algorithm is built.
        self.fn, self.label, self.bodies, self.states = fn, label, bodies, states

    def __call__(self, ctx):
        return jnp.asarray(self.fn(ctx), bool)

    def __and__(self, other):
        o = as_predicate(other)
        return Predicate(lambda c: self(c) & o(c), f"({self.label} and {o.label})", self.bodies + o.bodies,
                         self.states + o.states)

    def __or__(self, other):
        o = as_predicate(other)
        return Predicate(lambda c: self(c) | o(c), f"({self.label} or {o.label})", self.bodies + o.bodies,
                         self.states + o.states)

    def __invert__(self):
        return Predicate(lambda c: ~self(c), f"not {self.label}", self.bodies, self.states)

    def __repr__(self):
        return f"Predicate({self.label})"


def as_predicate(p) -> Predicate:
    """A `Predicate` from a predicate, `True`, or a jittable function of the context."""
    if isinstance(p, Predicate):
        return p
    if p is True:
        return TRUE
    if callable(p):
        return Predicate(p, getattr(p, "__name__", "predicate"))
    raise TypeError(f"a transition's condition must be a Predicate, True or a function of the context, not {p!r}")


TRUE = Predicate(lambda c: True, "TRUE")


def _body_of(body, roles):
    """A body name, a '{role}' template or a function of the roles, resolved for a binding."""
    if callable(body):
        return body(roles)
    return body.format(**vars(roles)) if roles is not None else body


def _per_binding(ctx, fn):
    """Evaluate fn(roles) for every binding and pick the live one's value."""
    prog = ctx._program
    vals = [fn(r) for r in prog.bindings]
    if len(vals) == 1:
        return vals[0]
    return jnp.stack(vals)[ctx.control.binding]


def _contacts_of(model: Model, body: str) -> np.ndarray:
    b = model.body_index(body)
    a, other = model.contact_bodies
    idx = [k for k in range(model.n_contacts) if a[k] == b or other[k] == b]
    if not idx:
        raise ValueError(f"body '{body}' has no contact slots: it can never touch the ground")
    return np.array(idx, dtype=int)


def hits_ground(body) -> Predicate:
    """A contact of `body` (a name, '{role}' template or function of the roles) struck in
    this step: fires at the isolated impact time."""
    def fn(c):
        return _per_binding(c, lambda r: jnp.any(c.touchdown[_contacts_of(c._program.model, _body_of(body, r))]))
    return Predicate(fn, f"hits_ground({body})", (body,))


def leaves_ground(body) -> Predicate:
    """The last contact of `body` released in the step before (none of them is on now)."""
    def fn(c):
        def one(r):
            k = _contacts_of(c._program.model, _body_of(body, r))
            return jnp.any(c.released[k]) & jnp.all(c.state.contact_mode[k] == 0)
        return _per_binding(c, one)
    return Predicate(fn, f"leaves_ground({body})", (body,))


def on_ground(body) -> Predicate:
    """Some contact of `body` is on (stick or slide) now: a state, not an event."""
    def fn(c):
        return _per_binding(c, lambda r: jnp.any(c.state.contact_mode[_contacts_of(c._program.model, _body_of(body, r))] != 0))
    return Predicate(fn, f"on_ground({body})", (body,))


def per_binding(fn: Callable, label: str = "per_binding") -> Predicate:
    """A predicate written for each role binding: `fn(roles)` returns `pred(ctx) -> bool`;
    the live binding's is used."""
    return Predicate(lambda c: _per_binding(c, lambda r: jnp.asarray(fn(r)(c), bool)), label)


def event(name: str) -> Predicate:
    """A user event (`Controller.add_event`) fired in the step before (at its isolated time)."""
    def fn(c):
        return c.fired[c.event_index(name)]
    return Predicate(fn, f"event({name})")


def after(seconds) -> Predicate:
    """Time in the current state >= seconds (a number, or `fn(ctx)`, e.g. a parameter)."""
    def fn(c):
        s = seconds(c) if callable(seconds) else seconds
        return c.time_in_state >= s
    return Predicate(fn, f"after({seconds if not callable(seconds) else 'fn'})")


def in_state(machine: str, state: str) -> Predicate:
    """Another machine is in the given state."""
    return Predicate(lambda c: c.in_state(machine, state), f"in_state({machine}, {state})", states=((machine, state),))


# --- actions --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Action:
    """One action of a transition (built by `add_equation`, `remove_equation`, ...): what it
    does (`kind`), to which slot or name, and its data; compiled at build time."""

    kind: str
    name: str
    spec: object = None  # an Equation, factory, Loose, quantity... per kind
    data: tuple = ()  # (key, value or fn(ctx)) pairs
    extra: tuple = ()


def add_equation(eq, loose: float | None = None, **data) -> Action:
    """Switch a named equation on (the paper's `add-equation`), setting its data.

    `eq`: an `Equation` (its name is the slot's), a `Loose` equation, a function of the roles
    returning one, or the name of an equation defined elsewhere in the algorithm. `data`
    values are constants or `fn(ctx)` evaluated when the transition fires (targets from the
    world state, horizons from the parameters)."""
    if isinstance(eq, Loose):
        eq, loose = eq.equation, eq.weight if loose is None else loose
    name = eq if isinstance(eq, str) else getattr(eq, "name", None)
    spec = None if isinstance(eq, str) else eq
    if name is None:  # a factory of the roles
        name = _factory_name(eq)
    return Action("add_equation", name, spec, tuple(data.items()), (loose,))


def _factory_name(fn):
    probe = getattr(fn, "_nj_name", None)
    if probe is None:
        raise TypeError("an equation written as a function of the roles must be wrapped with "
                        "controllers.per_role(name, fn) so the slot has a name before it is built")
    return probe


def per_role(name: str, fn: Callable):
    """Name a function of the roles that builds an equation (or quantity, for costs):
    `per_role("swing-heel", lambda r: move_to_target("swing-heel", Point(f"{r.swing}_foot", HEEL)))`."""
    fn._nj_name = name
    return fn


def add_named_equation(name: str, terms, rhs: Callable | None = None, **data) -> Action:
    """The paper's `add-named-equation`: `sum c_k q_k'' = rhs` from `(coefficient, quantity)` terms."""
    return add_equation(LinearEquation(name, tuple((float(c), q) for c, q in terms), rhs), **data)


def remove_equation(*names: str) -> Action:
    """Switch named equations off (the paper's `remove-equation(s)`)."""
    return Action("remove_equation", ",".join(names), None, (), names)


remove_equations = remove_equation


def new_unknown(name: str, dim: int = 1) -> Action:
    """Declare a user unknown (the paper's `new-unknown`); declared at build time."""
    return Action("new_unknown", name, int(dim))


def add_function(unknown: str, fn: Callable) -> Action:
    """The paper's `add-function`: the unknown's value each step is `fn(inst)` (e.g. of time)."""
    return Action("add_equation", f"{unknown}=f", LinearEquation(f"{unknown}=f", ((1.0, Unknown(unknown)),), fn), (), (None,))


def add_quadratic(name: str, quantity=None, weight=1.0, target: Callable | None = None) -> Action:
    """The paper's `add-quadratic`: the term `weight |quantity'' - target(inst)|^2` of Q is
    switched on (added, or its weight replaced). `quantity` may be a function of the roles
    (wrapped with `per_role`); `weight` a constant or `fn(ctx)`; omit `quantity` to
    re-weight a term defined elsewhere."""
    return Action("add_quadratic", name, (quantity, target), (("weight", weight),))


def remove_quadratic(*names: str) -> Action:
    """Switch cost terms off (weight 0)."""
    return Action("remove_quadratic", ",".join(names), None, (), names)


def set_data(name: str, **data) -> Action:
    """Change data of a named equation (target, horizon...) without switching it."""
    return Action("set_data", name, None, tuple(data.items()))


def set_weight(name: str, weight) -> Action:
    """Change the weight of a loose equation."""
    return Action("set_weight", name, None, (("weight", weight),))


def swap_roles() -> Action:
    """Move to the next role binding (swing <-> stance with two)."""
    return Action("swap_roles", "")


def set_roles(index: int) -> Action:
    """Set the role binding by index."""
    return Action("set_roles", "", int(index))


def set_var(name: str, value) -> Action:
    """Set an algorithm variable (a constant or `fn(ctx)`, e.g. a count of events)."""
    return Action("set_var", name, None, (("value", value),))


def hold_contacts(*bodies) -> Action:
    """Let the controller HOLD the contacts of these bodies (names, '{role}' templates or
    functions of the roles; see `newtonjax._contact`): while one point of a foot pushes,
    the torques keep its other points down with zero force rather than let them pull.
    Contacts of other bodies are not held."""
    return Action("hold", ",".join(map(str, bodies)), bodies)


def lift_contacts(*bodies) -> Action:
    """The contacts of these bodies are tried off first each step (a swing foot leaving the
    ground): they stay off unless the point would then move into the terrain. Contacts of
    other bodies are not."""
    return Action("lift", ",".join(map(str, bodies)), bodies)


def call(fn: Callable) -> Action:
    """Any other state change: `fn(ctx) -> State` (must keep the state's structure)."""
    return Action("call", getattr(fn, "__name__", "fn"), fn)


# --- machines -------------------------------------------------------------------------


@dataclasses.dataclass
class Transition:
    src: str
    dst: str
    when: Predicate
    actions: tuple[Action, ...]


class Machine:
    """One finite-state machine: `transition(src, dst, when, actions)` in the paper's order.

    `active_in=(machine, state)` makes it a sub-machine: it runs only while that machine is
    in that state, starts from its initial state each time it is entered, and its
    equations and cost terms are switched off when it is left (how algorithms combine)."""

    def __init__(self, name: str, initial: str, active_in: tuple[str, str] | None = None):
        self.name, self.initial, self.active_in = name, initial, active_in
        self.transitions: list[Transition] = []
        self._states: list[str] = [initial]

    def transition(self, src: str, dst: str, when=TRUE, actions: Sequence[Action] = ()) -> "Machine":
        """`src -> dst when predicate`, with actions run when it fires."""
        self.transitions.append(Transition(src, dst, as_predicate(when), tuple(actions)))
        for s in (src, dst):
            if s not in self._states:
                self._states.append(s)
        return self

    def state(self, name: str) -> "Machine":
        """Declare a state (states named in transitions are declared implicitly)."""
        if name not in self._states:
            self._states.append(name)
        return self

    @property
    def states(self) -> tuple[str, ...]:
        return tuple(self._states)

    def state_index(self, name: str) -> int:
        if name not in self._states:
            raise ValueError(f"machine '{self.name}' has no state '{name}'; states: {list(self._states)}")
        return self._states.index(name)


class ControlState(eqx.Module):
    """The algorithm's part of the simulator state (`State.control`)."""

    machine: jax.Array  # (n_machines,) int32: each machine's state
    entered: jax.Array  # (n_machines,) time each entered its state
    binding: jax.Array  # () int32: the live role binding
    active: jax.Array  # (n_logical,) bool: logical equations on
    cost: jax.Array  # (n_logical_costs,) logical cost weights
    vars: jax.Array  # (n_vars,) algorithm variables
    released: jax.Array  # (n_contacts,) contacts released in the last step
    fired: jax.Array  # (n_events,) user events fired in the last step
    transitions: jax.Array  # () int32: transitions fired so far
    diverged: jax.Array = None  # () bool: the simulation blew up; the state is kept as it was


# --- the builder ------------------------------------------------------------------------


class Controller:
    """Builder of a control algorithm (one or several machines) for a model.

    **Arguments:**
    - `model`: the figure.
    - `roles`: optional role bindings, e.g. `{"swing": ("right", "left"), "stance": ("left", "right")}`:
      binding k gives each role its k-th value (all tuples the same length).
    - `variables`: names (and initial values) of algorithm variables, `{"count": 0.0}`.
    - `equations`: equations defined up front (also switchable by name in actions).
    - `active`: names of equations on at t = 0.
    """

    def __init__(self, model: Model, *, roles: dict[str, Sequence[str]] | None = None,
                 variables: dict[str, float] | None = None, force_regularization: float = 1e-12):
        self.model = model
        roles = dict(roles or {})
        lens = {len(v) for v in roles.values()}
        if len(lens) > 1:
            raise ValueError(f"every role needs the same number of bindings; got {dict((k, len(v)) for k, v in roles.items())}")
        n = lens.pop() if lens else 1
        self.bindings = tuple(types.SimpleNamespace(**{k: v[i] for k, v in roles.items()}) for i in range(n))
        self.variables = dict(variables or {})
        self.force_regularization = force_regularization
        self.machines: list[Machine] = []
        self._defs: dict[str, tuple[object, float | None]] = {}
        self._cost_defs: dict[str, tuple[object, Callable | None]] = {}
        self._events: list[tuple] = []
        self._unknowns: list[tuple[str, int]] = []
        self._initial_active: list[str] = []

    def machine(self, name: str, initial: str, active_in: tuple[str, str] | None = None) -> Machine:
        """Add a machine (see `Machine`)."""
        if any(m.name == name for m in self.machines):
            raise ValueError(f"a machine named '{name}' already exists")
        m = Machine(name, initial, active_in)
        self.machines.append(m)
        return m

    def include(self, other: "Controller", prefix: str, within: tuple[str, str],
                params: Callable | None = None) -> "Controller":
        """Include another algorithm as a sub-algorithm that runs while machine `within[0]`
        is in state `within[1]` (how algorithms combine: walk until the stairs, climb, walk on).

        Its machines, equations, cost terms, events and variables are renamed `prefix + name`
        (its top-level machines become sub-machines of `within`); `params` is a lens from
        this algorithm's parameters to the part the included one reads (`lambda p: p.climb`;
        default: the same parameters). Both must be built for the same model object with the
        same roles. Leaving `within` stops it and switches off everything it added; entering
        it again starts it from its initial states. Returns self."""
        from ._compose import include

        return include(self, other, prefix, within, params)

    def equation(self, eq, loose: float | None = None, active: bool = False) -> str:
        """Define an equation up front (an `Equation`, `Loose` one or `per_role` factory); returns its name."""
        if isinstance(eq, Loose):
            eq, loose = eq.equation, eq.weight
        name = getattr(eq, "name", None) if not callable(eq) or isinstance(eq, Equation) else _factory_name(eq)
        self._define(name, eq, loose)
        if active:
            self._initial_active.append(name)
        return name

    def quadratic(self, name: str, quantity, weight: float = 0.0, target: Callable | None = None) -> str:
        """Define a cost term up front (weight 0: off until `add_quadratic(name)`)."""
        self._cost_defs[name] = (quantity, target)
        return name

    def new_unknown(self, name: str, dim: int = 1) -> str:
        if name not in (n for n, _ in self._unknowns):
            self._unknowns.append((name, int(dim)))
        return name

    def add_event(self, name: str, guard: Callable, direction: int = 0, tolerance: float = 1e-6) -> str:
        """A user event (guard(inst) crossing zero, isolated in the step) for `event(name)` predicates."""
        self._events.append((name, guard, direction, tolerance))
        return name

    def _define(self, name, spec, loose):
        if spec is None:
            return
        if name in self._defs and self._defs[name][0] is not spec:
            old = self._defs[name][0]
            if not (isinstance(old, Equation) and isinstance(spec, Equation) and old == spec):
                raise ValueError(f"equation '{name}' is defined twice with different contents; define it once "
                                 "(controller.equation or the first add_equation) and refer to it by name")
        self._defs[name] = (spec, loose)

    def build(self) -> "Program":
        """Check the algorithm against the model and compile it into a `Program`."""
        if not self.machines:
            raise ValueError("the algorithm has no machines")
        names = [m.name for m in self.machines]
        # Collect definitions from actions.
        for m in self.machines:
            for tr in m.transitions:
                for a in tr.actions:
                    if a.kind == "add_equation":
                        self._define(a.name, a.spec, a.extra[0] if a.extra else None)
                    elif a.kind == "new_unknown":
                        self.new_unknown(a.name, a.spec)
                    elif a.kind == "add_quadratic" and a.spec[0] is not None:
                        self._cost_defs[a.name] = a.spec
        # Structure checks.
        owner: dict[str, str] = {}
        added = set(self._initial_active)
        for m in self.machines:
            if m.active_in is not None:
                sup, st = m.active_in
                if sup not in names:
                    raise ValueError(f"machine '{m.name}': active_in names no machine '{sup}'; machines: {names}")
                if sup == m.name:
                    raise ValueError(f"machine '{m.name}' cannot be active_in itself")
                self.machines[names.index(sup)].state_index(st)
            entered = {m.initial} | {tr.dst for tr in m.transitions}
            for tr in m.transitions:
                if tr.src not in entered:
                    raise ValueError(f"machine '{m.name}': transition {tr.src} -> {tr.dst} starts from state '{tr.src}', "
                                     "which is neither the initial state nor entered by any transition (misspelt?); "
                                     f"states entered: {sorted(entered)}")
                for mn, sn in tr.when.states:
                    if mn not in names:
                        raise ValueError(f"machine '{m.name}', {tr.src} -> {tr.dst}: {tr.when.label} names no machine "
                                         f"'{mn}'; machines: {names}")
                    if sn not in self.machines[names.index(mn)].states:
                        raise ValueError(f"machine '{m.name}', {tr.src} -> {tr.dst}: {tr.when.label}: machine '{mn}' "
                                         f"has no state '{sn}'; states: {list(self.machines[names.index(mn)].states)}")
            for tr in m.transitions:
                for a in tr.actions:
                    touched = ()
                    if a.kind in ("add_equation", "set_data", "set_weight"):
                        if a.name not in self._defs:
                            raise ValueError(f"machine '{m.name}', {tr.src} -> {tr.dst}: {a.kind} '{a.name}': no equation "
                                             f"of that name is defined; equations: {sorted(self._defs)}")
                        touched = (a.name,)
                        if a.kind == "add_equation":
                            added.add(a.name)
                    elif a.kind == "remove_equation":
                        touched = a.extra
                    elif a.kind in ("add_quadratic", "remove_quadratic"):
                        for n in (a.extra if a.kind == "remove_quadratic" else (a.name,)):
                            if n not in self._cost_defs:
                                raise ValueError(f"machine '{m.name}', {tr.src} -> {tr.dst}: no cost term '{n}'; "
                                                 f"cost terms: {sorted(self._cost_defs)}")
                        touched = tuple(f"cost:{n}" for n in (a.extra if a.kind == "remove_quadratic" else (a.name,)))
                    elif a.kind == "set_var" and a.name not in self.variables:
                        raise ValueError(f"machine '{m.name}', {tr.src} -> {tr.dst}: no variable '{a.name}'; "
                                         f"declare it in Controller(variables=...); variables: {sorted(self.variables)}")
                    for n in touched:
                        if owner.setdefault(n, m.name) != m.name:
                            raise ValueError(f"machines '{owner[n]}' and '{m.name}' both write '{n.removeprefix('cost:')}'; "
                                             "each equation and cost term belongs to one machine")
        for m in self.machines:
            for tr in m.transitions:
                for a in tr.actions:
                    if a.kind == "remove_equation":
                        for n in a.extra:
                            if n not in self._defs:
                                raise ValueError(f"machine '{m.name}', {tr.src} -> {tr.dst}: remove_equation '{n}': "
                                                 f"no equation of that name; equations: {sorted(self._defs)}")
                            if n not in added:
                                raise ValueError(f"machine '{m.name}', {tr.src} -> {tr.dst}: remove_equation '{n}': "
                                                 "no transition adds it and it is not on at the start")
        return Program(self, owner)


# --- the compiled program ---------------------------------------------------------------


class Program:
    """A built control algorithm: the equation table, the initial state, the step and the
    rollout (all jittable; parameters are a pytree passed in)."""

    def __init__(self, ctl: Controller, owner: dict[str, str]):
        self.model = model = ctl.model
        self.machines = tuple(ctl.machines)
        self.bindings = ctl.bindings
        self.var_names = tuple(ctl.variables)
        self._var_init = np.array([float(v) for v in ctl.variables.values()], float)
        es = EquationSystem(model, force_regularization=ctl.force_regularization)
        for name, dim in ctl._unknowns:
            es.new_unknown(name, dim)
        # Logical equations -> physical slots (one per binding for role factories).
        self.logical = tuple(ctl._defs)
        self._instances: list[list[int]] = []
        self._slot_equations: list[Equation] = []
        slot = 0
        for name in self.logical:
            spec, loose = ctl._defs[name]
            copies = []
            if callable(spec) and not isinstance(spec, Equation):
                for k, r in enumerate(self.bindings):
                    eq = spec(r)
                    if isinstance(eq, Loose):
                        eq, loose = eq.equation, eq.weight
                    eq = _renamed(eq, f"{name}[{k}]")
                    es.add_slot(eq, loose=loose)
                    self._slot_equations.append(eq)
                    copies.append(slot)
                    slot += 1
            else:
                es.add_slot(spec, loose=loose)
                self._slot_equations.append(spec)
                copies.append(slot)
                slot += 1
            self._instances.append(copies)
        self.cost_logical = tuple(ctl._cost_defs)
        self._cost_instances: list[list[int]] = []
        c = 0
        for name in self.cost_logical:
            q, target = ctl._cost_defs[name]
            copies = []
            if callable(q) and not isinstance(q, Quantity):
                for k, r in enumerate(self.bindings):
                    es.add_quadratic(f"{name}[{k}]", q(r), 0.0, target)
                    copies.append(c)
                    c += 1
            else:
                es.add_quadratic(name, q, 0.0, target)
                copies.append(c)
                c += 1
            self._cost_instances.append(copies)
        for name, guard, direction, tol in ctl._events:
            es.add_event(name, guard, direction, tol)
        layout = es._layout()
        hard_rows = {name: max((self._slot_equations[k].n_rows(model, layout) for k in copies
                                if es._loose[k] is None), default=0)
                     for name, copies in zip(self.logical, self._instances)}
        self.max_active_rows = max_active_rows(ctl.machines, owner, ctl._initial_active, hard_rows)
        try:
            self.equations = es.build()
            # The program's own step solves with the table capped to what its machines can
            # switch on; `equations` stays whole, for stepping the table by hand (nj.set_active).
            self.step_equations = (self.equations if self.max_active_rows is None
                                   else es.build(max_active_rows=self.max_active_rows))
        except ValueError as e:
            raise ValueError(f"control algorithm: {e}") from None
        self._initial_active = tuple(ctl._initial_active)
        self._owner = owner
        # Predicates that name bodies: resolve them now, so a missing body fails at build time.
        for m in self.machines:
            for tr in m.transitions:
                for b in tr.when.bodies:
                    for r in self.bindings:
                        try:
                            _contacts_of(model, _body_of(b, r))
                        except ValueError as e:
                            raise ValueError(f"machine '{m.name}', {tr.src} -> {tr.dst}, {tr.when.label}: {e}") from None
                for a in tr.actions:
                    if a.kind in ("add_equation", "set_data"):
                        self._check_data(m, tr, a)
        self._slot_map = _copy_map(self._instances, slot)
        self._cost_map = _copy_map(self._cost_instances, c)
        self._subs = {i: [j for j, s in enumerate(self.machines) if s.active_in is not None
                          and s.active_in[0] == m.name] for i, m in enumerate(self.machines)}

    # -- names --

    def _machine_index(self, name):
        for i, m in enumerate(self.machines):
            if m.name == name:
                return i
        raise ValueError(f"no machine '{name}'; machines: {[m.name for m in self.machines]}")

    def _var_index(self, name):
        if name not in self.var_names:
            raise ValueError(f"no variable '{name}'; variables: {list(self.var_names)}")
        return self.var_names.index(name)

    def _logical_index(self, name):
        return self.logical.index(name)

    def equations_event_index(self, name):
        names = [e.name for e in self.equations.events]
        if name not in names:
            raise ValueError(f"no event '{name}'; events: {names}")
        return names.index(name)

    def state_names(self, machine: str) -> tuple[str, ...]:
        return self.machines[self._machine_index(machine)].states

    def _check_data(self, m, tr, a):
        lay = self.equations.layout
        for k in self._instances[self._logical_index(a.name)]:
            eq = unwrap(self._slot_equations[k])
            init = eq.init_data(self.model, lay)
            for key, value in a.data:
                if key == "weight" and "weight" not in init:
                    if not self.equations.is_loose(k):
                        raise ValueError(f"machine '{m.name}', {tr.src} -> {tr.dst}: equation '{a.name}' is not loose; "
                                         "only a loose equation takes a weight")
                    continue
                if key not in init:
                    raise ValueError(f"machine '{m.name}', {tr.src} -> {tr.dst}: equation '{a.name}' has no data '{key}'; "
                                     f"it has {sorted(init)}")
                if not callable(value):
                    want = np.shape(init[key])
                    got = np.shape(value)
                    if got != want and got != () and not (isinstance(eq, PDEquation) and key == "target" and got == want):
                        raise ValueError(f"machine '{m.name}', {tr.src} -> {tr.dst}: equation '{a.name}', data '{key}' "
                                         f"has shape {got}; it needs {want}")

    # -- state --

    def init_state(self, params=None, *, actuated=None):
        """The simulator state at t = 0 with the algorithm in its initial states."""
        model = self.model
        st = _core_init_state(model, self.equations, active=(), actuated=actuated if actuated is not None else (
            [model.joint_names[j] for j, a in enumerate(model.joint_actuated) if a] or list(model.joint_names)))
        active = np.array([n in self._initial_active for n in self.logical], bool)
        ctrl = ControlState(
            machine=jnp.array([m.state_index(m.initial) for m in self.machines], jnp.int32),
            entered=jnp.zeros(len(self.machines)),
            binding=jnp.zeros((), jnp.int32),
            active=jnp.asarray(active),
            cost=jnp.zeros(len(self.cost_logical)),
            vars=jnp.asarray(self._var_init),
            released=jnp.zeros(model.n_contacts, bool),
            fired=jnp.zeros(len(self.equations.events), bool),
            transitions=jnp.zeros((), jnp.int32),
            diverged=jnp.zeros((), bool),
        )
        if model.n_contacts:  # points resting on the terrain at t = 0 start in contact
            geom = contact_geometry(model, kinematics(model, st.bodies))
            st = dataclasses.replace(st, contact_mode=jnp.where(geom.dist <= TOUCH_TOL, STICK, OFF).astype(jnp.int32))
        return self._sync(dataclasses.replace(st, control=ctrl))

    def _sync(self, state):
        """Physical slot masks and cost weights from the logical ones and the binding."""
        c = state.control
        # One gather and one compare per table (per slot: its logical equation and the
        # binding its copy is for, -1 for an equation without roles).
        lg, bd = self._slot_map
        slot_active = c.active[lg] & ((bd < 0) | (bd == c.binding))
        lg, bd = self._cost_map
        cost = jnp.where((bd < 0) | (bd == c.binding), c.cost[lg], 0.0)
        return dataclasses.replace(state, slot_active=slot_active, cost_weight=cost)

    # -- evaluation --

    def _apply(self, state, ctx_for, action: Action, fire):
        c = state.control
        if action.kind in ("add_equation", "set_data", "set_weight"):
            i = self._logical_index(action.name)
            data = list(state.slot_data)
            weight = state.slot_weight
            for k, s in enumerate(self._instances[i]):
                ctx = ctx_for(self.bindings[k] if len(self._instances[i]) > 1 else None)
                eq = self._slot_equations[s]
                old = data[s]
                if action.kind == "set_weight":
                    w = _value(action.data[0][1], ctx)
                    weight = _put(weight, s, w, fire)
                    continue
                new = dict(old)
                for key, value in action.data:
                    if key == "weight" and "weight" not in old:  # a loose equation's weight
                        weight = _put(weight, s, jnp.asarray(_value(value, ctx), float), fire)
                        continue
                    v = jnp.asarray(_value(value, ctx), float)
                    try:
                        new[key] = jnp.broadcast_to(v, jnp.shape(old[key]))
                    except ValueError:
                        raise ValueError(f"equation '{action.name}', data '{key}': value of shape {jnp.shape(v)} "
                                         f"does not fit {jnp.shape(old[key])}") from None
                if action.kind == "add_equation" and hasattr(eq, "start"):
                    new = eq.start(ctx.inst, new)
                data[s] = jax.tree.map(lambda a, b: jnp.where(fire, a, b), new, old)
            state = dataclasses.replace(state, slot_data=tuple(data), slot_weight=weight)
            if action.kind == "add_equation":
                c = dataclasses.replace(c, active=_put(c.active, i, True, fire))
        elif action.kind == "remove_equation":
            for n in action.extra:
                i = self._logical_index(n)
                c = dataclasses.replace(c, active=_put(c.active, i, False, fire))
        elif action.kind == "add_quadratic":
            i = self.cost_logical.index(action.name)
            w = jnp.asarray(_value(action.data[0][1], ctx_for(None)), float)
            c = dataclasses.replace(c, cost=_put(c.cost, i, w, fire))
        elif action.kind == "remove_quadratic":
            for n in action.extra:
                i = self.cost_logical.index(n)
                c = dataclasses.replace(c, cost=_put(c.cost, i, 0.0, fire))
        elif action.kind == "swap_roles":
            c = dataclasses.replace(c, binding=jnp.where(fire, (c.binding + 1) % len(self.bindings), c.binding))
        elif action.kind == "set_roles":
            c = dataclasses.replace(c, binding=jnp.where(fire, jnp.int32(action.spec), c.binding))
        elif action.kind == "set_var":
            j = self._var_index(action.name)
            v = jnp.asarray(_value(action.data[0][1], ctx_for(None)), float)
            c = dataclasses.replace(c, vars=_put(c.vars, j, v, fire))
        elif action.kind in ("hold", "lift"):
            masks = []
            for r in self.bindings:
                m = np.zeros(self.model.n_contacts, bool)
                for b in action.spec:
                    m[_contacts_of(self.model, _body_of(b, r))] = True
                masks.append(m)
            mask = jnp.asarray(np.stack(masks))[c.binding]
            field = "contact_hold" if action.kind == "hold" else "contact_lift"
            state = dataclasses.replace(state, **{field: jnp.where(fire, mask, getattr(state, field))})
        elif action.kind == "call":
            new = action.spec(ctx_for(None))
            return jax.tree.map(lambda a, b: jnp.where(fire, a, b), new, state)
        return dataclasses.replace(state, control=c)

    def _leave(self, state, i, fire):
        """Machine i leaves its state: sub-machines of that state stop and drop what they hold."""
        c = state.control
        src = c.machine[i]
        for j in self._subs[i]:
            sub = self.machines[j]
            own = sub.active_in[1]
            stop = fire & (src == self.machines[i].state_index(own))
            mine = [n for n, o in self._owner.items() if o == sub.name]
            active, cost = c.active, c.cost
            for n in mine:
                if n.startswith("cost:"):
                    k = self.cost_logical.index(n[5:])
                    cost = _put(cost, k, 0.0, stop)
                else:
                    k = self._logical_index(n)
                    active = _put(active, k, False, stop)
            c = dataclasses.replace(c, active=active, cost=cost,
                                    machine=_put(c.machine, j, sub.state_index(sub.initial), stop),
                                    entered=_put(c.entered, j, state.t, stop))
            state = dataclasses.replace(state, control=c)
            state = self._leave(state, j, stop)
            c = state.control
        return state

    def _enter(self, state, i, dst: str, fire):
        """Machine i enters `dst`: sub-machines of that state start afresh (their time in
        state counts from now, not from when they were last stopped)."""
        for j in self._subs[i]:
            sub = self.machines[j]
            if sub.active_in[1] == dst:
                c = state.control
                state = dataclasses.replace(state, control=dataclasses.replace(
                    c, entered=_put(c.entered, j, state.t, fire)))
                state = self._enter(state, j, sub.initial, fire)
        return state

    def evaluate(self, state, params, *, touchdown=None, released=None, fired=None):
        """Run every machine once on `state`: fire the first transition that holds in each."""
        model = self.model
        k = model.n_contacts
        touchdown = jnp.zeros(k, bool) if touchdown is None else touchdown
        released = jnp.zeros(k, bool) if released is None else released
        fired = jnp.zeros(len(self.equations.events), bool) if fired is None else fired
        inst = make_instant(model, self.equations, state, params)
        for i, m in enumerate(self.machines):
            if m.active_in is not None:
                sup = self._machine_index(m.active_in[0])
                enabled = state.control.machine[sup] == self.machines[sup].state_index(m.active_in[1])
            else:
                enabled = jnp.asarray(True)
            done = jnp.asarray(False)
            for tr in m.transitions:
                def ctx_for(roles, _state=None, _i=i):
                    st = state if _state is None else _state
                    r = roles if roles is not None else _live_roles(self, st)
                    return Context(self, st, inst, params, _i, r, touchdown, released, fired)
                ctx = Context(self, state, inst, params, i, None, touchdown, released, fired)
                fire = enabled & ~done & (state.control.machine[i] == m.state_index(tr.src)) & tr.when(ctx)
                state = self._leave(state, i, fire)
                for a in tr.actions:
                    state = self._apply(state, lambda r, _s=state: ctx_for(r, _s), a, fire)
                c = state.control
                state = dataclasses.replace(state, control=dataclasses.replace(
                    c, machine=_put(c.machine, i, m.state_index(tr.dst), fire),
                    entered=_put(c.entered, i, state.t, fire),
                    transitions=c.transitions + fire.astype(jnp.int32)))
                state = self._enter(state, i, tr.dst, fire)
                done = done | fire
        return self._sync(state)

    def step(self, state, dt, params=None, pushes=()):
        """One step: the machines at the step's start, the simulator step (machines again at a
        touch-down's isolated time), the events kept for the next step. Returns `(state, StepInfo)`.

        `pushes`: deliberate disturbances, `(time, fx, fy, fz, duration, body)` tuples (the
        numbers may be arrays, inputs of a compiled rollout; the body is static):
        the force acts on the body's COM while `time <= t < time + duration`.
        """
        state = self.evaluate(state, params, released=state.control.released, fired=state.control.fired)
        if pushes:
            f = jnp.zeros((self.model.n_bodies, 3))
            for t0, fx, fy, fz, dur, body in pushes:
                on = (state.t >= t0 - 1e-12) & (state.t < t0 + dur - 1e-12)
                f = f.at[self.model.body_index(body)].add(jnp.where(on, jnp.array([fx, fy, fz], float), 0.0))
            state = dataclasses.replace(state, external_force=f)

        def on_impact(st, hits):
            return self.evaluate(st, params, touchdown=hits)

        new, info = _core_step(self.model, state, dt, equations=self.step_equations, params=params,
                               on_impact=on_impact if self.model.n_contacts else None)
        c = new.control
        # A blow-up (non-finite numbers, a body faster than MAX_SPEED, a joint coming apart)
        # stops the simulation where it was, flagged, instead of feeding overflows to the
        # solver; the rollout records it as a constraint error of inf.
        b = new.bodies
        finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(a)) for a in (b.pos, b.quat, b.vel, b.omega)]))
        bad = (~finite | (jnp.max(jnp.abs(b.vel)) > MAX_SPEED) | (jnp.max(jnp.abs(b.omega)) > MAX_SPIN)
               | ~(info.constraint_error < MAX_JOINT_ERROR))
        diverged = c.diverged | bad
        bodies = jax.tree.map(lambda old, nw: jnp.where(diverged, old, nw), state.bodies, new.bodies)
        new = dataclasses.replace(new, bodies=bodies, control=dataclasses.replace(
            c, released=info.release, fired=info.event_fired, diverged=diverged))
        return new, info

    def rollout(self, state, n_steps: int, dt, params=None, pushes=()):
        """`n_steps` steps as one jitted `lax.scan`. Returns `(final_state, Trajectory, machine)`,
        `machine` the machines' states (T, n_machines) with T = n_steps + 1. `pushes` as for `step`."""
        return _rollout(self, state, n_steps, dt, params, tuple(tuple(p) for p in pushes))


def _live_roles(program, state):
    return program.bindings[0] if len(program.bindings) == 1 else None


@eqx.filter_jit
def _rollout(program, state, n_steps, dt, params, pushes=()):
    model, eqs = program.model, program.equations

    def body(st, _):
        new, info = program.step(st, dt, params, pushes)
        rec = _record(model, eqs, new, info)
        rec["constraint_error"] = jnp.where(new.control.diverged, jnp.inf, rec["constraint_error"])
        return new, (rec, new.control.machine)

    final, (recs, machine) = jax.lax.scan(body, state, None, length=n_steps)
    first = _record(model, eqs, state, None)
    traj = Trajectory(**{k: jnp.concatenate([jnp.asarray(first[k])[None], recs[k]]) for k in first})
    return final, traj, jnp.concatenate([state.control.machine[None], machine])


MAX_CONFIGURATIONS = 20000  # per machine, in `max_active_rows`


def max_active_rows(machines, owner, initial_active, hard_rows) -> int | None:
    """An upper bound on the hard equation rows on at once, from the machines alone.

    Each machine is explored over (state, equations it has on), every transition taken as
    possible whatever its predicate, its actions applied in order. Machines own disjoint
    equations (`Controller.build` checks it), so the bound is the sum over machines of
    their largest configuration, plus the equations on from the start that no machine
    touches. A sub-machine that is stopped drops its equations and restarts from its
    initial state, a configuration below one already explored. Returns None (no bound)
    when an action may change anything (`call`) or a machine has more than
    `MAX_CONFIGURATIONS` configurations."""
    if any(a.kind == "call" for m in machines for tr in m.transitions for a in tr.actions):
        return None
    total = sum(hard_rows.get(n, 0) for n in initial_active if n not in owner)
    for m in machines:
        mine = {n for n, o in owner.items() if o == m.name and not n.startswith("cost:")}
        start = (m.initial, frozenset(n for n in initial_active if n in mine))
        seen, todo = {start}, [start]
        out = {}
        for tr in m.transitions:
            out.setdefault(tr.src, []).append(tr)
        while todo:
            state, on = todo.pop()
            for tr in out.get(state, ()):
                nxt = set(on)
                for a in tr.actions:
                    if a.kind == "add_equation":
                        nxt.add(a.name)
                    elif a.kind == "remove_equation":
                        nxt.difference_update(a.extra)
                cfg = (tr.dst, frozenset(nxt))
                if cfg not in seen:
                    if len(seen) >= MAX_CONFIGURATIONS:
                        return None
                    seen.add(cfg)
                    todo.append(cfg)
        total += max(sum(hard_rows.get(n, 0) for n in on) for _, on in seen)
    return total


def _copy_map(instances, n):
    """Per physical slot (or cost term) of `n`: its logical index and the binding its
    copy is for (-1 for one without roles), as numpy arrays."""
    logical, binding = np.zeros(n, int), np.full(n, -1, int)
    for i, copies in enumerate(instances):
        for k, s in enumerate(copies):
            logical[s] = i
            binding[s] = k if len(copies) > 1 else -1
    return logical, binding


def _put(a, i, value, where):
    """`a` with entry `i` (static) set to `value` where `where` holds. A select against a
    constant one-hot mask: XLA fuses a run of these into one loop, where a run of
    `.at[i].set` is one dynamic-update-slice (and a copy) each, and the per-operation
    cost of those dominated the walking step on the CPU."""
    hot = np.zeros(a.shape[0], bool)
    hot[i] = True
    return jnp.where(hot & where, jnp.asarray(value, a.dtype), a)


def _value(v, ctx):
    return v(ctx) if callable(v) else v


def _renamed(eq: Equation, name: str) -> Equation:
    new = copy.copy(eq)
    object.__setattr__(new, "name", name)
    return new
