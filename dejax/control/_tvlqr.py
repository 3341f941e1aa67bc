"""A stabilising full-state tracking controller: discrete-time, time-varying LQR (TVLQR).

The controller runs at its own rate ``f_c`` (period ``T = 1/f_c``) and holds its input over
each period (zero-order hold). Its design model is the exact one-period map of the sampled
plant with the nominal parameters,

    x_{k+1} = Φ(x_k, u_k),   x = [q, q̇],

the plant of eq. (1) integrated by RK4 over ``T`` in ``n`` equal substeps of at most
``plant_dt`` with the input held. ``Φ`` is linearised about the plan's samples
``(x_ref[k], u_ff[k])`` by ``jax.jacfwd`` (``A_k = ∂Φ/∂x``, ``B_k = ∂Φ/∂u``: the ZOH
linearisation of the sampled plant, not a discretisation of a continuous linearisation).

Integral action on the DEA lengths: ``s_{k+1} = s_k + T (l_DE(q_ref[k]) − l_DE(q̂_k))``
[m s], linearised as ``s_{k+1} = s_k − T J(q_ref[k]) δq_k``. On the augmented state
``ξ = [x − x_ref, s]`` a backward Riccati recursion (``lax.scan``) gives ``δu_k = −[Kx Ks] ξ_k``,
so the law is

    u_k = clip(u_ff[k] + K[k] (x_ref[k] − x̂_k) + Ki[k] s_k, 0, û),   K = Kx, Ki = −Ks.

Weights by Bryson's rule (``Q = diag(1/tol²)``, ``R = diag(1/(ρ û)²)``): the plant's states are
of very different scales (the axial stiffness is ≈ 1.6e4 N/m against rotational moments of
order 1e-3 N m), so unit weights would be meaningless.

State estimate (``x̂``): a time-varying Kalman filter on the same linearisation, designed
here as well (``L``): measured ``y = q + noise``; predicted
``x̂⁻_{k+1} = x_pred[k] + A_k (x̂_k − x_ref[k]) + B_k (u_k − u_ff[k])`` with
``x_pred[k] = Φ(x_ref[k], u_ff[k])``; corrected ``x̂_k = x̂⁻_k + L_k (y_k − q̂⁻_k)``. A
differentiated measurement would carry the position noise into the velocity amplified by
``1/T`` (at 1 kHz, 0.05° of angle noise is ≈ 1.2 rad/s of velocity noise); the filter uses
the model to get the velocity from the positions and inputs instead. With
``Tolerances.disturbance_std > 0`` it also estimates an input disturbance ``d`` (the plant driven
by ``u + d``, ``d`` a random walk): ``d̂_k = d̂⁻_k + Ld_k (y_k − q̂⁻_k)``, ``d̂⁻_{k+1} = d̂_k``,
``u + d̂`` in the prediction, and the law subtracts ``d̂_k``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import model
from .._optimise.exported import exported
from .._optimise.programs import Programs
from ..model import Array, Params

PLANT_DT = 1e-4
"""Largest plant integration step [s]: ω_axial·dt ≈ 0.09 for the ≈ 142 Hz axial mode."""


class RateError(ValueError):
    """A controller rate that is not positive or does not fit the plan's samples."""


class PlanSamples(NamedTuple):
    """A planned trajectory on its own sample grid (a trajectory file's ``planned`` group).

    Attributes:
        t: sample times [s], f64[N+1], equally spaced from 0.
        q, qd, qdd: configuration, velocity and acceleration, f64[N+1, 3] each.
        u: planned input [N], f64[N+1, 2]; ``u[j]`` is held over ``[t_j, t_j+1)``.
    """

    t: Array
    q: Array
    qd: Array
    qdd: Array
    u: Array


