"""Static equilibria of eq. (1) by Newton's method: a given input, or the 0 V rest poses."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import model
from ..model import Array, Params


def solve_equilibrium(p: Params, q_guess: Array, u: Array, iterations: int = 50) -> Array:
    """Newton's method on ``G(q) − J(q)ᵀu = 0`` from a guess (fixed iterations).

    Converges to the nearest equilibrium, stable or not. Use it for isolated
    points; Algorithm 1 (``evaluate_grid``) finds all of them.

    Args:
        p: model parameters.
        q_guess: starting configuration, f64[3].
        u: constant input, f64[2] [N].
        iterations: Newton steps (quadratic convergence; 50 is generous).

    Returns:
        The equilibrium configuration, f64[3].
    """
    def residual(q):
        return model.generalized_force(p, q) - model.actuation_jacobian(p, q).T @ u

    def step(q, _):
        return q - jnp.linalg.solve(jax.jacfwd(residual)(q), residual(q)), None

    q, _ = jax.lax.scan(step, q_guess, None, length=iterations)
    return q


def rest_pose(p: Params, side: int) -> Array:
    """A 0 V equilibrium: ``side = +1`` tilted with qx > 0 (α < 0), ``−1`` mirrored, ``0`` straight.

    The straight pose is unstable for the default (bistable) robot.
    """
    guess = {1: [0.4 * p.Lb, 0.9 * p.Lb, -0.42], -1: [-0.4 * p.Lb, 0.9 * p.Lb, 0.42], 0: [0.0, p.Lb, 0.0]}[side]
    return solve_equilibrium(p, jnp.array(guess), jnp.zeros(2))
