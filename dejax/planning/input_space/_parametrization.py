"""The input-space parametrization: tasks, settings, the inputs u(θ, t) inside U, and the rollout."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ... import model, simulate
from ...model import Array, Params
from .._band import pinned_centre
from .._common import PlanningError
from .._profiles import sinusoid
from .._tasks import band_task
from .._zero_dynamics import FEASIBILITY_TOL

_Q_SCALE = jnp.array([1e-4, 1e-4, 1e-3])  # settle error scales [m, m, rad]


_V_SCALE = jnp.array([1e-3, 1e-3, 1e-2])  # [m/s, m/s, rad/s]


class InputSpaceConfig(NamedTuple):
    """Settings of the input-space planner (static: one compilation per config).

    Attributes:
        basis: number K of Gaussian bumps per input.
        ramp: envelope ramp at each end, as a fraction of the duration.
        u_frac: ρ, the largest planned input as a fraction of û (margin for feedback).
        u_floor: φ₀, the smallest planned input as a fraction of û where the envelope is 1 (margin
            for feedback that pushes down); ``0 ≤ u_floor < u_frac``. The envelope's hand-over
            to the end poses' static inputs may lie below it.
        track_stop: a sine's optimisation stops only once ``|α − α_ref| ≤ track_stop ·
            track_tol_deg`` at every sample (a plan well inside its goal, leaving the tolerance
            to the feedback); ``goal_met`` still judges ``track_tol_deg``.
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
    u_floor: float = 0.0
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
    track_stop: float = 1.0


REST_TO_REST, TRACK_SINE = 0, 1
"""``Task.kind``: arrive at q_end at rest, or follow α(t) = center + amp·sin(2π·freq·t)."""


TRACK_SCALE = jnp.radians(0.1)
"""Scale of the α tracking residual of a ``TRACK_SINE`` task [rad]."""


SINE_BUMP_SPACING_S = 1.0 / 12.0
"""Largest spacing of a sine plan's input bumps [s] (``default_config``)."""


ROBUST_U_FRAC = 0.85
"""``default_config``'s largest planned input as a fraction of û: the rest is headroom for the
feedback of a sampled controller on a mismatched robot (``docs/execution.md``)."""


SINE_TRACK_STOP = 0.2
"""``default_config``'s ``track_stop`` for a sine: its optimisation runs on until α is within a fifth
of the tolerance (or the steps run out), leaving the rest of the tolerance to the feedback."""


def default_config(profile: str, amp: float = 0.0, duration: float = 1.0) -> InputSpaceConfig:
    """The settings ``dejax plan`` and ``dejax reproduce`` use for a profile.

    Both kinds plan with ``u ≤ ROBUST_U_FRAC û`` (headroom for feedback; no floor: the other
    DEA pushes the other way). A rest-to-rest move (``"quintic"``) keeps the other defaults. A
    sine of amplitude ``amp`` [rad] over ``duration`` [s] gets 300 Adam steps of 800, the
    tolerance ``min(0.25°, 5 % of |amp|)``, the stop ``SINE_TRACK_STOP`` and
    ``max(25, ⌈12 T⌉ + 1)`` bumps: at least 25 (the Fig. 5 swing crosses the middle three
    times), and at most ``SINE_BUMP_SPACING_S`` apart (fewer bumps stall off the sine;
    ``docs/benchmarks.md``).
    """
    if profile == "sine":
        basis = max(25, int(np.ceil(duration / SINE_BUMP_SPACING_S - 1e-9)) + 1)
        return InputSpaceConfig(basis=basis, u_frac=ROBUST_U_FRAC, adam_iter=300, max_iter=800,
                              track_tol_deg=min(0.25, 0.05 * abs(float(np.degrees(amp)))),
                              track_stop=SINE_TRACK_STOP)
    return InputSpaceConfig(u_frac=ROBUST_U_FRAC)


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
    """A ``TRACK_SINE`` task's α(t) = center + amp·sin(2π·freq·t) [rad] (``sinusoid``)."""
    return sinusoid(task.amp, task.freq, task.center)(t)


