"""Control algorithms: finite-state machines over the simulator's equation slots
(DESIGN.md section 4, the paper's Figures 1, 3 and 8), and the low-level controllers.

```python
ctl = controllers.Controller(model)
walk = ctl.machine("walk", initial="START")
walk.transition("START", "CM-ACCEL", when=controllers.TRUE, actions=[
    controllers.new_unknown("cm-accel", 3),
    controllers.add_named_equation("cm-eq", [(1.0, COM()), (-1.0, Unknown("cm-accel"))]),
    controllers.add_function("cm-accel", lambda inst: f(inst.t)),
    controllers.add_quadratic("stay-still", BodyAccelerations(), 1.0),
])
program = ctl.build()
final, traj, machine = program.rollout(program.init_state(), 1000, 1e-3, params)
```
"""

from ._algorithm import (
    TRUE as TRUE,
    Action as Action,
    Context as Context,
    ControlState as ControlState,
    Controller as Controller,
    Machine as Machine,
    Predicate as Predicate,
    Program as Program,
    add_equation as add_equation,
    add_function as add_function,
    add_named_equation as add_named_equation,
    add_quadratic as add_quadratic,
    after as after,
    as_predicate as as_predicate,
    call as call,
    event as event,
    hits_ground as hits_ground,
    hold_contacts as hold_contacts,
    in_state as in_state,
    leaves_ground as leaves_ground,
    lift_contacts as lift_contacts,
    new_unknown as new_unknown,
    on_ground as on_ground,
    per_binding as per_binding,
    per_role as per_role,
    remove_equation as remove_equation,
    remove_equations as remove_equations,
    remove_quadratic as remove_quadratic,
    set_data as set_data,
    set_roles as set_roles,
    set_var as set_var,
    set_weight as set_weight,
    swap_roles as swap_roles,
)
from ._diagnose import explain_rollout as explain_rollout
from ._lowlevel import (
    Loose as Loose,
    QuinticEquation as QuinticEquation,
    accelerate as accelerate,
    loose as loose,
    move_to_target as move_to_target,
    orient_with_pd as orient_with_pd,
    position_with_pd as position_with_pd,
    quintic_coefficients as quintic_coefficients,
    quintic_eval as quintic_eval,
    set_angle_with_pd as set_angle_with_pd,
)
