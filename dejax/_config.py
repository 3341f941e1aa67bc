"""Process-wide JAX configuration: dejax computes in float64.

The backbone is nearly incompressible (axial stiffness ≈ 1.6e4 N/m beside
input forces below 0.64 N), so a qy error of tens of micrometres costs the
whole input range. float32 cannot represent that reliably, hence float64 is
switched on as soon as ``dejax`` is imported. Set ``DEJAX_X64=0`` before the
import to keep JAX's float32 default (not supported; for experiments only).
"""

import os

import jax

if os.environ.get("DEJAX_X64", "1") != "0":
    jax.config.update("jax_enable_x64", True)
