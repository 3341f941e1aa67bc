"""Crossing the unstable middle by shooting in input space (beyond the paper).

Algorithm 2 plans two coordinates of q and integrates the third from the
zero dynamics, eq. (6). Across the straight pose every such chart is
unstable for every u ∈ U (README, "Crossing the middle"), so no plan of that
kind crosses with u in U. Here the roles are reversed: the DEA inputs are
planned, inside U *by construction*, and q(t) follows from the forward
dynamics, eq. (1), so eq. (6) holds identically along the plan:

    u_i(t) = (1 − e(t)) ū_i(t) + e(t) ρ û σ(Σ_k θ_ik φ_k(t)),   i = 1, 2,

with ``ū`` the smoothstep blend from q_start's static input to q_end's (flat
over each end ramp, so that the envelope hands over to exactly those), ``e``
a smoothstep plateau envelope (0 at both ends, 1 inside; ramps of
``ramp · T``), ``σ`` the logistic function, ``ρ = u_frac`` and ``φ_k``
Gaussian bumps centred on ``K`` equally spaced times with the spacing as
width. Each ``u_i`` is a convex combination of values in ``[0, û]``, so
``u ∈ U`` for every θ. (A logistic, not ``sin²``: ``sin²`` has zero gradient
at ``u = 0``, so an input that starts off would never switch on.)

θ is tuned by Adam (optax) through the RK4 rollout so that the robot arrives
at q_end at rest: the loss is the mean squared scaled state error to
``(q_end, 0)`` over the last ``settle · T`` of the move, plus a penalty on α
overshooting α_end (so that α stays inside the workspace), plus an optional
penalty on α moving backwards (``w_monotone``), plus a small ``|θ|²``. The
initial guess is physical: the DEA that pulls towards q_end switches on
(a bump to ≈ 0.76 û at 0.4 T) and the other one stays near zero; the
optimizer discovers the braking pulse of the other DEA itself.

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

from . import model, planning, simulate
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
        learning_rate, max_iter: Adam's step and the largest number of steps.
        w_overshoot: weight of the α-overshoot penalty (scale 0.1°).
        w_monotone: weight of the backwards-α penalty (scale 0.01 rad/s); 0 = off.
        w_reg: weight of ``|θ|²``.
        end_tol_q, end_tol_v: success: final |q − q_end| ≤ end_tol_q [m, m, rad] and
            |q̇| ≤ end_tol_v [m/s, m/s, rad/s], elementwise.
        overshoot_tol_deg: success: α overshoots α_end by at most this [deg].
        backwards_tol_deg: success: α moves backwards by at most this in total [deg]
            (infinite by default: monotonicity is not required).
    """

    basis: int = 16
    ramp: float = 0.1
    u_frac: float = 0.98
    dt: float = 5e-4
    settle: float = 0.4
    learning_rate: float = 0.1
    max_iter: int = 600
    w_overshoot: float = 1.0
    w_monotone: float = 0.0
    w_reg: float = 1e-4
    end_tol_q: tuple = (1e-5, 1e-5, 1e-4)
    end_tol_v: tuple = (1e-4, 1e-4, 1e-3)
    overshoot_tol_deg: float = 0.1
    backwards_tol_deg: float = float("inf")


class Task(NamedTuple):
    """One crossing task (a pytree of arrays).

    Attributes:
        q_start, q_end: equilibria to leave and reach, f64[3].
        u_start, u_end: their static inputs [N], f64[2].
        duration: T [s].
    """

    q_start: Array
    q_end: Array
    u_start: Array
    u_end: Array
    duration: Array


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


def _smoothstep(x: Array) -> Array:
    x = jnp.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def inputs(p: Params, task: Task, theta: Array, cfg: CrossingConfig, t: Array) -> Array:
    """The planned input u(t) [N], f64[2], at a time t [s] (in U for every θ, f64[2, K])."""
    T = task.duration
    s = t / T
    centres = jnp.linspace(0.0, 1.0, cfg.basis)
    width = 1.0 / (cfg.basis - 1)
    phi = jnp.exp(-0.5 * ((s - centres) / width) ** 2)
    env = _smoothstep(s / cfg.ramp) * _smoothstep((1.0 - s) / cfg.ramp)
    # ū holds u_start over the first ramp and u_end over the last one.
    base = task.u_start + (task.u_end - task.u_start) * _smoothstep((s - cfg.ramp) / (1.0 - 2.0 * cfg.ramp))
    return (1.0 - env) * base + env * cfg.u_frac * p.u_max * jax.nn.sigmoid(theta @ phi)


def initial_theta(task: Task, cfg: CrossingConfig) -> Array:
    """The physical first guess: the DEA pulling towards q_end switches on, the other stays low.

    Increasing α is pulled by DEA 2, decreasing α by DEA 1 (the default robot's geometry).
    """
    centres = jnp.linspace(0.0, 1.0, cfg.basis)
    pull = -3.0 + 4.2 * jnp.exp(-(((centres - 0.4) / 0.15) ** 2))
    low = jnp.full(cfg.basis, -3.0)
    up = task.q_end[2] > task.q_start[2]
    return jnp.stack([jnp.where(up, low, pull), jnp.where(up, pull, low)])


