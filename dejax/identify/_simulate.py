"""The simulated experiment: the plant of eq. (1) under zero-order-held voltages, on any sample grid.

Sample interval ``k`` (from ``t_k`` to ``t_k+1``) is integrated with ``n_k = ceil(Δt_k / dt_max)``
equal RK4 substeps of ``Δt_k / n_k ≤ dt_max`` with the input ``γ v_k²`` held. The whole record is
one ``lax.scan`` over the intervals, each running ``n_max = max n_k`` substeps of which those past
``n_k`` are masked out; on a uniform grid no substep is masked. A grid whose padded work exceeds
``MAX_PADDING`` times the work it needs (a few very long intervals among short ones) is refused.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import model
from ..model import Array, Params
from ..simulate import plant_step
from ._errors import IdentificationError

MAX_PADDING = 4.0
"""The largest accepted ratio of padded substeps ``N·n_max`` to needed substeps ``Σ n_k``."""

EQUILIBRIUM_ITERATIONS = 20
"""Newton steps of ``equilibrium`` (quadratic convergence from a nearby guess)."""


class SubstepGrid(NamedTuple):
    """How each sample interval is integrated.

    Attributes:
        dt: interval lengths ``t_k+1 − t_k`` [s], f64[N−1].
        n: substeps per interval, i64[N−1] (each ≥ 1).
        n_max: ``max(n)``, the substeps the scan runs per interval (static).
        uniform: whether every interval has ``n_max`` substeps (no masking; static).
    """

    dt: np.ndarray
    n: np.ndarray
    n_max: int
    uniform: bool


def make_grid(t, dt_max: float) -> SubstepGrid:
    """The substep grid of a record's sample times.

    Args:
        t: sample times [s], f64[N], strictly increasing.
        dt_max: the largest RK4 substep [s], > 0.

    Returns:
        The ``SubstepGrid``.

    Raises:
        IdentificationError: ``dt_max`` not > 0, or a grid too irregular to pad (see ``MAX_PADDING``).
    """
    if not (isinstance(dt_max, (int, float)) and math.isfinite(dt_max) and dt_max > 0):
        raise IdentificationError(f"dt_max = {dt_max!r}; a step > 0 s is required")
    dt = np.diff(np.asarray(t, dtype=np.float64))
    n = np.maximum(np.ceil(dt / dt_max - 1e-9), 1).astype(np.int64)
    n_max = int(n.max())
    padding = n_max * n.size / n.sum()
    if padding > MAX_PADDING:
        k = int(np.argmax(n))
        raise IdentificationError(
            f"sample interval {dt[k]!r} s at sample {k} is {padding:.1f}x the padded cost of the typical "
            f"interval; at most {MAX_PADDING:g}x is accepted (resample the record more uniformly)")
    return SubstepGrid(dt, n, n_max, bool((n == n_max).all()))


def simulate(p: Params, q0: Array, qd0: Array, voltage: Array, grid: SubstepGrid) -> Array:
    """Simulate the record: configurations at the sample times under held voltages.

    Args:
        p: model parameters (may be traced).
        q0, qd0: state at ``t_0``, f64[3] each.
        voltage: voltages [V], f64[N, 2]; ``voltage[k]`` is held over ``[t_k, t_k+1)``.
        grid: the ``SubstepGrid`` of the sample times.

    Returns:
        The simulated ``q`` at the ``N`` samples, f64[N, 3] (``q[0] = q0``).
    """
    u = model.input_from_voltage(p, voltage[:-1])
    h = jnp.asarray(grid.dt) / jnp.asarray(grid.n)
    n = jnp.asarray(grid.n)
    n_max, uniform = grid.n_max, grid.uniform

    def interval(x, inp):
        uk, hk, nk = inp

        def sub(j, xx):
            xn = plant_step(p, xx, uk, hk)
            return xn if uniform else jnp.where(j < nk, xn, xx)

        x1 = jax.lax.fori_loop(0, n_max, sub, x)
        return x1, x1[:3]

    x0 = jnp.concatenate([q0, qd0])
    _, qs = jax.lax.scan(interval, x0, (u, h, n))
    return jnp.concatenate([q0[None], qs])


def as_f64(p: Params) -> Params:
    """``p`` with every leaf a float64 array (one jit cache entry for floats and arrays alike)."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), p)


@functools.partial(jax.jit, static_argnames=("n_max", "uniform"))
def _rollout(p, q0, qd0, voltage, dt, n, *, n_max, uniform):
    return simulate(p, q0, qd0, voltage, SubstepGrid(dt, n, n_max, uniform))


def simulate_record(p: Params, q0, qd0, voltage, grid: SubstepGrid) -> np.ndarray:
    """``simulate``, jitted (compiled once per record length and grid), as a NumPy array f64[N, 3]."""
    return np.asarray(_rollout(as_f64(p), jnp.asarray(q0, jnp.float64), jnp.asarray(qd0, jnp.float64),
                               jnp.asarray(voltage, jnp.float64), jnp.asarray(grid.dt), jnp.asarray(grid.n),
                               n_max=grid.n_max, uniform=grid.uniform))


static_residual = model.static_residual


