"""Zero dynamics, eq. (6), inverse dynamics and the ``Plan``.

Two of (qx, qy, α) are planned; the third (the slave) follows from
``J0ᵀ(M q̈ + D q̇ + G) = 0`` with ``J0 = J₁ × J₂``, integrated by RK4. The
open-loop input is then ``u = (J Jᵀ)⁻¹ J (M q̈ + D q̇ + G)`` and the actuated
reference ``za* = l_DE(q)``; ``feasibility`` checks ``u ∈ U``.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from .. import control, model
from ..model import Array, Params
from ..simulate import rk4_stages
from ._common import TimeFn
from ._profiles import derivatives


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


def _slave_acceleration(p: Params, slave: int, q: Array, qd: Array, qdd_planned: Array) -> Array:
    """Eq. (6) solved for the slave coordinate's acceleration.

    ``q̈_s = −(J0ᵀ(M q̈ + D q̇ + G) without the slave term) / (J0_s M_ss)``;
    ``qdd_planned`` holds the planned accelerations (its slave entry is ignored).
    """
    # J is evaluated here and again inside bias_force, as two expressions: inside the zero-dynamics
    # scan XLA then fuses each into its consumer. Sharing one J makes a one-task plan slower, since
    # the scan's per-step kernels set its time (docs/benchmarks.md).
    return _slave_acceleration_at(p, slave, model.actuation_jacobian(p, q), model.bias_force(p, q, qd),
                                  qdd_planned)


def _slave_acceleration_at(p: Params, slave: int, J: Array, h: Array, qdd_planned: Array) -> Array:
    """``_slave_acceleration`` from ``J(q)`` and ``h = D q̇ + G`` already evaluated."""
    j0 = _annihilator_of(J)
    mdiag = jnp.array([p.m, p.m, p.Jp])
    acc = qdd_planned.at[slave].set(0.0)
    rest = model.mm(j0, mdiag * acc + h)
    return -rest / (j0[slave] * mdiag[slave])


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
    # (the steps and their midpoints), outside the sequential scan, where it would be evaluated at
    # every stage and sample; see docs/benchmarks.md.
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
        return jnp.stack([x[1], _slave_acceleration(p, slave, q, qd, qdd)]), ()

    def step(x, js):
        j0, jm, j1 = js  # the jet at t, t + dt/2 and t + dt
        return rk4_stages(rhs, x, dt, jax.tree_util.tree_map(lambda *s: jnp.stack(s), j0, jm, j1))[0], x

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


def plan_from_samples(p: Params, ts: Array, q: Array, qd: Array, qdd: Array) -> Plan:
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
