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

import functools
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import control, model
from .model import Array, Params

TimeFn = Callable[[Array], Array]


class PlanningError(ValueError):
    """A planning request that cannot be met (reported as a user error)."""


def each_task(build: Callable, tasks: list[tuple], numbers: list[int] | None = None) -> list:
    """``[build(*task) for task in tasks]``, a ``PlanningError`` re-raised as ``task i: …``.

    Args:
        build: sets up one task from its arguments.
        tasks: the tasks' argument tuples.
        numbers: each task's number in the message (default 0, 1, …).
    """
    out = []
    for i, task in zip(range(len(tasks)) if numbers is None else numbers, tasks):
        try:
            out.append(build(*task))
        except PlanningError as exc:
            raise PlanningError(f"task {i}: {exc}") from None
    return out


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
    """``(f, ḟ, f̈)`` at t by forward-mode autodiff (nested ``jax.jvp``); t may be an array of times
    when f is elementwise in t.

    Forward mode, not ``jax.grad``: for a scalar function of time it needs no
    transposed pass. Measured on the 2-core CPU, 32 vmapped band plans of
    0.5 s (2000 steps): 5.9 → 5.5 ms a plan, results equal to 1e-14 N.
    """
    t = jnp.asarray(t, float)
    one = jnp.ones_like(t)

    def rate(s):
        return jax.jvp(f, (s,), (one,))[1]

    value, d1 = jax.jvp(f, (t,), (one,))
    return value, d1, jax.jvp(rate, (t,), (one,))[1]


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


CLENSHAW_UNROLL = 8
"""Recurrence steps per pass of ``chebyshev_eval``. Measured on the 2-core CPU (the band centreline's
jet, 48 coefficients, at the 4001 times of a 0.5 s plan): 32 vmapped tasks took 5.5 ms a task
rolled, 1.5 with 8, 1.6 with 64 (one task: 2.3–3.1 ms in all three); the batched refinement
check compiles 1 s slower (11.0 → 11.8 s)."""


def chebyshev_eval(coeffs: Array, x: Array) -> Array:
    """Clenshaw evaluation of ``Σ c_k T_k(x)`` (differentiable).

    A loop unrolled by ``CLENSHAW_UNROLL``, so long series still compile fast. The unrolling
    lets XLA fuse eight recurrence steps into one pass over x; rolled, each step wrote the
    whole (tasks × times) array, which in a vmapped batch no longer fits in cache.
    """
    def body(carry, c):
        b1, b2 = carry
        return (2.0 * x * b1 - b2 + c, b1), None

    zero = jnp.zeros_like(x)
    (b1, b2), _ = jax.lax.scan(body, (zero, zero), coeffs[:0:-1], unroll=CLENSHAW_UNROLL)
    return x * b1 - b2 + coeffs[0]


@functools.cache
def _chebyshev_derivative_matrix(n: int) -> np.ndarray:
    """``D`` with ``d = D c``: the coefficients of ``d/dx Σ c_k T_k(x)``, f64[n, n] (last row zero).

    From ``T'_{k+1}/(k+1) − T'_{k−1}/(k−1) = 2 T_k``: ``d_{k−1} = d_{k+1} + 2k c_k``,
    with ``d_0`` halved.
    """
    D = np.zeros((n, n))
    for k in range(n - 1, 0, -1):
        D[k - 1] = (D[k + 1] if k + 1 < n else 0.0)
        D[k - 1, k] += 2.0 * k
    D[0] *= 0.5
    return D


def chebyshev_derivative_series(coeffs: Array) -> Array:
    """Coefficients of ``f``, ``f'`` and ``f''`` for rows ``coeffs`` of ``f = Σ c_k T_k``:
    f64[3, ..., K] (exact; ``_chebyshev_derivative_matrix``)."""
    Dt = jnp.asarray(_chebyshev_derivative_matrix(coeffs.shape[-1]).T)
    d1 = coeffs @ Dt
    return jnp.stack([coeffs, d1, d1 @ Dt])


def chebyshev_jet(coeffs: Array, x: Array) -> tuple[Array, Array, Array]:
    """``(f, f', f'')`` of ``f(x) = Σ c_k T_k(x)`` for coefficient rows ``coeffs``, f64[..., K], at x of
    any shape: f64[..., *x.shape] each.

    The derivative series are exact, and all three are summed in one Clenshaw
    pass, so a planner evaluates position, rate and acceleration without
    nested autodiff through the loop.
    """
    stacked = chebyshev_derivative_series(coeffs)
    flat = stacked.reshape(-1, coeffs.shape[-1])
    vals = jax.vmap(chebyshev_eval, in_axes=(0, None))(flat, x).reshape(stacked.shape[:-1] + jnp.shape(x))
    return vals[0], vals[1], vals[2]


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
    return _annihilator_of(model.actuation_jacobian(p, q))


def _annihilator_of(J: Array) -> Array:
    """``annihilator`` from ``J(q)``, f64[2, 3], already evaluated."""
    return jnp.cross(J[0], J[1])


def zero_dynamics_residual(p: Params, q: Array, qd: Array, qdd: Array) -> Array:
    """``J0ᵀ(M q̈ + D q̇ + G)`` [N m/m…] — zero along a consistent plan (eq. 6)."""
    f = model.mass_matrix(p) @ qdd + model.bias_force(p, q, qd)
    return annihilator(p, q) @ f


