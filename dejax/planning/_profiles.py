"""Time profiles of Algorithm 2: the quintic, the sinusoid, their derivatives, and the paper's correction hump.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..model import Array
from ._common import TimeFn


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
    transposed pass.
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
