"""Algorithm 2 (paper §III-B): task-space trajectories from the equilibrium set.

The paper's parametrization, implemented here:

1. plan α(t): a quintic with zero velocity and acceleration at both ends, a
   sinusoid, or any jnp function of t;
2. ``qy(t) = P10(α(t)) + hump(t)``: a 10th-order Chebyshev fit of qy over
   one path through the equilibrium set A (``fit_qy``), plus a 9th-order
   correction hump in time (``hump``);
3. qx(t) from the zero dynamics, eq. (6), ``J0ᵀ(M q̈ + D q̇ + G) = 0`` with
   ``J0 = J₁ × J₂``, integrated by RK4 from q_start (``plan``);
4. the open-loop input ``u = (J Jᵀ)⁻¹ J (M q̈ + D q̇ + G)`` and the actuated
   reference ``za*(t) = l_DE(q(t))`` with its derivatives;
5. feasibility: ``u(t) ∈ U`` (``feasibility``); the paper's random retry over
   hump parameters (``random_retry``).

Everything is a pure function of its arguments; time functions are
differentiated by autodiff, so any smooth jnp function of t can be a profile.
"""

from __future__ import annotations

import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import control, model
from .model import Array, Params

TimeFn = Callable[[Array], Array]


# --------------------------------------------------------------------------
# Time profiles
# --------------------------------------------------------------------------

def quintic(a0: float, a1: float, duration: float) -> TimeFn:
    """``a0 + (a1 − a0)(10s³ − 15s⁴ + 6s⁵)``, ``s = t/T``: zero velocity and acceleration at both ends."""
    def f(t):
        s = jnp.clip(t / duration, 0.0, 1.0)
        return a0 + (a1 - a0) * s**3 * (10.0 - 15.0 * s + 6.0 * s**2)

    return f


def sinusoid(amp: float, freq: float, center: float = 0.0) -> TimeFn:
    """``center + amp·sin(2π·freq·t)`` (amp and center in rad, freq in Hz)."""
    def f(t):
        return center + amp * jnp.sin(2.0 * jnp.pi * freq * t)

    return f


def derivatives(f: TimeFn, t: Array) -> tuple[Array, Array, Array]:
    """``(f, ḟ, f̈)`` at t by forward-mode autodiff."""
    df = jax.grad(f)
    return f(t), df(t), jax.grad(df)(t)


class Hump(NamedTuple):
    """The qy correction hump (paper: 9th-order polynomial in time).

    ``h(s) = s³(1 − s)³ c(s)``, ``s = t/T``, c a cubic: zero position,
    velocity and acceleration at both ends by construction. The 4
    coefficients of c are fixed by the peak conditions ``h(s_p) = height``,
    ``h'(s_p) = 0``, ``h''(s_p) = −height/width²`` and ``h'''(s_p) = 0``
    (locally a symmetric bump of curvature width ``width``), a 4×4 linear
    system that is regular for ``0 < s_p < 1``.

    Attributes:
        height: peak height [m].
        peak: peak time as a fraction of the duration, in (0, 1).
        width: width as a fraction of the duration, > 0.
    """

    height: Array
    peak: Array
    width: Array


def _hump_basis(s: Array) -> Array:
    """``s³(1−s)³ s^j`` for j = 0..3 and their first three derivatives, f64[4, 4] (row: derivative)."""
    def basis(x):
        return x**3 * (1.0 - x) ** 3 * jnp.array([1.0, x, x**2, x**3])

    d1 = jax.jacfwd(basis)
    d2 = jax.jacfwd(d1)
    d3 = jax.jacfwd(d2)
    return jnp.stack([basis(s), d1(s), d2(s), d3(s)])


def hump_coefficients(h: Hump) -> Array:
    """The 4 free coefficients of the cubic c(s), f64[4]."""
    rhs = jnp.stack([h.height, 0.0 * h.height, -h.height / h.width**2, 0.0 * h.height])
    return jnp.linalg.solve(_hump_basis(h.peak), rhs)


def hump_fn(h: Hump, duration: float) -> TimeFn:
    """The hump as a function of time t [s] → [m]."""
    c = hump_coefficients(h)

    def f(t):
        s = jnp.clip(t / duration, 0.0, 1.0)
        return s**3 * (1.0 - s) ** 3 * (c[0] + c[1] * s + c[2] * s**2 + c[3] * s**3)

    return f


