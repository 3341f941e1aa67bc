"""Algorithm 2 and beyond: trajectories from the equilibrium set, inside U.

Three parametrizations plan a task (a rest-to-rest move or a sine in α):

* ``paper``: α planned, ``qy = P10(α) + hump`` fitted over the equilibria,
  qx from the zero dynamics, eq. (6), and the paper's random hump retry
  (``_paper_fit``, ``_retry``);
* ``band``: qy and α along the band's exact centreline, walked by a station
  in qx, qx again from eq. (6) (``_band``), with a gradient-refined qy
  correction (``refinement``);
* ``input``: the DEA inputs planned inside U and q from the forward
  dynamics, which crosses the unstable middle (``input_space``).

``_dispatch`` picks the planner per task. The public entry points for users
are ``dejax.plan`` and ``dejax.plan_batch``; this package holds the parts.
"""

from . import input_space, refinement
from ._api import (
    METHODS,
    PLANNERS,
    PlanResult,
    Quintic,
    Sine,
    Task,
    plan_batch,
    task_from_dict,
)
from ._api import plan as plan_task
from ._band import (
    CENTRE_TOL,
    STATIONARITY_TOL,
    Band,
    Pins,
    band_centre,
    fit_band,
    pin_band,
    pinned_centre,
    pinned_centre_jet,
    plan_band,
    unactuated_balance,
)
from ._chebyshev import (
    CLENSHAW_UNROLL,
    chebyshev_derivative_series,
    chebyshev_eval,
    chebyshev_jet,
)
from ._common import PlanningError, TimeFn, each_task
from ._dispatch import (
    auto_batch,
    auto_task,
    crosses_straight_pose,
    input_config,
    max_iter_override,
    succeeded,
    task_goal,
    verdict,
)
from ._goals import ARRIVAL_TOL_DEG, REST_TOL, SINE_TOL_DEG, SINE_TOL_FRACTION, Goal, goal, sine_tolerance_deg
from ._paper_fit import QyFit, fit_qy, path_through_set, qy_of_alpha
from ._profiles import Hump, derivatives, hump_coefficients, hump_fn, quintic, sinusoid
from ._retry import (
    NO_HUMP,
    RetryResult,
    band_attempt,
    jit_attempt,
    paper_planner,
    random_humps,
    random_retry,
    run_task,
    task_planner,
)
from ._endpoints import ALPHA_TOL_DEG, equilibrium_at, nearest_equilibrium
from ._tasks import (
    PARAMETRIZATIONS,
    PIN_WIDTH,
    TaskResult,
    TaskSpec,
    band_task,
    plan_spec,
    station,
    track,
)
from ._zero_dynamics import (
    FEASIBILITY_TOL,
    Feasibility,
    Jet,
    Plan,
    annihilator,
    feasibility,
    plan,
    plan_from_samples,
    plan_zero_dynamics,
    plan_zero_dynamics_jet,
)

__all__ = [
    "PlanningError", "TimeFn", "each_task", "Hump", "derivatives", "hump_coefficients", "hump_fn", "quintic",
    "sinusoid", "CLENSHAW_UNROLL", "chebyshev_derivative_series", "chebyshev_eval", "chebyshev_jet", "QyFit",
    "fit_qy", "path_through_set", "qy_of_alpha", "FEASIBILITY_TOL", "Feasibility", "Jet", "Plan", "annihilator",
    "feasibility", "plan", "plan_from_samples", "plan_zero_dynamics", "plan_zero_dynamics_jet", "CENTRE_TOL",
    "STATIONARITY_TOL", "Band", "Pins", "band_centre", "fit_band", "pin_band", "pinned_centre",
    "pinned_centre_jet", "plan_band", "unactuated_balance", "ALPHA_TOL_DEG", "PARAMETRIZATIONS", "PIN_WIDTH",
    "TaskResult", "TaskSpec", "band_task", "equilibrium_at", "nearest_equilibrium", "plan_spec", "station", "track", "NO_HUMP",
    "RetryResult", "band_attempt", "jit_attempt", "paper_planner", "random_humps", "random_retry", "run_task",
    "task_planner", "refinement", "input_space", "auto_batch", "auto_task", "crosses_straight_pose",
    "input_config", "max_iter_override", "succeeded", "verdict", "METHODS", "PLANNERS", "PlanResult", "Quintic",
    "Sine", "Task", "plan_batch", "plan_task", "task_from_dict", "task_goal", "ARRIVAL_TOL_DEG", "REST_TOL",
    "SINE_TOL_DEG", "SINE_TOL_FRACTION", "Goal", "goal", "sine_tolerance_deg",
]
