"""Robustness of plans on a real robot: Monte Carlo over plant mismatch and measurement noise.

A plan is executed by a digital controller (``simulate._sampled``) on many perturbed plants at
once (``jax.vmap``); success is judged on the task's goal (``_montecarlo``). ``DEFAULT_SETTING``
is the documented default; ``tune_feedforward`` re-tunes a plan's feed-forward for the robot it
will meet.
"""

from ._montecarlo import (
    ARRIVAL_TOL,
    CONTROLLERS,
    CROSSING_TOLERANCES,
    REST_TOL,
    REST_WINDOW_S,
    SIDE_TOLERANCES,
    SINE_TOLERANCES,
    Goal,
    GoalError,
    RobustnessResult,
    batch_rollouts,
    default_tolerances,
    design_for_task,
    equilibrium,
    error_ratio,
    goal_of_task,
    judge,
    make_controller,
    mismatch_sweep,
    robustness,
)
from ._setting import (
    DAMPING_FIELDS,
    DEFAULT_SETTING,
    STIFFNESS_FIELDS,
    MismatchError,
    RobustnessSetting,
    check_mismatch,
    fields_of,
    parse_mismatch,
    sample_plants,
)
from ._tune import MIN_SCORE, SCREEN_EDGE, TuneResult, edge_batch, influential_field, screened_plants, tune_feedforward

__all__ = [
    "ARRIVAL_TOL",
    "CONTROLLERS",
    "CROSSING_TOLERANCES",
    "DAMPING_FIELDS",
    "DEFAULT_SETTING",
    "REST_TOL",
    "REST_WINDOW_S",
    "SCREEN_EDGE",
    "SIDE_TOLERANCES",
    "SINE_TOLERANCES",
    "STIFFNESS_FIELDS",
    "Goal",
    "GoalError",
    "MIN_SCORE",
    "MismatchError",
    "RobustnessResult",
    "RobustnessSetting",
    "TuneResult",
    "batch_rollouts",
    "check_mismatch",
    "default_tolerances",
    "design_for_task",
    "edge_batch",
    "equilibrium",
    "error_ratio",
    "fields_of",
    "goal_of_task",
    "influential_field",
    "judge",
    "make_controller",
    "mismatch_sweep",
    "parse_mismatch",
    "robustness",
    "sample_plants",
    "screened_plants",
    "tune_feedforward",
]
