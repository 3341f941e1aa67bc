"""Static equilibria of eq. (1) by Newton's method: a given input, or the 0 V rest poses."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._dynamics import static_residual
from ._params import Array, Params


def solve_equilibrium(p: Params, q_guess: Array, u: Array, iterations: int = 50) -> Array:
    """Newton's method on ``G(q) − J(q)ᵀu = 0`` from a guess (fixed iterations).

    Converges to the nearest equilibrium, stable or not. Use it for isolated
    points; Algorithm 1 (``dejax.compute_workspace``) finds all of them. Differentiating
    through it differentiates the iterations; wrap the arguments in ``jax.lax.stop_gradient``
    where that is not wanted.

    Args:
        p: model parameters.
        q_guess: starting configuration, f64[3].
        u: constant input, f64[2] [N].
        iterations: Newton steps (quadratic convergence; 50 is generous).

    Returns:
        The equilibrium configuration, f64[3].
    """
    def step(q, _):
        return q - jnp.linalg.solve(jax.jacfwd(static_residual, argnums=1)(p, q, u), static_residual(p, q, u)), None

    q, _ = jax.lax.scan(step, q_guess, None, length=iterations)
    return q


def rest_pose(p: Params, side: int) -> Array:
    """A 0 V equilibrium: ``side = +1`` tilted with qx > 0 (α < 0), ``−1`` mirrored, ``0`` straight.

    The straight pose is unstable for the default (bistable) robot.
    """
    guess = {1: [0.4 * p.Lb, 0.9 * p.Lb, -0.42], -1: [-0.4 * p.Lb, 0.9 * p.Lb, 0.42], 0: [0.0, p.Lb, 0.0]}[side]
    return solve_equilibrium(p, jnp.array(guess), jnp.zeros(2))