_static_input = jax.jit(model.static_input)
"""``model.static_input`` as one program (called on the host, it would compile each of its operations)."""


def make_task(p: Params, q_start: Array, q_end: Array, duration: float) -> Task:
    """A ``Task`` between two equilibria (their static inputs must lie in U).

    Raises:
        PlanningError: for a duration ≤ 0 or an end whose static input is outside U.
    """
    if not duration > 0:
        raise PlanningError(f"duration={duration!r} must be > 0 s")
    us = []
    for name, q in (("start", q_start), ("end", q_end)):
        u = np.asarray(_static_input(p, np.asarray(q, float)))
        if not ((u >= -FEASIBILITY_TOL * p.u_max).all() and (u <= p.u_max * (1 + 1e-9)).all()):
            raise PlanningError(f"the {name} pose's static input {u.tolist()} N is outside "
                                         f"U = [0, {p.u_max:.4f}] N")
        us.append(jnp.asarray(np.clip(u, 0.0, p.u_max)))
    return Task(jnp.asarray(q_start, float), jnp.asarray(q_end, float), us[0], us[1], jnp.asarray(float(duration)))


_centre_tangent = jax.jit(jax.jacfwd(pinned_centre, argnums=2))
"""``d pinned_centre / dx`` at a station, f64[3], as one program."""


def make_sine_task(p: Params, q_start: Array, qd_start: Array, amp: float, freq: float, duration: float) -> Task:
    """A ``TRACK_SINE`` task: follow α(t) = α_start + amp·sin(2π·freq·t) from ``(q_start, qd_start)``.

    Raises:
        PlanningError: for a duration or frequency ≤ 0, or a start whose static input is outside U.
    """
    if not freq > 0:
        raise PlanningError(f"sine frequency {freq!r} must be > 0 Hz")
    task = make_task(p, q_start, q_start, duration)
    return task._replace(kind=jnp.asarray(TRACK_SINE), qd_start=jnp.asarray(qd_start, float),
                         amp=jnp.asarray(float(amp)), freq=jnp.asarray(float(freq)), center=task.q_start[2])


def sine_task(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray, amp: float, freq: float,
              center: float, duration: float) -> Task:
    """The ``TRACK_SINE`` task of a workspace: the band parametrization's start, moving along the band.

    q_start is the centre equilibrium that ``band_task`` starts its sine from; the
    initial velocity is the pinned centreline's tangent there, scaled so that
    ``α̇(0) = 2π·freq·amp``.

    Raises:
        PlanningError: for bad arguments (as ``band_task``), or a band with no α slope there.
    """
    spec = band_task(p, ws_q, ws_u, ws_stable, "sine", amp, freq, duration, center)
    tangent = np.asarray(_centre_tangent(spec.band, spec.pins, spec.x0))
    if abs(tangent[2]) < 1e-9:
        raise PlanningError("the band has no alpha slope at the sine's start pose")
    qd0 = tangent * (2.0 * np.pi * freq * amp) / tangent[2]
    return make_sine_task(p, np.asarray(spec.q_end), qd0, amp, freq, duration)


def _smoothstep(x: Array) -> Array:
    x = jnp.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


_EPS = 1e-4
"""Floor of ``ū / (ρ û)`` inside the logit, so that a 0 V end pose has a finite offset."""


def _basis(cfg: InputSpaceConfig, s: Array) -> Array:
    """The Gaussian bumps ``φ_k(s)`` at normalised times s, f64[..., K]."""
    centres = jnp.linspace(0.0, 1.0, cfg.basis)
    width = 1.0 / (cfg.basis - 1)
    return jnp.exp(-0.5 * ((s[..., None] - centres) / width) ** 2)


def _fit(cfg: InputSpaceConfig, s: Array, target: Array) -> Array:
    """Least-squares coefficients f64[2, K] of ``target`` (f64[2, S], at the normalised times s) in the bumps."""
    return jnp.linalg.lstsq(_basis(cfg, s), target.T)[0].T


