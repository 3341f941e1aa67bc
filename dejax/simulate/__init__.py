"""Fixed-step rollouts of the plant, eq. (1): open loop and under the PFL law."""

from ._rollout import (
    DEFAULT_DT, Rollout, closed_loop, hermite_midpoint, open_loop, plant_rhs, plant_step, rk4_step,
)

__all__ = ["DEFAULT_DT", "Rollout", "closed_loop", "hermite_midpoint", "open_loop", "plant_rhs",
           "plant_step", "rk4_step"]
