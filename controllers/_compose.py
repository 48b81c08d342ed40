"""Combining algorithms: one `Controller` included in another under a prefix, as a
sub-algorithm that runs while a machine of the host is in a given state
(`Controller.include`; the paper's abstract: algorithms "reused or combined to produce
complex sequences of movements").

Everything the included algorithm names (machines, equations, cost terms, events,
variables) gets the prefix, so two copies of the same algorithm, or two algorithms that
use the same names, live side by side in one slot table. Everything it reads from the
parameters goes through a *lens* (`params=lambda p: p.climb`): its equations, predicates
and action data see `inst.params` / `ctx.params` as the lens's part of the host's
parameter pytree, so each algorithm keeps its own parameter class and the host's
parameters stay one pytree (differentiable, vmappable). Unknowns keep their names (they
are shared quantities of the equation system).
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable

import equinox as eqx

from newtonjax import Equation

from ._lowlevel import Loose


def _lensed_inst(inst, lens):
    new = copy.copy(inst)
    object.__setattr__(new, "params", lens(inst.params))
    return new


class Scoped(Equation):
    """An included algorithm's equation: `inner` built with the instant's parameters seen
    through `lens`."""

    inner: Equation
    lens: Callable = eqx.field(static=True)

    def n_rows(self, model, layout):
        return self.inner.n_rows(model, layout)

    def init_data(self, model, layout):
        return self.inner.init_data(model, layout)

    def build(self, inst, data):
        return self.inner.build(_lensed_inst(inst, self.lens), data)

    def check(self, model, layout):
        return self.inner.check(model, layout)

    def start(self, inst, data):
        if hasattr(self.inner, "start"):
            return self.inner.start(_lensed_inst(inst, self.lens), data)
        return data


def unwrap(eq):
    """The equation inside any `Scoped` wrappers."""
    while isinstance(eq, Scoped):
        eq = eq.inner
    return eq


class ScopedContext:
    """The context an included algorithm's predicates and action data see: the host's,
    with the parameters through the lens and its own names (machines, variables, events)
    prefixed."""

    def __init__(self, ctx, scope):
        self._ctx, self._scope = ctx, scope
        self.params = scope.lens(ctx.params)
        self.inst = _lensed_inst(ctx.inst, scope.lens)

    def __getattr__(self, name):  # t, state, roles, touchdown, control, time_in_state, _program ...
        return getattr(self._ctx, name)

    def var(self, name):
        return self._ctx.var(self._scope.prefix + name)

    def in_state(self, machine, state):
        return self._ctx.in_state(self._scope.prefix + machine, state)

    def event_index(self, name):
        return self._ctx.event_index(self._scope.prefix + name)


@dataclasses.dataclass(frozen=True)
class Scope:
    prefix: str
    lens: Callable

    def ctx_fn(self, fn):
        """`fn(ctx)` as the included algorithm wrote it, called with the host's context."""
        if not callable(fn):
            return fn
        return lambda c: fn(ScopedContext(c, self))

    def inst_fn(self, fn):
        """`fn(inst)` (an equation's rhs, a cost target, an event guard) under the lens."""
        if fn is None:
            return None
        return lambda inst: fn(_lensed_inst(inst, self.lens))

    def equation(self, spec, memo: dict):
        """An equation spec (an `Equation`, a `Loose` one or a function of the roles) wrapped."""
        if spec is None:
            return None
        if id(spec) in memo:
            return memo[id(spec)][1]
        if isinstance(spec, Loose):
            out = Loose(self.equation(spec.equation, memo), spec.weight)
        elif isinstance(spec, Equation):
            out = Scoped(self.prefix + spec.name, spec, self.lens)
        elif callable(spec):
            name = self.prefix + getattr(spec, "_nj_name", "")

            def out(r, _f=spec):
                return self.equation(_f(r), {})
            out._nj_name = name
        else:
            raise TypeError(f"cannot include an equation spec of type {type(spec).__name__}")
        memo[id(spec)] = (spec, out)  # keep spec alive so its id stays unique
        return out

    def predicate(self, pred):
        from ._algorithm import Predicate

        return Predicate(self.ctx_fn(pred.fn), f"{self.prefix}{pred.label}", pred.bodies,
                         tuple((self.prefix + m, s) for m, s in pred.states))

    def action(self, a, memo: dict):
        from ._algorithm import Action

        p = self.prefix
        data = tuple((k, self.ctx_fn(v)) for k, v in a.data)
        if a.kind == "add_equation":
            return Action(a.kind, p + a.name, self.equation(a.spec, memo), data, a.extra)
        if a.kind in ("set_data", "set_weight", "set_var"):
            return Action(a.kind, p + a.name, a.spec, data, a.extra)
        if a.kind in ("remove_equation", "remove_quadratic"):
            names = tuple(p + n for n in a.extra)
            return Action(a.kind, ",".join(names), a.spec, data, names)
        if a.kind == "add_quadratic":
            q, target = a.spec
            return Action(a.kind, p + a.name, (q, self.inst_fn(target)), data, a.extra)
        if a.kind == "call":
            return Action(a.kind, p + a.name, self.ctx_fn(a.spec), data, a.extra)
        return Action(a.kind, a.name, a.spec, data, a.extra)  # roles, contacts, unknowns


