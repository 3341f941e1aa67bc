"""A task's end points: the equilibria at the requested angles, solved from the statics.

A workspace stores equilibria on a grid, so the one nearest a requested α is
up to half a grid step away from it. The planners start (and end) instead at
an equilibrium whose α is the requested one to round-off: the workspace's
nearest equilibrium is only the starting guess.

At a fixed α the equilibria with u ∈ ℝ² form a curve in (qx, qy), the zero set
of the unactuated balance ``F(q) = J0ᵀ(G_b + G_g)`` (``_band.unactuated_balance``);
the holding input is then ``u = static_input(q)``. ``equilibrium_at`` takes the
point of that curve nearest the guess (minimum-norm Newton steps in metres).
Where its input leaves U it walks along the curve to the point whose input
touches the violated bound instead (Newton on ``F = 0, u_i = bound``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .. import model
from .._optimise.exported import exported
from ..model import Array, Params
from ._band import unactuated_balance
from ._common import PlanningError

ALPHA_TOL_DEG = 1.0
"""Largest allowed gap [deg] between a requested angle and the workspace's nearest equilibrium
(the guess that ``equilibrium_at`` starts from)."""

NEWTON_ITERATIONS = 20
"""Newton steps of either solve (quadratic convergence from an equilibrium ≤ ``ALPHA_TOL_DEG`` away)."""

STATIC_TOL = 1e-10
"""Largest relative static residual ``|G − Jᵀu| / force_scale`` of an accepted end point."""


def nearest_equilibrium(ws_q: np.ndarray, ws_stable: np.ndarray, alpha: float,
                        tol_deg: float = ALPHA_TOL_DEG, near_qx: float | None = None) -> np.ndarray:
    """The workspace equilibrium nearest in α (stable ones preferred), f64[3].

    With ``near_qx`` [m]: of the equilibria within ``tol_deg`` of α, the one
    nearest to that qx (α = 0, say, is reached at three places on the band).

    Raises:
        PlanningError: when no equilibrium lies within ``tol_deg`` of α.
    """
    gap = np.abs(ws_q[:, 2] - alpha)
    if near_qx is not None and (gap <= np.radians(tol_deg)).any():
        idx = np.nonzero(gap <= np.radians(tol_deg))[0]
        return ws_q[idx[np.argmin(np.abs(ws_q[idx, 0] - near_qx))]]
    for mask in (ws_stable.astype(bool), np.ones(len(ws_q), bool)):
        if mask.any() and gap[mask].min() <= np.radians(tol_deg):
            k = np.nonzero(mask)[0][np.argmin(gap[mask])]
            return ws_q[k]
    lo, hi = np.degrees(ws_q[:, 2].min()), np.degrees(ws_q[:, 2].max())
    raise PlanningError(f"no equilibrium within {tol_deg} deg of alpha={np.degrees(alpha):.3f} deg in the "
                        f"workspace (its equilibria, all with u in U, span {lo:.2f} .. {hi:.2f} deg; the nearest is "
                        f"{np.degrees(gap.min()):.3f} deg away); compute the workspace on a finer grid or with "
                        "refinement levels ('dejax workspace --levels 2', levels=2)")


def _on_slice(p: Params, alpha: Array, q_guess: Array) -> Array:
    """The point of ``F(qx, qy, α) = 0`` at fixed α reached from ``q_guess`` by minimum-norm Newton steps."""
    def step(v, _):
        f, g = jax.value_and_grad(lambda w: unactuated_balance(p, jnp.stack([w[0], w[1], alpha])))(v)
        return v - f * g / (g @ g), None

    v, _ = jax.lax.scan(step, q_guess[:2], None, length=NEWTON_ITERATIONS)
    return jnp.stack([v[0], v[1], alpha])


def _on_slice_at_bound(p: Params, alpha: Array, q_guess: Array, index: Array, bound: Array) -> Array:
    """The point of the fixed-α slice whose static input ``u[index]`` equals ``bound`` [N] (Newton on
    ``F = 0, u_index = bound`` in (qx, qy), from ``q_guess``)."""
    def residual(w):
        q = jnp.stack([w[0], w[1], alpha])
        return jnp.stack([unactuated_balance(p, q), model.static_input(p, q)[index] - bound])

    def step(v, _):
        return v - jnp.linalg.solve(jax.jacfwd(residual)(v), residual(v)), None

    v, _ = jax.lax.scan(step, q_guess[:2], None, length=NEWTON_ITERATIONS)
    return jnp.stack([v[0], v[1], alpha])


def _qx_on_slice(p: Params, qy: Array, alpha: Array, qx_guess: Array) -> Array:
    """The qx where ``F(qx, qy, α) = 0`` at fixed qy and α, by Newton from ``qx_guess``."""
    def step(x, _):
        f, g = jax.value_and_grad(lambda w: unactuated_balance(p, jnp.stack([w, qy, alpha])))(x)
        return x - f / g, None

    x, _ = jax.lax.scan(step, qx_guess, None, length=NEWTON_ITERATIONS)
    return jnp.stack([x, qy, alpha])


def _checked(p: Params, q: Array) -> tuple[Array, Array, Array]:
    """``(q, static input [N], relative static residual)`` of a solved point."""
    u = model.static_input(p, q)
    return q, u, jnp.linalg.norm(model.static_residual(p, q, u)) / model.force_scale(p, q)


_solve_free = exported(lambda p, a, q: _checked(p, _on_slice(p, a, q)), name="endpoints.free")
_solve_qx = exported(lambda p, qy, a, x: _checked(p, _qx_on_slice(p, qy, a, x)), name="endpoints.qx")
_solve_bound = exported(lambda p, a, q, i, b: _checked(p, _on_slice_at_bound(p, a, q, i, b)), name="endpoints.bound")


def _accepted(p: Params, solved) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(q, u, ok)`` of a ``_checked`` result: ok when q is finite, its relative static residual is at
    most ``STATIC_TOL`` and its input lies in U (to 1e-12 û)."""
    q, u, res = (np.asarray(v) for v in solved)
    slack = 1e-12 * float(p.u_max)
    in_u = bool(np.all(u >= -slack) and np.all(u <= float(p.u_max) + slack))
    return q, u, bool(np.isfinite(q).all() and res <= STATIC_TOL and in_u)


