"""Crossing the unstable middle by shooting in input space (beyond the paper).

See ``docs/algorithms.md`` ("The input-space planner") for the method. The
modules: ``_parametrization`` (tasks, settings, the inputs ``u(θ, t) ∈ U`` and
the rollout), ``_objective`` (residuals and loss), ``_optimise`` (batched Adam
and Levenberg–Marquardt, restarts), ``_library`` (the shipped solved crossings,
first guesses), ``_homotopy`` (the pose continuation from an entry) and ``_tasks`` (workspace requests to planned, checked and
tracked results).
"""

from ._homotopy import HOMOTOPY_DU, HOMOTOPY_MAX_STEPS, MIRROR, entry_ends, input_distance, pose_steps
from ._library import (
    BASIN_CHECK,
    BASIN_DROP,
    CONTINUE_ITER,
    DURATION_RATIO,
    LIBRARY_FILE,
    LIBRARY_ITER,
    LIBRARY_STEP_FACTOR,
    LIBRARY_STEP_MAX,
    MAX_DISTANCE_DEG,
    MAX_SINE_DISTANCE_DEG,
    SINE_CHECK,
    SINE_GAIN,
    SINE_RATIO,
    Crossing,
    Guess,
    continuation_config,
    in_basin,
    library_config,
    library_step,
    nearest,
    read_library,
    shipped,
    warm_start,
    write_library,
)
from ._objective import (
    LossAux,
    backwards_deg,
    end_error,
    end_tolerance,
    loss,
    residuals,
    residuals_jacobian,
    rollout_residuals,
)
from ._optimise import (
    LANES,
    LM_LANES,
    RESTART_W_END,
    SINE_PLAN_SHARE,
    SINE_RESTART_U_FRAC,
    Attempt,
    InputSpaceResult,
    optimise,
    optimise_batch,
    refit,
    restarts,
    stack,
)
from ._parametrization import (
    PULL_PEAK,
    REST_TO_REST,
    ROBUST_U_FRAC,
    SINE_BUMP_SPACING_S,
    SINE_TRACK_STOP,
    TRACK_SCALE,
    TRACK_SINE,
    InputSpaceConfig,
    Task,
    alpha_reference,
    default_config,
    initial_theta,
    inputs,
    make_sine_task,
    make_task,
    rollout,
    rollout_sensitivity,
    samples,
    segment,
    sine_task,
)
from ._tasks import (
    END_ROOM,
    FIRST_GUESS,
    InputPath,
    arrived,
    goal_met,
    input_batch,
    input_task,
    plan,
    plan_record,
    room_for_ends,
    task_of,
)

__all__ = [
    "LossAux", "backwards_deg", "end_error", "end_tolerance", "loss", "residuals", "residuals_jacobian", "rollout_residuals", "LANES", "LM_LANES",
    "RESTART_W_END", "SINE_PLAN_SHARE", "SINE_RESTART_U_FRAC", "Attempt", "InputSpaceResult", "optimise", "optimise_batch", "refit", "restarts", "stack",
    "PULL_PEAK", "REST_TO_REST", "ROBUST_U_FRAC", "SINE_TRACK_STOP",
    "SINE_BUMP_SPACING_S", "TRACK_SCALE", "TRACK_SINE", "InputSpaceConfig", "Task",
    "alpha_reference", "default_config", "initial_theta", "inputs", "make_sine_task", "make_task", "rollout", "rollout_sensitivity", "samples", "segment",
    "sine_task", "END_ROOM", "InputPath", "arrived", "goal_met", "input_batch", "input_task", "plan", "plan_record", "room_for_ends",
    "task_of", "DURATION_RATIO", "LIBRARY_FILE", "LIBRARY_ITER", "LIBRARY_STEP_FACTOR", "LIBRARY_STEP_MAX", "library_step", "MAX_DISTANCE_DEG", "MAX_SINE_DISTANCE_DEG", "SINE_CHECK", "SINE_GAIN", "SINE_RATIO", "Crossing", "Guess", "FIRST_GUESS",
    "BASIN_CHECK", "BASIN_DROP", "CONTINUE_ITER", "continuation_config", "in_basin", "library_config",
    "nearest", "read_library", "shipped", "warm_start", "write_library",
    "HOMOTOPY_DU", "HOMOTOPY_MAX_STEPS", "MIRROR", "entry_ends", "input_distance", "pose_steps",
]
