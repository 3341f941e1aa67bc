"""Tasks of the band parametrization as arrays (``TaskSpec``), their results (``TaskResult``) and PFL tracking.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import control
from .._optimise.exported import exported
from .._optimise.programs import Programs
from ..model import Array, Params
from ._band import Band, Pins, _x_of, band_centre, fit_band, pin_band, plan_band
from ._chebyshev import chebyshev_derivative_series, chebyshev_eval
from ._common import PlanningError, TimeFn
from ._endpoints import equilibrium_at, nearest_equilibrium
from ._profiles import Hump, derivatives
from ._zero_dynamics import Feasibility, Plan

PARAMETRIZATIONS = ("band", "paper")
"""``band``: qy and α along the band's exact centreline, walked by a station in
qx (``plan_band``); ``paper``: α planned, qy = P10(α) fitted over one path
through A (``fit_qy``). Both add the hump to qy and take qx from eq. (6)."""


class TaskResult(NamedTuple):
    """A planned, tracked trajectory and its reports.

    Attributes:
        plan, report: the plan and its input-bound report.
        hump, iterations, wall_time_s: the retry loop's result.
        parametrization: ``"band"`` or ``"paper"``.
        path: the fitted path: a ``Band`` or a ``QyFit``.
        closed_loop: the PFL rollout (``simulate.Rollout``).
        tracking_max, tracking_rms: max and RMS of ``|q − q_planned|`` over
            all samples and coordinates [m and rad mixed].
        closed_loop_u_ok: the saturated closed-loop input stayed in U.
        history: gradient refinement only: ``{"loss": …, "violation": …}`` per iteration.
    """

    plan: Plan
    report: Feasibility
    hump: Hump
    iterations: int
    wall_time_s: float
    parametrization: str
    path: object
    closed_loop: object
    tracking_max: float
    tracking_rms: float
    closed_loop_u_ok: bool
    history: object = None


PIN_WIDTH = 1.5e-3
"""Largest width [m] of the pins that blend q_start and q_end into the centreline."""


class TaskSpec(NamedTuple):
    """One band-parametrization task as arrays (a pytree, so tasks can be stacked and vmapped).

    Attributes:
        band, pins: the centreline and its pins (two pins; a sine's second
            pin has zero weight).
        kind: 0 for a quintic station, 1 for a sinusoid.
        x0, x1: quintic: start and end stations [m]; sine: centre and amplitude [m].
        freq: sine frequency [Hz] (unused for a quintic).
        duration: T [s].
        qx0, qxd0: initial qx [m] and q̇x [m/s] of the zero dynamics.
        q_end: the equilibrium the plan must reach (quintic) or return near (sine), f64[3].
    """

    band: Band
    pins: Pins
    kind: Array
    x0: Array
    x1: Array
    freq: Array
    duration: Array
    qx0: Array
    qxd0: Array
    q_end: Array


QUINTIC, SINE_IN_QX, SINE_IN_ALPHA = 0, 1, 2
"""``TaskSpec.kind``: a quintic station; a sine of the station; a station that makes the centreline's
α follow the sine ``α(t) = x0 + x1 sin(2π f t)`` (x0, x1 in rad)."""

STATION_NEWTON_ITERATIONS = 12
"""Newton iterations that invert the centreline's α(x) for ``SINE_IN_ALPHA`` (from the centre station)."""


def centre_alpha(band: Band, x: Array, series: Array | None = None) -> tuple[Array, Array]:
    """The centreline's α [rad] and dα/dx [rad/m] at stations x [m] (elementwise).

    ``series``: the α row's ``chebyshev_derivative_series``, when the caller has it already.
    """
    series = chebyshev_derivative_series(band.centre[2]) if series is None else series
    s = _x_of(band, x)
    return chebyshev_eval(series[0], s), chebyshev_eval(series[1], s) * 2.0 / (band.hi - band.lo)


def station_of_alpha(band: Band, alpha: Array, x_start: Array) -> Array:
    """The station x [m] where the centreline's α equals ``alpha`` [rad] (elementwise), by Newton's method
    from ``x_start`` within the band; α must be monotone in x between them."""
    series = chebyshev_derivative_series(band.centre[2])

    def body(_, x):
        a, da = centre_alpha(band, x, series)
        return jnp.clip(x - (a - alpha) / da, band.lo, band.hi)

    return jax.lax.fori_loop(0, STATION_NEWTON_ITERATIONS, body, jnp.broadcast_to(x_start, jnp.shape(alpha)))


