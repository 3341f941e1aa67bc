"""Levenberg–Marquardt's step and damping schedule, shared by ``refine`` and ``crossing``."""

from __future__ import annotations

import numpy as np

LAMBDA0 = 1e-2
"""The first damping, relative to ``diag(JᵀJ)``."""

LAMBDA_MAX = 1e10
"""A task gives up (stalled) once its damping grows past this."""

ACCEPT_FACTOR = 1.0 / 3.0
"""Damping factor after an accepted step (never below ``LAMBDA_MIN``)."""

REJECT_FACTOR = 4.0
"""Damping factor after a rejected step."""

LAMBDA_MIN = 1e-12
"""The smallest damping (LM stays a damped Gauss–Newton step)."""


def step(jm: np.ndarray, r: np.ndarray, lam: float) -> np.ndarray:
    """The step ``−(JᵀJ + λ D)⁻¹ Jᵀr``, ``D = diag(JᵀJ)`` (plus 1e-12 of its largest entry).

    Args:
        jm: the Jacobian ∂r/∂θ, f64[M, N].
        r: the residuals, f64[M].
        lam: the damping λ.

    Returns:
        The step in θ, f64[N]; NaN where the Jacobian overflows (a diverged rollout), which
        the callers reject like any step that does not lower the loss.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        h, g = jm.T @ jm, jm.T @ r
        if not (np.isfinite(h).all() and np.isfinite(g).all()):
            return np.full(jm.shape[1], np.nan)
        d = np.diag(h) + 1e-12 * max(float(np.max(np.diag(h))), 1e-300)
        return np.linalg.solve(h + lam * np.diag(d), -g)


def accepted(lam: float) -> float:
    """The damping after an accepted step."""
    return max(lam * ACCEPT_FACTOR, LAMBDA_MIN)


def rejected(lam: float) -> float:
    """The damping after a rejected step."""
    return lam * REJECT_FACTOR
