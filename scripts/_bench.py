"""Shared helpers of the benchmark scripts (run as ``python scripts/NAME.py``, so this directory is on the path)."""

from __future__ import annotations

import time

import jax
import numpy as np


def median_time(fn, repeats: int) -> float:
    """Median wall time [s] of ``fn()`` over ``repeats`` runs, waiting for any JAX arrays it returns."""
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))