def station(spec: TaskSpec, t: Array) -> Array:
    """The planned station x(t) [m] of a task."""
    s = jnp.clip(t / spec.duration, 0.0, 1.0)
    quint = spec.x0 + (spec.x1 - spec.x0) * s**3 * (10.0 - 15.0 * s + 6.0 * s**2)
    wave = jnp.sin(2.0 * jnp.pi * spec.freq * t)
    sine = spec.x0 + spec.x1 * wave
    follow = spec.kind == SINE_IN_ALPHA
    # Other kinds invert a harmless target (the centre station's own α), so no branch makes a NaN.
    target = jnp.where(follow, spec.x0 + spec.x1 * wave, centre_alpha(spec.band, spec.qx0)[0])
    along = station_of_alpha(spec.band, target, spec.qx0)
    return jnp.where(spec.kind == QUINTIC, quint, jnp.where(follow, along, sine))


def plan_spec(p: Params, spec: TaskSpec, qy_correction: TimeFn, dt: float | None = None,
              steps: int | None = None) -> Plan:
    """``plan_band`` for a ``TaskSpec`` with a qy correction (a hump, or ``refinement``'s basis)."""
    return plan_band(p, spec.band, spec.pins, lambda t: station(spec, t), qy_correction, spec.qx0,
                     spec.duration, dt, spec.qxd0, steps)


def band_task(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray, profile: str, a: float,
              b: float, duration: float, center: float = 0.0) -> TaskSpec:
    """Describe one task in the band parametrization (arguments as ``task_planner``).

    A move starts and ends at the equilibria at exactly α = a and α = b, and a sine is centred on
    the equilibrium at exactly α = center (``equilibrium_at``); its swing's extremes are taken
    from the workspace's equilibria nearest center ± |a|.

    Raises:
        PlanningError: for a bad duration, profile or frequency, an angle with no equilibrium
            in U (``equilibrium_at``), or a move too short in qx for the band.
    """
    if not duration > 0:
        raise PlanningError(f"duration={duration!r} must be > 0 s")
    if profile == "quintic":
        q_start = equilibrium_at(p, ws_q, ws_stable, a)
        q_end = equilibrium_at(p, ws_q, ws_stable, b)
        kind, x0, x1, freq = 0, float(q_start[0]), float(q_end[0]), 0.0
        lo, hi = sorted((x0, x1))
        pinned = np.stack([q_start, q_end])
    elif profile == "sine":
        if not b > 0:
            raise PlanningError(f"sine frequency {b!r} must be > 0 Hz")
        lo_q = nearest_equilibrium(ws_q, ws_stable, center - abs(a))
        hi_q = nearest_equilibrium(ws_q, ws_stable, center + abs(a))
        # The station swings between the qx of the extreme equilibria, from the
        # centre equilibrium nearest their midpoint, in the direction that makes
        # α start towards center + a.
        q_start = equilibrium_at(p, ws_q, ws_stable, center, near_qx=0.5 * (lo_q[0] + hi_q[0]))
        q_end = q_start
        amp_x = float(np.sign(a) * 0.5 * (hi_q[0] - lo_q[0]))
        kind, x0, x1, freq = 1, float(q_start[0]), amp_x, float(b)
        lo, hi = x0 - abs(amp_x), x0 + abs(amp_x)
        pinned = q_start[None]
    else:
        raise PlanningError(f"unknown profile {profile!r}; allowed: quintic, sine")
    if hi - lo < 1e-6:
        raise PlanningError(f"the requested move spans only {(hi - lo) * 1e6:.2f} um of qx; the band "
                            "parametrization walks qx and cannot plan it (use the paper parametrization)")
    follow = _alpha_sine_band(p, ws_q, ws_u, a, center, lo, hi) if profile == "sine" else None
    if follow is not None:  # the centreline's α follows the requested sine, from its exact centre point
        band, q_start = follow
        q_end, pinned = q_start, q_start[None]
        kind, x0, x1 = SINE_IN_ALPHA, float(center), float(a)
    else:
        band = fit_band(p, ws_q, ws_u, lo, hi)
    pins = pin_band(band, pinned, width=min(PIN_WIDTH, (hi - lo) / 4))
    if len(pinned) == 1:  # pad to two pins: the second one far away, with zero weight
        pins = Pins(jnp.concatenate([pins.stations, pins.stations + 1.0]),
                    jnp.concatenate([pins.weights, jnp.zeros_like(pins.weights)]), pins.width)
    f = lambda v: jnp.asarray(v, float)  # noqa: E731
    spec = TaskSpec(band, pins, jnp.asarray(kind), f(x0), f(x1), f(freq), f(duration), f(q_start[0]), f(0.0),
                    jnp.asarray(q_end))
    xd0 = _station_rate(spec)
    return spec._replace(qxd0=xd0)