def _slave_acceleration(p: Params, slave: int, q: Array, qd: Array, qdd_planned: Array) -> Array:
    """Eq. (6) solved for the slave coordinate's acceleration.

    ``q̈_s = −(J0ᵀ(M q̈ + D q̇ + G) without the slave term) / (J0_s M_ss)``;
    ``qdd_planned`` holds the planned accelerations (its slave entry is ignored).
    """
    # J is evaluated here and again inside bias_force, as two expressions: inside the zero-dynamics
    # scan XLA then fuses each into its consumer. Sharing one J made a one-task plan slower on the
    # 2-core CPU (15–17 → 23 ms, 0.5 s, minimums of 15, two runs each way), since the scan's per-step
    # kernels set its time.
    return _slave_acceleration_at(p, slave, model.actuation_jacobian(p, q), model.bias_force(p, q, qd),
                                  qdd_planned)


def _slave_acceleration_at(p: Params, slave: int, J: Array, h: Array, qdd_planned: Array) -> Array:
    """``_slave_acceleration`` from ``J(q)`` and ``h = D q̇ + G`` already evaluated."""
    j0 = _annihilator_of(J)
    mdiag = jnp.array([p.m, p.m, p.Jp])
    acc = qdd_planned.at[slave].set(0.0)
    rest = model.mm(j0, mdiag * acc + h)
    return -rest / (j0[slave] * mdiag[slave])


SLAVE_NAMES = ("qx", "qy", "alpha")


def plan_zero_dynamics(p: Params, planned: tuple[TimeFn | None, TimeFn | None, TimeFn | None], x0: float,
                       duration: float, dt: float, xd0: float = 0.0, steps: int | None = None) -> Plan:
    """Steps 3–4 of Algorithm 2 for any choice of planned coordinates.

    Two of ``q = (qx, qy, α)`` are planned as jnp functions of t; the third
    (the entry that is None) follows from eq. (6),
    ``J0ᵀ(M q̈ + D q̇ + G) = 0``, integrated by RK4 in ``lax.scan``. Then the
    open-loop input and the actuated reference are computed on the samples.

    Args:
        p: model parameters.
        planned: ``(qx_fn, qy_fn, alpha_fn)`` with exactly one None.
        x0, xd0: the slave coordinate and its rate at t = 0.
        duration: T [s]; the plan has ``round(T/dt) + 1`` samples.
        dt: RK4 step [s].
        steps: fix the number of steps instead (then ``dt = T/steps``, and
            T may be traced: batches of tasks of different durations).
    """
    slaves = [i for i, f in enumerate(planned) if f is None]
    if len(slaves) != 1:
        raise ValueError("exactly one coordinate must be left to the zero dynamics")
    fns = [f for f in planned if f is not None]

    def jet(t):
        d = [derivatives(f, t) for f in fns]
        return tuple(jnp.stack([di[k] for di in d]) for k in range(3))

    return plan_zero_dynamics_jet(p, slaves[0], jet, x0, duration, dt, xd0, steps)


Jet = Callable[[Array], tuple[Array, Array, Array]]
"""``t ↦ (value, rate, acceleration)`` of the two planned coordinates, f64[2] each."""


def _rk4_grid(duration: float, dt: float, steps: int | None) -> tuple[int, float]:
    """The RK4 step count n and step [s]: ``round(T/dt)`` steps of dt, or ``steps`` of T/steps."""
    if steps is None:
        return int(round(duration / dt)), dt
    return steps, duration / steps


def _half_step_times(n: int, dt: float) -> Array:
    """The 2n + 1 times RK4 needs: the steps and their midpoints, f64[2n + 1] [s]."""
    return jnp.arange(2 * n + 1) * (0.5 * dt)


def plan_zero_dynamics_jet(p: Params, slave: int, jet: Jet, x0: float, duration: float, dt: float,
                           xd0: float = 0.0, steps: int | None = None) -> Plan:
    """``plan_zero_dynamics`` with the planned coordinates given as a ``Jet``.

    Args:
        slave: index of the coordinate left to eq. (6) (0 qx, 1 qy, 2 α).
        jet: the other two coordinates, in index order, with their first two
            time derivatives.
        Others: as ``plan_zero_dynamics``.
    """
    n, dt = _rk4_grid(duration, dt, steps)
    # The jet depends on t only: it is evaluated once, vmapped over the 2n + 1 times RK4 needs
    # (the steps and their midpoints), outside the sequential scan, where it was traced five
    # times per step (four stages and the sampling). Measured on the 2-core CPU: the HLO of
    # ``refine``'s forward loss fell from 1.72 to 1.44 MB (compile 10 % faster), and 96 such
    # losses of 0.5 s quintics, one after the other, from 9.7 to 6.3 s.
    return _plan_zero_dynamics_sampled(p, slave, jax.vmap(jet)(_half_step_times(n, dt)), x0, n, dt, xd0)


