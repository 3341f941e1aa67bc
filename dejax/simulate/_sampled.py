"""Sampled-data execution: a digital controller at its own rate on a finely integrated plant.

At every control instant ``t_k = k T`` (``T = 1/f_c``) the controller measures the plant,

    y_k = q(t_k) + n_k,   n_k ~ N(0, diag(σ²))   (seeded ``jax.random``),

estimates the state ``x̂_k`` from the measurements, evaluates its law once and holds the
clipped input over ``[t_k, t_k+1)`` (zero-order hold). In between, the plant (its own
``Params``, which may differ from the law's) is integrated by RK4 in ``n`` equal substeps of
at most ``plant_dt`` (default 1e-4 s: the backbone's axial mode, ≈ 142 Hz, then has
ω·dt ≈ 0.09, where RK4's per-step amplitude error (ω·dt)⁶/144 is ≈ 3e-9).

Optional amplifier lag: the high-voltage amplifier delivers ``u_a`` with
``τ u̇_a = u_cmd − u_a``, integrated exactly per substep (the plant sees its mean over the
substep). Since ``u_a`` is a convex combination of inputs in U, it stays in U.

State estimators (``SampledConfig.estimator``):

* ``"kalman"`` (default): the time-varying Kalman filter of a ``control.GainSchedule``,
  on the nominal ZOH linearisation about the plan (see ``control._tvlqr``). It gives the
  velocity from the model and the measured positions, with far less noise than a difference.
* ``"difference"``: ``q̂ = y``, velocity by a first-order low-pass filtered backward difference,
  ``v̂_k = v̂_{k-1} + β ((y_k − y_{k-1})/T − v̂_{k-1})``, ``β = 1 − exp(−2π f_v T)``: model-free,
  as a lab without a model would do.
* ``"exact"``: the true state (no estimator, noise ignored), for comparisons with the continuous loop.

Everything is a pure function of pytrees: it jits, and vmaps over plant parameters and
noise keys (``robustness`` does both).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import control, model
from ..control._tvlqr import (
    PLANT_DT,
    GainSchedule,
    PlanSamples,
    RateError,
    reference_at_rate,
    substeps,
)
from ..model import Array, Params
from ._rollout import plant_step

ESTIMATORS = ("kalman", "difference", "exact")


class ConfigError(ValueError):
    """A sampled-execution setting outside its allowed values."""


@dataclasses.dataclass(frozen=True)
class SampledConfig:
    """How the digital controller meets the plant.

    Attributes:
        rate_hz: controller rate f_c [Hz] (static).
        plant_dt: largest plant RK4 step [s] (static).
        estimator: ``"kalman"``, ``"difference"`` or ``"exact"`` (static; module docstring).
        velocity_cutoff_hz: cutoff f_v of the ``"difference"`` estimator's filter [Hz] (static).
        amplifier_tau: time constant τ of the amplifier lag [s]; 0 for none (static).
        noise_std: measurement noise standard deviation on ``[qx, qy, α]`` [m, m, rad], f64[3].
    """

    rate_hz: float = 1000.0
    plant_dt: float = PLANT_DT
    estimator: str = "kalman"
    velocity_cutoff_hz: float = 50.0
    amplifier_tau: float = 0.0
    noise_std: Array | tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        if self.estimator not in ESTIMATORS:
            raise ConfigError(f"estimator {self.estimator!r} is unknown; allowed: {', '.join(ESTIMATORS)}")
        for name in ("rate_hz", "plant_dt", "velocity_cutoff_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0 and v < float("inf")):
                raise ConfigError(f"{name} = {v!r} must be a finite number > 0")
        if not (isinstance(self.amplifier_tau, (int, float)) and 0 <= self.amplifier_tau < float("inf")):
            raise ConfigError(f"amplifier_tau = {self.amplifier_tau!r} s must be a finite number >= 0")


jax.tree_util.register_dataclass(
    SampledConfig, data_fields=["noise_std"],
    meta_fields=["rate_hz", "plant_dt", "estimator", "velocity_cutoff_hz", "amplifier_tau"])


@dataclasses.dataclass(frozen=True)
class SampledPFL:
    """The paper's PFL law, eq. (3), as a digital controller on the control instants.

    Attributes:
        params: the law's (nominal) model.
        gains: PD gains of eq. (3).
        ref: ``(za*, ża*, z̈a*)`` at the control instants, fields f64[N, 2].
    """

    params: Params
    gains: control.Gains
    ref: control.Reference

    def law(self, k: Array, xhat: Array, s: Array, dhat: Array | None = None) -> Array:
        r = control.Reference(*(a[k] for a in self.ref))
        return control.pfl_input(self.params, self.gains, xhat[:3], xhat[3:], r, saturation=False)

    def update(self, k: Array, xhat: Array, s: Array) -> Array:
        return s

    @property
    def u_max(self) -> Array:
        return self.params.u_max

    @property
    def instants(self) -> int:
        """The control instants N its reference covers."""
        return int(self.ref.za.shape[0])


jax.tree_util.register_dataclass(SampledPFL, data_fields=["params", "gains", "ref"], meta_fields=[])


@dataclasses.dataclass(frozen=True)
class SampledTVLQR:
    """A ``control.GainSchedule`` as a digital controller, with its model's geometry for ``l_DE``.

    Attributes:
        params: the law's (nominal) model (only its geometry enters, through ``l_DE``).
        schedule: the gain schedule.
    """

    params: Params
    schedule: GainSchedule

    def law(self, k: Array, xhat: Array, s: Array, dhat: Array | None = None) -> Array:
        return self.schedule.law(k, xhat, s, dhat)

    def update(self, k: Array, xhat: Array, s: Array) -> Array:
        err = self.schedule.l_ref[k] - model.actuator_lengths(self.params, xhat[:3])
        return s + self.schedule.period * err

    @property
    def u_max(self) -> Array:
        return self.schedule.u_max

    @property
    def instants(self) -> int:
        """The control instants N its schedule covers."""
        return int(self.schedule.t.shape[0])


jax.tree_util.register_dataclass(SampledTVLQR, data_fields=["params", "schedule"], meta_fields=[])


class SampledRollout(NamedTuple):
    """A sampled closed loop on the ``N`` control instants.

    Attributes:
        t: control instants [s], f64[N].
        q, qd: true plant state at ``t_k``, f64[N, 3] each.
        xhat: the controller's state estimate at ``t_k``, f64[N-1, 6].
        u: input commanded (clipped to U) and held over ``[t_k, t_k+1)`` [N], f64[N-1, 2].
        u_law: the law before clipping [N], f64[N-1, 2].
    """

    t: Array
    q: Array
    qd: Array
    xhat: Array
    u: Array
    u_law: Array


def pfl_reference(params: Params, plan: PlanSamples, rate_hz: float, hold_s: float = 0.0) -> control.Reference:
    """The plan's ``(za*, ża*, z̈a*)`` at the control instants (and ``hold_s`` of hold at its end).

    ``za* = l_DE(q)``, ``ża* = J q̇``, ``z̈a* = J q̈ + J̇ q̇`` from the plan's own samples.

    Raises:
        RateError: a bad rate for the plan (``control.control_grid``).
    """
    _, x_ref, _ = reference_at_rate(plan, rate_hz, hold_s)
    stride = round(1.0 / (rate_hz * float(plan.t[1] - plan.t[0])))
    qdd = np.asarray(plan.qdd)[::stride]
    qdd = np.concatenate([qdd, np.zeros((x_ref.shape[0] - qdd.shape[0], 3))])[: x_ref.shape[0]]
    return control.Reference(*_actuated_reference(params, x_ref, qdd))


@jax.jit
def _actuated_reference(params: Params, x: Array, qdd: Array) -> tuple[Array, Array, Array]:
    """``(za*, ża*, z̈a*)`` f64[N, 2] each of the states ``x`` f64[N, 6] and accelerations ``qdd`` f64[N, 3]
    (one program per shape)."""
    def one(q, qd, a):
        J = model.actuation_jacobian(params, q)
        zd, jd = jax.jvp(lambda qq: model.actuation_jacobian(params, qq) @ qd, (q,), (qd,))
        return model.actuator_lengths(params, q), zd, J @ a + jd

    return jax.vmap(one)(x[:, :3], x[:, 3:], qdd)


def sampled_pfl(params: Params, plan: PlanSamples, *, rate_hz: float = 1000.0, gains: control.Gains | None = None,
                hold_s: float = 0.0) -> SampledPFL:
    """The paper's PFL law as a digital controller tracking a plan at ``rate_hz`` (gains default: KP=100, KD=10).

    Raises:
        RateError: a bad rate for the plan.
    """
    return SampledPFL(params, gains or control.Gains(), pfl_reference(params, plan, rate_hz, hold_s))


def sampled_closed_loop(plant: Params, controller, x0: Array, *, config: SampledConfig = SampledConfig(),
                        key: Array | None = None, estimator: GainSchedule | None = None,
                        xhat0: Array | None = None) -> SampledRollout:
    """Run a digital controller on the plant (module docstring).

    Args:
        plant: the true plant's parameters (may be batched under ``vmap``).
        controller: a ``SampledPFL`` or ``SampledTVLQR`` with ``N`` control instants; it runs
            ``N − 1`` periods at ``config.rate_hz``.
        x0: true initial state ``[q, q̇]``, f64[6].
        config: rate, plant step, estimator, amplifier lag and noise.
        key: ``jax.random`` key of the measurement noise; None for none.
        estimator: the schedule whose Kalman filter estimates the state (``"kalman"``); defaults to
            the controller's own schedule for a ``SampledTVLQR``.
        xhat0: the estimator's initial state, f64[6]; defaults to the schedule's ``x_ref[0]``
            (``"kalman"``) or ``x0`` (``"difference"``).

    Returns:
        A ``SampledRollout``.

    Raises:
        ConfigError: ``"kalman"`` without a schedule, or a controller of another rate.
    """
    if estimator is None and isinstance(controller, SampledTVLQR):
        estimator = controller.schedule
    if config.estimator == "kalman" and estimator is None:
        raise ConfigError("estimator 'kalman' needs a GainSchedule (pass estimator=...); "
                          "or use 'difference' or 'exact'")
    for sched in (estimator, getattr(controller, "schedule", None)):
        if sched is not None and abs(sched.rate_hz - config.rate_hz) > 1e-9 * config.rate_hz:
            raise ConfigError(f"the gain schedule is for {sched.rate_hz:g} Hz, the execution for "
                              f"{config.rate_hz:g} Hz; design it at the execution's rate")
    n = controller.instants
    period = 1.0 / config.rate_hz
    n_sub = substeps(config.rate_hz, config.plant_dt)
    h = period / n_sub
    tau = float(config.amplifier_tau)
    lag = tau > 0.0
    decay = jnp.exp(-h / tau) if lag else 0.0
    mean_w = tau / h * (1.0 - decay) if lag else 0.0
    noise_std = jnp.asarray(config.noise_std, float)
    noise = (jnp.zeros((n, 3)) if key is None else noise_std * jax.random.normal(key, (n, 3)))
    beta = 1.0 - jnp.exp(-2.0 * jnp.pi * config.velocity_cutoff_hz * period)
    x0 = jnp.asarray(x0, float)
    if xhat0 is None:
        xhat0 = estimator.x_ref[0] if config.estimator == "kalman" else x0
    u_max = controller.u_max

    def substep(carry, _):
        x, ua, u = carry
        if lag:
            held = u + (ua - u) * mean_w
            ua = u + (ua - u) * decay
        else:
            held = ua = u
        return (plant_step(plant, x, held, h), ua, u), None

    def step(carry, inp):
        x, ua, xpred, dpred, s, yprev, vprev = carry
        k, nk = inp
        y = x[:3] + nk
        if config.estimator == "kalman":
            xhat = xpred + estimator.L[k] @ (y - xpred[:3])
            dhat = dpred + estimator.Ld[k] @ (y - xpred[:3])
            v = vprev
        elif config.estimator == "difference":
            v = jnp.where(k == 0, vprev, vprev + beta * ((y - yprev) / period - vprev))
            xhat, dhat = jnp.concatenate([y, v]), dpred
        else:
            xhat, v, dhat = x, vprev, dpred
        w = controller.law(k, xhat, s, dhat)
        u = jnp.clip(w, 0.0, u_max)
        s_next = controller.update(k, xhat, s)
        (x_next, ua, _), _ = jax.lax.scan(substep, (x, ua, u), None, length=n_sub)
        if config.estimator == "kalman":
            xpred = (estimator.x_pred[k] + estimator.A[k] @ (xhat - estimator.x_ref[k])
                     + estimator.B[k] @ (u + dhat - estimator.u_ff[k]))
        return (x_next, ua, xpred, dhat, s_next, y, v), (x, xhat, u, w)

    u0 = jnp.clip(controller.law(0, xhat0, jnp.zeros(2)), 0.0, u_max)  # the amplifier starts settled
    init = (x0, u0, xhat0, jnp.zeros(2), jnp.zeros(2), x0[:3] + noise[0], xhat0[3:])
    # checkpoint: reverse mode (robust feed-forward tuning) recomputes each period's substeps
    (xN, *_), (xs, xh, us, ws) = jax.lax.scan(jax.checkpoint(step), init, (jnp.arange(n - 1), noise[:-1]))
    xs = jnp.concatenate([xs, xN[None]])
    return SampledRollout(jnp.arange(n) * period, xs[:, :3], xs[:, 3:], xh, us, ws)


__all__ = [
    "ESTIMATORS",
    "ConfigError",
    "PlanSamples",
    "RateError",
    "SampledConfig",
    "SampledPFL",
    "SampledRollout",
    "SampledTVLQR",
    "pfl_reference",
    "sampled_closed_loop",
    "sampled_pfl",
]
