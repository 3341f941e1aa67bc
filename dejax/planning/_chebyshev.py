"""Chebyshev series: evaluation (Clenshaw) and exact derivative series, for the fitted paths.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..model import Array

CLENSHAW_UNROLL = 8
"""Recurrence steps per pass of ``chebyshev_eval`` (``lax.fori_loop``'s unroll): the rolled loop is
memory-bound in a batch of vmapped plans (``docs/benchmarks.md``)."""


def chebyshev_eval(coeffs: Array, x: Array) -> Array:
    """Clenshaw evaluation of ``Σ c_k T_k(x)`` (differentiable).

    A loop unrolled by ``CLENSHAW_UNROLL``, so long series still compile fast. The unrolling
    lets XLA fuse eight recurrence steps into one pass over x; rolled, each step wrote the
    whole (tasks × times) array, which in a vmapped batch no longer fits in cache.
    """
    def body(carry, c):
        b1, b2 = carry
        return (2.0 * x * b1 - b2 + c, b1), None

    zero = jnp.zeros_like(x)
    (b1, b2), _ = jax.lax.scan(body, (zero, zero), coeffs[:0:-1], unroll=CLENSHAW_UNROLL)
    return x * b1 - b2 + coeffs[0]


@functools.cache
def _chebyshev_derivative_matrix(n: int) -> np.ndarray:
    """``D`` with ``d = D c``: the coefficients of ``d/dx Σ c_k T_k(x)``, f64[n, n] (last row zero).

    From ``T'_{k+1}/(k+1) − T'_{k−1}/(k−1) = 2 T_k``: ``d_{k−1} = d_{k+1} + 2k c_k``,
    with ``d_0`` halved.
    """
    D = np.zeros((n, n))
    for k in range(n - 1, 0, -1):
        D[k - 1] = (D[k + 1] if k + 1 < n else 0.0)
        D[k - 1, k] += 2.0 * k
    D[0] *= 0.5
    return D


def chebyshev_derivative_series(coeffs: Array) -> Array:
    """Coefficients of ``f``, ``f'`` and ``f''`` for rows ``coeffs`` of ``f = Σ c_k T_k``:
    f64[3, ..., K] (exact; ``_chebyshev_derivative_matrix``)."""
    Dt = jnp.asarray(_chebyshev_derivative_matrix(coeffs.shape[-1]).T)
    d1 = coeffs @ Dt
    return jnp.stack([coeffs, d1, d1 @ Dt])


def chebyshev_jet(coeffs: Array, x: Array) -> tuple[Array, Array, Array]:
    """``(f, f', f'')`` of ``f(x) = Σ c_k T_k(x)`` for coefficient rows ``coeffs``, f64[..., K], at x of
    any shape: f64[..., *x.shape] each.

    The derivative series are exact, and all three are summed in one Clenshaw
    pass, so a planner evaluates position, rate and acceleration without
    nested autodiff through the loop.
    """
    stacked = chebyshev_derivative_series(coeffs)
    flat = stacked.reshape(-1, coeffs.shape[-1])
    vals = jax.vmap(chebyshev_eval, in_axes=(0, None))(flat, x).reshape(stacked.shape[:-1] + jnp.shape(x))
    return vals[0], vals[1], vals[2]