def equilibrium_at(p: Params, ws_q: np.ndarray, ws_stable: np.ndarray, alpha: float, *,
                   near_qx: float | None = None, tol_deg: float = ALPHA_TOL_DEG) -> np.ndarray:
    """The equilibrium at exactly the requested angle, its holding input in U, f64[3].

    Starts from the workspace's nearest equilibrium (``nearest_equilibrium``, with
    ``near_qx`` and ``tol_deg``) and solves the statics at the requested α: the nearest
    point of the fixed-α slice, or, where that point's input leaves U, the point whose
    input meets the bound it crossed.

    Args:
        p: model parameters.
        ws_q, ws_stable: the workspace's equilibria f64[N, 3] and stability flags.
        alpha: the requested angle [rad].
        near_qx, tol_deg: as ``nearest_equilibrium``.

    Returns:
        ``q`` with ``q[2] == alpha``, a static residual ≤ ``STATIC_TOL`` and
        ``0 ≤ static_input(p, q) ≤ û``.

    Raises:
        PlanningError: when no workspace equilibrium lies within ``tol_deg`` of α, or no
            equilibrium with u in U is found at α from it (the message names the workspace's α range).
    """
    guess = nearest_equilibrium(ws_q, ws_stable, alpha, tol_deg, near_qx)
    a = jnp.asarray(alpha, float)
    q, u, ok = _accepted(p, _solve_free(p, a, jnp.asarray(guess)))
    if ok:
        return q
    if np.isfinite(u).all():
        # Walk along the slice to the bound that the nearest point's input crossed.
        i = int(np.argmax(np.maximum(-u, u - float(p.u_max))))
        bound = 0.0 if u[i] < 0 else float(p.u_max)
        q, u, ok = _accepted(p, _solve_bound(p, a, jnp.asarray(guess), jnp.asarray(i), jnp.asarray(bound)))
        if ok:
            return q
    lo, hi = np.degrees(ws_q[:, 2].min()), np.degrees(ws_q[:, 2].max())
    raise PlanningError(f"no equilibrium with u in U found at alpha={np.degrees(alpha):.3f} deg near the workspace's "
                        f"nearest one (alpha={np.degrees(guess[2]):.3f} deg); the workspace's equilibria span "
                        f"{lo:.2f} .. {hi:.2f} deg")


def equilibrium_near(p: Params, alpha: float, q_guess: np.ndarray) -> np.ndarray | None:
    """The point of the fixed-α slice reached from ``q_guess`` by minimum-norm Newton steps.

    Args:
        p: model parameters.
        alpha: the angle [rad]; it replaces ``q_guess``'s.
        q_guess: the starting point [m, m, rad], f64[3].

    Returns:
        The equilibrium [m, m, rad], f64[3], or None when the point reached is not finite, has a
        relative static residual above ``STATIC_TOL`` or an input outside U (to 1e-12 û). Unlike
        ``equilibrium_at`` it does not walk along the slice to a bound of U.
    """
    q, _, ok = _accepted(p, _solve_free(p, jnp.asarray(alpha, float), jnp.asarray(q_guess, float)))
    return q if ok else None


def equilibrium_with(p: Params, qy: float, alpha: float, qx_guess: float) -> np.ndarray:
    """The equilibrium with the given qy [m] and α [rad], its qx solved from ``qx_guess`` [m], f64[3]
    (the paper parametrization's start on its fitted qy(α)).

    Raises:
        PlanningError: when no equilibrium with u in U is found there.
    """
    q, u, ok = _accepted(p, _solve_qx(p, jnp.asarray(qy, float), jnp.asarray(alpha, float),
                                      jnp.asarray(qx_guess, float)))
    if ok:
        return q
    raise PlanningError(f"no equilibrium with u in U at qy={qy * 1e3:.4f} mm, alpha={np.degrees(alpha):.3f} deg "
                        f"near qx={qx_guess * 1e3:.4f} mm (static input {np.round(u, 4).tolist()} N)")
