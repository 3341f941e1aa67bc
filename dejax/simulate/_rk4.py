"""The classical Runge–Kutta step, its four stages one rolled loop.

Every fixed-step integrator of dejax (the plant's rollouts, the PFL closed loop, the zero
dynamics of a band plan, the input-space planner's rollouts and the sampled-data loop) takes its
steps here. Written out, a step holds four copies of the right-hand side, and the model's right-
hand side is large (the mass matrix, the DEA forces and their Jacobians); as a ``lax.scan`` over
the four stages a compiled program holds it once, so it is smaller and compiles and loads faster
(``docs/benchmarks.md``). The products and the order of the sum are the written-out formula's;
results agree with it to round-off (XLA may fuse the two forms differently).
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp

from ..model import Array

RK4_NODES = (0.0, 0.5, 0.5, 1.0)
"""The stages' times as shares of the step (classical RK4)."""

RK4_WEIGHTS = (1.0, 2.0, 2.0, 1.0)
"""The stages' weights, times 6 (classical RK4)."""

RK4_SAMPLES = (0, 1, 1, 2)
"""The sample of a step (0 its start, 1 its middle, 2 its end) each stage is evaluated at."""


def rk4_stages(f: Callable[[Array, Any], tuple[Array, Any]], x: Array, dt,
               stage_args: Any = None) -> tuple[Array, Any]:
    """One classical RK4 step of ``ẋ = f(x, a)``, the four stages a rolled loop.

    Stage ``i`` evaluates ``k_i = f(x + (c_i·dt)·k_{i-1}, a_i)`` with ``c = RK4_NODES`` (stage 1
    at ``x`` itself), and the step returns ``x + dt/6·(k1 + 2 k2 + 2 k3 + k4)``, summed in that
    order: the written-out step's arithmetic, to round-off. The stage times, weights and carries
    take ``x``'s floating dtype (float32 stays float32).

    Args:
        f: ``(x, a) -> (ẋ, aux)``: the state's rate, an array shaped like ``x``, and any pytree of
            arrays beside it (``()`` for none).
        x: the state, an array.
        dt: the step (a float or a traced scalar).
        stage_args: a pytree of ``f``'s argument at the step's start, middle and end (leaves with a
            leading axis of 3; stage ``i`` gets sample ``RK4_SAMPLES[i]``), or None (``f`` gets None
            at every stage).

    Returns:
        ``(x_next, aux)``: the state after the step, and ``aux`` of stage 1 (``f`` at ``x``).
    """
    x = jnp.asarray(x)
    tree = jax.tree_util
    first = None if stage_args is None else tree.tree_map(lambda a: a[0], stage_args)
    if stage_args is not None:
        stage_args = tree.tree_map(lambda a: jnp.asarray(a)[jnp.asarray(RK4_SAMPLES)], stage_args)
    aux_shape = jax.eval_shape(lambda: f(x, first)[1])
    aux0 = tree.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), aux_shape)
    dtype = x.dtype if jnp.issubdtype(x.dtype, jnp.floating) else jnp.result_type(float)
    nodes = jnp.asarray(RK4_NODES, dtype)
    weights = jnp.asarray(RK4_WEIGHTS, dtype)

    def stage(carry, inp):
        acc, k, aux_first = carry
        i, a = inp
        k, aux = f(x + (dt * nodes[i]) * k, a)
        aux_first = tree.tree_map(lambda new, old: jnp.where(i == 0, new, old), aux, aux_first)
        return (acc + weights[i] * k, k, aux_first), None

    zero = jnp.zeros(jnp.shape(x), dtype)
    (acc, _, aux), _ = jax.lax.scan(stage, (zero, zero, aux0), (jnp.arange(4), stage_args))
    return x + dt / 6.0 * acc, aux


def rk4_step(f: Callable[[Array], Array], x: Array, dt) -> Array:
    """One classical Runge–Kutta step of ``ẋ = f(x)`` (``rk4_stages``)."""
    return rk4_stages(lambda xx, _: (f(xx), ()), x, dt)[0]
