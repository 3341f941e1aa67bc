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


def run(theta: np.ndarray, todo: np.ndarray, jacobian: Callable, evaluate: Callable, it0: int, max_iter: int,
        record: Callable, progress: Callable | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Levenberg–Marquardt trial steps ``it0 + 1 … max_iter`` for the tasks ``todo`` of a batch.

    Each task keeps its own damping and Jacobian, and stops at its first accepted step that
    succeeds, or stalls: its damping grows past ``LAMBDA_MAX``, or its Jacobian or residual
    overflows (a diverged rollout).

    Args:
        theta: start points, f64[B, ...].
        todo: the tasks to run, bool[B].
        jacobian: ``(ks, θ[ks]) ↦ (∂r/∂θ f64[n, M, ...], (r f64[n, M], aux))`` for the tasks ks
            (``jax.jacfwd`` of ``θ ↦ (r, (r, aux))``, vmapped, or any Jacobian equal to it).
        evaluate: ``(ks, trial θ[ks]) ↦ (|r|² f64[n], aux)``, with ``aux.success`` bool[n].
        it0, max_iter: the trial steps are numbered ``it0 + 1 … max_iter``.
        record: ``record(ks, it, accepted bool[n], loss f64[n], aux, trial θ[ks])``, called on every trial.
        progress: ``progress(it, success)`` after each trial step, if given.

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
        trial = theta.copy()
        for k in ks:
            jm, rk, f = jac[k]
            dx = step(jm, rk, lam[k]) if np.isfinite(f) else np.full(jm.shape[1], np.nan)
            if np.isfinite(dx).all():
                trial[k] = theta[k] + dx.reshape(theta[k].shape)
            else:  # nothing finite to step from: stalled before this trial
                running[k], stop[k] = False, it - 1
        ks = ks[running[ks]]
        if not len(ks):
            break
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
