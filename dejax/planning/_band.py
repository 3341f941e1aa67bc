"""The band parametrization of Algorithm 2 (beyond the paper).

With qy and α planned, the zero dynamics (6) for qx are a stable oscillator
on both sides, but the paper's least-squares qy(α) misses the statics by tens
of µm, and every 10–40 µm costs the whole input range. Here qy(t) and α(t)
come from the band's centreline, solved exactly from the statics at each
station x (= qx): the equilibrium on the slice qx = x whose static input is
nearest the middle of U. It is interpolated by Chebyshev polynomials in x,
pinned smoothly onto q_start and q_end, and walked by a planned station
x(t); qx itself still follows from eq. (6), so the plan is dynamically exact.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import model
from .._optimise.exported import exported
from ..model import Array, Params
from ._chebyshev import chebyshev_eval, chebyshev_jet
from ._common import PlanningError, TimeFn
from ._profiles import derivatives
from ._zero_dynamics import (
    Plan,
    _half_step_times,
    _plan_zero_dynamics_sampled,
    _rk4_grid,
    annihilator,
)


def unactuated_balance(p: Params, q: Array) -> Array:
    """``F(q) = J0ᵀ(G_b + G_g)`` — zero exactly on the equilibrium set (J0·G_DEA ≡ 0)."""
    return annihilator(p, q) @ model.passive_force(p, q)


def _centre_point(p: Params, qx: Array, guess: Array, iterations: int = 30) -> tuple[Array, Array]:
    """The band's centre on the slice ``qx = const``.

    The equilibrium on the slice whose static input is nearest the middle of
    U, ``min |u(q) − û/2|²`` s.t. ``F(q) = 0``, by Gauss–Newton–KKT steps in
    ``v = (qy, Lb·α)`` from a nearby equilibrium ``guess = (qy, α)``.

    Returns:
        ``(q, residual)``: the point f64[3] and a residual that is ≤ 1 when it
        lies within ``CENTRE_TOL`` of the surface and is stationary to 1e-6
        (objective per µm).
    """
    def q_of(v):
        return jnp.stack([qx, v[0], v[1] / p.Lb])

    def r(v):  # input offset from the middle of U, in units of û
        return (model.static_input(p, q_of(v)) - 0.5 * p.u_max) / p.u_max

    def c(v):
        return unactuated_balance(p, q_of(v))

    def r_twice(v):
        rv = r(v)
        return rv, rv

    def grad_c(v):
        cv, gc = jax.value_and_grad(c)(v)
        return gc, (gc, cv)

    jac_r = jax.jacfwd(r_twice, has_aux=True)  # v ↦ (∂r/∂v, r): one trace of r for both
    hess_c = jax.jacfwd(grad_c, has_aux=True)  # v ↦ (∇²c, (∇c, c)): one trace of ∇c for all three

    def step(state, i):  # one Gauss–Newton–KKT step, and the KKT terms at its start
        v, lam = state
        (jr, rv), (hc, (gc, cv)) = jac_r(v), hess_c(v)
        grad_obj = 2.0 * jr.T @ rv  # the objective's gradient 2 (∂r/∂v)ᵀ r
        lam = jnp.where(i == 0, -grad_obj @ gc / (gc @ gc), lam)  # the first step's multiplier: least squares
        grad_l = grad_obj + lam * gc
        h = 2.0 * jr.T @ jr + lam * hc
        a = jnp.block([[h, gc[:, None]], [gc[None, :], jnp.zeros((1, 1))]])
        d = jnp.linalg.solve(a, -jnp.concatenate([grad_l, cv[None]]))
        return (v + d[:2], lam + d[2]), (v, grad_l, cv, gc)

    v0 = jnp.stack([guess[0], guess[1] * p.Lb])
    # One step more than ``iterations``: the last one's start is the result, and its KKT terms
    # are the residual's (one copy of the model's derivatives in the compiled program).
    _, (vs, grad_ls, cvs, gcs) = jax.lax.scan(step, (v0, jnp.zeros(())), jnp.arange(iterations + 1))
    v, grad_l, cv, gc = vs[-1], grad_ls[-1], cvs[-1], gcs[-1]
    # Distance to the equilibrium surface [m], and stationarity in units of
    # the objective per micrometre of slice motion (both should be ≪ 1).
    res = jnp.maximum(jnp.abs(cv) / jnp.linalg.norm(gc) / CENTRE_TOL, jnp.abs(grad_l).max() * 1e-6 / STATIONARITY_TOL)
    return q_of(v), res


_centre_points = exported(jax.vmap(_centre_point, in_axes=(None, 0, 0)), name="band.centre_points")


class Band(NamedTuple):
    """Chebyshev interpolant of the band's centreline over a station (qx) interval.

    Attributes:
        lo, hi: the station (qx) interval [m].
        centre: coefficients of ``(qx, qy, α)(x)``, f64[3, K] ([m, m, rad]).
        interp_error: largest difference between the interpolant and an exact
            centre point, at the midpoints between nodes [m, with α as Lb·α].
        margin: smallest static input margin ``min(u, û − u)`` along the
            centreline at those midpoints [N].
    """

    lo: Array
    hi: Array
    centre: Array
    interp_error: Array
    margin: Array


CENTRE_TOL = 1e-12
"""Largest distance [m] of a centreline point from the equilibrium surface."""


STATIONARITY_TOL = 1e-6
"""Largest change of the centring objective per µm of motion along the slice at a centreline point."""


def _x_of(band: Band, x: Array) -> Array:
    return (2.0 * x - (band.hi + band.lo)) / (band.hi - band.lo)


def band_centre(band: Band, x: Array) -> Array:
    """Centreline point at station x [m], f64[3]."""
    return jax.vmap(chebyshev_eval, in_axes=(0, None))(band.centre, _x_of(band, x))


_band_centres = exported(jax.vmap(band_centre, in_axes=(None, 0)), name="band.band_centres")


_static_inputs = exported(jax.vmap(model.static_input, in_axes=(None, 0)), name="band.static_inputs")


def fit_band(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, lo: float, hi: float, nodes: int = 48) -> Band:
    """The centreline of the feasible band between stations ``lo < hi`` (qx, [m]).

    Args:
        p: model parameters.
        ws_q, ws_u: the workspace's feasible equilibria and inputs (starting
            guesses only: each centre point is solved exactly).
        lo, hi: the qx interval.
        nodes: Chebyshev nodes (the interpolant's degree + 1).

    Raises:
        PlanningError: when a centre point does not converge.
    """
    if not hi > lo:
        raise PlanningError(f"band interval {lo!r} .. {hi!r} is empty")
    margin = np.minimum(ws_u, p.u_max - ws_u).min(axis=1)
    # Starting guesses: per qx bin the workspace equilibrium of largest margin.
    edges = np.linspace(ws_q[:, 0].min(), ws_q[:, 0].max(), 61)
    best = []
    for a, b in zip(edges[:-1], edges[1:]):
        s = (ws_q[:, 0] >= a) & (ws_q[:, 0] <= b)
        if s.any():
            best.append(ws_q[np.nonzero(s)[0][np.argmax(margin[s])]])
    best = np.array(best)
    k = np.arange(nodes)
    xn = np.cos(np.pi * (k + 0.5) / nodes)  # Chebyshev points of the first kind
    xm = np.cos(np.pi * (np.arange(nodes - 1) + 1.0) / nodes)  # midpoints, for the check
    stations = 0.5 * (hi + lo) + 0.5 * (hi - lo) * np.concatenate([xn, xm])
    guess = np.stack([np.interp(stations, best[:, 0], best[:, 1]),
                      np.interp(stations, best[:, 0], best[:, 2])], axis=1)
    q, res = _centre_points(p, stations, guess)  # NumPy in: no eager transfer program per shape
    q, res = np.asarray(q), np.asarray(res)
    bad = ~(res <= 1.0)
    if bad.any():
        x = stations[np.argmax(np.where(np.isfinite(res), res, np.inf))]
        raise PlanningError(f"the band centreline did not converge at qx = {x * 1e3:.3f} mm "
                            f"({int(bad.sum())} of {len(res)} points); the workspace may not cover this range")
    cc = np.polynomial.chebyshev.chebfit(xn, q[:nodes], nodes - 1).T
    band = Band(jnp.asarray(lo), jnp.asarray(hi), jax.device_put(cc), jnp.asarray(0.0), jnp.asarray(0.0))
    qm = np.asarray(_band_centres(band, stations[nodes:]))
    scale = np.array([1.0, 1.0, p.Lb])
    err = float(np.abs((qm - q[nodes:]) * scale).max())
    um = np.asarray(_static_inputs(p, q[nodes:]))
    return band._replace(interp_error=jnp.asarray(err),
                         margin=jnp.asarray(float(np.minimum(um, p.u_max - um).min())))


class Pins(NamedTuple):
    """Smooth corrections that make the base path pass exactly through given equilibria.

    ``Δ(x) = Σ_k a_k exp(−((x − x_k)/w)²)``, with the 3-vectors a_k solved so
    that ``centre(x_k) + Δ(x_k) = q_k``.

    Attributes:
        stations: x_k [m], f64[P].
        weights: a_k, f64[P, 3].
        width: w [m].
    """

    stations: Array
    weights: Array
    width: Array


def pin_band(band: Band, points: np.ndarray, width: float) -> Pins:
    """Pins through the equilibria ``points`` (f64[P, 3]; their qx are the stations)."""
    x = np.asarray(points)[:, 0]
    phi = np.exp(-(((x[:, None] - x[None, :]) / width) ** 2))
    delta = np.asarray(points) - np.asarray(_band_centres(band, x))
    return Pins(jax.device_put(x), jax.device_put(np.linalg.solve(phi, delta)), jnp.asarray(width))


def _pin_gaussians(pins: Pins, x: Array) -> tuple[Array, Array]:
    """``u_j = (x − x_j)/width`` and ``e_j = exp(−u_j²)`` at stations x [m] of any shape: f64[..., P] each."""
    u = (jnp.asarray(x)[..., None] - pins.stations) / pins.width
    return u, jnp.exp(-(u**2))


def _pin_offset(pins: Pins, x: Array) -> Array:
    """The pins' correction ``Δ(x) = Σ_j w_j e_j`` at station x [m], f64[3] (``_pin_gaussians``)."""
    return model.mm(_pin_gaussians(pins, x)[1], pins.weights)


def pinned_centre(band: Band, pins: Pins, x: Array) -> Array:
    """The pinned centreline point ``centre(x) + Δ(x)`` at station x [m], f64[3]."""
    return band_centre(band, x) + _pin_offset(pins, x)


def pinned_centre_jet(band: Band, pins: Pins, x: Array, xd: Array, xdd: Array) -> tuple[Array, Array, Array]:
    """``pinned_centre`` along a station motion ``(x, ẋ, ẍ)``: the point and its first two time
    derivatives, f64[R, ...] each for x of any shape (R = 3, the rows of ``band.centre``).

    Exact: the centreline's derivative series, the pins' derivatives in closed form, and the chain
    rule. Vectorised over x (all of a plan's times in one Clenshaw pass, time the fastest axis).
    """
    k = 2.0 / (band.hi - band.lo)  # dX/dx of the Chebyshev variable
    c0, c1, c2 = chebyshev_jet(band.centre, _x_of(band, x))
    # Δ' = Σ w_j e_j (−2u_j)/width, Δ'' = Σ w_j e_j (4u_j² − 2)/width² (``_pin_gaussians``).
    u, e = _pin_gaussians(pins, x)

    def pin_sum(basis):  # Σ_j basis_j w_j, rows first: f64[R, ...]
        return jnp.einsum("...p,pr->r...", basis, pins.weights)

    g0, g1, g2 = pin_sum(e), pin_sum(-2.0 * u * e / pins.width), pin_sum((4.0 * u**2 - 2.0) * e / pins.width**2)
    f1, f2 = k * c1 + g1, k * k * c2 + g2  # d/dx and d²/dx² of the pinned centreline
    return c0 + g0, f1 * xd, f2 * xd**2 + f1 * xdd


def plan_band(p: Params, band: Band, pins: Pins, station_fn: TimeFn, qy_hump: TimeFn, qx0: float,
              duration: float, dt: float, qxd0: float = 0.0, steps: int | None = None) -> Plan:
    """The band parametrization: qy and α planned along the pinned centreline, qx from eq. (6).

    ``(qy, α)(t) = (centre + Δ)(x(t)) + (hump(t), 0)``, with the station x(t)
    planned and the paper's hump on qy; qx is integrated from
    ``(qx0, qxd0)`` exactly as in the paper's planner.

    Args:
        p: model parameters.
        band, pins: from ``fit_band`` and ``pin_band``.
        station_fn: the station x(t) [m] (a quintic or sinusoid in qx), elementwise in t.
        qy_hump: correction added to qy [m] (``hump_fn``), elementwise in t.
        qx0, qxd0: qx [m] and q̇x [m/s] at t = 0.
        duration, dt: T and the RK4 step [s].
        steps: see ``plan_zero_dynamics``.
    """
    n, dt = _rk4_grid(duration, dt, steps)
    t = _half_step_times(n, dt)
    # All 2n + 1 times at once (``station_fn`` and ``qy_hump`` are elementwise in t), and only the
    # (qy, α) rows: qx is left to eq. (6). So Clenshaw runs with time as the fastest axis (vmapped
    # per time, time would be the leading axis and the 9 series the fastest; docs/benchmarks.md).
    rows = band._replace(centre=band.centre[1:]), pins._replace(weights=pins.weights[:, 1:])
    centre = pinned_centre_jet(*rows, *derivatives(station_fn, t))  # f64[2, 2n + 1] each
    hump = derivatives(qy_hump, t)
    samples = tuple(jnp.stack([c[0] + h, c[1]], axis=-1) for c, h in zip(centre, hump))
    return _plan_zero_dynamics_sampled(p, 0, samples, qx0, n, dt, qxd0)
