"""Statistics of a least-squares fit: FIT %, the Gauss–Newton covariance, identifiability flags, and
the parameter distribution that robustness analyses sample from."""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..model import Array, Params
from ._errors import IdentificationError

RCOND = 1e-10
"""Directions of the normalised ``JᵀJ`` with eigenvalue below ``RCOND`` times the largest are not identified."""


def fit_percent(y, y_hat) -> np.ndarray:
    """The FIT per output, ``100 (1 − ‖y − ŷ‖ / ‖y − mean(y)‖)`` [%] (the paper's measure).

    Args:
        y: measured outputs, f64[N, n_out].
        y_hat: simulated outputs, f64[N, n_out].

    Returns:
        f64[n_out]: 100 for a perfect fit, 0 for one no better than the mean, negative if worse
        (``-inf`` for a constant output that is not matched exactly).
    """
    y, y_hat = np.asarray(y, dtype=np.float64), np.asarray(y_hat, dtype=np.float64)
    err = np.linalg.norm(y - y_hat, axis=0)
    spread = np.linalg.norm(y - y.mean(axis=0), axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(spread > 0, 100.0 * (1.0 - err / spread), np.where(err == 0, 100.0, -np.inf))


class Covariance(NamedTuple):
    """The covariance of a weighted least-squares estimate.

    Attributes:
        cov: covariance of the parameters, f64[k, k] (zero in directions that are not identified).
        noise_var: the estimated variance of each output's scaled residual, f64[n_out].
        dropped: the unidentified directions, f64[k, d]: columns are unit vectors in the parameters.
        no_effect: bool[k], parameters whose Jacobian column is zero.
    """

    cov: np.ndarray
    noise_var: np.ndarray
    dropped: np.ndarray
    no_effect: np.ndarray


def covariance(jac, residual, n_out: int) -> Covariance:
    """Gauss–Newton covariance of a least-squares fit, with one noise variance per output.

    The residual rows are grouped by output (row ``i`` belongs to output ``i mod n_out``). Each
    output's noise variance is estimated from its residuals (``s_j² = mean(r_j²) M/(M − k)``, M
    rows, k parameters), and the covariance is the sandwich ``H⁺ (Σ_j s_j² J_jᵀJ_j) H⁺`` with
    ``H = JᵀJ``, which is ``s² (JᵀJ)⁻¹`` when all outputs have the same variance. ``H⁺`` is the
    pseudo-inverse after normalising ``H`` to unit diagonal, dropping directions below ``RCOND``.

    Args:
        jac: the Jacobian ∂r/∂θ at the estimate, f64[M, k].
        residual: the residuals at the estimate, f64[M].
        n_out: the number of outputs (``M`` must be a multiple of it).

    Returns:
        A ``Covariance``.

    Raises:
        IdentificationError: ``M`` not a multiple of ``n_out``, or ``M <= k``.
    """
    jac, r = np.asarray(jac, dtype=np.float64), np.asarray(residual, dtype=np.float64)
    m, k = jac.shape
    if m % n_out or m <= k:
        raise IdentificationError(f"{m} residuals for {k} parameters and {n_out} outputs; "
                                  f"a multiple of {n_out} larger than {k} is required")
    h = jac.T @ jac
    d = np.sqrt(np.diag(h))
    no_effect = d <= 1e-300
    ds = np.where(no_effect, 1.0, d)
    lam, vec = np.linalg.eigh(h / np.outer(ds, ds))
    keep = lam > RCOND * max(lam.max(), 1e-300)
    pinv = (vec[:, keep] / lam[keep]) @ vec[:, keep].T / np.outer(ds, ds)
    rj, jj = r.reshape(-1, n_out), jac.reshape(-1, n_out, k)
    noise_var = np.mean(rj**2, axis=0) * m / (m - k)
    b = np.einsum("j,ija,ijb->ab", noise_var, jj, jj)
    cov = pinv @ b @ pinv
    return Covariance(0.5 * (cov + cov.T), noise_var, vec[:, ~keep], no_effect)


def correlation(cov) -> np.ndarray:
    """The correlation matrix of a covariance, f64[k, k] (NaN rows for zero-variance parameters)."""
    cov = np.asarray(cov, dtype=np.float64)
    s = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        c = cov / np.outer(s, s)
    return np.where(np.outer(s, s) > 0, np.clip(c, -1.0, 1.0), np.nan)


def identifiability(names, cov: Covariance, *, max_rel_std_error: float, max_correlation: float
                    ) -> tuple[np.ndarray, tuple[str, ...]]:
    """Which parameters the record identifies, and one message per problem found.

    A parameter is not identified when it has no effect on the response, lies in a direction
    of ``JᵀJ`` below ``RCOND``, or its relative standard error exceeds ``max_rel_std_error``.
    Pairs with ``|correlation| > max_correlation`` are reported (only their combination is well
    determined) but do not by themselves mark a parameter unidentified.

    Args:
        names: parameter names, k strings.
        cov: the ``Covariance`` of the log-parameters ``log(p/p_start)``.
        max_rel_std_error: the bound on the standard error of ``log p`` (≈ relative error).
        max_correlation: the bound on the absolute correlation of two parameters.

    Returns:
        ``(identified, messages)``: bool[k] and a tuple of one-line messages.
    """
    k = len(names)
    identified = np.ones(k, dtype=bool)
    msgs: list[str] = []
    for i in np.flatnonzero(cov.no_effect):
        identified[i] = False
        msgs.append(f"{names[i]}: no effect on the simulated response; not identified")
    for col in cov.dropped.T:
        big = np.flatnonzero(np.abs(col) > 0.1)
        if all(cov.no_effect[big]):
            continue
        identified[big] = False
        combo = " ".join(f"{col[i]:+.2f} log({names[i]})" for i in big)
        msgs.append(f"the combination {combo} has no measurable effect; those parameters are not identified")
    rel = np.sqrt(np.clip(np.diag(cov.cov), 0.0, None))
    for i in range(k):
        if identified[i] and rel[i] > max_rel_std_error:
            identified[i] = False
            msgs.append(f"{names[i]}: relative standard error {100 * rel[i]:.3g} % exceeds "
                        f"{100 * max_rel_std_error:g} %; not identified by this record")
    corr = correlation(cov.cov)
    for i in range(k):
        for j in range(i + 1, k):
            if np.isfinite(corr[i, j]) and abs(corr[i, j]) > max_correlation:
                msgs.append(f"{names[i]} and {names[j]} are correlated (rho = {corr[i, j]:+.4f}); "
                            "the record determines mainly their combination")
    return identified, tuple(msgs)


@functools.partial(jax.jit, static_argnums=3)
def _gaussian(key, mean, cov, n):
    return jax.random.multivariate_normal(key, mean, cov, (n,), method="svd")


class ParameterDistribution(NamedTuple):
    """A log-normal distribution of some robot parameters around a nominal model.

    ``log(p_i / nominal_i)`` for the named fields is Gaussian with mean ``mean_log`` and
    covariance ``cov_log``; the other fields are those of ``nominal``. An identification
    returns one with ``nominal`` its fit and ``mean_log = 0``. (It holds strings, so pass its
    samples, not the distribution itself, through ``jax.jit``.)

    Attributes:
        names: the distributed ``Params`` fields, k names.
        nominal: the nominal parameters (``model.Params``).
        mean_log: f64[k], the mean of ``log(p/nominal)``.
        cov_log: f64[k, k], the covariance of ``log(p/nominal)`` (symmetric PSD).
    """

    names: tuple[str, ...]
    nominal: Params
    mean_log: Array
    cov_log: Array

    def sample(self, key: Array, n: int) -> Params:
        """Draw ``n`` robots.

        Args:
            key: a JAX PRNG key.
            n: the number of draws (≥ 1).

        Returns:
            A batched ``Params``: every leaf is f64[n] (the named fields are the draws
            ``nominal_i exp(z_i)``, the others repeat the nominal value), ready for ``jax.vmap``.

        Raises:
            IdentificationError: ``n < 1``, an unknown name, or shapes that do not match ``names``.
        """
        if not isinstance(n, (int, np.integer)) or n < 1:
            raise IdentificationError(f"n = {n!r}; a whole number >= 1 is required")
        k = len(self.names)
        mean, cov = jnp.asarray(self.mean_log, jnp.float64), jnp.asarray(self.cov_log, jnp.float64)
        if mean.shape != (k,) or cov.shape != (k, k):
            raise IdentificationError(f"mean_log {mean.shape} and cov_log {cov.shape} do not match "
                                      f"{k} names; ({k},) and ({k}, {k}) are required")
        fields = {f.name for f in dataclasses.fields(Params)}
        unknown = [x for x in self.names if x not in fields]
        if unknown:
            raise IdentificationError(f"unknown parameter {unknown[0]!r}; allowed: {', '.join(sorted(fields))}")
        z = _gaussian(key, mean, cov, int(n)) if k else jnp.zeros((int(n), 0))
        leaves = {f: jnp.full((int(n),), getattr(self.nominal, f), jnp.float64) for f in sorted(fields)}
        for i, name in enumerate(self.names):
            leaves[name] = getattr(self.nominal, name) * jnp.exp(z[:, i])
        return Params(**leaves)