@dataclasses.dataclass(frozen=True)
class Tolerances:
    """Bryson's-rule scales of the TVLQR weights and the Kalman filter's noise model.

    Attributes:
        q: acceptable position error [m, m, rad], 3 floats.
        qd: acceptable velocity error [m/s, m/s, rad/s], 3 floats.
        integral: acceptable integral of the DEA length errors [m s].
        input_fraction: ρ, the acceptable input deviation as a fraction of û.
        terminal: factor on the final state weight.
        process_std: Kalman process noise per control period, on ``[q, q̇]``
            [m, m, rad, m/s, m/s, rad/s] (covers the model mismatch).
        measurement_floor: smallest measurement standard deviation the filter assumes [m, m, rad].
        disturbance_std: random-walk standard deviation per control period of an input
            disturbance ``d`` [N] that the filter estimates beside the state (the plant moves as
            if driven by ``u + d``) and the law cancels; 0 for none.
    """

    q: tuple = (1e-4, 1e-4, 5e-3)
    qd: tuple = (1e-2, 1e-2, 5e-1)
    integral: float = 2e-6
    input_fraction: float = 0.2
    terminal: float = 1.0
    process_std: tuple = (1e-7, 1e-7, 1e-6, 1e-3, 1e-3, 1e-2)
    measurement_floor: tuple = (1e-6, 1e-6, 1e-5)
    disturbance_std: float = 0.0


jax.tree_util.register_dataclass(Tolerances, data_fields=[], meta_fields=[f.name for f in
                                                                           dataclasses.fields(Tolerances)])


@dataclasses.dataclass(frozen=True)
class GainSchedule:
    """The sampled controller's schedule on ``N`` control samples ``t_k = k T``.

    Attributes:
        t: control instants [s], f64[N].
        x_ref: planned state ``[q, q̇]`` at ``t_k``, f64[N, 6].
        u_ff: feed-forward input over ``[t_k, t_k+1)`` [N], f64[N, 2].
        K: state feedback gain, f64[N, 2, 6] [N/m, N/rad, N s/m, N s/rad].
        Ki: gain on the running integral ``s`` of ``l_DE(q_ref) − l_DE(q̂)``, f64[N, 2, 2] [N/(m s)].
        l_ref: ``l_DE(q_ref[k])`` [m], f64[N, 2].
        x_pred: ``Φ(x_ref[k], u_ff[k])``, the nominal state one period later, f64[N, 6].
        A, B: the ZOH linearisation of Φ at ``(x_ref[k], u_ff[k])``, f64[N, 6, 6] and f64[N, 6, 2].
        L: Kalman gain of the measurement update on ``y = q``, f64[N, 6, 3].
        Ld: its gain on the input disturbance estimate ``d̂`` [N/m, N/rad], f64[N, 2, 3] (zero
            without one: ``Tolerances.disturbance_std``).
        u_max: û [N] (the law clips to ``[0, û]``).
        rate_hz: controller rate f_c [Hz] (static).
    """

    t: Array
    x_ref: Array
    u_ff: Array
    K: Array
    Ki: Array
    l_ref: Array
    x_pred: Array
    A: Array
    B: Array
    L: Array
    u_max: Array
    rate_hz: float = 1000.0
    Ld: Array | None = None

    def __post_init__(self):
        if self.Ld is None and getattr(self.L, "ndim", 0) >= 2:  # no disturbance estimate: zero gains
            object.__setattr__(self, "Ld", jnp.zeros(self.L.shape[:-2] + (2, 3)))

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    def law(self, k: Array, xhat: Array, s: Array, dhat: Array | None = None) -> Array:
        """The input before clipping, ``u_ff[k] + K[k](x_ref[k] − x̂) + Ki[k] s − d̂`` [N]: f64[2]
        (``d̂``: the filter's input disturbance estimate [N], zero if None)."""
        u = self.u_ff[k] + self.K[k] @ (self.x_ref[k] - xhat) + self.Ki[k] @ s
        return u if dhat is None else u - dhat


jax.tree_util.register_dataclass(
    GainSchedule, data_fields=["t", "x_ref", "u_ff", "K", "Ki", "l_ref", "x_pred", "A", "B", "L", "u_max", "Ld"],
    meta_fields=["rate_hz"])