def _plan_zero_dynamics_sampled(p: Params, slave: int, samples: tuple[Array, Array, Array], x0: float,
                                n: int, dt: float, xd0: float) -> Plan:
    """``plan_zero_dynamics_jet`` from the jet sampled at ``_half_step_times(n, dt)``: value, rate and
    acceleration of the two planned coordinates, f64[2n + 1, 2] each."""
    value, rate, accel = samples
    ts = jnp.arange(n + 1) * dt

    def assemble(x, j):
        v, r, a = j
        return (jnp.insert(v, slave, x[0]), jnp.insert(r, slave, x[1]), jnp.insert(a, slave, 0.0 * x[0]))

    def rhs(x, j):
        q, qd, qdd = assemble(x, j)
        return jnp.stack([x[1], _slave_acceleration(p, slave, q, qd, qdd)])

    def step(x, js):
        j0, jm, j1 = js  # the jet at t, t + dt/2 and t + dt
        k1 = rhs(x, j0)
        k2 = rhs(x + 0.5 * dt * k1, jm)
        k3 = rhs(x + 0.5 * dt * k2, jm)
        k4 = rhs(x + dt * k3, j1)
        return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4), x

    at_steps = (value[::2], rate[::2], accel[::2])  # f64[n + 1, 2] each
    mids = (value[1::2], rate[1::2], accel[1::2])  # f64[n, 2]
    begin = jax.tree_util.tree_map(lambda a: a[:-1], at_steps)
    end = jax.tree_util.tree_map(lambda a: a[1:], at_steps)
    # checkpoint: reverse mode through the scan stores only the carry per step.
    xN, xs = jax.lax.scan(jax.checkpoint(step), jnp.stack([jnp.asarray(x0, float), jnp.asarray(xd0, float)]),
                          (begin, mids, end))
    xs = jnp.concatenate([xs, xN[None]])

    def sample(x, j):  # J and h once, for the slave's q̈ and for step 4
        q, qd, qdd = assemble(x, j)
        J, dJ = _jacobian_and_rate(p, q, qd)
        h = model.bias_force_at(p, J, q, qd)
        qdd = qdd.at[slave].set(_slave_acceleration_at(p, slave, J, h, qdd))
        return (q, qd, qdd) + _step_4(p, q, qd, qdd, J, dJ, h)

    q, qd, qdd, u, z, zad, zadd = jax.vmap(sample)(xs, at_steps)
    return Plan(ts, q, qd, qdd, u, z, control.Reference(z[:, :2], zad, zadd))


def plan(p: Params, alpha_fn: TimeFn, qy_fn: TimeFn, qx0: float, duration: float, dt: float,
         qxd0: float = 0.0) -> Plan:
    """The paper's steps 3–4: α and qy planned, eq. (6) integrated for qx from ``(qx0, qxd0)``."""
    return plan_zero_dynamics(p, (None, qy_fn, alpha_fn), qx0, duration, dt, qxd0)


def _jacobian_and_rate(p: Params, q: Array, qd: Array) -> tuple[Array, Array]:
    """``J(q)`` and ``J̇ = dJ/dt`` along q̇, f64[2, 3] each (one forward-mode pass)."""
    return jax.jvp(lambda x: model.actuation_jacobian(p, x), (q,), (qd,))


def _step_4(p: Params, q: Array, qd: Array, qdd: Array, J: Array, dJ: Array,
            h: Array) -> tuple[Array, Array, Array, Array]:
    """Step 4 of Algorithm 2 at one sample: ``u``, ``z``, ``ża = J q̇``, ``z̈a = J q̈ + J̇ q̇``."""
    u = model.inverse_dynamics_at(p, J, h, qdd)
    z = jnp.concatenate([model.actuator_lengths(p, q), q[2:]])
    return u, z, model.mm(J, qd), model.mm(J, qdd) + model.mm(dJ, qd)


def _plan_from_samples(p: Params, ts: Array, q: Array, qd: Array, qdd: Array) -> Plan:
    """Step 4 of Algorithm 2 on sampled ``q, q̇, q̈``: the open-loop input, z and the actuated reference."""
    def at(qq, qqd, qqdd):
        J, dJ = _jacobian_and_rate(p, qq, qqd)
        return _step_4(p, qq, qqd, qqdd, J, dJ, model.bias_force_at(p, J, qq, qqd))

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
# The band parametrization (beyond the paper)
# --------------------------------------------------------------------------
#
# The paper's choice of slave coordinate is the right one on this robot: with
# qy and α planned, the zero dynamics (6) for qx are a stable oscillator on
# both sides (λ = ∂F/∂qx / (J0x m) ≈ −5e3 1/s², ≈ 11 Hz), while a qy slave is
# unstable (λ ≈ +2e4 1/s²) and an α slave turns unstable towards |α| ≈ 15°.
# What breaks the paper's planner is its qy: a least-squares P10(α) over the
# equilibria misses the statics by tens of µm, and every 10–40 µm costs the
# whole input range. Here qy(t) and α(t) instead come from the band's
# centreline, solved exactly from the statics at each station x (= qx):
# the equilibrium on the slice qx = x whose static input is nearest the
# middle of U. It is interpolated by Chebyshev polynomials in x to ≈ 1e-11 m,
# pinned smoothly onto q_start and q_end, and walked by a planned station
# x(t); qx itself still follows from eq. (6), so the plan is dynamically
# exact. The station is monotone along the band (α is not: design.md §3).

def unactuated_balance(p: Params, q: Array) -> Array:
    """``F(q) = J0ᵀ(G_b + G_g)`` — zero exactly on the equilibrium set (J0·G_DEA ≡ 0)."""
    return annihilator(p, q) @ model.passive_force(p, q)


