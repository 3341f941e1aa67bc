"""The input-space planner's residuals: arrival at rest, α overshoot and monotonicity, or the sine."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ...model import Array, Params
from ...simulate import Rollout
from ._parametrization import (
    _Q_SCALE,
    _V_SCALE,
    REST_TO_REST,
    TRACK_SCALE,
    InputSpaceConfig,
    Task,
    alpha_reference,
    rollout,
    rollout_sensitivity,
    samples,
)


def backwards_deg(alpha: Array, direction: Array) -> Array:
    """How far α [rad], f64[N], moves against ``direction`` (±1) in total [deg]."""
    return jnp.degrees(jnp.sum(jax.nn.relu(-direction * jnp.diff(alpha))))


def end_error(task: Task, q: Array, qd: Array) -> Array:
    """Final-state error ``[q(T) − q_end, q̇(T)]`` [m, m, rad, m/s, m/s, rad/s], f64[6]."""
    return jnp.concatenate([q - task.q_end, qd])


def end_tolerance(cfg: "InputSpaceConfig") -> Array:
    """The arrival tolerances on ``end_error``, f64[6]."""
    return jnp.concatenate([jnp.asarray(cfg.end_tol_q), jnp.asarray(cfg.end_tol_v)])


class LossAux(NamedTuple):
    """Diagnostics of one loss evaluation: the terms (``settle`` is the α tracking term of a
    sine), the final-state error, α's total backwards motion [deg], a sine's largest
    ``|α − α_ref|`` [deg], and success (a sine: within ``track_stop · track_tol_deg``, where the
    optimiser stops)."""

    settle: Array
    overshoot: Array
    monotone: Array
    end_error: Array
    backwards_deg: Array
    track_deg: Array
    success: Array


def residuals(p: Params, task: Task, theta: Array, cfg: InputSpaceConfig, steps: int) -> tuple[Array, LossAux]:
    """The loss as a sum of squares, ``loss = |r|²`` (module docstring), and its diagnostics.

    ``r`` stacks the scaled settle errors (weighted so that their squares average over the
    window), the α overshoot and backwards motion per sample, and ``√w_reg θ``.
    """
    return rollout_residuals(task, theta, cfg, rollout(p, task, theta, cfg, steps))


def rollout_residuals(task: Task, theta: Array, cfg: InputSpaceConfig, r: Rollout) -> tuple[Array, LossAux]:
    """``residuals`` of a given rollout ``r`` of θ.

    Args:
        task, theta, cfg: as ``residuals``.
        r: the rollout on N samples evenly spaced over ``[0, T]``, the first at 0 and the last at T
            (the arrival is judged on the last; the per-sample terms are weighted by ``1/√N``).

    Returns:
        ``(r, aux)`` as ``residuals``: the residual vector f64[M] and its ``LossAux``.
    """
    n = r.t.shape[0]
    rest = (task.kind == REST_TO_REST).astype(float)
    w = (r.t >= (1.0 - cfg.settle) * task.duration).astype(float)
    err = jnp.concatenate([(r.q - task.q_end) / _Q_SCALE, r.qd / _V_SCALE], axis=1)
    settle_r = rest * err * jnp.sqrt(w / jnp.sum(w))[:, None]
    sgn = jnp.sign(task.q_end[2] - task.q_start[2])
    over = rest * jax.nn.relu(sgn * (r.q[:, 2] - task.q_end[2]))
    over_r = over / (jnp.radians(0.1) * jnp.sqrt(n))
    mono_r = rest * jax.nn.relu(-sgn * r.qd[:, 2]) / (0.01 * jnp.sqrt(n))
    track = (1.0 - rest) * (r.q[:, 2] - alpha_reference(task, r.t))
    track_r = track / (TRACK_SCALE * jnp.sqrt(n))
    end = end_error(task, r.q[-1], r.qd[-1])
    end_r = rest * end / end_tolerance(cfg)
    res = jnp.concatenate([settle_r.ravel(), jnp.sqrt(cfg.w_overshoot) * over_r,
                           jnp.sqrt(cfg.w_monotone) * mono_r, track_r, jnp.sqrt(cfg.w_end) * end_r,
                           jnp.sqrt(cfg.w_reg) * theta.ravel()])
    back = backwards_deg(r.q[:, 2], sgn)
    arrived_ok = (jnp.all(jnp.abs(end) <= end_tolerance(cfg)) & (jnp.max(over) <= jnp.radians(cfg.overshoot_tol_deg))
                  & (back <= cfg.backwards_tol_deg))
    tracked_ok = jnp.max(jnp.abs(track)) <= jnp.radians(cfg.track_stop * cfg.track_tol_deg)
    ok = jnp.where(rest > 0, arrived_ok, tracked_ok) & jnp.all(jnp.isfinite(res))
    aux = LossAux(jnp.sum(settle_r**2) + jnp.sum(track_r**2), jnp.sum(over_r**2), jnp.sum(mono_r**2), end, back,
                  jnp.degrees(jnp.max(jnp.abs(track))), ok)
    return res, aux


def residuals_jacobian(p: Params, task: Task, theta: Array, cfg: InputSpaceConfig,
                       steps: int) -> tuple[Array, tuple[Array, LossAux]]:
    """The Jacobian of ``residuals`` in θ, with the residuals: ``jax.jacfwd(residuals)``'s result to
    round-off, at a fraction of its cost (the states' sensitivity from ``rollout_sensitivity``, then
    one tangent per coefficient through the cheap residual terms and the inputs).

    Returns:
        ``(J, (r, aux))``: J f64[M, 2, K] (``r``'s M by θ's shape), and ``residuals``' result.
    """
    r0, S = rollout_sensitivity(p, task, theta, cfg, steps)
    xs, t = jnp.concatenate([r0.q, r0.qd], axis=1), r0.t

    def res(x, th):
        r = samples(p, task, th, cfg, jnp.concatenate([x, t[:, None]], axis=1))
        return rollout_residuals(task, th, cfg, r)[0]

    basis = jnp.eye(theta.size).reshape(theta.size, *theta.shape)
    dr = jax.vmap(lambda dx, dth: jax.jvp(res, (xs, theta), (dx, dth))[1])(
        jnp.moveaxis(S.reshape(S.shape[0], 6, theta.size), 2, 0), basis)
    out = rollout_residuals(task, theta, cfg, r0)
    return jnp.moveaxis(dr, 0, 1).reshape(dr.shape[1], *theta.shape), out


def loss(p: Params, task: Task, theta: Array, cfg: InputSpaceConfig, steps: int) -> tuple[Array, LossAux]:
    """The input-space planner's loss ``|residuals|²`` and its diagnostics."""
    res, aux = residuals(p, task, theta, cfg, steps)
    return jnp.sum(res**2), aux