def control_grid(t_plan, rate_hz: float, what: str = "plan") -> tuple[int, int]:
    """Check a controller rate against a plan's samples.

    Args:
        t_plan: the plan's sample times [s], f64[N+1] (equally spaced from 0).
        rate_hz: controller rate f_c [Hz].
        what: the plan's name in error messages.

    Returns:
        ``(stride, n_periods)``: plan samples per control period, and control periods in the plan.

    Raises:
        RateError: ``rate_hz`` is not a positive finite number, or its period is not a whole
            number of the plan's steps, or the plan is not a whole number of periods.
    """
    try:
        rate = float(rate_hz)
    except (TypeError, ValueError):
        raise RateError(f"controller rate {rate_hz!r} is not a number; give a rate in Hz > 0") from None
    if not (math.isfinite(rate) and rate > 0):
        raise RateError(f"controller rate {rate_hz!r} Hz must be a finite number > 0")
    t = np.asarray(t_plan, float)
    if t.ndim != 1 or t.size < 2:
        raise RateError(f"{what} has {t.size} samples; need at least 2 to run a controller on it")
    dt = (t[-1] - t[0]) / (t.size - 1)
    stride = 1.0 / (rate * dt)
    if abs(stride - round(stride)) > 1e-6 * max(1.0, stride) or round(stride) < 1:
        allowed = 1.0 / dt
        raise RateError(f"controller rate {rate:g} Hz does not divide the {what}'s sample rate "
                        f"{allowed:g} Hz; use {allowed:g}/n Hz for a whole number n")
    stride = round(stride)
    steps = t.size - 1
    if steps % stride:
        raise RateError(f"the {what}'s {steps} steps are not a whole number of {stride}-step control periods "
                        f"at {rate:g} Hz; use a rate whose period divides the duration {t[-1] - t[0]:g} s")
    return stride, steps // stride


def substeps(rate_hz: float, plant_dt: float = PLANT_DT) -> int:
    """Number of equal RK4 plant steps per control period, each at most ``plant_dt`` [s]."""
    return max(1, math.ceil(1.0 / (rate_hz * plant_dt) - 1e-9))


def period_map(p: Params, x: Array, u: Array, period: float, n_sub: int) -> Array:
    """``Φ(x, u)``: the plant over one control period with ``u`` held, ``n_sub`` RK4 steps: f64[6]."""
    from ..simulate import plant_step

    h = period / n_sub

    def sub(xx, _):
        return plant_step(p, xx, u, h), None

    return jax.lax.scan(sub, x, None, length=n_sub)[0]


def zoh_linearization(p: Params, x: Array, u: Array, period: float, n_sub: int) -> tuple[Array, Array, Array]:
    """The exact ZOH linearisation of the one-period map at ``(x, u)``.

    Returns:
        ``(Φ(x, u) f64[6], A = ∂Φ/∂x f64[6, 6], B = ∂Φ/∂u f64[6, 2])``.
    """
    def f(xu):
        return period_map(p, xu[:6], xu[6:], period, n_sub)

    xu = jnp.concatenate([x, u])
    jac = jax.jacfwd(f)(xu)
    return f(xu), jac[:, :6], jac[:, 6:]


def reference_at_rate(plan: PlanSamples, rate_hz: float, hold_s: float = 0.0) -> tuple[Array, Array, Array]:
    """The plan at the control instants: ``(t f64[N], x_ref f64[N, 6], u_ff f64[N, 2])``, NumPy arrays.

    ``u_ff[k]`` is the mean of the plan's inputs over the period (the plan holds ``u[j]`` over its
    own steps), so a 10 kHz plan's impulse over each period is kept. ``hold_s`` [s] appends
    ``round(hold_s f_c)`` samples at the plan's final state and input.

    Raises:
        RateError: as ``control_grid``; or ``hold_s < 0``.
    """
    stride, n = control_grid(plan.t, rate_hz)
    if not hold_s >= 0:
        raise RateError(f"hold time {hold_s!r} s must be >= 0")
    x = np.concatenate([np.asarray(plan.q), np.asarray(plan.qd)], axis=1)  # host arrays: no device program per shape
    u = np.asarray(plan.u)
    x_ref = x[: n * stride: stride]
    u_ff = u[: n * stride].reshape(n, stride, 2).mean(axis=1)
    n_hold = round(hold_s * rate_hz)
    x_ref = np.concatenate([x_ref, np.repeat(x[-1:], n_hold + 1, axis=0)])
    u_ff = np.concatenate([u_ff, np.repeat(u[-1:], n_hold + 1, axis=0)])
    t = np.arange(x_ref.shape[0]) / rate_hz
    return t, x_ref, u_ff