def _centre_point(p: Params, qx: Array, guess: Array, iterations: int = 30) -> tuple[Array, Array]:
    """The band's centre on the slice ``qx = const``.

    The equilibrium on the slice whose static input is nearest the middle of
    U, ``min |u(q) − û/2|²`` s.t. ``F(q) = 0``, by Gauss–Newton–KKT steps in
    ``v = (qy, Lb·α)`` from a nearby equilibrium ``guess = (qy, α)``.

    Returns:
        ``(q, residual)``: the point f64[3] and a residual that is ≤ 1 when it
        lies within ``CENTRE_TOL`` of the surface and is stationary to 1e-6
        (objective per µm).
    """
    def q_of(v):
        return jnp.stack([qx, v[0], v[1] / p.Lb])

    def r(v):  # input offset from the middle of U, in units of û
        return (model.static_input(p, q_of(v)) - 0.5 * p.u_max) / p.u_max

    def c(v):
        return unactuated_balance(p, q_of(v))

    def r_twice(v):
        rv = r(v)
        return rv, rv

    def grad_c(v):
        cv, gc = jax.value_and_grad(c)(v)
        return gc, (gc, cv)

    jac_r = jax.jacfwd(r_twice, has_aux=True)  # v ↦ (∂r/∂v, r): one trace of r for both
    hess_c = jax.jacfwd(grad_c, has_aux=True)  # v ↦ (∇²c, (∇c, c)): one trace of ∇c for all three

    def kkt(v, lam):
        (jr, rv), (cv, gc) = jac_r(v), jax.value_and_grad(c)(v)
        return 2.0 * jr.T @ rv + lam * gc, cv, jr, gc

    def step(state, _):
        v, lam = state
        (jr, rv), (hc, (gc, cv)) = jac_r(v), hess_c(v)
        grad_l = 2.0 * jr.T @ rv + lam * gc
        h = 2.0 * jr.T @ jr + lam * hc
        a = jnp.block([[h, gc[:, None]], [gc[None, :], jnp.zeros((1, 1))]])
        d = jnp.linalg.solve(a, -jnp.concatenate([grad_l, cv[None]]))
        return (v + d[:2], lam + d[2]), None

    v0 = jnp.stack([guess[0], guess[1] * p.Lb])
    grad0, _, _, gc0 = kkt(v0, 0.0)  # the objective's gradient 2 (∂r/∂v)ᵀ r at v0
    lam0 = -grad0 @ gc0 / (gc0 @ gc0)
    (v, lam), _ = jax.lax.scan(step, (v0, lam0), None, iterations)
    grad_l, cv, _, gc = kkt(v, lam)
    # Distance to the equilibrium surface [m], and stationarity in units of
    # the objective per micrometre of slice motion (both should be ≪ 1).
    res = jnp.maximum(jnp.abs(cv) / jnp.linalg.norm(gc) / CENTRE_TOL, jnp.abs(grad_l).max() * 1e-6 / STATIONARITY_TOL)
    return q_of(v), res


_centre_points = jax.jit(jax.vmap(_centre_point, in_axes=(None, 0, 0)))


class Band(NamedTuple):
    """Chebyshev interpolant of the band's centreline over a station (qx) interval.

    Attributes:
        lo, hi: the station (qx) interval [m].
        centre: coefficients of ``(qx, qy, α)(x)``, f64[3, K] ([m, m, rad]).
        interp_error: largest difference between the interpolant and an exact
            centre point, at the midpoints between nodes [m, with α as Lb·α].
        margin: smallest static input margin ``min(u, û − u)`` along the
            centreline at those midpoints [N].
    """

    lo: Array
    hi: Array
    centre: Array
    interp_error: Array
    margin: Array


CENTRE_TOL = 1e-12
"""Largest distance [m] of a centreline point from the equilibrium surface."""

STATIONARITY_TOL = 1e-6
"""Largest change of the centring objective per µm of motion along the slice at a centreline point."""


def _x_of(band: Band, x: Array) -> Array:
    return (2.0 * x - (band.hi + band.lo)) / (band.hi - band.lo)


def band_centre(band: Band, x: Array) -> Array:
    """Centreline point at station x [m], f64[3]."""
    return jax.vmap(chebyshev_eval, in_axes=(0, None))(band.centre, _x_of(band, x))


_band_centres = jax.jit(jax.vmap(band_centre, in_axes=(None, 0)))
_static_inputs = jax.jit(jax.vmap(model.static_input, in_axes=(None, 0)))