def rollout(p: Params, task: Task, theta: Array, cfg: CrossingConfig, steps: int) -> simulate.Rollout:
    """RK4 rollout of eq. (1) from q_start at rest under u(t), u evaluated at every stage time.

    Returns:
        A ``simulate.Rollout`` on ``steps + 1`` samples; ``u`` is u(t) at the samples.
    """
    dt = task.duration / steps

    def f(x):  # x = [q, q̇, t]
        return jnp.concatenate([simulate.plant_rhs(p, x[:6], inputs(p, task, theta, cfg, x[6])), jnp.ones(1)])

    def step(x, _):
        return simulate.rk4_step(f, x, dt), x

    x0 = jnp.concatenate([task.q_start, jnp.zeros(3), jnp.zeros(1)])
    xN, xs = jax.lax.scan(jax.checkpoint(step), x0, None, length=steps)
    xs = jnp.concatenate([xs, xN[None]])
    u = jax.vmap(lambda tk: inputs(p, task, theta, cfg, tk))(xs[:, 6])
    return simulate.Rollout(xs[:, 6], xs[:, :3], xs[:, 3:6], u)


def end_error(task: Task, q: Array, qd: Array) -> Array:
    """Final-state error ``[q(T) − q_end, q̇(T)]`` [m, m, rad, m/s, m/s, rad/s], f64[6]."""
    return jnp.concatenate([q - task.q_end, qd])


def end_tolerance(cfg: "CrossingConfig") -> Array:
    """The arrival tolerances on ``end_error``, f64[6]."""
    return jnp.concatenate([jnp.asarray(cfg.end_tol_q), jnp.asarray(cfg.end_tol_v)])


class LossAux(NamedTuple):
    """Diagnostics of one loss evaluation: the terms, the final-state error, α's total backwards
    motion [deg] and success."""

    settle: Array
    overshoot: Array
    monotone: Array
    end_error: Array
    backwards_deg: Array
    success: Array


def loss(p: Params, task: Task, theta: Array, cfg: CrossingConfig, steps: int) -> tuple[Array, LossAux]:
    """The input-space planner's loss (module docstring) and its diagnostics."""
    r = rollout(p, task, theta, cfg, steps)
    w = (r.t >= (1.0 - cfg.settle) * task.duration).astype(float)
    err = ((r.q - task.q_end) / _Q_SCALE) ** 2 + (r.qd / _V_SCALE) ** 2
    settle = jnp.sum(w[:, None] * err) / jnp.sum(w)
    sgn = jnp.sign(task.q_end[2] - task.q_start[2])
    over = jax.nn.relu(sgn * (r.q[:, 2] - task.q_end[2]))
    overshoot = jnp.mean(over**2) / jnp.radians(0.1) ** 2
    monotone = jnp.mean(jax.nn.relu(-sgn * r.qd[:, 2]) ** 2) / 0.01**2
    total = settle + cfg.w_overshoot * overshoot + cfg.w_monotone * monotone + cfg.w_reg * jnp.sum(theta**2)
    end = end_error(task, r.q[-1], r.qd[-1])
    tol = end_tolerance(cfg)
    back = jnp.degrees(jnp.sum(jax.nn.relu(-sgn * jnp.diff(r.q[:, 2]))))
    ok = (jnp.all(jnp.abs(end) <= tol) & (jnp.max(over) <= jnp.radians(cfg.overshoot_tol_deg))
          & (back <= cfg.backwards_tol_deg) & jnp.isfinite(total))
    return total, LossAux(settle, overshoot, monotone, end, back, ok)


def _steps(duration: float, dt: float) -> int:
    return max(int(round(duration / dt)), 1)


_COMPILED: dict = {}


def _compiled(p: Params, cfg: CrossingConfig, steps: int):
    """Jitted ``(θ, opt state, task) ↦ (θ', state', loss, aux)``, cached per (config, steps)."""
    key = (cfg, steps)
    if key not in _COMPILED:
        opt = optax.adam(cfg.learning_rate)

        def step(theta, state, task, pp):
            (val, aux), g = jax.value_and_grad(lambda th: loss(pp, task, th, cfg, steps), has_aux=True)(theta)
            g = jnp.where(jnp.isfinite(g), g, 0.0)
            upd, state = opt.update(g, state, theta)
            return optax.apply_updates(theta, upd), state, val, aux

        _COMPILED[key] = (opt, jax.jit(step))
    opt, step = _COMPILED[key]
    return opt, lambda theta, state, task: step(theta, state, task, p)


