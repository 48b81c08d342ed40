"""Tuning: gait metrics, objectives, optimistix loops and limit-cycle stability (issue 6).

```python
import tuning
from controllers.walking import WalkParams, walking_program

program = walking_program(nj.load_model("biped"))
objective = tuning.Objective(tuning.Scenario(program, n_steps=2000, dt=1e-3), [
    tuning.Term("speed", target=0.3, scale=0.05),
    tuning.Term("fall", kind="max", target=0.0, scale=0.1, weight=10.0),
])
space = tuning.ParamSpace(WalkParams(), [tuning.Bounded("time_in_air", 0.2, 1.0),
                                         tuning.Bounded("step_length", 0.1, 0.5)])
result = tuning.tune(objective, space, solver="bfgs", max_steps=10, history_path="history.json")
```
"""

from . import metrics as metrics
from ._batch import batch_sharding as batch_sharding
from ._batch import best_finite as best_finite
from ._batch import evaluate_batch as evaluate_batch
from ._batch import multi_start as multi_start
from ._batch import sample_unconstrained as sample_unconstrained
from ._batch import starts_around as starts_around
from ._objective import METRICS as METRICS
from ._objective import Objective as Objective
from ._objective import Term as Term
from ._objective import make_terms as make_terms
from ._rollout import Rollout as Rollout
from ._rollout import Scenario as Scenario
from ._space import Bounded as Bounded
from ._space import ParamSpace as ParamSpace
from ._space import all_fields as all_fields
from ._probe import ReturnProbe as ReturnProbe
from ._stability import BipedStrideMap as BipedStrideMap
from ._stability import StabilityMargin as StabilityMargin
from ._stability import fd_jacobian as fd_jacobian
from ._stability import find_fixed_point as find_fixed_point
from ._stability import floquet_multipliers as floquet_multipliers
from ._stability import jacobian as jacobian
from ._stability import multipliers as multipliers
from ._stability import periodicity_residual as periodicity_residual
from ._stability import piece_slope as piece_slope
from ._stability import reduced_jacobian as reduced_jacobian
from ._stability import section_map as section_map
from ._stability import spectral_radius as spectral_radius
from ._stability import tangent_jacobian as tangent_jacobian
from ._stability import touchdown_sections as touchdown_sections
from ._tune import SOLVERS as SOLVERS
from ._tune import NormalizedGradientDescent as NormalizedGradientDescent
from ._tune import Stage as Stage
from ._tune import TuneResult as TuneResult
from ._tune import format_progress as format_progress
from ._tune import load_history as load_history
from ._tune import params_json as params_json
from ._tune import tune as tune