def fit_band(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, lo: float, hi: float, nodes: int = 48) -> Band:
    """The centreline of the feasible band between stations ``lo < hi`` (qx, [m]).

    Args:
        p: model parameters.
        ws_q, ws_u: the workspace's feasible equilibria and inputs (starting
            guesses only: each centre point is solved exactly).
        lo, hi: the qx interval.
        nodes: Chebyshev nodes (the interpolant's degree + 1).

    Raises:
        PlanningError: when a centre point does not converge.
    """
    if not hi > lo:
        raise PlanningError(f"band interval {lo!r} .. {hi!r} is empty")
    margin = np.minimum(ws_u, p.u_max - ws_u).min(axis=1)
    # Starting guesses: per qx bin the workspace equilibrium of largest margin.
    edges = np.linspace(ws_q[:, 0].min(), ws_q[:, 0].max(), 61)
    best = []
    for a, b in zip(edges[:-1], edges[1:]):
        s = (ws_q[:, 0] >= a) & (ws_q[:, 0] <= b)
        if s.any():
            best.append(ws_q[np.nonzero(s)[0][np.argmax(margin[s])]])
    best = np.array(best)
    k = np.arange(nodes)
    xn = np.cos(np.pi * (k + 0.5) / nodes)  # Chebyshev points of the first kind
    xm = np.cos(np.pi * (np.arange(nodes - 1) + 1.0) / nodes)  # midpoints, for the check
    stations = 0.5 * (hi + lo) + 0.5 * (hi - lo) * np.concatenate([xn, xm])
    guess = np.stack([np.interp(stations, best[:, 0], best[:, 1]),
                      np.interp(stations, best[:, 0], best[:, 2])], axis=1)
    q, res = _centre_points(p, jnp.asarray(stations), jnp.asarray(guess))
    q, res = np.asarray(q), np.asarray(res)
    bad = ~(res <= 1.0)
    if bad.any():
        x = stations[np.argmax(np.where(np.isfinite(res), res, np.inf))]
        raise PlanningError(f"the band centreline did not converge at qx = {x * 1e3:.3f} mm "
                            f"({int(bad.sum())} of {len(res)} points); the workspace may not cover this range")
    cc = np.polynomial.chebyshev.chebfit(xn, q[:nodes], nodes - 1).T
    band = Band(jnp.asarray(lo), jnp.asarray(hi), jnp.asarray(cc), jnp.asarray(0.0), jnp.asarray(0.0))
    qm = np.asarray(_band_centres(band, jnp.asarray(stations[nodes:])))
    scale = np.array([1.0, 1.0, p.Lb])
    err = float(np.abs((qm - q[nodes:]) * scale).max())
    um = np.asarray(_static_inputs(p, jnp.asarray(q[nodes:])))
    return band._replace(interp_error=jnp.asarray(err),
                         margin=jnp.asarray(float(np.minimum(um, p.u_max - um).min())))


class Pins(NamedTuple):
    """Smooth corrections that make the base path pass exactly through given equilibria.

    ``Δ(x) = Σ_k a_k exp(−((x − x_k)/w)²)``, with the 3-vectors a_k solved so
    that ``centre(x_k) + Δ(x_k) = q_k``.

    Attributes:
        stations: x_k [m], f64[P].
        weights: a_k, f64[P, 3].
        width: w [m].
    """

    stations: Array
    weights: Array
    width: Array


def pin_band(band: Band, points: np.ndarray, width: float) -> Pins:
    """Pins through the equilibria ``points`` (f64[P, 3]; their qx are the stations)."""
    x = np.asarray(points)[:, 0]
    phi = np.exp(-(((x[:, None] - x[None, :]) / width) ** 2))
    delta = np.asarray(points) - np.asarray(_band_centres(band, jnp.asarray(x)))
    return Pins(jnp.asarray(x), jnp.asarray(np.linalg.solve(phi, delta)), jnp.asarray(width))


def _pin_gaussians(pins: Pins, x: Array) -> tuple[Array, Array]:
    """``u_j = (x − x_j)/width`` and ``e_j = exp(−u_j²)`` at stations x [m] of any shape: f64[..., P] each."""
    u = (jnp.asarray(x)[..., None] - pins.stations) / pins.width
    return u, jnp.exp(-(u**2))


def _pin_offset(pins: Pins, x: Array) -> Array:
    """The pins' correction ``Δ(x) = Σ_j w_j e_j`` at station x [m], f64[3] (``_pin_gaussians``)."""
    return model.mm(_pin_gaussians(pins, x)[1], pins.weights)


def pinned_centre(band: Band, pins: Pins, x: Array) -> Array:
    """The pinned centreline point ``centre(x) + Δ(x)`` at station x [m], f64[3]."""
    return band_centre(band, x) + _pin_offset(pins, x)


def pinned_centre_jet(band: Band, pins: Pins, x: Array, xd: Array, xdd: Array) -> tuple[Array, Array, Array]:
    """``pinned_centre`` along a station motion ``(x, ẋ, ẍ)``: the point and its first two time
    derivatives, f64[R, ...] each for x of any shape (R = 3, the rows of ``band.centre``).

    Exact: the centreline's derivative series, the pins' derivatives in closed form, and the chain
    rule. Vectorised over x (all of a plan's times in one Clenshaw pass, time the fastest axis).
    """
    k = 2.0 / (band.hi - band.lo)  # dX/dx of the Chebyshev variable
    c0, c1, c2 = chebyshev_jet(band.centre, _x_of(band, x))
    # Δ' = Σ w_j e_j (−2u_j)/width, Δ'' = Σ w_j e_j (4u_j² − 2)/width² (``_pin_gaussians``).
    u, e = _pin_gaussians(pins, x)

    def pin_sum(basis):  # Σ_j basis_j w_j, rows first: f64[R, ...]
        return jnp.einsum("...p,pr->r...", basis, pins.weights)

    g0, g1, g2 = pin_sum(e), pin_sum(-2.0 * u * e / pins.width), pin_sum((4.0 * u**2 - 2.0) * e / pins.width**2)
    f1, f2 = k * c1 + g1, k * k * c2 + g2  # d/dx and d²/dx² of the pinned centreline
    return c0 + g0, f1 * xd, f2 * xd**2 + f1 * xdd