# --------------------------------------------------------------------------
# The qy(α) fit over the equilibrium set
# --------------------------------------------------------------------------

class QyFit(NamedTuple):
    """A Chebyshev fit ``qy = Σ c_k T_k(x)``, ``x = (2α − (hi + lo))/(hi − lo)`` ∈ [−1, 1].

    Attributes:
        coeffs: Chebyshev coefficients c_0 … c_10 [m].
        lo, hi: the α range of the fitted points [rad].
        rms: RMS residual of the fit over its points [m].
        points: the (α, qy) points used, f64[K, 2].
    """

    coeffs: Array
    lo: Array
    hi: Array
    rms: Array
    points: Array


def chebyshev_eval(coeffs: Array, x: Array) -> Array:
    """Clenshaw evaluation of ``Σ c_k T_k(x)`` (differentiable)."""
    b1 = jnp.zeros_like(x)
    b2 = jnp.zeros_like(x)
    for c in coeffs[:0:-1]:
        b1, b2 = 2.0 * x * b1 - b2 + c, b1
    return x * b1 - b2 + coeffs[0]


def qy_of_alpha(fit: QyFit, alpha: Array) -> Array:
    """``P10(α)`` [m]."""
    x = (2.0 * alpha - (fit.hi + fit.lo)) / (fit.hi - fit.lo)
    return chebyshev_eval(fit.coeffs, x)


def path_through_set(q: np.ndarray, q_start: np.ndarray, q_end: np.ndarray, bins: int = 200) -> np.ndarray:
    """One path through the equilibrium set between two of its points.

    The set is multi-valued in the (α, qy) projection. Between the end
    angles, α is cut into ``bins`` bins; walking from q_start, each bin keeps
    the equilibrium nearest (in (qx, qy)) to the one kept before.

    Returns:
        The chosen rows of ``q``, ordered in α from q_start to q_end, f64[K, 3].
    """
    lo, hi = sorted((q_start[2], q_end[2]))
    inside = q[(q[:, 2] >= lo) & (q[:, 2] <= hi)]
    edges = np.linspace(lo, hi, bins + 1)
    order = edges if q_start[2] <= q_end[2] else edges[::-1]
    chosen, prev = [q_start], q_start
    for a, b in zip(order[:-1], order[1:]):
        sel = inside[(inside[:, 2] >= min(a, b)) & (inside[:, 2] <= max(a, b))]
        if len(sel):
            prev = sel[np.argmin(np.linalg.norm(sel[:, :2] - prev[:2], axis=1))]
            chosen.append(prev)
    chosen.append(q_end)
    return np.unique(np.array(chosen), axis=0)


def fit_qy(q_path: np.ndarray, q_start: np.ndarray, q_end: np.ndarray, degree: int = 10) -> QyFit:
    """Least-squares Chebyshev fit of qy(α) over a path, passing exactly through both ends.

    Conditioning: α is mapped to [−1, 1] and the Chebyshev basis is used, so
    the normal matrix stays well conditioned for degree 10; the two end
    conditions are imposed as equality constraints (KKT system). With fewer
    than ``degree + 1`` distinct points the degree is lowered.

    Args:
        q_path: equilibria along one path (``path_through_set``), f64[K, 3].
        q_start, q_end: the end equilibria, f64[3].
        degree: polynomial degree (the paper's 10).
    """
    a = np.concatenate([q_path[:, 2], [q_start[2], q_end[2]]])
    lo, hi = a.min(), a.max()
    if hi - lo < 1e-9:
        raise ValueError("the start and end angles coincide; nothing to fit")
    x = (2 * q_path[:, 2] - (hi + lo)) / (hi - lo)
    deg = int(min(degree, max(len(np.unique(np.round(x, 12))) - 1, 1)))
    V = np.polynomial.chebyshev.chebvander(x, deg)
    xe = (2 * np.array([q_start[2], q_end[2]]) - (hi + lo)) / (hi - lo)
    C = np.polynomial.chebyshev.chebvander(xe, deg)
    d = np.array([q_start[1], q_end[1]])
    kkt = np.block([[V.T @ V, C.T], [C, np.zeros((2, 2))]])
    rhs = np.concatenate([V.T @ q_path[:, 1], d])
    sol = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
    coeffs = np.zeros(degree + 1)
    coeffs[: deg + 1] = sol[: deg + 1]
    rms = float(np.sqrt(np.mean((V @ sol[: deg + 1] - q_path[:, 1]) ** 2)))
    return QyFit(jnp.asarray(coeffs), jnp.asarray(lo), jnp.asarray(hi), jnp.asarray(rms),
                 jnp.asarray(q_path[:, [2, 1]]))


