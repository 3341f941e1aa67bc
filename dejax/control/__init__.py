"""Tracking controllers: the paper's partial feedback linearization (PFL), eq. (3), and a
stabilising time-varying LQR about a plan, designed on the exact zero-order-hold linearisation of
the sampled plant (``docs/execution.md``)."""

from ._pfl import Gains, Reference, closed_loop_acceleration, pfl_input, saturate
from ._tvlqr import (
    PLANT_DT, GainSchedule, PlanSamples, RateError, Tolerances, control_grid, design_tvlqr, kalman_gains,
    period_map, reference_at_rate, riccati, substeps, zoh_linearization,
)

__all__ = [
    "Gains", "Reference", "closed_loop_acceleration", "pfl_input", "saturate", "PLANT_DT", "GainSchedule",
    "PlanSamples", "RateError", "Tolerances", "control_grid", "design_tvlqr", "kalman_gains", "period_map",
    "reference_at_rate", "riccati", "substeps", "zoh_linearization",
]