def plan_band(p: Params, band: Band, pins: Pins, station_fn: TimeFn, qy_hump: TimeFn, qx0: float,
              duration: float, dt: float, qxd0: float = 0.0, steps: int | None = None) -> Plan:
    """The band parametrization: qy and α planned along the pinned centreline, qx from eq. (6).

    ``(qy, α)(t) = (centre + Δ)(x(t)) + (hump(t), 0)``, with the station x(t)
    planned and the paper's hump on qy; qx is integrated from
    ``(qx0, qxd0)`` exactly as in the paper's planner.

    Args:
        p: model parameters.
        band, pins: from ``fit_band`` and ``pin_band``.
        station_fn: the station x(t) [m] (a quintic or sinusoid in qx), elementwise in t.
        qy_hump: correction added to qy [m] (``hump_fn``), elementwise in t.
        qx0, qxd0: qx [m] and q̇x [m/s] at t = 0.
        duration, dt: T and the RK4 step [s].
        steps: see ``plan_zero_dynamics``.
    """
    n, dt = _rk4_grid(duration, dt, steps)
    t = _half_step_times(n, dt)
    # All 2n + 1 times at once (``station_fn`` and ``qy_hump`` are elementwise in t), and only the
    # (qy, α) rows: qx is left to eq. (6). So Clenshaw runs with time as the fastest axis; vmapped
    # per time, time had been the leading axis and the 9 series the fastest. Measured on the 2-core
    # CPU (0.5 s plans, 2000 steps, medians of 5): the jet of 32 vmapped plans took 97–101 ms
    # before and 23 ms after; the whole plan 245–376 → 177–186 ms in 32 lanes and 32–34 → 18–19 ms
    # alone (two rounds, interleaved); the plans are equal to 2.5e-14 N.
    rows = band._replace(centre=band.centre[1:]), pins._replace(weights=pins.weights[:, 1:])
    centre = pinned_centre_jet(*rows, *derivatives(station_fn, t))  # f64[2, 2n + 1] each
    hump = derivatives(qy_hump, t)
    samples = tuple(jnp.stack([c[0] + h, c[1]], axis=-1) for c, h in zip(centre, hump))
    return _plan_zero_dynamics_sampled(p, 0, samples, qx0, n, dt, qxd0)


# --------------------------------------------------------------------------
# The paper's planner with its random retry
# --------------------------------------------------------------------------

class RetryResult(NamedTuple):
    plan: Plan
    report: Feasibility
    hump: Hump
    iterations: int
    wall_time_s: float


NO_HUMP = Hump(jnp.array(0.0), jnp.array(0.5), jnp.array(0.2))
"""Iteration 0 of the retry loop: the plan without a correction."""


def random_humps(seed: int, max_height: float = 1e-4):
    """The retry loop's seeded hump draws: height uniform in ``±max_height`` [m],
    peak in (0.1, 0.9) and width in (0.05, 0.3) of the duration."""
    rng = np.random.default_rng(seed)
    while True:
        yield Hump(jnp.array(rng.uniform(-max_height, max_height)), jnp.array(rng.uniform(0.1, 0.9)),
                   jnp.array(rng.uniform(0.05, 0.3)))


def jit_attempt(p: Params, make_plan: Callable[[Hump], Plan]) -> Callable[[Hump], tuple[Plan, Feasibility]]:
    """One retry attempt, jitted: ``h ↦ (plan, feasibility)``."""
    return jax.jit(lambda h: (lambda pl: (pl, feasibility(p, pl)))(make_plan(h)))


@functools.partial(jax.jit, static_argnums=(3,))
def band_attempt(p: Params, spec: "TaskSpec", h: Hump, steps: int) -> tuple[Plan, Feasibility]:
    """A band plan with hump h and its feasibility; compiled once per step count, shared by all tasks."""
    pl = plan_spec(p, spec, hump_fn(h, spec.duration), steps=steps)
    return pl, feasibility(p, pl)


def random_retry(p: Params, attempt: Callable[[Hump], tuple[Plan, Feasibility]], max_iter: int = 50,
                 seed: int = 0, max_height: float = 1e-4) -> RetryResult:
    """Algorithm 2's main loop: random humps until ``u(t) ∈ U`` or ``max_iter``.

    Iteration 0 is the plan without a hump (``NO_HUMP``); each further one
    draws from ``random_humps(seed, max_height)``.

    Args:
        p: model parameters.
        attempt: ``h ↦ (plan, feasibility)`` (``jit_attempt`` or ``band_attempt``).
        max_iter: largest number of random humps.
        seed: seed of the draws (reproducible).
        max_height: largest hump height [m].

    Returns:
        The first feasible plan, or the one with the largest input margin
        when none was feasible, with its hump, iterations and wall time.
    """
    draws = random_humps(seed, max_height)
    t0 = time.perf_counter()
    best = None
    for it in range(max_iter + 1):
        h = NO_HUMP if it == 0 else next(draws)
        pl, rep = attempt(h)
        if best is None or float(rep.margin) > float(best[1].margin):
            best = (pl, rep, h)
        if bool(rep.feasible):
            break
    return RetryResult(best[0], best[1], best[2], it, time.perf_counter() - t0)


def paper_planner(p: Params, alpha_fn: TimeFn, fit: QyFit, qx0: float, duration: float, dt: float,
                  qxd0: float = 0.0) -> Callable[[Hump], Plan]:
    """The paper's plan as a function of the hump: ``qy = P10(α) + hump``, qx from eq. (6)."""
    def make(h: Hump) -> Plan:
        hf = hump_fn(h, duration)
        return plan(p, alpha_fn, lambda t: qy_of_alpha(fit, alpha_fn(t)) + hf(t), qx0, duration, dt, qxd0)

    return make


# --------------------------------------------------------------------------
# Tasks: from requested angles to a planned and tracked trajectory
# --------------------------------------------------------------------------

ALPHA_TOL_DEG = 0.5
"""Largest allowed gap [deg] between a requested angle and the workspace's nearest equilibrium."""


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
                        f"workspace (its equilibria span {lo:.2f} .. {hi:.2f} deg)")


