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
from ._batch import (
    batch_sharding as batch_sharding,
    evaluate_batch as evaluate_batch,
    multi_start as multi_start,
    sample_unconstrained as sample_unconstrained,
)
from ._objective import METRICS as METRICS, Objective as Objective, Term as Term, make_terms as make_terms
from ._rollout import Rollout as Rollout, Scenario as Scenario
from ._space import Bounded as Bounded, ParamSpace as ParamSpace, all_fields as all_fields
from ._stability import (
    BipedStrideMap as BipedStrideMap,
    fd_jacobian as fd_jacobian,
    find_fixed_point as find_fixed_point,
    floquet_multipliers as floquet_multipliers,
    jacobian as jacobian,
    multipliers as multipliers,
    periodicity_residual as periodicity_residual,
    section_map as section_map,
    touchdown_sections as touchdown_sections,
)
from ._tune import (
    SOLVERS as SOLVERS,
    Stage as Stage,
    TuneResult as TuneResult,
    format_progress as format_progress,
    load_history as load_history,
    params_json as params_json,
    tune as tune,
)
