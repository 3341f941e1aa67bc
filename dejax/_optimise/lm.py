"""Levenberg–Marquardt's step and damping schedule, shared by ``planning.refinement`` and ``planning.input_space``."""

from __future__ import annotations

from typing import Callable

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
    return _damped(jm, lam)(r)


def _damped(jm: np.ndarray, lam: float) -> Callable[[np.ndarray], np.ndarray]:
    """``rhs ↦ −(JᵀJ + λ D)⁻¹ Jᵀ rhs`` (``step``'s system, for one or more right-hand sides f64[M]); NaN
    where the Jacobian or the right-hand side overflows."""
    with np.errstate(over="ignore", invalid="ignore"):
        h = jm.T @ jm
    if not np.isfinite(h).all():
        return lambda rhs: np.full(jm.shape[1], np.nan)
    d = np.diag(h) + 1e-12 * max(float(np.max(np.diag(h))), 1e-300)
    a = h + lam * np.diag(d)

    def solve(rhs):
        with np.errstate(over="ignore", invalid="ignore"):
            g = jm.T @ rhs
        return np.linalg.solve(a, -g) if np.isfinite(g).all() else np.full(jm.shape[1], np.nan)
    return solve


ACCEL_H = 0.1
"""Geodesic acceleration: the finite-difference step along the velocity, as a fraction of it."""

ACCEL_RATIO = 0.75
"""Geodesic acceleration: a trial whose acceleration is larger than this fraction of its velocity
(``2|a| / |v|`` in the D-norm) is rejected before it is evaluated."""


def acceleration(jm: np.ndarray, r: np.ndarray, solve: Callable, v: np.ndarray,
                 r_h: np.ndarray) -> tuple[np.ndarray, bool]:
    """The LM step with geodesic acceleration (Transtrum & Sethna, "Improvements to the
    Levenberg–Marquardt algorithm for nonlinear least-squares minimization", 2012): from the
    velocity ``v`` (the plain step) and the residuals ``r_h = r(θ + h v)``, the residuals' second
    directional derivative ``r_vv ≈ (2/h) ((r_h − r)/h − J v)``, the acceleration ``a`` from the same
    damped system with ``r_vv`` for ``r``, and the step ``v + a/2``. Along a long curved valley of
    the loss it follows the valley where the plain step leaves it.

    Args:
        jm, r: the Jacobian f64[M, N] and the residuals f64[M] at θ.
        solve: the damped system's solver (``rhs ↦ −(JᵀJ + λ D)⁻¹ Jᵀ rhs``, ``_damped``).
        v: the plain step, f64[N].
        r_h: the residuals at ``θ + ACCEL_H · v``, f64[M].

    Returns:
        ``(step, ok)``: ``v + a/2``, and whether ``2|a| ≤ ACCEL_RATIO |v|`` in the D-norm (else the
        trial is to be rejected unevaluated).
    """
    with np.errstate(over="ignore", invalid="ignore"):
        rvv = (2.0 / ACCEL_H) * ((np.asarray(r_h) - r) / ACCEL_H - jm @ v)
    a = solve(rvv)
    if not np.isfinite(a).all():
        return v, False
    d = np.sqrt(np.einsum("ij,ij->j", jm, jm))
    return v + 0.5 * a, bool(2.0 * np.linalg.norm(d * a) <= ACCEL_RATIO * np.linalg.norm(d * v))


def accepted(lam: float) -> float:
    """The damping after an accepted step."""
    return max(lam * ACCEPT_FACTOR, LAMBDA_MIN)


def rejected(lam: float) -> float:
    """The damping after a rejected step."""
    return lam * REJECT_FACTOR