# --------------------------------------------------------------------------
# Zero dynamics, inverse dynamics and the plan
# --------------------------------------------------------------------------

class Plan(NamedTuple):
    """A planned trajectory on N + 1 samples.

    Attributes:
        t: times [s], f64[N+1].
        q, qd, qdd: configuration and its derivatives, f64[N+1, 3].
        u: open-loop input along the plan [N], f64[N+1, 2].
        z: collocated coordinates, f64[N+1, 3].
        ref: the actuated reference ``za*, ża*, z̈a*`` for eq. (3), f64[N+1, 2] each.
    """

    t: Array
    q: Array
    qd: Array
    qdd: Array
    u: Array
    z: Array
    ref: control.Reference


def annihilator(p: Params, q: Array) -> Array:
    """``J0 = J₁ × J₂``: a right annihilator of J (``J J0 = 0``), f64[3]."""
    J = model.actuation_jacobian(p, q)
    return jnp.cross(J[0], J[1])


def zero_dynamics_residual(p: Params, q: Array, qd: Array, qdd: Array) -> Array:
    """``J0ᵀ(M q̈ + D q̇ + G)`` [N m/m…] — zero along a consistent plan (eq. 6)."""
    f = model.mass_matrix(p) @ qdd + model.damping_matrix(p, q) @ qd + model.generalized_force(p, q)
    return annihilator(p, q) @ f


def _qxdd(p: Params, qx: Array, qxd: Array, qy3, al3) -> Array:
    """Eq. (6) solved for q̈x given qy and α with their derivatives."""
    q = jnp.stack([qx, qy3[0], al3[0]])
    qd = jnp.stack([qxd, qy3[1], al3[1]])
    j0 = annihilator(p, q)
    rest = j0 @ (model.damping_matrix(p, q) @ qd + model.generalized_force(p, q))
    return -(j0[1] * p.m * qy3[2] + j0[2] * p.Jp * al3[2] + rest) / (j0[0] * p.m)


def plan(p: Params, alpha_fn: TimeFn, qy_fn: TimeFn, qx0: float, duration: float, dt: float,
         qxd0: float = 0.0) -> Plan:
    """Steps 3–4 of Algorithm 2: integrate eq. (6) for qx and compute u along the plan.

    Args:
        p: model parameters.
        alpha_fn, qy_fn: planned α(t) [rad] and qy(t) [m] (jnp functions of t).
        qx0: qx at t = 0 [m] (q_start's).
        qxd0: q̇x at t = 0 [m/s] (0 for a start at rest).
        duration: T [s]; the plan has ``round(T/dt) + 1`` samples.
        dt: RK4 step [s].
    """
    n = int(round(duration / dt))
    ts = jnp.arange(n + 1) * dt

    def rhs(x, t):
        return jnp.stack([x[1], _qxdd(p, x[0], x[1], derivatives(qy_fn, t), derivatives(alpha_fn, t))])

    def step(x, t):
        k1 = rhs(x, t)
        k2 = rhs(x + 0.5 * dt * k1, t + 0.5 * dt)
        k3 = rhs(x + 0.5 * dt * k2, t + 0.5 * dt)
        k4 = rhs(x + dt * k3, t + dt)
        return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4), x

    x0 = jnp.array([qx0, qxd0])
    xN, xs = jax.lax.scan(step, x0, ts[:-1])
    xs = jnp.concatenate([xs, xN[None]])
    qy3 = jax.vmap(lambda t: jnp.stack(derivatives(qy_fn, t)))(ts)
    al3 = jax.vmap(lambda t: jnp.stack(derivatives(alpha_fn, t)))(ts)
    qxdd = jax.vmap(lambda x, a, b: _qxdd(p, x[0], x[1], a, b))(xs, qy3, al3)
    q = jnp.stack([xs[:, 0], qy3[:, 0], al3[:, 0]], axis=-1)
    qd = jnp.stack([xs[:, 1], qy3[:, 1], al3[:, 1]], axis=-1)
    qdd = jnp.stack([qxdd, qy3[:, 2], al3[:, 2]], axis=-1)

    def at(qq, qqd, qqdd):
        J = model.actuation_jacobian(p, qq)
        _, dJ = jax.jvp(lambda x: model.actuation_jacobian(p, x), (qq,), (qqd,))
        u = model.inverse_dynamics(p, qq, qqd, qqdd)
        z = jnp.concatenate([model.actuator_lengths(p, qq), qq[2:]])
        return u, z, J @ qqd, J @ qqdd + dJ @ qqd

    u, z, zad, zadd = jax.vmap(at)(q, qd, qdd)
    return Plan(ts, q, qd, qdd, u, z, control.Reference(z[:, :2], zad, zadd))


