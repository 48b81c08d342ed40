"""The combined algorithm (walk, climb, walk on: `controllers.walking.route_program`): the
hand-over logic of its higher-level machine, checked on the machines alone (one
evaluation, no physics step). The whole route is run by `newtonjax walk --stairs-at`
(`benchmarks/route.py`)."""

import dataclasses

import jax
import numpy as np
import pytest

import newtonjax as nj
from controllers.walking import RouteParams, route_program
from newtonjax.models._biped import biped_spec


def _route(start):
    model = nj.build_model(biped_spec(stairs=dict(start=start, steps=3, rise=0.15, run=0.30)))
    program = route_program(model)
    params = RouteParams()
    return program, params, jax.jit(program.evaluate), program.init_state(params)


@pytest.fixture(scope="module")
def route():
    """The figure standing with the first step's edge 0.35 m ahead: its next walking step
    (0.25 m from the front heel) would land on the step."""
    return _route(0.35)


@pytest.fixture(scope="module")
def far(route):
    """The same figure 3 m further back (the same compiled evaluation): its next step
    lands on the flat."""
    program, params, evaluate, st0 = route
    b = st0.bodies
    back = dataclasses.replace(b, pos=b.pos.at[:, 0].add(-3.0))
    return program, params, evaluate, dataclasses.replace(st0, bodies=back)


def _with_machine(program, state, machine, name):
    c = state.control
    i = [m.name for m in program.machines].index(machine)
    return dataclasses.replace(state, control=dataclasses.replace(
        c, machine=c.machine.at[i].set(program.machines[i].state_index(name))))


def _states(program, state):
    return {m.name: m.states[int(s)] for m, s in zip(program.machines, np.asarray(state.control.machine))}


def _on(program, state, prefix):
    active = np.asarray(state.control.active)
    return {n for n, a in zip(program.logical, active) if a and n.startswith(prefix)}


def test_route_machines_and_names(route):
    program, *_ = route
    assert [(m.name, m.active_in) for m in program.machines] == [
        ("route", None), ("walk/walk", ("route", "WALK")), ("climb/walk", ("route", "CLIMB"))]
    assert "DONE" in program.state_names("walk/walk") and "DONE" in program.state_names("climb/walk")
    # Two algorithms, each with its own copy of the procedures.
    assert {"walk/swing-heel", "climb/swing-heel", "walk/balance-double", "climb/balance-double"} <= set(program.logical)


def test_walk_starts_and_climb_waits(route):
    program, params, evaluate, st0 = route
    st = evaluate(st0, params)
    assert _states(program, st) == {"route": "WALK", "walk/walk": "LAUNCH", "climb/walk": "START"}
    assert "walk/torso-orientation" in _on(program, st, "walk/") and not _on(program, st, "climb/")


def test_walk_done_hands_over_to_the_climb_and_back(route):
    program, params, evaluate, st0 = route
    st = evaluate(st0, params)  # walking (LAUNCH): the walk's equations on
    walk_on = _on(program, st, "walk/")
    binding = int(st.control.binding)
    st = evaluate(_with_machine(program, st, "walk/walk", "DONE"), params)
    # The walk ended: control passes to the climb in the same evaluation, the walk's
    # equations go off, the climb starts from START (now in LAUNCH), the roles swap (the
    # foot the weight is on becomes the climb's stance foot).
    assert _states(program, st) == {"route": "CLIMB", "walk/walk": "START", "climb/walk": "LAUNCH"}
    assert walk_on and not _on(program, st, "walk/")
    assert {"climb/torso-orientation", "climb/balance-single"} <= _on(program, st, "climb/")
    assert int(st.control.binding) == 1 - binding
    st = evaluate(_with_machine(program, st, "climb/walk", "DONE"), params)
    assert _states(program, st) == {"route": "WALK", "walk/walk": "LAUNCH", "climb/walk": "START"}
    assert not _on(program, st, "climb/") and "walk/balance-single" in _on(program, st, "walk/")
    assert int(st.control.binding) == binding


def test_each_algorithm_reads_its_own_parameters(route):
    program, params, evaluate, st0 = route
    st = evaluate(_with_machine(program, evaluate(st0, params), "walk/walk", "DONE"), params)
    slots = program.equations.slot_names
    w = np.asarray(st.slot_weight)
    # The climb's torso term carries ClimbParams.w_torso, not the walk's.
    k = [i for i, n in enumerate(slots) if n.startswith("climb/torso-orientation")]
    assert w[k[0]] == params.climb.w_torso != params.walk.w_torso


def test_walk_done_without_a_step_up_ahead_keeps_walking_control(far):
    # The walk ends (DONE) at a drop too, where the route does not hand over: the figure
    # stays standing under the walk's double-support equations.
    program, params, evaluate, st0 = far
    st = evaluate(_with_machine(program, evaluate(st0, params), "walk/walk", "DONE"), params)
    assert _states(program, st) == {"route": "WALK", "walk/walk": "DONE", "climb/walk": "START"}
    assert _on(program, st, "walk/") and not _on(program, st, "climb/")


def test_route_parameters_as_dotted_names():
    from controllers.biped_run import ParamsError, apply_overrides, params_to_dict

    base = RouteParams()
    flat = params_to_dict(base)
    assert flat["walk.launch_time"] == 2.0 and flat["climb.lift_first"] == base.climb.lift_first
    assert len(flat) == len(params_to_dict(base.walk)) + len(params_to_dict(base.climb))
    p = apply_overrides({"climb.step_length": 0.31, "walk.torso_horizon": 0.5}, base)
    assert p.climb.step_length == 0.31 and p.walk.step_length == base.walk.step_length
    assert p.walk.torso_horizon == 0.5 and type(p.climb) is type(base.climb)
    # Round trip: what params.json holds is a valid --params file.
    assert params_to_dict(apply_overrides(params_to_dict(p), base)) == params_to_dict(p)
    with pytest.raises(ParamsError, match=r"unknown parameter 'time_in_air'; did you mean 'walk.time_in_air'"):
        apply_overrides({"time_in_air": 0.4}, base)