def _alpha_sine_band(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, amp: float, center: float, lo: float,
                     hi: float) -> tuple[Band, np.ndarray] | None:
    """A band whose centreline's α is monotone in x and spans ``center ± |amp|`` [rad], and its centre point
    at α = center (an exact equilibrium, f64[3]; its qx is the station there); None if the stations ``lo .. hi``
    [m], widened on both sides by max(span/2, 1 mm), max(span, 2 mm) or span/4 (tried in that order),
    hold no such band (then the sine is planned in qx)."""
    span = hi - lo
    for pad in (max(0.5 * span, 1e-3), max(span, 2e-3), 0.25 * span):
        try:
            band = fit_band(p, ws_q, ws_u, lo - pad, hi + pad)
        except PlanningError:
            continue
        xs = np.linspace(float(band.lo), float(band.hi), 801)
        al = np.asarray(_centre_alphas(band, jnp.asarray(xs)))
        steps = np.diff(al)
        if not (np.all(steps > 0) or np.all(steps < 0)):
            continue
        if not (al.min() < center - abs(amp) and center + abs(amp) < al.max()):
            continue
        order = np.argsort(al)
        x_c = station_of_alpha(band, jnp.asarray(center), jnp.asarray(np.interp(center, al[order], xs[order])))
        return band, np.asarray(band_centre(band, x_c))
    return None


_centre_alphas = exported(lambda band, xs: centre_alpha(band, xs)[0], name="tasks.centre_alphas")
_station_rate = exported(lambda spec: derivatives(lambda t: station(spec, t), jnp.array(0.0))[1],
                         name="tasks.station_rate")
"""The planned station's rate ẋ(0) [m/s] of a task (one program, not one per operation)."""


PROGRAMS = Programs(maxsize=4)
"""The tracking check's built programs, one per time step dt (each ``exported``: one program per shape)."""


def _closed_loop(p, gains, q0, qd0, ref, dt):
    """The PFL closed loop, compiled once per (shapes, dt) and reused across tasks."""
    from .. import simulate

    dt = float(dt)
    run = PROGRAMS.get(("closed_loop", dt), lambda: exported(functools.partial(simulate.closed_loop, dt=dt),
                                                             name="tasks.closed_loop", static=(dt,)))
    return run(p, gains, q0, qd0, ref)


def track(p: Params, pl: Plan, dt: float):
    """PFL closed loop (saturation on) from the plan's start; returns (rollout, max err, RMS err, u in U)."""
    q, qd = np.asarray(pl.q), np.asarray(pl.qd)  # host copies: no eager device operation per index
    cl = _closed_loop(p, control.Gains(), q[0], qd[0], pl.ref, dt)
    return (cl, *tracking_errors(pl, cl, p.u_max))


def tracked(r: TaskResult, track_tol: float) -> bool:
    """The saturated closed loop of a result stayed within ``track_tol`` [m, rad] of its plan, its input in U."""
    return r.tracking_max < track_tol and bool(r.closed_loop_u_ok)


def tracking_errors(pl: Plan, cl, u_max: float) -> tuple[float, float, bool]:
    """``(max, RMS of |q − q_planned|, u in [0, u_max] at every step)`` of a closed-loop rollout ``cl``
    (``simulate.Rollout``) of the plan ``pl``, on the host; a non-finite rollout gives ``(inf, inf, False)``."""
    err = np.abs(np.asarray(cl.q) - np.asarray(pl.q))
    finite = bool(np.isfinite(err).all())
    u = np.asarray(cl.u)
    return (float(err.max()) if finite else float("inf"),
            float(np.sqrt(np.mean(err**2))) if finite else float("inf"),
            bool(finite and (u >= 0).all() and (u <= u_max).all()))
