"""Tracking controllers: the paper's partial feedback linearization (PFL), eq. (3)."""

from ._pfl import Gains, Reference, closed_loop_acceleration, pfl_input, saturate

__all__ = ["Gains", "Reference", "closed_loop_acceleration", "pfl_input", "saturate"]
