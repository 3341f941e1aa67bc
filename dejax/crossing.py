"""Crossing the unstable middle by shooting in input space (beyond the paper).

Algorithm 2 plans two coordinates of q and integrates the third from the
zero dynamics, eq. (6). Across the straight pose every such chart is
unstable for every u ∈ U (README, "Crossing the middle"), so no plan of that
kind crosses with u in U. Here the roles are reversed: the DEA inputs are
planned, inside U *by construction*, and q(t) follows from the forward
dynamics, eq. (1), so eq. (6) holds identically along the plan:

    u_i(t) = (1 − e(t)) ū_i(t) + e(t) ρ û σ(logit(ū_i(t) / (ρ û)) + Σ_k θ_ik φ_k(t)),   i = 1, 2,

with ``ū`` the smoothstep blend from q_start's static input to q_end's (flat
over each end ramp, so that the envelope hands over to exactly those), ``e``
a smoothstep plateau envelope (0 at both ends, 1 inside; ramps of
``ramp · T``; ``e ≡ 1`` for a sine, which starts and ends moving), ``σ`` the
logistic function, ``ρ = u_frac`` and ``φ_k`` Gaussian bumps centred on
``K`` equally spaced times with the spacing as width. Each ``u_i`` is a
convex combination of values in ``[0, û]``, so ``u ∈ U`` for every θ. The
logit offset makes θ = 0 the quasi-static plan ``u = ū``, so ``|θ|²``
regularises towards it. (A logistic, not ``sin²``: ``sin²`` has zero
gradient at ``u = 0``, so an input that starts off would never switch on.)

Two kinds of task (``Task.kind``):

* ``REST_TO_REST`` (Fig. 4): arrive at q_end at rest. The loss is the mean
  squared scaled state error to ``(q_end, 0)`` over the last ``settle · T``,
  plus a penalty on α overshooting α_end (so that α stays inside the
  workspace), plus an optional penalty on α moving backwards
  (``w_monotone``), plus an optional terminal term, the final-state error in
  units of the arrival tolerance (``w_end``).
* ``TRACK_SINE`` (Fig. 5): follow α(t) = center + amp·sin(2π·freq·t) from a
  moving start; the loss is the mean squared ``(α − α_ref) / 0.1°``.

Both add ``w_reg |θ|²``, and both are sums of squares (``residuals``). θ is
tuned through the RK4 rollout first by Adam (optax), which finds the basin
from a physical first guess (``initial_theta``), then by Levenberg–Marquardt
on the residuals, which converges where Adam creeps: near the solution
``cond(JᵀJ)`` is 1e8–1e10.

The result is an ordinary ``planning.Plan`` (q, q̇, q̈ sampled at the
closed loop's step, u by inverse dynamics, the actuated reference ``za*``),
tracked by the same PFL closed loop as every other plan.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import _lanes, _lm, model, planning, simulate
from ._progress import Progress
from .model import Array, Params

_Q_SCALE = jnp.array([1e-4, 1e-4, 1e-3])  # settle error scales [m, m, rad]
_V_SCALE = jnp.array([1e-3, 1e-3, 1e-2])  # [m/s, m/s, rad/s]


class CrossingConfig(NamedTuple):
    """Settings of the input-space planner (static: one compilation per config).

    Attributes:
        basis: number K of Gaussian bumps per input.
        ramp: envelope ramp at each end, as a fraction of the duration.
        u_frac: ρ, the largest planned input as a fraction of û (margin for feedback).
        dt: RK4 step [s] inside the loss (the result is re-planned at the closed loop's step).
        settle: final fraction of the duration over which the state must sit at (q_end, 0).
        learning_rate: Adam's step.
        adam_iter: the largest number of Adam steps (the first phase).
        max_iter: the largest total number of steps; Levenberg–Marquardt takes those Adam left.
        w_overshoot: weight of the α-overshoot penalty (scale 0.1°).
        w_monotone: weight of the backwards-α penalty (scale 0.01 rad/s); 0 = off.
        w_reg: weight of ``|θ|²``.
        w_end: weight of the terminal residual ``end_error / end_tolerance`` (rest to rest); 0 = off.
        restarts: ``input_task`` restarts a rest-to-rest task that failed from the first guess with
            the tries of ``restarts``; False = no restarts.
        end_tol_q, end_tol_v: success: final |q − q_end| ≤ end_tol_q [m, m, rad] and
            |q̇| ≤ end_tol_v [m/s, m/s, rad/s], elementwise.
        overshoot_tol_deg: success: α overshoots α_end by at most this [deg].
        backwards_tol_deg: success: α moves backwards by at most this in total [deg]
            (infinite by default: monotonicity is not required).
        track_tol_deg: success of a sine: ``|α − α_ref| ≤`` this at every sample [deg].
    """

    basis: int = 16
    ramp: float = 0.1
    u_frac: float = 0.98
    dt: float = 5e-4
    settle: float = 0.4
    learning_rate: float = 0.1
    adam_iter: int = 150
    max_iter: int = 300
    w_overshoot: float = 1.0
    w_monotone: float = 0.0
    w_reg: float = 1e-4
    w_end: float = 0.0
    restarts: bool = True
    end_tol_q: tuple = (1e-5, 1e-5, 1e-4)
    end_tol_v: tuple = (1e-4, 1e-4, 1e-3)
    overshoot_tol_deg: float = 0.1
    backwards_tol_deg: float = float("inf")
    track_tol_deg: float = 0.25


REST_TO_REST, TRACK_SINE = 0, 1
"""``Task.kind``: arrive at q_end at rest, or follow α(t) = center + amp·sin(2π·freq·t)."""

TRACK_SCALE = jnp.radians(0.1)
"""Scale of the α tracking residual of a ``TRACK_SINE`` task [rad]."""


SINE_BUMP_SPACING_S = 1.0 / 12.0
"""Largest spacing of a sine plan's input bumps [s] (``default_config``)."""


def default_config(profile: str, amp: float = 0.0, duration: float = 1.0) -> CrossingConfig:
    """The settings ``dejax plan`` and ``dejax reproduce`` use for a profile.

    A rest-to-rest move (``"quintic"``) keeps the defaults. A sine of amplitude ``amp`` [rad]
    over ``duration`` [s] gets 300 Adam steps of 400, the tolerance
    ``min(0.25°, 5 % of |amp|)``, and ``max(25, ⌈12 T⌉ + 1)`` bumps: at least 25 (the Fig. 5
    swing crosses the middle three times; with 16, Adam + LM stalled 3.6° off the sine), and
    at most ``SINE_BUMP_SPACING_S`` apart (the 22°, 0.25 Hz crossing sine of 3 s stalled 2.0°
    off with 25 bumps, 0.125 s apart, and met 0.25° with 37).
    """
    if profile == "sine":
        basis = max(25, int(np.ceil(duration / SINE_BUMP_SPACING_S - 1e-9)) + 1)
        return CrossingConfig(basis=basis, adam_iter=300, max_iter=400,
                              track_tol_deg=min(0.25, 0.05 * abs(float(np.degrees(amp)))))
    return CrossingConfig()


class Task(NamedTuple):
    """One input-space task (a pytree of arrays).

    Attributes:
        q_start, q_end: equilibria to leave and reach, f64[3] (a sine: q_end = q_start).
        u_start, u_end: their static inputs [N], f64[2].
        duration: T [s].
        kind: ``REST_TO_REST`` or ``TRACK_SINE``.
        qd_start: initial velocity [m/s, m/s, rad/s], f64[3] (zero for rest to rest).
        amp, freq, center: the sine's amplitude [rad], frequency [Hz] and centre [rad].
    """

    q_start: Array
    q_end: Array
    u_start: Array
    u_end: Array
    duration: Array
    kind: Array = jnp.asarray(REST_TO_REST)
    qd_start: Array = jnp.zeros(3)
    amp: Array = jnp.asarray(0.0)
    freq: Array = jnp.asarray(0.0)
    center: Array = jnp.asarray(0.0)


def alpha_reference(task: Task, t: Array) -> Array:
    """A ``TRACK_SINE`` task's α(t) = center + amp·sin(2π·freq·t) [rad] (``planning.sinusoid``)."""
    return planning.sinusoid(task.amp, task.freq, task.center)(t)


def make_task(p: Params, q_start: Array, q_end: Array, duration: float) -> Task:
    """A ``Task`` between two equilibria (their static inputs must lie in U).

    Raises:
        planning.PlanningError: for a duration ≤ 0 or an end whose static input is outside U.
    """
    if not duration > 0:
        raise planning.PlanningError(f"duration={duration!r} must be > 0 s")
    us = []
    for name, q in (("start", q_start), ("end", q_end)):
        u = np.asarray(model.static_input(p, jnp.asarray(q)))
        if not ((u >= -planning.FEASIBILITY_TOL * p.u_max).all() and (u <= p.u_max * (1 + 1e-9)).all()):
            raise planning.PlanningError(f"the {name} pose's static input {u.tolist()} N is outside "
                                         f"U = [0, {p.u_max:.4f}] N")
        us.append(jnp.asarray(np.clip(u, 0.0, p.u_max)))
    return Task(jnp.asarray(q_start, float), jnp.asarray(q_end, float), us[0], us[1], jnp.asarray(float(duration)))


def make_sine_task(p: Params, q_start: Array, qd_start: Array, amp: float, freq: float, duration: float) -> Task:
    """A ``TRACK_SINE`` task: follow α(t) = α_start + amp·sin(2π·freq·t) from ``(q_start, qd_start)``.

    Raises:
        planning.PlanningError: for a duration or frequency ≤ 0, or a start whose static input is outside U.
    """
    if not freq > 0:
        raise planning.PlanningError(f"sine frequency {freq!r} must be > 0 Hz")
    task = make_task(p, q_start, q_start, duration)
    return task._replace(kind=jnp.asarray(TRACK_SINE), qd_start=jnp.asarray(qd_start, float),
                         amp=jnp.asarray(float(amp)), freq=jnp.asarray(float(freq)), center=task.q_start[2])


def sine_task(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray, amp: float, freq: float,
              center: float, duration: float) -> Task:
    """The ``TRACK_SINE`` task of a workspace: the band parametrization's start, moving along the band.

    q_start is the centre equilibrium that ``planning.band_task`` starts its sine from; the
    initial velocity is the pinned centreline's tangent there, scaled so that
    ``α̇(0) = 2π·freq·amp``.

    Raises:
        planning.PlanningError: for bad arguments (as ``band_task``), or a band with no α slope there.
    """
    spec = planning.band_task(p, ws_q, ws_u, ws_stable, "sine", amp, freq, duration, center)
    tangent = np.asarray(jax.jacfwd(lambda x: planning.pinned_centre(spec.band, spec.pins, x))(spec.x0))
    if abs(tangent[2]) < 1e-9:
        raise planning.PlanningError("the band has no alpha slope at the sine's start pose")
    qd0 = tangent * (2.0 * np.pi * freq * amp) / tangent[2]
    return make_sine_task(p, np.asarray(spec.q_end), qd0, amp, freq, duration)


def _smoothstep(x: Array) -> Array:
    x = jnp.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


_EPS = 1e-4
"""Floor of ``ū / (ρ û)`` inside the logit, so that a 0 V end pose has a finite offset."""


def _basis(cfg: CrossingConfig, s: Array) -> Array:
    """The Gaussian bumps ``φ_k(s)`` at normalised times s, f64[..., K]."""
    centres = jnp.linspace(0.0, 1.0, cfg.basis)
    width = 1.0 / (cfg.basis - 1)
    return jnp.exp(-0.5 * ((s[..., None] - centres) / width) ** 2)


def _fit(cfg: CrossingConfig, s: Array, target: Array) -> Array:
    """Least-squares coefficients f64[2, K] of ``target`` (f64[2, S], at the normalised times s) in the bumps."""
    return jnp.linalg.lstsq(_basis(cfg, s), target.T)[0].T


def _static_blend(task: Task, cfg: CrossingConfig, s: Array) -> Array:
    """ū(s) [N] at a normalised time s: u_start over the first ramp, u_end over the last one, a
    smoothstep between, f64[2]."""
    return task.u_start + (task.u_end - task.u_start) * _smoothstep((s - cfg.ramp) / (1.0 - 2.0 * cfg.ramp))


def _offset(p: Params, task: Task, cfg: CrossingConfig, s: Array) -> Array:
    """``logit(ū / (ρ û))``: with this offset θ = 0 plans exactly the static blend ū."""
    x = jnp.clip(_static_blend(task, cfg, s) / (cfg.u_frac * p.u_max), _EPS, 1.0 - _EPS)
    return jnp.log(x) - jnp.log1p(-x)


def inputs(p: Params, task: Task, theta: Array, cfg: CrossingConfig, t: Array) -> Array:
    """The planned input u(t) [N], f64[2], at a time t [s] (in U for every θ, f64[2, K])."""
    s = t / task.duration
    env = _smoothstep(s / cfg.ramp) * _smoothstep((1.0 - s) / cfg.ramp)
    env = jnp.where(task.kind == TRACK_SINE, 1.0, env)  # a swing starts and ends moving: no hand-over
    w = _offset(p, task, cfg, s) + theta @ _basis(cfg, s)
    return (1.0 - env) * _static_blend(task, cfg, s) + env * cfg.u_frac * p.u_max * jax.nn.sigmoid(w)


def initial_theta(p: Params, task: Task, cfg: CrossingConfig) -> Array:
    """The physical first guess: a DEA switches on to pull α out of a well, the other holds ū.

    Increasing α is pulled by DEA 2, decreasing α by DEA 1 (the default robot's geometry).
    Rest to rest, the DEA pulling towards q_end rises from ``logit(ū)`` to ``PULL_PEAK`` at
    0.4 T along a Gaussian of width 0.15 T. On a sine, DEA 1 pulls while α_ref climbs down
    out of the upper well (α_ref above its centre and falling) and DEA 2 while it climbs out of
    the lower one, with the weight ``(−d·ḋ)⁺ / max``, ``d = α_ref − centre``; falling into the
    other well needs no pull. The profiles are fitted in the basis by least squares.
    """
    s = jnp.linspace(0.0, 1.0, 8 * cfg.basis)
    off = jax.vmap(lambda si: _offset(p, task, cfg, si))(s)
    # rest to rest
    up = task.q_end[2] > task.q_start[2]
    bump = jnp.exp(-(((s - 0.4) / 0.15) ** 2))
    rest_w = jnp.stack([jnp.where(up, 0.0, 1.0) * bump, jnp.where(up, 1.0, 0.0) * bump])
    # a sine
    t = s * task.duration
    d = alpha_reference(task, t) - task.center
    dd = jax.vmap(jax.grad(lambda tk: alpha_reference(task, tk)))(t)
    climb = jax.nn.relu(-d * dd)
    climb = climb / jnp.maximum(jnp.max(climb), 1e-30)
    sine_w = jnp.stack([climb * (d > 0), climb * (d < 0)])
    weight = jnp.where(task.kind == REST_TO_REST, rest_w, sine_w)  # f64[2, S]
    return _fit(cfg, s, weight * (PULL_PEAK - off.T))


PULL_PEAK = 1.4
"""The first guess's peak logit of the pulling DEA (σ = 0.80, so u ≈ 0.78 û)."""


def rollout(p: Params, task: Task, theta: Array, cfg: CrossingConfig, steps: int) -> simulate.Rollout:
    """RK4 rollout of eq. (1) from (q_start, qd_start) under u(t), u evaluated at every stage time.

    Returns:
        A ``simulate.Rollout`` on ``steps + 1`` samples; ``u`` is u(t) at the samples.
    """
    dt = task.duration / steps

    def f(x):  # x = [q, q̇, t]
        return jnp.concatenate([simulate.plant_rhs(p, x[:6], inputs(p, task, theta, cfg, x[6])), jnp.ones(1)])

    def step(x, _):
        return simulate.rk4_step(f, x, dt), x

    x0 = jnp.concatenate([task.q_start, task.qd_start, jnp.zeros(1)])
    # Measured on the 2-core CPU (a 2 s crossing, 4000 steps; session 10): an Adam step takes
    # 104 ms as written, 161 and 194 ms with the scan unrolled 4 and 8 times (compiling 2× and
    # 3.6× longer), and 284 ms without the checkpoint (the stored residuals cost more than the
    # recomputation). The forward rollout alone takes 15 ms.
    xN, xs = jax.lax.scan(jax.checkpoint(step), x0, None, length=steps)
    xs = jnp.concatenate([xs, xN[None]])
    u = jax.vmap(lambda tk: inputs(p, task, theta, cfg, tk))(xs[:, 6])
    return simulate.Rollout(xs[:, 6], xs[:, :3], xs[:, 3:6], u)


def backwards_deg(alpha: Array, direction: Array) -> Array:
    """How far α [rad], f64[N], moves against ``direction`` (±1) in total [deg]."""
    return jnp.degrees(jnp.sum(jax.nn.relu(-direction * jnp.diff(alpha))))


def end_error(task: Task, q: Array, qd: Array) -> Array:
    """Final-state error ``[q(T) − q_end, q̇(T)]`` [m, m, rad, m/s, m/s, rad/s], f64[6]."""
    return jnp.concatenate([q - task.q_end, qd])


def end_tolerance(cfg: "CrossingConfig") -> Array:
    """The arrival tolerances on ``end_error``, f64[6]."""
    return jnp.concatenate([jnp.asarray(cfg.end_tol_q), jnp.asarray(cfg.end_tol_v)])


class LossAux(NamedTuple):
    """Diagnostics of one loss evaluation: the terms (``settle`` is the α tracking term of a
    sine), the final-state error, α's total backwards motion [deg], a sine's largest
    ``|α − α_ref|`` [deg], and success."""

    settle: Array
    overshoot: Array
    monotone: Array
    end_error: Array
    backwards_deg: Array
    track_deg: Array
    success: Array


def residuals(p: Params, task: Task, theta: Array, cfg: CrossingConfig, steps: int) -> tuple[Array, LossAux]:
    """The loss as a sum of squares, ``loss = |r|²`` (module docstring), and its diagnostics.

    ``r`` stacks the scaled settle errors (weighted so that their squares average over the
    window), the α overshoot and backwards motion per sample, and ``√w_reg θ``.
    """
    r = rollout(p, task, theta, cfg, steps)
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
    tracked_ok = jnp.max(jnp.abs(track)) <= jnp.radians(cfg.track_tol_deg)
    ok = jnp.where(rest > 0, arrived_ok, tracked_ok) & jnp.all(jnp.isfinite(res))
    aux = LossAux(jnp.sum(settle_r**2) + jnp.sum(track_r**2), jnp.sum(over_r**2), jnp.sum(mono_r**2), end, back,
                  jnp.degrees(jnp.max(jnp.abs(track))), ok)
    return res, aux


def loss(p: Params, task: Task, theta: Array, cfg: CrossingConfig, steps: int) -> tuple[Array, LossAux]:
    """The input-space planner's loss ``|residuals|²`` and its diagnostics."""
    res, aux = residuals(p, task, theta, cfg, steps)
    return jnp.sum(res**2), aux


def _steps(duration: float, dt: float) -> int:
    return max(int(round(duration / dt)), 1)


_COMPILED: dict = {}

LANES = 8
"""Most tasks per vmapped Adam step of the input-space planner (``optimise_batch``). Measured on the
2-core CPU (2 s cross quintics, 4000 steps, K = 16; ``bench_crossing.py --phase batch``, medians of
3): 99 ms a task with 1 lane, 53 with 2, 31 with 4, 23 with 8."""

LM_LANES = 4
"""Most tasks per vmapped Levenberg–Marquardt call (Jacobian and trial) of the input-space planner.
The forward-mode Jacobian (2K = 32 tangents) gains less from lanes and then loses: 214 ms a task
with 1 lane, 168 with 2, 136 with 4, 208 with 8 (same measurement as ``LANES``)."""


def _compiled(p: Params, cfg: CrossingConfig, steps: int):
    """Jitted and vmapped over tasks (leading axis: task): ``(θ, opt state, task) ↦ (θ', state', loss,
    aux)`` (an Adam step), ``(θ, task) ↦ (residuals, aux)`` and ``(θ, task) ↦ (∂residuals/∂θ,
    (residuals, aux))``; cached per (config, steps)."""
    key = (cfg, steps)
    if key not in _COMPILED:
        opt = optax.adam(cfg.learning_rate)

        def step(theta, state, task, pp):
            (val, aux), g = jax.value_and_grad(lambda th: loss(pp, task, th, cfg, steps), has_aux=True)(theta)
            g = jnp.where(jnp.isfinite(g), g, 0.0)
            upd, state = opt.update(g, state, theta)
            return optax.apply_updates(theta, upd), state, val, aux

        def res(theta, task, pp):
            return residuals(pp, task, theta, cfg, steps)

        def with_res(theta, task, pp):
            r, aux = res(theta, task, pp)
            return r, (r, aux)

        def batched(f, n):  # vmapped over every argument but the parameters
            return jax.jit(jax.vmap(f, in_axes=(0,) * n + (None,)))

        _COMPILED[key] = (opt, batched(step, 3), batched(res, 2), batched(jax.jacfwd(with_res, has_aux=True), 2))
    opt, vstep, vres, vjac = _COMPILED[key]  # new names: with_res must keep calling the unbatched res
    return (opt, lambda theta, state, tasks: vstep(theta, state, tasks, p),
            lambda theta, tasks: vres(theta, tasks, p), lambda theta, tasks: vjac(theta, tasks, p))


class CrossingResult(NamedTuple):
    """The tuned input plan of one task.

    Attributes:
        theta: input coefficients, f64[2, K].
        success: the refinement-step rollout ended at (q_end, 0) within tolerance without overshoot.
        iterations: optimiser steps taken (Adam steps, then Levenberg–Marquardt trial steps).
        adam_iterations: how many of those were Adam steps.
        history: ``{"loss", "settle", "overshoot"}`` per evaluated iterate, f64[iterations + 1].
        wall_time_s: wall time of the optimisation [s] (of the whole batch, for ``optimise_batch``).
    """

    theta: np.ndarray
    success: bool
    iterations: int
    adam_iterations: int
    history: dict
    wall_time_s: float


def stack(tasks: list[Task]) -> Task:
    """Stack tasks along a new leading axis (for ``optimise_batch``), as NumPy arrays (``_lanes.stack``)."""
    return _lanes.stack(tasks)


def optimise(p: Params, task: Task, cfg: CrossingConfig = CrossingConfig(), theta0: Array | None = None,
             quiet: bool = True) -> CrossingResult:
    """Tune the input coefficients: Adam, then Levenberg–Marquardt, stopping at the first success.

    Adam (``cfg.adam_iter`` steps at most) finds the basin: from the first guess the
    Gauss–Newton model is poor and LM alone stalls in a local minimum. The loss is a sum of
    squares whose Jacobian is badly conditioned (``cond(JᵀJ)`` ≈ 1e8–1e10 near the solution:
    the backbone's stiff axial mode against the slow swing), so Adam then creeps; LM's
    Gauss–Newton steps (``J`` by forward mode, 2K tangents) finish in a few tens of steps
    instead. With ``cfg.adam_iter = 0`` (a continuation from a good ``theta0``), LM from the
    start. This is ``optimise_batch`` of one task.

    Args:
        p: model parameters.
        task: the crossing (``make_task``).
        cfg: settings.
        theta0: first guess, f64[2, K]; default ``initial_theta``.
        quiet: no progress bar.

    Returns:
        The best iterate (the first successful one, else the lowest loss).
    """
    return optimise_batch(p, [task], cfg, None if theta0 is None else np.asarray(theta0, float)[None], quiet)[0]


def optimise_batch(p: Params, tasks: list[Task], cfg: CrossingConfig = CrossingConfig(),
                   theta0: Array | None = None, quiet: bool = True) -> list[CrossingResult]:
    """``optimise`` for tasks of one step count, vmapped (at most ``LANES`` tasks per Adam call and
    ``LM_LANES`` per Levenberg–Marquardt call).

    Each task runs as it would alone (its own Adam state, its own Levenberg–Marquardt damping)
    and stops at its own first success, up to rounding: a vmapped call rounds differently from a
    one-task call, and over hundreds of steps of a Jacobian with ``cond(JᵀJ)`` up to 1e10 a
    path can part from the one-task path. Measured (``bench_crossing.py --phase batch``, four
    2 s cross quintics): the same two tasks succeed either way; one arrives on the same path
    (θ equal to 8e-9, 294 steps), the other on a nearby one (227 steps against 230).

    Args:
        p: model parameters.
        tasks: the tasks; their durations must give the same number of steps at ``cfg.dt``.
        cfg: settings.
        theta0: first guesses, f64[B, 2, K]; default ``initial_theta`` of each task.
        quiet: no progress bar.

    Returns:
        One ``CrossingResult`` per task, each with the batch's wall time.

    Raises:
        ValueError: for tasks of different step counts.
    """
    counts = {_steps(float(t.duration), cfg.dt) for t in tasks}
    if len(counts) != 1:
        raise ValueError(f"optimise_batch takes tasks of one step count at dt = {cfg.dt:g} s, got {sorted(counts)}")
    steps, b = counts.pop(), len(tasks)
    opt, step, res_fn, jac_fn = _compiled(p, cfg, steps)
    batch = stack(tasks)
    theta = (np.stack([np.asarray(initial_theta(p, t, cfg)) for t in tasks]) if theta0 is None
             else np.asarray(theta0, float))
    hist = [{"loss": [], "settle": [], "overshoot": []} for _ in range(b)]

    def record(ks, val, aux):
        for m, k in enumerate(ks):
            for name, v in (("loss", val), ("settle", aux.settle), ("overshoot", aux.overshoot)):
                hist[k][name].append(float(v[m]))

    bar = Progress(cfg.max_iter, "crossing (input space)", " it", quiet=quiet)

    def progress(succ, lm=""):
        last = min(h["loss"][-1] for h in hist)
        bar.update(1, f"loss {last:.3g}{lm}" if b == 1 else f"{int(succ.sum())}/{b} at goal, best loss {last:.3g}{lm}")

    def adam_step(ks, th, st):
        def call(idx, t, s):
            new, new_s, val, aux = step(jnp.asarray(t), s, _lanes.take(batch, idx))
            return new, new_s, val, aux.success, aux
        return _lanes.map_chunks(call, ks, b, LANES, th, st)

    residuals_of = _lanes.over(res_fn, batch, b, LM_LANES)

    def evaluate(ks, th):
        r, aux = residuals_of(ks, th)
        return np.array([rm @ rm for rm in r]), aux

    t0 = time.perf_counter()
    adam_iter = min(cfg.adam_iter, cfg.max_iter)
    if adam_iter > 0:
        theta, success, iters, best, _ = _lanes.descend(
            theta, jax.vmap(opt.init)(jnp.asarray(theta)), np.ones(b, bool), adam_step, adam_iter,
            lambda ks, it, val, aux: record(ks, val, aux), lambda it, succ: it < adam_iter and progress(succ))
        theta = np.where(success[:, None, None], theta, best)  # LM from each failed task's best Adam iterate
    else:  # LM from the start (a continuation, ``restarts``): iteration 0 is a forward check
        val, aux = evaluate(np.arange(b), theta)
        record(np.arange(b), val, aux)
        success, iters = np.asarray(aux.success, bool), np.zeros(b, int)
    adam_steps = iters.copy()
    if not success.all() and cfg.max_iter > adam_iter:
        theta, lm_ok, lm_stop = _lm.run(theta, ~success, _lanes.over(jac_fn, batch, b, LM_LANES), evaluate,
                                        adam_iter, cfg.max_iter,
                                        lambda ks, it, acc, val, aux: record(ks, val, aux),
                                        lambda it, succ: progress(success | succ, " (LM)"))
        iters = np.where(success, iters, lm_stop)
        success = success | lm_ok
    bar.update(cfg.max_iter - bar.done)
    bar.close()
    wall = time.perf_counter() - t0
    return [CrossingResult(theta[k], bool(success[k]), int(iters[k]), int(adam_steps[k]),
                           {n: np.asarray(v) for n, v in hist[k].items()}, wall) for k in range(b)]


RESTART_W_END = 0.1
"""``w_end`` of the terminal-term restart (``restarts``)."""


class Attempt(NamedTuple):
    """One try of ``input_task``'s restart chain (``restarts``).

    Attributes:
        config: its settings.
        warm_from: the index of an earlier try whose final iterate, refitted to this basis
            (``refit``), is the start; None: the first guess (``initial_theta``).
    """

    config: CrossingConfig
    warm_from: int | None = None


def refit(theta: Array, cfg_from: CrossingConfig, cfg_to: CrossingConfig) -> np.ndarray:
    """Coefficients in ``cfg_to``'s basis whose bump sum fits ``theta``'s in ``cfg_from``'s, f64[2, K_to]
    (least squares on ``8 K_to`` samples; exact when the bases are equal)."""
    s = jnp.linspace(0.0, 1.0, 8 * max(cfg_from.basis, cfg_to.basis))
    return np.asarray(_fit(cfg_to, s, jnp.asarray(theta) @ _basis(cfg_from, s).T))


def restarts(task: Task, cfg: CrossingConfig) -> list[Attempt]:
    """The tries ``input_task`` makes on a task, in turn, until one succeeds: ``cfg``; then, rest to
    rest (and if ``cfg.restarts``), three restarts:

    1. ``cfg`` with the terminal term (``w_end = RESTART_W_END``), from the first guess;
    2. a continuation of 1: its final iterate refitted to twice the bumps, the same loss,
       Levenberg–Marquardt from the start for ``cfg.max_iter // 2`` steps (150 by default);
    3. ``cfg`` with twice the bumps and twice the steps, from the first guess.

    The landscape is rough, and which change reaches a solution depends on the task. Measured on
    the default workspace (bench_refine's cross quintics, session 9):

    * −17.9° → 21.8° in 2 s arrives with ``cfg`` (174 steps), but neither with the terminal
      term (300 steps) nor with 32 bumps (600);
    * −14.2° → 11.6° in 3 s stalls with ``cfg`` (3.6× off its α tolerance after 300 steps; 500
      did not help) and with 32 bumps (600), and arrives with the terminal term (170 steps);
    * −24.7° → 14.2° in 1 s stalls with ``cfg`` (900 steps), with the terminal term (300 and
      900), with 24 bumps, a settle window of 0.2 T and end ramps of 0.05 T or 0.2 T, and
      arrives with 32 bumps (394 steps of 600).

    ``w_end`` of 0.03, 1 or 10 solved none of the first two. The continuation came in session 13:
    with that session's round-off the 3 s move no longer arrived with the terminal term (300
    steps; final state within tolerance but α overshooting α_end by ≈ 0.8°, while the loss still
    fell), nor with 32 bumps (600). From the terminal-term try's final iterate, LM arrived in 14
    steps with 32 bumps (47 s), and in 62 with 16.
    """
    if int(task.kind) != REST_TO_REST or not cfg.restarts:
        return [Attempt(cfg)]
    terminal = cfg._replace(w_end=RESTART_W_END, restarts=False)
    return [Attempt(cfg), Attempt(terminal),
            Attempt(terminal._replace(basis=2 * cfg.basis, adam_iter=0, max_iter=max(1, cfg.max_iter // 2)), 1),
            Attempt(cfg._replace(basis=2 * cfg.basis, max_iter=2 * cfg.max_iter, restarts=False))]


def plan(p: Params, task: Task, theta: Array, cfg: CrossingConfig = CrossingConfig(),
         dt: float = simulate.DEFAULT_DT) -> planning.Plan:
    """The plan of an input profile: the rollout at step dt, with q̈ from eq. (1) and u by inverse dynamics."""
    r = rollout(p, task, jnp.asarray(theta), cfg, _steps(float(task.duration), dt))
    qdd = jax.vmap(lambda q, qd, u: model.forward_dynamics(p, q, qd, u))(r.q, r.qd, r.u)
    return planning._plan_from_samples(p, r.t, r.q, r.qd, qdd)


class InputPath(NamedTuple):
    """What the ``input`` parametrization stores as its path: the coefficients, the task and
    how close the plan came to its goal: ``end_error`` (f64[6]) and, for a sine, ``track_deg``, the
    largest ``|α − α_ref|`` [deg] (NaN rest to rest)."""

    theta: np.ndarray
    task: Task
    config: CrossingConfig
    end_error: np.ndarray
    track_deg: float


def arrived(end_err: Array, cfg: CrossingConfig) -> bool:
    """The plan ends at q_end at rest: ``|end_error| ≤ end_tolerance(cfg)`` elementwise."""
    return bool(np.all(np.abs(np.asarray(end_err)) <= np.asarray(end_tolerance(cfg))))


def goal_met(path: InputPath) -> tuple[bool, str]:
    """Whether an input-space plan reached its goal, and a one-line note saying which goal."""
    if int(path.task.kind) == TRACK_SINE:
        ok = path.track_deg <= path.config.track_tol_deg
        return ok, (f"alpha within {path.config.track_tol_deg:g} deg of the sine: {ok} "
                    f"(max |alpha - alpha_ref| = {path.track_deg:.3f} deg)")
    ok = arrived(path.end_error, path.config)
    return ok, f"arrives at q_end at rest: {ok}"


def task_of(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray, profile: str, a: float,
            b: float, duration: float, center: float = 0.0) -> Task:
    """The input-space ``Task`` of a workspace move (arguments as ``input_task``).

    Raises:
        planning.PlanningError: for a bad profile, duration or frequency, or ends outside the workspace.
    """
    if profile == "quintic":
        return make_task(p, planning.nearest_equilibrium(ws_q, ws_stable, a),
                         planning.nearest_equilibrium(ws_q, ws_stable, b), duration)
    if profile == "sine":
        return sine_task(p, ws_q, ws_u, ws_stable, a, b, center, duration)
    raise planning.PlanningError(f"unknown profile {profile!r}; allowed: quintic, sine")


def input_task(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray, profile: str, a: float,
               b: float, duration: float, center: float = 0.0, cfg: CrossingConfig = CrossingConfig(),
               dt: float = simulate.DEFAULT_DT, quiet: bool = True) -> planning.TaskResult:
    """Plan a move in input space, then track it with PFL.

    Args:
        p: model parameters.
        ws_q, ws_u, ws_stable: the workspace's equilibria, inputs and stability flags.
        profile: ``"quintic"``: rest to rest between the workspace equilibria nearest to
            α = a and α = b [rad]; ``"sine"``: follow α = center + a·sin(2π·b·t) (a [rad],
            b [Hz], center [rad]) from the band parametrization's start (``sine_task``).
        duration: T [s].
        cfg: settings; a rest-to-rest task that fails with them is restarted (``restarts``).
        dt: step of the final plan and closed loop [s].
        quiet: no progress bar.

    Returns:
        A ``planning.TaskResult`` with ``parametrization = "input"``; ``path`` is an ``InputPath``
        whose config is the one that succeeded (else ``cfg``), ``history`` that run's, and
        ``iterations`` and ``wall_time_s`` the totals over the runs.

    Raises:
        planning.PlanningError: for a bad profile, duration or frequency, or ends outside the workspace.
    """
    task = task_of(p, ws_q, ws_u, ws_stable, profile, a, b, duration, center)
    return _solve(p, [task], [cfg], dt, quiet)[0]


def input_batch(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray, tasks: list[tuple],
                cfgs: list[CrossingConfig], dt: float = simulate.DEFAULT_DT, quiet: bool = True,
                numbers: list[int] | None = None) -> list[planning.TaskResult]:
    """``input_task`` for many tasks: the tasks of one kind, config and step count are optimised together
    (``optimise_batch``), restarts included.

    Args:
        p, ws_q, ws_u, ws_stable, dt, quiet: as ``input_task``.
        tasks: ``(profile, a, b, duration, center)`` per task, as ``input_task``'s arguments.
        cfgs: the settings of each task.
        numbers: each task's number in error messages (default 0, 1, …; a caller planning part of
            its batch here passes the tasks' places in the whole batch).

    Returns:
        One ``planning.TaskResult`` per task, as ``input_task``'s; ``wall_time_s`` is that of the
        batches the task ran in.

    Raises:
        planning.PlanningError: ``task i: …`` for a task that cannot be set up (checked for every
            task before anything runs).
    """
    built = planning.each_task(lambda *task: task_of(p, ws_q, ws_u, ws_stable, *task), tasks, numbers)
    return _solve(p, built, list(cfgs), dt, quiet)


def _solve(p: Params, tasks: list[Task], cfgs: list[CrossingConfig], dt: float,
           quiet: bool) -> list[planning.TaskResult]:
    """Optimise the tasks in groups of one (kind, config, step count), each group through its restart
    chain, then re-plan each at dt and track it."""
    groups: dict = {}
    for i, (t, c) in enumerate(zip(tasks, cfgs)):
        groups.setdefault((int(t.kind), c, _steps(float(t.duration), c.dt)), []).append(i)
    chosen: list = [None] * len(tasks)
    iterations, wall = np.zeros(len(tasks), int), np.zeros(len(tasks))
    for (_, cfg, _), members in groups.items():
        pending, attempts = members, restarts(tasks[members[0]], cfg)
        final: list[dict] = []  # per try: task → its final θ
        for n, (c, warm) in enumerate(attempts):
            theta0 = None if warm is None else np.stack([refit(final[warm][i], attempts[warm].config, c)
                                                         for i in pending])
            out = optimise_batch(p, [tasks[i] for i in pending], c, theta0, quiet=quiet)
            final.append({i: r.theta for i, r in zip(pending, out)})
            for i, r in zip(pending, out):
                iterations[i], wall[i] = iterations[i] + r.iterations, wall[i] + r.wall_time_s
                if n == 0 or r.success:
                    chosen[i] = (r, c)
            pending = [i for i, r in zip(pending, out) if not r.success]
            if not pending:
                break
    return [_input_result(p, t, res, c, int(n), float(w), dt)
            for t, (res, c), n, w in zip(tasks, chosen, iterations, wall)]


def _input_result(p: Params, task: Task, res: CrossingResult, cfg: CrossingConfig, iterations: int,
                  wall_s: float, dt: float) -> planning.TaskResult:
    """The ``TaskResult`` of an optimised task: re-planned at dt, checked and tracked."""
    pl = plan(p, task, res.theta, cfg, dt)
    rep = planning.feasibility(p, pl)
    cl, emax, erms, u_ok = planning.track(p, pl, dt)
    end = np.asarray(end_error(task, pl.q[-1], pl.qd[-1]))
    track_deg = (float(np.degrees(np.abs(np.asarray(pl.q[:, 2] - alpha_reference(task, pl.t))).max()))
                 if int(task.kind) == TRACK_SINE else float("nan"))
    return planning.TaskResult(pl, rep, planning.NO_HUMP, iterations, wall_s, "input",
                               InputPath(res.theta, task, cfg, end, track_deg), cl, emax, erms, u_ok, res.history)
