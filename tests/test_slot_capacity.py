"""The slot table's row capacity (issue 4): the control layer bounds the hard equation
rows on at once from its machines, and the solve factorises only that many slot rows.

A capped table must give the motion of the full one (the rows cut are inactive ones), and
a step with more rows on than the capacity must be reported, never solved silently."""

import copy

import numpy as np
import pytest

import controllers as C
import newtonjax as nj
from newtonjax import Point


@pytest.fixture(scope="module")
def tree9():
    return nj.load_model("tree9")


def _controller(tree9, *, extra_action=None, sub=False):
    """START -> A adds the torso's orientation PD (3 rows) and the left knee's (1); A -> B
    swaps the torso PD for the right knee's and the torso position PD (1 + 3); B -> A back.
    Defined but never added: both hips (3 + 3) and a loose heel quintic (not hard rows)."""
    ctl = C.Controller(tree9)
    torso = C.orient_with_pd("torso-orient", "torso")
    lk, rk = C.set_angle_with_pd("left-knee", "left_knee"), C.set_angle_with_pd("right-knee", "right_knee")
    pos = C.position_with_pd("torso-pos", Point("torso"))
    for s in ("left", "right"):
        ctl.equation(C.set_angle_with_pd(f"{s}-hip", f"{s}_hip"))
    ctl.equation(C.move_to_target("heel", Point("left_foot", (-0.1, 0.0, -0.03))), loose=1.0)
    m = ctl.machine("phases", initial="START")
    h = {"horizon": 0.2}
    m.transition("START", "A", C.TRUE, [C.add_equation(torso, **h), C.add_equation(lk, target=0.3, **h)])
    to_b = [C.remove_equation("torso-orient"), C.add_equation(rk, target=0.2, **h), C.add_equation(pos, **h)]
    m.transition("A", "B", C.after(0.05), to_b + ([extra_action] if extra_action else []))
    m.transition("B", "A", C.after(0.05), [C.remove_equation("right-knee", "torso-pos"), C.add_equation("torso-orient")])
    if sub:  # a sub-machine of state B with its own equation: its rows add to the bound
        s = ctl.machine("inner", initial="I", active_in=("phases", "B"))
        s.transition("I", "J", C.TRUE, [C.add_equation(C.set_angle_with_pd("left-ankle", "left_ankle"), **h)])
    return ctl


def test_the_bound_is_the_largest_reachable_set_of_hard_rows(tree9):
    prog = _controller(tree9).build()
    # A: 3 + 1, B: 1 + 1 + 3; the hips (6 rows) are never added, the heel is loose.
    assert prog.max_active_rows == 5
    assert prog.step_equations.max_active_rows == 5
    assert prog.equations.max_active_rows is None  # the public table stays whole (nj.set_active)
    # A sub-machine's equations add their rows (the left ankle: 2, universal).
    assert _controller(tree9, sub=True).build().max_active_rows == 7
    # An action that may change anything leaves the table uncapped.
    assert _controller(tree9, extra_action=C.call(lambda c: c.state)).build().max_active_rows is None
    # Adding the hips in B raises the bound past them.
    grown = _controller(tree9, extra_action=C.add_equation("left-hip", horizon=0.2)).build()
    assert grown.max_active_rows == 8


def test_a_capped_table_moves_the_figure_as_the_full_table_does(tree9):
    prog = _controller(tree9).build()
    full = copy.copy(prog)
    full.step_equations = prog.equations
    state = prog.init_state()
    n = 300  # 0.3 s: several A <-> B switches
    final_c, traj_c, _ = prog.rollout(state, n, 1e-3)
    final_f, traj_f, _ = full.rollout(state, n, 1e-3)
    assert int(final_c.control.transitions) >= 5
    assert np.all(np.asarray(traj_c.residual) < 1e-6)
    # Not bitwise: the factorisation is smaller and rounds differently. The rows hold to the
    # solve's own accuracy (a residual of about 2e-9, from the compliance that keeps the
    # factorisation defined), and the two solves agree to that level: measured 1.5e-11 m
    # after the second step, 4.1e-10 m after 0.3 s.
    np.testing.assert_allclose(np.asarray(traj_c.pos), np.asarray(traj_f.pos), rtol=0, atol=1e-9)
    # The joint wrenches come from the range-space system A A^T, whose conditioning is the
    # rows' squared: they agree to 7e-7 relative (1e-4 N on 25 N) from the second step on.
    w_c, w_f = np.asarray(traj_c.joint_wrench), np.asarray(traj_f.joint_wrench)
    assert np.max(np.abs(w_c - w_f)) <= 1e-5 * np.max(np.abs(w_f))


def test_more_rows_on_than_the_capacity_is_a_reported_fault(tree9):
    es = nj.EquationSystem(tree9)
    es.add_pd("torso", nj.Orientation("torso"), horizon=0.2)  # 3 rows
    es.add_pd("knee", nj.JointAngle("left_knee"), horizon=0.2)  # 1 row
    with pytest.raises(ValueError, match="max_active_rows"):
        es.build(max_active_rows=-1)
    assert es.build(max_active_rows=4).max_active_rows is None  # no cut: the full table
    eqs = es.build(max_active_rows=3)
    state = nj.init_state(tree9, eqs, active=["torso", "knee"])
    _, traj = nj.rollout(tree9, state, 5, 1e-3, equations=eqs)
    assert np.all(np.isinf(np.asarray(traj.residual)[1:]))
    fault = nj.explain(tree9, traj, equations=eqs, state=state)
    assert fault is not None and fault.kind == "residual"
    assert "max_active_rows = 3" in fault.message and "step 1" in fault.message
    # One slot on fits: no fault.
    ok_state = nj.init_state(tree9, eqs, active=["torso"])
    _, ok = nj.rollout(tree9, ok_state, 5, 1e-3, equations=eqs)
    assert np.all(np.asarray(ok.residual) < 1e-6)