class CrossingResult(NamedTuple):
    """The tuned input plan of one task.

    Attributes:
        theta: input coefficients, f64[2, K].
        success: the refinement-step rollout ended at (q_end, 0) within tolerance without overshoot.
        iterations: Adam steps taken.
        history: ``{"loss", "settle", "overshoot"}`` per iteration, f64[iterations + 1].
        wall_time_s: wall time of the optimisation [s].
    """

    theta: np.ndarray
    success: bool
    iterations: int
    history: dict
    wall_time_s: float


def optimise(p: Params, task: Task, cfg: CrossingConfig = CrossingConfig(), theta0: Array | None = None,
             quiet: bool = True) -> CrossingResult:
    """Tune the input coefficients with Adam, stopping at the first successful iterate.

    Args:
        p: model parameters.
        task: the crossing (``make_task``).
        cfg: settings.
        theta0: first guess, f64[2, K]; default ``initial_theta``.
        quiet: no progress bar.

    Returns:
        The best iterate (the first successful one, else the lowest loss).
    """
    steps = _steps(float(task.duration), cfg.dt)
    opt, step = _compiled(p, cfg, steps)
    theta = initial_theta(task, cfg) if theta0 is None else jnp.asarray(theta0, float)
    state = opt.init(theta)
    hist = {"loss": [], "settle": [], "overshoot": []}
    best = (np.inf, theta)
    bar = Progress(cfg.max_iter, "crossing (input space)", " it", quiet=quiet)
    t0 = time.perf_counter()
    success, it = False, 0
    for it in range(cfg.max_iter + 1):
        new, new_state, val, aux = step(theta, state, task)
        val = float(val)
        for k, v in (("loss", val), ("settle", aux.settle), ("overshoot", aux.overshoot)):
            hist[k].append(float(v))
        if np.isfinite(val) and val < best[0]:
            best = (val, theta)
        if bool(aux.success):
            best, success = (val, theta), True
            break
        if it == cfg.max_iter:
            break
        theta, state = new, new_state
        bar.update(1, f"loss {val:.3g}")
    bar.update(cfg.max_iter - bar.done)
    bar.close()
    return CrossingResult(np.asarray(best[1]), success, it, {k: np.asarray(v) for k, v in hist.items()},
                          time.perf_counter() - t0)


def plan(p: Params, task: Task, theta: Array, cfg: CrossingConfig = CrossingConfig(),
         dt: float = simulate.DEFAULT_DT) -> planning.Plan:
    """The plan of an input profile: the rollout at step dt, with q̈ from eq. (1) and u by inverse dynamics."""
    r = rollout(p, task, jnp.asarray(theta), cfg, _steps(float(task.duration), dt))
    qdd = jax.vmap(lambda q, qd, u: model.forward_dynamics(p, q, qd, u))(r.q, r.qd, r.u)
    return planning._plan_from_samples(p, r.t, r.q, r.qd, qdd)


class InputPath(NamedTuple):
    """What the ``input`` parametrization stores as its path: the coefficients and the task."""

    theta: np.ndarray
    task: Task
    config: CrossingConfig
    end_error: np.ndarray


def arrived(end_err: Array, cfg: CrossingConfig) -> bool:
    """The plan ends at q_end at rest: ``|end_error| ≤ end_tolerance(cfg)`` elementwise."""
    return bool(np.all(np.abs(np.asarray(end_err)) <= np.asarray(end_tolerance(cfg))))


def crossing_task(p: Params, ws_q: np.ndarray, ws_stable: np.ndarray, alpha_start: float, alpha_end: float,
                  duration: float, cfg: CrossingConfig = CrossingConfig(), dt: float = simulate.DEFAULT_DT,
                  quiet: bool = True) -> planning.TaskResult:
    """Plan a quintic-style move (rest to rest) in input space, then track it with PFL.

    Args:
        p: model parameters.
        ws_q, ws_stable: the workspace's equilibria and stability flags.
        alpha_start, alpha_end: requested angles [rad] (the nearest workspace equilibria are used).
        duration: T [s].
        cfg: settings.
        dt: step of the final plan and closed loop [s].
        quiet: no progress bar.

    Returns:
        A ``planning.TaskResult`` with ``parametrization = "input"``; ``path`` is an ``InputPath``.
    """
    q_start = planning.nearest_equilibrium(ws_q, ws_stable, alpha_start)
    q_end = planning.nearest_equilibrium(ws_q, ws_stable, alpha_end)
    task = make_task(p, q_start, q_end, duration)
    res = optimise(p, task, cfg, quiet=quiet)
    pl = plan(p, task, res.theta, cfg, dt)
    rep = planning.feasibility(p, pl)
    cl, emax, erms, u_ok = planning.track(p, pl, dt)
    end = np.asarray(end_error(task, pl.q[-1], pl.qd[-1]))
    return planning.TaskResult(pl, rep, planning.NO_HUMP, res.iterations, res.wall_time_s, "input",
                               InputPath(res.theta, task, cfg, end), cl, emax, erms, u_ok, res.history)