def _static_blend(task: Task, cfg: InputSpaceConfig, s: Array) -> Array:
    """ū(s) [N] at a normalised time s: u_start over the first ramp, u_end over the last one, a
    smoothstep between, f64[2]."""
    return task.u_start + (task.u_end - task.u_start) * _smoothstep((s - cfg.ramp) / (1.0 - 2.0 * cfg.ramp))


def _offset(p: Params, task: Task, cfg: InputSpaceConfig, s: Array) -> Array:
    """``logit((ū/û − φ₀) / (ρ − φ₀))``: with this offset θ = 0 plans exactly the static blend ū
    where it lies in ``[φ₀ û, ρ û]`` (and the nearer bound elsewhere)."""
    x = jnp.clip((_static_blend(task, cfg, s) - cfg.u_floor * p.u_max) / ((cfg.u_frac - cfg.u_floor) * p.u_max),
                 _EPS, 1.0 - _EPS)
    return jnp.log(x) - jnp.log1p(-x)


def inputs(p: Params, task: Task, theta: Array, cfg: InputSpaceConfig, t: Array) -> Array:
    """The planned input u(t) [N], f64[2], at a time t [s] (in U for every θ, f64[2, K]).

    ``u = (1 − e) ū + e û (φ₀ + (ρ − φ₀) σ(offset + θ φ(s)))``: where the envelope e is 1, u lies in
    ``[φ₀ û, ρ û]`` (``cfg.u_floor``, ``cfg.u_frac``).
    """
    s = t / task.duration
    env = _smoothstep(s / cfg.ramp) * _smoothstep((1.0 - s) / cfg.ramp)
    env = jnp.where(task.kind == TRACK_SINE, 1.0, env)  # a swing starts and ends moving: no hand-over
    w = _offset(p, task, cfg, s) + theta @ _basis(cfg, s)
    bounded = cfg.u_floor * p.u_max + (cfg.u_frac - cfg.u_floor) * p.u_max * jax.nn.sigmoid(w)
    return (1.0 - env) * _static_blend(task, cfg, s) + env * bounded


def initial_theta(p: Params, task: Task, cfg: InputSpaceConfig) -> Array:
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


def segment(p: Params, task: Task, theta: Array, cfg: InputSpaceConfig, x0: Array, t0: Array, dt: Array,
            steps: int) -> tuple[Array, Array]:
    """RK4 integration of eq. (1) under u(t) from the state ``x0 = [q, q̇]`` (f64[6]) at the time ``t0``
    [s], ``steps`` steps of ``dt`` [s], u evaluated at every stage time. The time is integrated with
    the state (``ṫ = 1``), so a sample's time is ``t0`` plus the steps summed, equal to ``t0 + k dt``
    to round-off. Jittable and vmappable over ``x0`` and ``t0``; ``steps`` is static (a Python int).

    Returns:
        ``(x_end, xs)``: the final ``[q, q̇, t]``, f64[7], and the ``steps`` samples before it
        (the first is ``[x0, t0]``), f64[steps, 7].
    """
    def f(x):  # x = [q, q̇, t]
        return jnp.concatenate([simulate.plant_rhs(p, x[:6], inputs(p, task, theta, cfg, x[6])), jnp.ones(1)])

    def step(x, _):
        return simulate.rk4_step(f, x, dt), x

    # Checkpointed and not unrolled: storing the residuals costs more than recomputing them, and
    # unrolling slows both the step and its compilation (docs/benchmarks.md).
    return jax.lax.scan(jax.checkpoint(step), jnp.concatenate([x0, jnp.reshape(t0, (1,))]), None, length=steps)


def rollout(p: Params, task: Task, theta: Array, cfg: InputSpaceConfig, steps: int) -> simulate.Rollout:
    """RK4 rollout of eq. (1) from (q_start, qd_start) under u(t), u evaluated at every stage time.

    Returns:
        A ``simulate.Rollout`` on ``steps + 1`` samples; ``u`` is u(t) at the samples.
    """
    x0 = jnp.concatenate([task.q_start, task.qd_start])
    xN, xs = segment(p, task, theta, cfg, x0, jnp.zeros(()), task.duration / steps, steps)
    return samples(p, task, theta, cfg, jnp.concatenate([xs, xN[None]]))