PARAMETRIZATIONS = ("band", "paper")
"""``band``: qy and α along the band's exact centreline, walked by a station in
qx (``plan_band``); ``paper``: α planned, qy = P10(α) fitted over one path
through A (``fit_qy``). Both add the hump to qy and take qx from eq. (6)."""


class TaskResult(NamedTuple):
    """A planned, tracked trajectory and its reports.

    Attributes:
        plan, report: the plan and its input-bound report.
        hump, iterations, wall_time_s: the retry loop's result.
        parametrization: ``"band"`` or ``"paper"``.
        path: the fitted path: a ``Band`` or a ``QyFit``.
        closed_loop: the PFL rollout (``simulate.Rollout``).
        tracking_max, tracking_rms: max and RMS of ``|q − q_planned|`` over
            all samples and coordinates [m and rad mixed].
        closed_loop_u_ok: the saturated closed-loop input stayed in U.
        history: gradient refinement only: ``{"loss": …, "violation": …}`` per iteration.
    """

    plan: Plan
    report: Feasibility
    hump: Hump
    iterations: int
    wall_time_s: float
    parametrization: str
    path: object
    closed_loop: object
    tracking_max: float
    tracking_rms: float
    closed_loop_u_ok: bool
    history: object = None


PIN_WIDTH = 1.5e-3
"""Largest width [m] of the pins that blend q_start and q_end into the centreline."""


def task_planner(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray, profile: str, a: float,
                 b: float, duration: float, center: float = 0.0, dt: float = 1e-4,
                 parametrization: str = "band") -> tuple[Callable[[Hump], tuple[Plan, Feasibility]], object]:
    """One task's retry attempt ``h ↦ (plan, feasibility)`` (jitted), and its fitted path.

    Args:
        p: model parameters.
        ws_q, ws_u, ws_stable: the workspace's equilibria, inputs and stability flags.
        profile: ``"quintic"`` (a, b = α_start, α_end [rad]) or ``"sine"``
            (a, b = amplitude [rad], frequency [Hz]; ``center`` [rad]).
        duration: T [s].
        dt: step [s].
        parametrization: one of ``PARAMETRIZATIONS``.

    Raises:
        PlanningError: for a bad duration, profile or parametrization, or
            angles with no equilibrium nearby.
    """
    if not duration > 0:
        raise PlanningError(f"duration={duration!r} must be > 0 s")
    if parametrization not in PARAMETRIZATIONS:
        raise PlanningError(f"unknown parametrization {parametrization!r}; allowed: {', '.join(PARAMETRIZATIONS)}")
    if parametrization == "band":
        spec = band_task(p, ws_q, ws_u, ws_stable, profile, a, b, duration, center)
        steps = int(round(duration / dt))
        return (lambda h: band_attempt(p, spec, h, steps)), spec.band
    if profile == "quintic":
        q_start = nearest_equilibrium(ws_q, ws_stable, a)
        q_end = nearest_equilibrium(ws_q, ws_stable, b)
        lo_q, hi_q = q_start, q_end
    elif profile == "sine":
        if not b > 0:
            raise PlanningError(f"sine frequency {b!r} must be > 0 Hz")
        q_start = nearest_equilibrium(ws_q, ws_stable, center)
        lo_q = nearest_equilibrium(ws_q, ws_stable, center - abs(a))
        hi_q = nearest_equilibrium(ws_q, ws_stable, center + abs(a))
    else:
        raise PlanningError(f"unknown profile {profile!r}; allowed: quintic, sine")

    # The paper's parametrization.
    alpha_fn = quintic(q_start[2], q_end[2], duration) if profile == "quintic" else sinusoid(a, b, q_start[2])
    path = path_through_set(ws_q, lo_q, hi_q)
    fit = fit_qy(path, lo_q, hi_q)
    # A sinusoid starts moving: start q̇x on the equilibrium set's slope
    # dqx/dα (local least-squares line through the path near α(0)) times α̇(0).
    _, alpha_d0, _ = derivatives(alpha_fn, jnp.array(0.0))
    near = path[np.argsort(np.abs(path[:, 2] - q_start[2]))[:7]]
    slope = np.polyfit(near[:, 2], near[:, 0], 1)[0] if len(near) >= 2 else 0.0
    return jit_attempt(p, paper_planner(p, alpha_fn, fit, float(q_start[0]), duration, dt,
                                        float(slope * alpha_d0))), fit



class TaskSpec(NamedTuple):
    """One band-parametrization task as arrays (a pytree, so tasks can be stacked and vmapped).

    Attributes:
        band, pins: the centreline and its pins (two pins; a sine's second
            pin has zero weight).
        kind: 0 for a quintic station, 1 for a sinusoid.
        x0, x1: quintic: start and end stations [m]; sine: centre and amplitude [m].
        freq: sine frequency [Hz] (unused for a quintic).
        duration: T [s].
        qx0, qxd0: initial qx [m] and q̇x [m/s] of the zero dynamics.
        q_end: the equilibrium the plan must reach (quintic) or return near (sine), f64[3].
    """

    band: Band
    pins: Pins
    kind: Array
    x0: Array
    x1: Array
    freq: Array
    duration: Array
    qx0: Array
    qxd0: Array
    q_end: Array