def riccati(A: Array, B: Array, Q: Array, R: Array, P_final: Array) -> Array:
    """Backward Riccati recursion of the finite-horizon discrete LQR, in ``lax.scan``.

    Args:
        A: f64[N, n, n]; B: f64[N, n, m]; Q: f64[n, n]; R: f64[m, m]; P_final: f64[n, n].

    Returns:
        Gains ``K`` f64[N, m, n] of ``u_k = −K_k ξ_k`` minimising ``Σ ξᵀQξ + uᵀRu + ξ_NᵀP_final ξ_N``.
    """
    def step(P, ab):
        a, b = ab
        bp = b.T @ P
        k = jnp.linalg.solve(R + bp @ b, bp @ a)
        acl = a - b @ k
        P = Q + a.T @ P @ acl
        return 0.5 * (P + P.T), k

    _, K = jax.lax.scan(step, P_final, (A, B), reverse=True)
    return K


def kalman_gains(A: Array, Q: Array, Rm: Array, P0: Array) -> Array:
    """Forward recursion of the time-varying Kalman filter measuring ``y = q`` (the first 3 states).

    Args:
        A: f64[N, n, n] (n = 6, or 8 with an input disturbance); Q: process noise covariance
            f64[n, n]; Rm: measurement noise f64[3, 3]; P0: prior covariance at the first sample,
            f64[n, n].

    Returns:
        Measurement-update gains ``L_k`` f64[N, n, 3].
    """
    n = A.shape[-1]
    C = jnp.eye(3, n)

    def step(P, a):
        S = C @ P @ C.T + Rm
        L = jnp.linalg.solve(S, C @ P).T
        Pc = (jnp.eye(n) - L @ C) @ P
        Pn = a @ Pc @ a.T + Q
        return 0.5 * (Pn + Pn.T), L

    _, L = jax.lax.scan(step, P0, A)
    return L


def weights(p: Params, tol: Tolerances) -> tuple[Array, Array]:
    """Bryson's-rule weights ``(Q f64[8, 8], R f64[2, 2])`` on ``[δq, δq̇, s]`` and ``δu``."""
    scale = jnp.array([*tol.q, *tol.qd, tol.integral, tol.integral])
    R = jnp.eye(2) / (tol.input_fraction * p.u_max) ** 2
    return jnp.diag(1.0 / scale**2), R


def design_tvlqr(params: Params, plan, *, rate_hz: float = 1000.0, hold_s: float = 0.0,
                 tolerances: Tolerances = Tolerances(), noise_std=(1e-5, 1e-5, 8.726646259971648e-4),
                 plant_dt: float = PLANT_DT) -> GainSchedule:
    """Design the TVLQR with integral action and its Kalman filter about a plan.

    Args:
        params: the controller's (nominal) model parameters.
        plan: a ``PlanSamples`` (the plan on its own grid; checked against ``rate_hz``), or an
            already resampled ``(t f64[N], x_ref f64[N, 6], u_ff f64[N, 2])``.
        rate_hz: controller rate f_c [Hz].
        hold_s: seconds of hold at the final state appended to a ``PlanSamples`` plan.
        tolerances: Bryson's-rule scales and the filter's noise model.
        noise_std: standard deviation of the position measurement [m, m, rad] the filter assumes
            (floored by ``tolerances.measurement_floor``).
        plant_dt: largest RK4 step of the one-period map [s].

    Returns:
        The ``GainSchedule`` (feed-forward, gains and filter on the control instants).

    Raises:
        RateError: a bad rate (``control_grid``).
    """
    if isinstance(plan, PlanSamples):
        t, x_ref, u_ff = reference_at_rate(plan, rate_hz, hold_s)
    else:
        t, x_ref, u_ff = (jnp.asarray(a, float) for a in plan)
        if not (math.isfinite(float(rate_hz)) and rate_hz > 0):
            raise RateError(f"controller rate {rate_hz!r} Hz must be a finite number > 0")
    return _design(params, t, x_ref, u_ff, float(rate_hz), substeps(float(rate_hz), plant_dt), tolerances,
                   jnp.asarray(noise_std, float))


_PROGRAMS = Programs(maxsize=8)
"""The design's programs per static setting, kept between runs as exported programs."""

LINEARIZE_BLOCK = 256
"""Plan samples per call of the linearisation program: a plan of any length is linearised in blocks
of this many samples (the last padded with its final sample), so one compiled program serves every
plan length."""


