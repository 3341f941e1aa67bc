"""Fixed-step RK4 rollouts of the plant, eq. (1), in open and closed loop.

Open loop, a given input sequence is held constant over each step
(zero-order hold). Closed loop, the PFL law of eq. (3) is a continuous-time
law: it is evaluated at every RK4 stage, with the reference at the half step
taken from the quintic Hermite interpolant of the sampled ``(za*, ża*, z̈a*)``
(exact for quintic references, O(dt⁶) otherwise). ``sample_hold=True``
instead evaluates it once per step and holds it, as a digital controller
running at ``1/dt`` would; the tracking error then no longer follows the
linear error dynamics exactly (at 10 kHz the difference reached ≈ 10 % of
the initial error in a 1 mm step test on the default robot).

Step size: the stiffest mode of the default robot is the backbone's axial
mode, ≈ 142 Hz (ω ≈ 890 rad/s) in the straight pose. ``DEFAULT_DT = 1e-4 s``
gives ω·dt ≈ 0.09, where RK4's per-step amplitude error (ω·dt)⁶/144 is
≈ 3e-9 (tests check the energy drift this produces).

All rollouts use ``lax.scan``: they jit, vmap over initial states and
references, and differentiate with ``jax.grad``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .. import control, model
from ..model import Array, Params
from ._rk4 import rk4_stages, rk4_step

DEFAULT_DT = 1e-4
"""Default integration and control step [s] (10 kHz)."""


class Rollout(NamedTuple):
    """A simulated trajectory on ``N + 1`` samples.

    Attributes:
        t: sample times [s], f64[N+1].
        q: configurations, f64[N+1, 3].
        qd: velocities, f64[N+1, 3].
        u: input held over ``[t_k, t_k+1)``, f64[N+1, 2] [N]; ``u[N]`` is the
            input the controller would apply at the last sample.
        u_law: closed loop only (else None): the control law before saturation at the
            samples, f64[N+1, 2] [N]; ``u`` is its clip to U. It is computed in the rollout's
            own first RK4 stage, so a loss on it (``planning.refinement``) needs no second pass of eq. (3).
    """

    t: Array
    q: Array
    qd: Array
    u: Array
    u_law: Array | None = None


def plant_rhs(p: Params, x: Array, u: Array) -> Array:
    """State derivative of eq. (1) for ``x = [q, q̇]``: f64[6]."""
    q, qd = x[:3], x[3:]
    return jnp.concatenate([qd, model.forward_dynamics(p, q, qd, u)])


def plant_step(p: Params, x: Array, u: Array, dt: float) -> Array:
    """Advance ``x = [q, q̇]`` by one step with the input held at ``u``."""
    return rk4_step(lambda xx: plant_rhs(p, xx, u), x, dt)


def _pack(dt: float, xs: Array, us: Array, u_law: Array | None = None) -> Rollout:
    n = xs.shape[0]
    return Rollout(jnp.arange(n) * dt, xs[:, :3], xs[:, 3:], us, u_law)


def open_loop(p: Params, q0: Array, qd0: Array, u: Array, dt: float = DEFAULT_DT) -> Rollout:
    """Roll out eq. (1) under a given input sequence.

    Args:
        p: model parameters.
        q0, qd0: initial state, f64[3] each.
        u: inputs, f64[N, 2] [N]; ``u[k]`` is held over ``[k dt, (k+1) dt)``.
        dt: step [s].

    Returns:
        A ``Rollout`` of ``N + 1`` samples (its last input repeats ``u[N-1]``).
    """
    x0 = jnp.concatenate([q0, qd0])

    def step(x, uk):
        return plant_step(p, x, uk, dt), x

    xN, xs = jax.lax.scan(step, x0, u)
    return _pack(dt, jnp.concatenate([xs, xN[None]]), jnp.concatenate([u, u[-1:]]))


def hermite_midpoint(r0: control.Reference, r1: control.Reference, dt: float) -> control.Reference:
    """Reference at ``t + dt/2`` from the quintic Hermite interpolant of two samples."""
    za = 0.5 * (r0.za + r1.za) + dt * 5.0 / 32.0 * (r0.za_d - r1.za_d) + dt**2 / 64.0 * (r0.za_dd + r1.za_dd)
    za_d = (15.0 / (8.0 * dt) * (r1.za - r0.za) - 7.0 / 16.0 * (r0.za_d + r1.za_d)
            + dt / 32.0 * (r1.za_dd - r0.za_dd))
    za_dd = 1.5 / dt * (r1.za_d - r0.za_d) - 0.25 * (r0.za_dd + r1.za_dd)
    return control.Reference(za, za_d, za_dd)


def closed_loop(p: Params, gains: control.Gains, q0: Array, qd0: Array,
                ref: control.Reference, dt: float = DEFAULT_DT,
                saturation: bool = True, sample_hold: bool = False) -> Rollout:
    """Roll out eq. (1) under the PFL law of eq. (3) tracking ``za*``.

    Args:
        p: model parameters.
        gains: PD gains of eq. (3).
        q0, qd0: initial state, f64[3] each.
        ref: reference sampled at the ``N + 1`` sample times, fields f64[N+1, 2].
        dt: control and integration step [s].
        saturation: clip the input to U (static).
        sample_hold: evaluate the law once per step and hold it (static);
            by default it is evaluated at every RK4 stage.

    Returns:
        A ``Rollout`` of ``N + 1`` samples; ``u`` is the law at the samples, ``u_law`` the
        same before saturation.
    """
    x0 = jnp.concatenate([q0, qd0])

    def clip(u):
        return control.saturate(p, u) if saturation else u

    def rhs(x, r):  # (ẋ, the law before saturation)
        qdd, w = control.closed_loop_acceleration(p, gains, x[:3], x[3:], r, saturation)
        return jnp.concatenate([x[3:], qdd]), w

    def step(x, rs):
        r0, r1 = control.Reference(*rs[0]), control.Reference(*rs[1])
        if sample_hold:
            w0 = rhs(x, r0)[1]
            u0 = clip(w0)
            return plant_step(p, x, u0, dt), (x, u0, w0)
        rm = hermite_midpoint(r0, r1, dt)
        x_next, w0 = rk4_stages(rhs, x, dt, jax.tree_util.tree_map(lambda *s: jnp.stack(s), r0, rm, r1))
        return x_next, (x, clip(w0), w0)

    ref = control.Reference(*ref)
    pairs = (tuple(a[:-1] for a in ref), tuple(a[1:] for a in ref))
    xN, (xs, us, ws) = jax.lax.scan(jax.checkpoint(step), x0, pairs)  # checkpoint: cheap reverse mode
    wN = rhs(xN, control.Reference(*(a[-1] for a in ref)))[1]
    return _pack(dt, jnp.concatenate([xs, xN[None]]), jnp.concatenate([us, clip(wN)[None]]),
                 jnp.concatenate([ws, wN[None]]))
