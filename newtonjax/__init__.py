"""newtonjax: a differentiable rigid-body simulator in JAX driven by control algorithms.

After Stewart & Cremer, "Beyond Keyframing" and their *Newton* simulator: maximal
coordinates, named equation slots switched on and off at run time, a quadratic cost that
picks the motion where the equations leave it open.
"""

import jax as _jax

# Physics runs in float64 (DESIGN.md section 1).
_jax.config.update("jax_enable_x64", True)

from ._equations import (  # noqa: E402
    CostTerm as CostTerm,
    Equation as Equation,
    Equations as Equations,
    EquationSystem as EquationSystem,
    LinearEquation as LinearEquation,
    PDEquation as PDEquation,
    empty_equations as empty_equations,
)
from ._kinematics import BodyState as BodyState  # noqa: E402
from ._model import Model as Model, build_model as build_model  # noqa: E402
from ._quantities import (  # noqa: E402
    COM as COM,
    BodyAccelerations as BodyAccelerations,
    Instant as Instant,
    JointAngle as JointAngle,
    JointTorque as JointTorque,
    Layout as Layout,
    Orientation as Orientation,
    Point as Point,
    Quantity as Quantity,
    Unknown as Unknown,
)
from ._spec import (  # noqa: E402
    BodySpec as BodySpec,
    JointSpec as JointSpec,
    ModelError as ModelError,
    ModelSpec as ModelSpec,
    ShapeSpec as ShapeSpec,
    SpringSpec as SpringSpec,
)
from ._state import (  # noqa: E402
    State as State,
    init_state as init_state,
    set_active as set_active,
    set_cost_weight as set_cost_weight,
    set_data as set_data,
)
from ._step import (  # noqa: E402
    StepInfo as StepInfo,
    Trajectory as Trajectory,
    accelerations as accelerations,
    energy as energy,
    rollout as rollout,
    step as step,
)