def run(theta: np.ndarray, todo: np.ndarray, jacobian: Callable, evaluate: Callable, it0: int, max_iter: int,
        record: Callable, progress: Callable | None = None,
        residuals: Callable | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Levenberg–Marquardt trial steps ``it0 + 1 … max_iter`` for the tasks ``todo`` of a batch.

    Each task keeps its own damping and Jacobian, and stops at its first accepted step that
    succeeds, or stalls: its damping grows past ``LAMBDA_MAX``, or its Jacobian or residual
    overflows (a diverged rollout).

    Args:
        theta: start points, f64[B, ...].
        todo: the tasks to run, bool[B].
        jacobian: ``(ks, θ[ks]) ↦ (∂r/∂θ f64[n, M, ...], (r f64[n, M], aux))`` for the tasks ks
            (``jax.jacfwd`` of ``θ ↦ (r, (r, aux))``, vmapped).
        evaluate: ``(ks, trial θ[ks]) ↦ (|r|² f64[n], aux)``, with ``aux.success`` bool[n].
        it0, max_iter: the trial steps are numbered ``it0 + 1 … max_iter``.
        record: ``record(ks, it, accepted bool[n], loss f64[n], aux, trial θ[ks])``, called on every
            evaluated trial.
        progress: ``progress(it, success)`` after each trial step, if given.
        residuals: ``(ks, θ[ks]) ↦ r f64[n, M]``; if given, every trial step has geodesic
            acceleration (``accelerated``: one more residual evaluation per trial), and a trial
            whose acceleration is too large is rejected without being evaluated (or recorded).

    Returns:
        ``(θ, success bool[B], stop int[B])``: each task's last accepted iterate (its start
        point if none), whether it succeeded, and the trial step it stopped at (``max_iter`` if
        it ran out; ``it0`` for a task not run, or stalled before its first trial).
    """
    theta = np.array(theta, float)
    b = len(todo)
    lam = np.full(b, LAMBDA0)
    running = np.array(todo, bool)
    success = np.zeros(b, bool)
    stop = np.where(running, max_iter, it0)
    jac: dict[int, tuple[np.ndarray, np.ndarray, float]] = {}  # task → (J, r, |r|²) at its θ
    for it in range(it0 + 1, max_iter + 1):
        ks = np.nonzero(running)[0]
        need = np.array([k for k in ks if k not in jac], int)
        if len(need):
            j, (r, _) = jacobian(need, theta[need])
            for n, k in enumerate(need):
                with np.errstate(over="ignore", invalid="ignore"):
                    jac[k] = (np.asarray(j[n]).reshape(r.shape[1], -1), np.asarray(r[n]), float(r[n] @ r[n]))
        trial, fits = theta.copy(), np.ones(b, bool)
        steps = _trial_steps(ks, jac, lam, theta, residuals)
        for k in ks:
            dx, fits[k] = steps[k]
            if np.isfinite(dx).all():
                trial[k] = theta[k] + dx.reshape(theta[k].shape)
            else:  # nothing finite to step from: stalled before this trial
                running[k], stop[k] = False, it - 1
        ks = ks[running[ks]]
        if not len(ks):
            break
        for k in ks[~fits[ks]]:  # an acceleration too large for its velocity: rejected unevaluated
            lam[k] = rejected(lam[k])
            if lam[k] > LAMBDA_MAX:
                running[k], stop[k] = False, it
        ks = ks[fits[ks]]
        if len(ks):
            val, aux = evaluate(ks, trial[ks])
            val, succ = np.asarray(val), np.asarray(aux.success, bool)
            acc = np.isfinite(val) & (val < np.array([jac[k][2] for k in ks]))
            record(ks, it, acc, val, aux, trial[ks])
            for m, k in enumerate(ks):
                if acc[m]:
                    theta[k], lam[k] = trial[k], accepted(lam[k])
                    del jac[k]
                    if succ[m]:
                        running[k], success[k], stop[k] = False, True, it
                else:  # rejected: more damping, same Jacobian
                    lam[k] = rejected(lam[k])
                    if lam[k] > LAMBDA_MAX:
                        running[k], stop[k] = False, it
        if progress is not None:
            progress(it, success)
    return theta, success, stop


def _trial_steps(ks: np.ndarray, jac: dict, lam: np.ndarray, theta: np.ndarray,
                 residuals: Callable | None) -> dict[int, tuple[np.ndarray, bool]]:
    """Each running task's trial step and whether it may be evaluated: ``step``, or with ``residuals``
    its ``acceleration`` (the residuals at ``θ + h v`` of all tasks in one call)."""
    out, solvers = {}, {}
    for k in ks:
        jm, rk, f = jac[k]
        if np.isfinite(f):
            solvers[k] = _damped(jm, lam[k])
            out[k] = solvers[k](rk), True
        else:
            out[k] = np.full(jm.shape[1], np.nan), True
    probe = [k for k in ks if np.isfinite(out[k][0]).all()]
    if residuals is None or not probe:
        return out
    at = np.stack([theta[k] + ACCEL_H * out[k][0].reshape(theta[k].shape) for k in probe])
    for k, r_h in zip(probe, np.asarray(residuals(np.array(probe), at))):
        jm, rk, _ = jac[k]
        out[k] = acceleration(jm, rk, solvers[k], out[k][0], r_h)
    return out