def _linearize_in_blocks(linearize, p, x_ref, u_ff):
    """``linearize(p, x_ref, u_ff)`` (a map over the samples) in blocks of ``LINEARIZE_BLOCK``; under an
    outer transformation (any input traced, the parameters included) in one call."""
    if any(isinstance(a, jax.core.Tracer) for a in jax.tree.leaves((p, x_ref, u_ff))):
        return linearize(p, x_ref, u_ff)
    x, u = np.asarray(x_ref, float), np.asarray(u_ff, float)
    n, b = x.shape[0], LINEARIZE_BLOCK
    pad = -n % b
    x, u = (np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]) for a in (x, u))
    parts = [linearize(p, x[i:i + b], u[i:i + b]) for i in range(0, n + pad, b)]
    return tuple(np.concatenate([np.asarray(part[j]) for part in parts])[:n] for j in range(3))


def _design(p, t, x_ref, u_ff, rate_hz, n_sub, tol, noise_std):
    period = 1.0 / rate_hz
    linearize = _PROGRAMS.get(("linearize", period, n_sub), lambda: exported(
        jax.vmap(lambda p, x, u: zoh_linearization(p, x, u, period, n_sub), in_axes=(None, 0, 0)),
        name="tvlqr.linearize", static=(period, n_sub)))
    gains = _PROGRAMS.get(("gains", rate_hz, tol), lambda: exported(
        lambda p, t, x_ref, u_ff, x_pred, A, B, noise_std: _gains(p, t, x_ref, u_ff, x_pred, A, B, rate_hz, tol,
                                                                  noise_std),
        name="tvlqr.gains", static=(rate_hz, tol)))
    x_pred, A, B = _linearize_in_blocks(linearize, p, x_ref, u_ff)
    return gains(p, t, x_ref, u_ff, x_pred, A, B, noise_std)


def _gains(p, t, x_ref, u_ff, x_pred, A, B, rate_hz, tol, noise_std):
    period = 1.0 / rate_hz
    J = jax.vmap(model.actuation_jacobian, in_axes=(None, 0))(p, x_ref[:, :3])
    n = A.shape[0]
    Aa = jnp.zeros((n, 8, 8)).at[:, :6, :6].set(A).at[:, 6:, :3].set(-period * J).at[:, 6:, 6:].set(jnp.eye(2))
    Ba = jnp.zeros((n, 8, 2)).at[:, :6, :].set(B)
    Q, R = weights(p, tol)
    Ka = riccati(Aa, Ba, Q, R, tol.terminal * Q)
    std = jnp.maximum(noise_std, jnp.asarray(tol.measurement_floor))
    Qn = jnp.diag(jnp.asarray(tol.process_std) ** 2)
    P0 = jnp.diag(jnp.concatenate([std, jnp.asarray(tol.process_std[3:])]) ** 2)
    if tol.disturbance_std > 0:  # the state and the input disturbance: x⁺ = A x + B (u + d), d⁺ = d
        Ad = jnp.zeros((n, 8, 8)).at[:, :6, :6].set(A).at[:, :6, 6:].set(B).at[:, 6:, 6:].set(jnp.eye(2))
        Qd = jnp.zeros((8, 8)).at[:6, :6].set(Qn).at[6:, 6:].set(tol.disturbance_std**2 * jnp.eye(2))
        P0d = jnp.zeros((8, 8)).at[:6, :6].set(P0).at[6:, 6:].set(tol.disturbance_std**2 * jnp.eye(2))
        La = kalman_gains(Ad, Qd, jnp.diag(std**2), P0d)
        L, Ld = La[:, :6], La[:, 6:]
    else:
        L, Ld = kalman_gains(A, Qn, jnp.diag(std**2), P0), None
    l_ref = jax.vmap(model.actuator_lengths, in_axes=(None, 0))(p, x_ref[:, :3])
    return GainSchedule(t=t, x_ref=x_ref, u_ff=u_ff, K=Ka[:, :, :6], Ki=-Ka[:, :, 6:], l_ref=l_ref,
                        x_pred=x_pred, A=A, B=B, L=L, u_max=jnp.asarray(p.u_max), rate_hz=rate_hz, Ld=Ld)