def newton_equilibrium(p: Params, q_guess: Array, u: Array, iterations: int = EQUILIBRIUM_ITERATIONS) -> Array:
    """Newton's method on ``static_residual`` from a guess, not differentiated (fixed steps).

    Args:
        p: model parameters.
        q_guess: starting configuration, f64[3].
        u: the held input [N], f64[2].
        iterations: the number of Newton steps.

    Returns:
        The configuration f64[3] after the Newton steps (check ``static_residual`` for convergence).
    """
    stop = jax.lax.stop_gradient
    return model.solve_equilibrium(stop(p), stop(q_guess), stop(u), iterations)


def implicit_equilibrium(p: Params, q_star: Array, u: Array) -> Array:
    """An equilibrium ``q_star`` of ``p`` under ``u``, with the implicit function theorem's derivatives.

    Returns ``q_star − K⁻¹ r(p, q_star, u)`` with ``K = ∂r/∂q`` held constant: at an equilibrium
    its value is ``q_star`` and its derivative ``∂q/∂p = −K⁻¹ ∂r/∂p`` (likewise in ``u``), so
    derivatives never run through the Newton iterations.

    Args:
        p: model parameters (may be traced).
        q_star: a converged equilibrium, f64[3] (its derivatives are ignored).
        u: the held input [N], f64[2].

    Returns:
        f64[3], equal to ``q_star`` up to its residual.
    """
    q_star = jax.lax.stop_gradient(q_star)
    k = jax.jacfwd(static_residual, argnums=1)(jax.lax.stop_gradient(p), q_star, jax.lax.stop_gradient(u))
    return q_star - jnp.linalg.solve(k, static_residual(p, q_star, u))


def equilibrium(p: Params, q_guess: Array, u: Array, iterations: int = EQUILIBRIUM_ITERATIONS) -> Array:
    """The equilibrium under a constant input nearest a guess, differentiable in ``p`` and ``u``.

    ``newton_equilibrium`` (same arguments) then ``implicit_equilibrium``.

    Returns:
        The configuration f64[3] (check ``static_residual`` for convergence).
    """
    return implicit_equilibrium(p, newton_equilibrium(p, q_guess, u, iterations), u)


@jax.jit
def _start_equilibrium(p, q_guess, v0):
    return newton_equilibrium(p, q_guess, model.input_from_voltage(p, v0))


def start_equilibrium(p: Params, q_guess, voltage0) -> Array:
    """``newton_equilibrium`` under the voltages ``voltage0`` [V], f64[2], jitted: f64[3]."""
    return _start_equilibrium(as_f64(p), jnp.asarray(q_guess, jnp.float64), jnp.asarray(voltage0, jnp.float64))


@jax.jit
def _equilibrium_report(p, q, u):
    return static_residual(p, q, u), model.force_scale(p, q), model.stiffness(p, q, u)


def check_stable_equilibrium(p: Params, q: Array, u: Array, *, source: str, q_near=None, tolerance=None) -> None:
    """Raise unless ``q`` is a converged, stable equilibrium of ``p`` under ``u`` (near ``q_near``).

    Args:
        p: model parameters.
        q: the candidate equilibrium, f64[3] (e.g. from ``newton_equilibrium``).
        u: the held input [N], f64[2].
        source: the name used in error messages.
        q_near: if given, the measured pose f64[3] that ``q`` must be near.
        tolerance: the largest accepted ``|q − q_near|`` per coordinate [m, m, rad], f64[3].

    Raises:
        IdentificationError: the Newton solve did not converge, ``q`` is farther than
            ``tolerance`` from ``q_near``, or the equilibrium is unstable.
    """
    res, scale, stiff = (np.asarray(a) for a in _equilibrium_report(as_f64(p), jnp.asarray(q, jnp.float64),
                                                                    jnp.asarray(u, jnp.float64)))
    q = np.asarray(q)
    if not (np.isfinite(res).all() and np.isfinite(scale)) or np.abs(res).max() > 1e-8 * max(float(scale), 1e-12):
        where = q if q_near is None else np.asarray(q_near)
        raise IdentificationError(f"{source}: no equilibrium of the model near the start "
                                  f"q = {np.round(where, 6).tolist()} under the first voltages")
    if q_near is not None:
        tol = np.asarray(tolerance, dtype=np.float64)
        gap = np.abs(q - np.asarray(q_near))
        if (gap > tol).any():
            j = int(np.argmax(gap / tol))
            unit, f = ("deg", math.degrees) if j == 2 else ("mm", lambda x: 1e3 * x)
            name = ("qx", "qy", "alpha")[j]
            raise IdentificationError(
                f"{source}: start {name} = {f(q_near[j]):.4g} {unit} is {f(gap[j]):.3g} {unit} from the starting "
                f"model's nearest equilibrium under the first voltages; at most {f(tol[j]):.3g} {unit} is accepted "
                "(is the robot at rest at the first sample, and is the starting model right?)")
    eig = np.linalg.eigvalsh(stiff)
    if eig.min() <= 0:
        raise IdentificationError(f"{source}: the start q = {np.round(q, 6).tolist()} is an unstable "
                                  f"equilibrium (stiffness eigenvalue {eig.min():.3g}); a stable rest pose is required")