class Feasibility(NamedTuple):
    """Input-bound report of a plan.

    Attributes:
        feasible: ``0 ≤ u ≤ û`` at every sample.
        u_min, u_max: extreme inputs [N].
        worst_time: time of the largest violation (or of the smallest margin) [s].
        margin: ``min(u, û − u)`` over the plan [N]; negative when infeasible.
        diverged: the zero dynamics blew up (non-finite or |u| > 1e3 û).
    """

    feasible: Array
    u_min: Array
    u_max: Array
    worst_time: Array
    margin: Array
    diverged: Array


FEASIBILITY_TOL = 1e-9
"""Round-off allowance on the input bounds, relative to û: a plan that starts
at a 0 V pose has u = 0 there exactly, which arithmetic lands within ±1e-15 N."""


def feasibility(p: Params, pl: Plan) -> Feasibility:
    """Check ``u ∈ U`` at every sample (within ``FEASIBILITY_TOL · û``)."""
    margins = jnp.minimum(pl.u, p.u_max - pl.u).min(axis=1)
    k = jnp.argmin(margins)
    diverged = ~jnp.all(jnp.isfinite(pl.u)) | (jnp.max(jnp.abs(pl.u)) > 1e3 * p.u_max)
    ok = ~diverged & (margins[k] >= -FEASIBILITY_TOL * p.u_max)
    return Feasibility(ok, pl.u.min(), pl.u.max(), pl.t[k], margins[k], diverged)


# --------------------------------------------------------------------------
# The paper's planner with its random retry
# --------------------------------------------------------------------------

class RetryResult(NamedTuple):
    plan: Plan
    report: Feasibility
    hump: Hump
    iterations: int
    wall_time_s: float


def random_retry(p: Params, alpha_fn: TimeFn, fit: QyFit, qx0: float, duration: float, dt: float,
                 max_iter: int = 200, seed: int = 0, max_height: float = 1e-4, qxd0: float = 0.0) -> RetryResult:
    """Algorithm 2's main loop: random humps until ``u(t) ∈ U`` or ``max_iter``.

    Iteration 0 is the plan without a hump. Each further iteration draws a
    hump with height uniform in ``±max_height`` [m], peak in (0.1, 0.9) and
    width in (0.05, 0.3) of the duration (seeded, reproducible).

    Returns:
        The first feasible plan, or the one with the largest input margin
        when none was feasible, with its hump, iterations and wall time.
    """
    @jax.jit
    def attempt(h: Hump):
        hf = hump_fn(h, duration)
        pl = plan(p, alpha_fn, lambda t: qy_of_alpha(fit, alpha_fn(t)) + hf(t), qx0, duration, dt, qxd0)
        return pl, feasibility(p, pl)

    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    best = None
    for it in range(max_iter + 1):
        if it == 0:
            h = Hump(jnp.array(0.0), jnp.array(0.5), jnp.array(0.2))
        else:
            h = Hump(jnp.array(rng.uniform(-max_height, max_height)), jnp.array(rng.uniform(0.1, 0.9)),
                     jnp.array(rng.uniform(0.05, 0.3)))
        pl, rep = attempt(h)
        if best is None or float(rep.margin) > float(best[1].margin):
            best = (pl, rep, h)
        if bool(rep.feasible):
            break
    return RetryResult(best[0], best[1], best[2], it, time.perf_counter() - t0)


# --------------------------------------------------------------------------
# Tasks: from requested angles to a planned and tracked trajectory
# --------------------------------------------------------------------------

ALPHA_TOL_DEG = 0.5
"""Largest allowed gap [deg] between a requested angle and the workspace's nearest equilibrium."""


class PlanningError(ValueError):
    """A planning request that cannot be met (reported as a user error)."""


