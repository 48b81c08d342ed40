"""newtonjax: a differentiable rigid-body simulator in JAX driven by control algorithms.

After Stewart & Cremer, "Beyond Keyframing" and their *Newton* simulator: maximal
coordinates, named equation slots switched on and off at run time, a quadratic cost that
picks the motion where the equations leave it open.
"""

import os as _os

# The solves are small dense factorizations (a few hundred unknowns), which LAPACK runs
# fastest on one thread: OpenBLAS's threads only add overhead there, and on a busy
# machine they spin against each other (measured: a 154 x 154 LU 300x slower with 12
# processes on 2 cores). Set before JAX loads LAPACK; a user's own setting wins.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import jax as _jax  # noqa: E402

# Physics runs in float64 (DESIGN.md section 1).
_jax.config.update("jax_enable_x64", True)

from ._cache import default_cache_dir as default_cache_dir, enable_compile_cache as enable_compile_cache  # noqa: E402
from ._equations import (  # noqa: E402
    CostTerm as CostTerm,
    Equation as Equation,
    Equations as Equations,
    Event as Event,
    EquationSystem as EquationSystem,
    LinearEquation as LinearEquation,
    PDEquation as PDEquation,
    empty_equations as empty_equations,
)
from ._io import (  # noqa: E402
    dump_model_spec as dump_model_spec,
    dumps_model_spec as dumps_model_spec,
    load_model_spec as load_model_spec,
    loads_model_spec as loads_model_spec,
    validate_spec as validate_spec,
)
from ._events import event_log as event_log  # noqa: E402
from ._diagnose import (  # noqa: E402
    Fault as Fault,
    RolloutStatus as RolloutStatus,
    explain as explain,
    rollout_status as rollout_status,
    simulate_checked as simulate_checked,
)
from ._kinematics import BodyState as BodyState  # noqa: E402
from ._model import Model as Model, build_model as build_model  # noqa: E402
from ._output import (  # noqa: E402
    OutputExistsError as OutputExistsError,
    save_json as save_json,
    save_trajectory as save_trajectory,
)
from ._plot import plot_trajectory as plot_trajectory  # noqa: E402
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
    TerrainSpec as TerrainSpec,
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
from ._run import DivergenceError as DivergenceError  # noqa: E402
from .models import example_path as example_path, list_examples as list_examples  # noqa: E402


def load_model(source) -> Model:
    """Load and build a model from a TOML file, or a bundled example by name.

    **Arguments:**
    - `source`: a path to a model file, or the name of an example (`list_examples()`).

    **Returns:** the built `Model`. Raises `ModelError` naming the file, entry and field
    of anything wrong with the file.
    """
    import pathlib

    path = pathlib.Path(source)
    if not path.exists() and len(path.parts) == 1 and path.suffix in ("", ".toml"):
        if path.stem in list_examples():
            path = example_path(path.stem)
        elif path.suffix == "":
            raise ModelError(f"no model file '{source}' and no bundled example of that name; "
                             f"examples: {', '.join(list_examples())}")
    return build_model(load_model_spec(path))
