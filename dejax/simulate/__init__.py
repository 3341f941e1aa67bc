"""Rollouts of the plant, eq. (1): open loop, under the continuous PFL law, and sampled-data
(a digital controller at its own rate, on a plant that may differ from the law's model, with
measurement noise and an amplifier lag; ``docs/execution.md``)."""

from ._rollout import (
    DEFAULT_DT, Rollout, closed_loop, hermite_midpoint, open_loop, plant_rhs, plant_step,
)
from ._rk4 import RK4_NODES, RK4_SAMPLES, RK4_WEIGHTS, rk4_stages, rk4_step
from ._sampled import (
    ESTIMATORS, ConfigError, SampledConfig, SampledPFL, SampledRollout, SampledTVLQR, pfl_reference,
    sampled_closed_loop, sampled_pfl,
)

__all__ = [
    "DEFAULT_DT", "Rollout", "closed_loop", "hermite_midpoint", "open_loop", "plant_rhs", "plant_step",
    "RK4_NODES", "RK4_SAMPLES", "RK4_WEIGHTS", "rk4_stages", "rk4_step",
    "ESTIMATORS", "ConfigError", "SampledConfig", "SampledPFL", "SampledRollout", "SampledTVLQR", "pfl_reference",
    "sampled_closed_loop", "sampled_pfl",
]