def nearest_equilibrium(ws_q: np.ndarray, ws_stable: np.ndarray, alpha: float,
                        tol_deg: float = ALPHA_TOL_DEG) -> np.ndarray:
    """The workspace equilibrium nearest in α (stable ones preferred), f64[3].

    Raises:
        PlanningError: when no equilibrium lies within ``tol_deg`` of α.
    """
    gap = np.abs(ws_q[:, 2] - alpha)
    for mask in (ws_stable.astype(bool), np.ones(len(ws_q), bool)):
        if mask.any() and gap[mask].min() <= np.radians(tol_deg):
            k = np.nonzero(mask)[0][np.argmin(gap[mask])]
            return ws_q[k]
    lo, hi = np.degrees(ws_q[:, 2].min()), np.degrees(ws_q[:, 2].max())
    raise PlanningError(f"no equilibrium within {tol_deg} deg of alpha={np.degrees(alpha):.3f} deg in the "
                        f"workspace (its equilibria span {lo:.2f} .. {hi:.2f} deg)")


class TaskResult(NamedTuple):
    """A planned, tracked trajectory and its reports."""

    plan: Plan
    report: Feasibility
    hump: Hump
    iterations: int
    wall_time_s: float
    fit: QyFit
    closed_loop: object
    tracking_max: float
    tracking_rms: float
    closed_loop_u_ok: bool


def run_task(p: Params, ws_q: np.ndarray, ws_stable: np.ndarray, profile: str, a: float, b: float,
             duration: float, center: float = 0.0, dt: float = 1e-4, max_iter: int = 200,
             seed: int = 0) -> TaskResult:
    """Plan (paper parametrization, random retry) and track one task.

    Args:
        p: model parameters.
        ws_q, ws_stable: the workspace equilibria and their stability flags.
        profile: ``"quintic"`` (a, b = α_start, α_end [rad]) or ``"sine"``
            (a, b = amplitude [rad], frequency [Hz]; ``center`` [rad]).
        duration: T [s].
        dt: step [s] of the plan and of the closed loop.
        max_iter: random-retry iterations.
        seed: random-retry seed.
    """
    from . import simulate

    if not duration > 0:
        raise PlanningError(f"duration={duration!r} must be > 0 s")
    if profile == "quintic":
        q_start = nearest_equilibrium(ws_q, ws_stable, a)
        q_end = nearest_equilibrium(ws_q, ws_stable, b)
        alpha_fn = quintic(q_start[2], q_end[2], duration)
        lo_q, hi_q = q_start, q_end
    elif profile == "sine":
        q_start = nearest_equilibrium(ws_q, ws_stable, center)
        lo_q = nearest_equilibrium(ws_q, ws_stable, center - abs(a))
        hi_q = nearest_equilibrium(ws_q, ws_stable, center + abs(a))
        alpha_fn = sinusoid(a, b, q_start[2])
    else:
        raise PlanningError(f"unknown profile {profile!r}; allowed: quintic, sine")
    path = path_through_set(ws_q, lo_q, hi_q)
    fit = fit_qy(path, lo_q, hi_q)
    # A sinusoid starts moving: start q̇x on the equilibrium set's slope dqx/dα
    # (local least-squares line through the path near α(0)) times α̇(0).
    _, alpha_d0, _ = derivatives(alpha_fn, jnp.array(0.0))
    near = path[np.argsort(np.abs(path[:, 2] - q_start[2]))[:7]]
    slope = np.polyfit(near[:, 2], near[:, 0], 1)[0] if len(near) >= 2 else 0.0
    res = random_retry(p, alpha_fn, fit, float(q_start[0]), duration, dt, max_iter=max_iter, seed=seed,
                       qxd0=float(slope * alpha_d0))
    pl = res.plan
    cl = simulate.closed_loop(p, control.Gains(), pl.q[0], pl.qd[0], pl.ref, dt)
    err = np.abs(np.asarray(cl.q - pl.q))
    finite = bool(np.isfinite(err).all())
    u = np.asarray(cl.u)
    return TaskResult(pl, res.report, res.hump, res.iterations, res.wall_time_s, fit, cl,
                      float(err.max()) if finite else float("inf"),
                      float(np.sqrt(np.mean(err**2))) if finite else float("inf"),
                      bool(finite and (u >= 0).all() and (u <= p.u_max).all()))