def include(host, other, prefix: str, within: tuple[str, str], params: Callable | None = None):
    """`Controller.include`: see there."""
    from ._algorithm import Machine

    if other is host:
        raise ValueError("a controller cannot include itself")
    if other.model is not host.model:
        raise ValueError(f"include '{prefix}': the included algorithm is built for another model "
                         f"('{other.model.name}'); build both for the same model object")
    if [vars(b) for b in other.bindings] != [vars(b) for b in host.bindings]:
        raise ValueError(f"include '{prefix}': its role bindings {[vars(b) for b in other.bindings]} differ from "
                         f"the host's {[vars(b) for b in host.bindings]}; give both the same roles")
    if not prefix:
        raise ValueError("include needs a non-empty prefix (its names would collide with the host's)")
    if other._initial_active:
        raise ValueError(f"include '{prefix}': the included algorithm has equations on at t = 0 "
                         f"({other._initial_active}); a sub-algorithm's equations must be added by its transitions")
    sup, st = within
    hosts = [m for m in host.machines if m.name == sup]
    if not hosts:
        raise ValueError(f"include '{prefix}': within names no machine '{sup}' of the host; "
                         f"machines: {[m.name for m in host.machines]}")
    hosts[0].state(st)
    taken = {m.name for m in host.machines} & {prefix + m.name for m in other.machines}
    if taken:
        raise ValueError(f"include '{prefix}': a machine named '{sorted(taken)[0]}' already exists (include each "
                         "algorithm under its own prefix)")
    scope = Scope(prefix, params if params is not None else (lambda p: p))
    memo: dict = {}
    for name, (spec, lo) in other._defs.items():
        host._define(prefix + name, scope.equation(spec, memo), lo)
    for name, (q, target) in other._cost_defs.items():
        host._cost_defs[prefix + name] = (q, scope.inst_fn(target))
    for name, guard, direction, tol in other._events:
        host._events.append((prefix + name, scope.inst_fn(guard), direction, tol))
    for name, dim in other._unknowns:
        host.new_unknown(name, dim)
    for name, value in other.variables.items():
        host.variables[prefix + name] = value
    for m in other.machines:
        active_in = (prefix + m.active_in[0], m.active_in[1]) if m.active_in is not None else (sup, st)
        new = Machine(prefix + m.name, m.initial, active_in)
        for s in m.states:
            new.state(s)
        for tr in m.transitions:
            new.transition(tr.src, tr.dst, scope.predicate(tr.when), [scope.action(a, memo) for a in tr.actions])
        host.machines.append(new)
    return host
