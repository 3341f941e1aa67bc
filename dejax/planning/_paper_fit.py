"""The paper's qy(α) fit: one path through the equilibrium set and a 10th-order Chebyshev fit of qy over it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ..model import Array
from ._chebyshev import chebyshev_eval


class QyFit(NamedTuple):
    """A Chebyshev fit ``qy = Σ c_k T_k(x)``, ``x = (2α − (hi + lo))/(hi − lo)`` ∈ [−1, 1].

    Attributes:
        coeffs: Chebyshev coefficients c_0 … c_10 [m].
        lo, hi: the α range of the fitted points [rad].
        rms: RMS residual of the fit over its points [m].
        points: the (α, qy) points used, f64[K, 2].
    """

    coeffs: Array
    lo: Array
    hi: Array
    rms: Array
    points: Array


def qy_of_alpha(fit: QyFit, alpha: Array) -> Array:
    """``P10(α)`` [m]."""
    x = (2.0 * alpha - (fit.hi + fit.lo)) / (fit.hi - fit.lo)
    return chebyshev_eval(fit.coeffs, x)


def path_through_set(q: np.ndarray, q_start: np.ndarray, q_end: np.ndarray, bins: int = 200) -> np.ndarray:
    """One path through the equilibrium set between two of its points.

    The set is multi-valued in the (α, qy) projection. Between the end
    angles, α is cut into ``bins`` bins; walking from q_start, each bin keeps
    the equilibrium nearest (in (qx, qy)) to the one kept before.

    Returns:
        The chosen rows of ``q``, ordered in α from q_start to q_end, f64[K, 3].
    """
    lo, hi = sorted((q_start[2], q_end[2]))
    inside = q[(q[:, 2] >= lo) & (q[:, 2] <= hi)]
    edges = np.linspace(lo, hi, bins + 1)
    order = edges if q_start[2] <= q_end[2] else edges[::-1]
    chosen, prev = [q_start], q_start
    for a, b in zip(order[:-1], order[1:]):
        sel = inside[(inside[:, 2] >= min(a, b)) & (inside[:, 2] <= max(a, b))]
        if len(sel):
            prev = sel[np.argmin(np.linalg.norm(sel[:, :2] - prev[:2], axis=1))]
            chosen.append(prev)
    chosen.append(q_end)
    return np.unique(np.array(chosen), axis=0)


def fit_qy(q_path: np.ndarray, q_start: np.ndarray, q_end: np.ndarray, degree: int = 10) -> QyFit:
    """Least-squares Chebyshev fit of qy(α) over a path, passing exactly through both ends.

    Conditioning: α is mapped to [−1, 1] and the Chebyshev basis is used, so
    the normal matrix stays well conditioned for degree 10; the two end
    conditions are imposed as equality constraints (KKT system). With fewer
    than ``degree + 1`` distinct points the degree is lowered.

    Args:
        q_path: equilibria along one path (``path_through_set``), f64[K, 3].
        q_start, q_end: the end equilibria, f64[3].
        degree: polynomial degree (the paper's 10).
    """
    a = np.concatenate([q_path[:, 2], [q_start[2], q_end[2]]])
    lo, hi = a.min(), a.max()
    if hi - lo < 1e-9:
        raise ValueError("the start and end angles coincide; nothing to fit")
    x = (2 * q_path[:, 2] - (hi + lo)) / (hi - lo)
    deg = int(min(degree, max(len(np.unique(np.round(x, 12))) - 1, 1)))
    V = np.polynomial.chebyshev.chebvander(x, deg)
    xe = (2 * np.array([q_start[2], q_end[2]]) - (hi + lo)) / (hi - lo)
    C = np.polynomial.chebyshev.chebvander(xe, deg)
    d = np.array([q_start[1], q_end[1]])
    kkt = np.block([[V.T @ V, C.T], [C, np.zeros((2, 2))]])
    rhs = np.concatenate([V.T @ q_path[:, 1], d])
    sol = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
    coeffs = np.zeros(degree + 1)
    coeffs[: deg + 1] = sol[: deg + 1]
    rms = float(np.sqrt(np.mean((V @ sol[: deg + 1] - q_path[:, 1]) ** 2)))
    return QyFit(jnp.asarray(coeffs), jnp.asarray(lo), jnp.asarray(hi), jnp.asarray(rms),
                 jnp.asarray(q_path[:, [2, 1]]))