def samples(p: Params, task: Task, theta: Array, cfg: InputSpaceConfig, xs: Array) -> simulate.Rollout:
    """The ``simulate.Rollout`` on N samples of the states ``xs = [q, q̇, t]``, f64[N, 7] (for example
    ``segment``'s samples with its final state appended): t f64[N] [s], q and q̇ f64[N, 3], and the
    planned u(t) [N] f64[N, 2]."""
    u = jax.vmap(lambda tk: inputs(p, task, theta, cfg, tk))(xs[:, 6])
    return simulate.Rollout(xs[:, 6], xs[:, :3], xs[:, 3:6], u)


def _stage_step(p: Params, x: Array, us: Array, dt: Array) -> Array:
    """One RK4 step of eq. (1) from ``x = [q, q̇]`` (f64[6]) with its stage inputs given: ``us`` f64[3, 2]
    holds u at the step's start, middle (stages 2 and 3) and end, where ``segment``'s step evaluates it."""
    return simulate.rk4_stages(lambda xx, u: (simulate.plant_rhs(p, xx, u), ()), x, dt, us)[0]


SENSITIVITY_UNROLL = 1
"""``rollout_sensitivity``'s scan unroll (larger unrolls compile slower and run no faster on a CPU)."""


def rollout_sensitivity(p: Params, task: Task, theta: Array, cfg: InputSpaceConfig,
                        steps: int) -> tuple[simulate.Rollout, Array]:
    """``rollout`` and the sensitivity of its states to θ, by the chain rule through each step.

    The state sensitivity ``S_k = ∂[q, q̇]_k / ∂θ`` obeys ``S_{k+1} = Ψ_x S_k + Ψ_u ∂u_k/∂θ``, where
    ``Ψ(x, u_k)`` is the RK4 step (``_stage_step``) and ``u_k`` its three stage inputs: the step's
    Jacobian (12 tangents through the model) is formed once per step and multiplied into the 2K
    columns of S, instead of pushing 2K tangents through the model as forward mode does. The result
    is forward mode's Jacobian of the same discrete rollout, to round-off; the samples' times and
    states are ``rollout``'s to round-off (the stage times and step of ``segment``'s
    ``simulate.rk4_step``, which ``_stage_step`` takes with the stage inputs as arguments).

    Returns:
        ``(rollout, S)``: the ``simulate.Rollout`` on ``steps + 1`` samples, and S f64[steps + 1, 6, 2, K].
    """
    dt = task.duration / steps
    n_theta = theta.size

    def u_and_jac(t):  # (∂u/∂θ f64[2, 2, K], u f64[2]) at the time t, u evaluated once
        def u(th):
            v = inputs(p, task, th, cfg, t)
            return v, v
        return jax.jacfwd(u, has_aux=True)(theta)

    def psi(z):
        y = _stage_step(p, z[:6], z[6:].reshape(3, 2), dt)
        return y, y

    def step(carry, _):
        x, t, S = carry
        ts = jnp.stack([t, t + 0.5 * dt, t + dt])  # the stage times of segment's rk4_step
        dU, us = jax.vmap(u_and_jac)(ts)
        dU = dU.reshape(6, n_theta)
        Jz, x_next = jax.jacfwd(psi, has_aux=True)(jnp.concatenate([x, us.ravel()]))
        t_next = simulate.rk4_step(jnp.ones_like, t, dt)  # segment's time row (ṫ = 1)
        return (x_next, t_next, Jz[:, :6] @ S + Jz[:, 6:] @ dU), (jnp.concatenate([x, t[None]]), S)

    x0 = jnp.concatenate([task.q_start, task.qd_start])
    (xN, tN, SN), (xs, Ss) = jax.lax.scan(step, (x0, jnp.zeros(()), jnp.zeros((6, n_theta))), None, length=steps,
                                          unroll=SENSITIVITY_UNROLL)
    xs = jnp.concatenate([xs, jnp.concatenate([xN, tN[None]])[None]])
    Ss = jnp.concatenate([Ss, SN[None]]).reshape(steps + 1, 6, *theta.shape)
    return samples(p, task, theta, cfg, xs), Ss