def station(spec: TaskSpec, t: Array) -> Array:
    """The planned station x(t) [m] of a task."""
    s = jnp.clip(t / spec.duration, 0.0, 1.0)
    quint = spec.x0 + (spec.x1 - spec.x0) * s**3 * (10.0 - 15.0 * s + 6.0 * s**2)
    sine = spec.x0 + spec.x1 * jnp.sin(2.0 * jnp.pi * spec.freq * t)
    return jnp.where(spec.kind == 0, quint, sine)


def plan_spec(p: Params, spec: TaskSpec, qy_correction: TimeFn, dt: float | None = None,
              steps: int | None = None) -> Plan:
    """``plan_band`` for a ``TaskSpec`` with a qy correction (a hump, or ``refine``'s basis)."""
    return plan_band(p, spec.band, spec.pins, lambda t: station(spec, t), qy_correction, spec.qx0,
                     spec.duration, dt, spec.qxd0, steps)


def band_task(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray, profile: str, a: float,
              b: float, duration: float, center: float = 0.0) -> TaskSpec:
    """Describe one task in the band parametrization (arguments as ``task_planner``)."""
    if not duration > 0:
        raise PlanningError(f"duration={duration!r} must be > 0 s")
    if profile == "quintic":
        q_start = nearest_equilibrium(ws_q, ws_stable, a)
        q_end = nearest_equilibrium(ws_q, ws_stable, b)
        kind, x0, x1, freq = 0, float(q_start[0]), float(q_end[0]), 0.0
        lo, hi = sorted((x0, x1))
        pinned = np.stack([q_start, q_end])
    elif profile == "sine":
        if not b > 0:
            raise PlanningError(f"sine frequency {b!r} must be > 0 Hz")
        lo_q = nearest_equilibrium(ws_q, ws_stable, center - abs(a))
        hi_q = nearest_equilibrium(ws_q, ws_stable, center + abs(a))
        # The station swings between the qx of the extreme equilibria, from the
        # centre equilibrium nearest their midpoint, in the direction that makes
        # α start towards center + a.
        q_start = nearest_equilibrium(ws_q, ws_stable, center, near_qx=0.5 * (lo_q[0] + hi_q[0]))
        q_end = q_start
        amp_x = float(np.sign(a) * 0.5 * (hi_q[0] - lo_q[0]))
        kind, x0, x1, freq = 1, float(q_start[0]), amp_x, float(b)
        lo, hi = x0 - abs(amp_x), x0 + abs(amp_x)
        pinned = q_start[None]
    else:
        raise PlanningError(f"unknown profile {profile!r}; allowed: quintic, sine")
    if hi - lo < 1e-6:
        raise PlanningError(f"the requested move spans only {(hi - lo) * 1e6:.2f} um of qx; the band "
                            "parametrization walks qx and cannot plan it (use the paper parametrization)")
    band = fit_band(p, ws_q, ws_u, lo, hi)
    pins = pin_band(band, pinned, width=min(PIN_WIDTH, (hi - lo) / 4))
    if len(pinned) == 1:  # pad to two pins: the second one far away, with zero weight
        pins = Pins(jnp.concatenate([pins.stations, pins.stations + 1.0]),
                    jnp.concatenate([pins.weights, jnp.zeros_like(pins.weights)]), pins.width)
    f = lambda v: jnp.asarray(v, float)  # noqa: E731
    spec = TaskSpec(band, pins, jnp.asarray(kind), f(x0), f(x1), f(freq), f(duration), f(q_start[0]), f(0.0),
                    jnp.asarray(q_end))
    _, xd0, _ = derivatives(lambda t: station(spec, t), jnp.array(0.0))
    return spec._replace(qxd0=xd0)


@functools.lru_cache(maxsize=None)
def _closed_loop_jit():
    from . import simulate

    return jax.jit(simulate.closed_loop, static_argnames=("dt", "saturation", "sample_hold"))


def _closed_loop(p, gains, q0, qd0, ref, dt):
    """The PFL closed loop, compiled once per (shapes, dt) and reused across tasks."""
    return _closed_loop_jit()(p, gains, q0, qd0, ref, dt=float(dt))


def track(p: Params, pl: Plan, dt: float):
    """PFL closed loop (saturation on) from the plan's start; returns (rollout, max err, RMS err, u in U)."""
    cl = _closed_loop(p, control.Gains(), pl.q[0], pl.qd[0], pl.ref, dt)
    err = np.abs(np.asarray(cl.q - pl.q))
    finite = bool(np.isfinite(err).all())
    u = np.asarray(cl.u)
    return (cl, float(err.max()) if finite else float("inf"),
            float(np.sqrt(np.mean(err**2))) if finite else float("inf"),
            bool(finite and (u >= 0).all() and (u <= p.u_max).all()))


def run_task(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray, profile: str, a: float,
             b: float, duration: float, center: float = 0.0, dt: float = 1e-4, max_iter: int = 50,
             seed: int = 0, parametrization: str = "band") -> TaskResult:
    """Plan one task with the random hump retry, then track it with PFL.

    Arguments as ``task_planner``, plus ``max_iter`` and ``seed`` of ``random_retry``.
    """
    attempt, path = task_planner(p, ws_q, ws_u, ws_stable, profile, a, b, duration, center, dt, parametrization)
    res = random_retry(p, attempt, max_iter=max_iter, seed=seed)
    cl, emax, erms, u_ok = track(p, res.plan, dt)
    return TaskResult(res.plan, res.report, res.hump, res.iterations, res.wall_time_s, parametrization, path,
                      cl, emax, erms, u_ok)
