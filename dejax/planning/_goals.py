"""Each task's own goal, measured against the request as given.

* A sine ``α(t) = C + A sin(2π f t)``: α within ``min(0.25°, 5 % of |A|)`` of the
  requested sine at every sample of the plan.
* A rest-to-rest move from α_start to α_end: the plan starts within
  ``ARRIVAL_TOL_DEG`` of α_start and ends at rest (``|q̇(T)|`` within
  ``REST_TOL``) within ``ARRIVAL_TOL_DEG`` of α_end. The planners start and end
  at the equilibria at exactly the requested angles (``_endpoints.equilibrium_at``);
  the goal line says how far the plan's ends are from the request.

``u ∈ U`` along the plan and the closed-loop tracking are checked beside the
goal (``_dispatch.succeeded``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

SINE_TOL_DEG = 0.25
"""Largest |α − α_requested| [deg] of a sine, at every sample (or ``SINE_TOL_FRACTION`` of |A| if smaller)."""

SINE_TOL_FRACTION = 0.05
"""Largest |α − α_requested| of a sine as a fraction of its amplitude."""

ARRIVAL_TOL_DEG = 0.25
"""Largest distance [deg] of a move's start and end α from the requested angles."""

REST_TOL = (1e-3, 1e-3, 1e-2)
"""At rest: ``|q̇(T)|`` at most this [m/s, m/s, rad/s], elementwise. After T the input is held at
the end equilibrium's, and what motion is left of the (stable, damped) zero dynamics, at about
11 Hz, has an amplitude of at most ``|q̇|/ω``: 15 µm and 0.01°."""


class Goal(NamedTuple):
    """Whether a plan meets its task's goal.

    Attributes:
        met: the goal is met.
        deviation_deg: the largest angle deviation from the request [deg] (a sine: over the plan;
            a move: at its two ends).
        note: one line naming the goal and the measured deviation.
    """

    met: bool
    deviation_deg: float
    note: str


def sine_tolerance_deg(amplitude_deg: float) -> float:
    """``min(SINE_TOL_DEG, SINE_TOL_FRACTION · |A|)`` [deg]."""
    return min(SINE_TOL_DEG, SINE_TOL_FRACTION * abs(float(amplitude_deg)))


def goal(task: tuple, t: np.ndarray, q: np.ndarray, qd: np.ndarray) -> Goal:
    """Measure a plan against its task's goal.

    Args:
        task: ``(profile, a, b, duration, center)`` as the planners take it: a quintic's start and
            end angles [rad], or a sine's amplitude [rad], frequency [Hz] and centre [rad].
        t: the plan's sample times [s], f64[N+1].
        q, qd: the plan's configurations and velocities, f64[N+1, 3].

    Returns:
        A ``Goal``.
    """
    profile, a, b, _, center = task
    t, q, qd = np.asarray(t), np.asarray(q), np.asarray(qd)
    alpha = q[:, 2]
    if not (np.isfinite(q).all() and np.isfinite(qd).all()):
        return Goal(False, float("inf"), "the plan is not finite")
    if profile == "sine":
        ref = center + a * np.sin(2.0 * np.pi * b * t)
        dev = float(np.degrees(np.abs(alpha - ref).max()))
        tol = sine_tolerance_deg(np.degrees(a))
        ok = dev <= tol
        return Goal(ok, dev, f"alpha within {tol:.3g} deg of the requested sine at every sample: {ok} "
                             f"(max |alpha - alpha_requested| = {dev:.3f} deg)")
    d0, d1 = float(np.degrees(abs(alpha[0] - a))), float(np.degrees(abs(alpha[-1] - b)))
    rest = bool(np.all(np.abs(qd[-1]) <= np.asarray(REST_TOL)))
    dev = max(d0, d1)
    ok = dev <= ARRIVAL_TOL_DEG and rest
    s = 10.0 * (t / t[-1])**3 - 15.0 * (t / t[-1])**4 + 6.0 * (t / t[-1])**5
    off_profile = float(np.degrees(np.abs(alpha - (a + (b - a) * s)).max()))
    return Goal(ok, dev, f"from {np.degrees(a):.2f} to {np.degrees(b):.2f} deg at rest within {ARRIVAL_TOL_DEG:g} deg: "
                         f"{ok} (start {d0:.3f} deg, end {d1:.3f} deg from the request, at rest: {rest}; "
                         f"max |alpha - quintic| = {off_profile:.2f} deg)")
