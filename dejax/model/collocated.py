"""Collocated coordinates ``z = [l_DE1, l_DE2, α]`` and the form of eq. (2).

In z the input enters only the actuated rows::

    Mz [z̈a; z̈u] + [ζa; ζu] = [u; 0],   ζ = Cz ż + Dz ż + Gz,

with ``A = ∂q/∂z``, ``Mz = AᵀMA``, ``Dz = AᵀDA``, ``Gz = AᵀG`` and
``Cz = AᵀM Ȧ`` (so that ``Ṁz − 2Cz = ȦᵀMA − AᵀMȦ`` is skew-symmetric).
The identity ``Aᵀ Jᵀ u = [u; 0]`` is what decouples the input.

The inverse map z → q is analytic on the set Q: for fixed α the plate
centre is the upper intersection of two circles (``docs/model.md``). Outside Q the
functions return finite placeholder values together with ``valid = False``;
they never return a silent NaN.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import _dynamics as model
from ._params import Array, Params
from ._dynamics import mm


def z_of_q(p: Params, q: Array) -> Array:
    """Collocated coordinates ``z = [l_DE1(q), l_DE2(q), α]``: f64[3]."""
    return jnp.concatenate([model.actuator_lengths(p, q), q[2:3]])


def q_of_z(p: Params, z: Array) -> tuple[Array, Array]:
    """Analytic inverse map z → q on Q.

    Args:
        p: model parameters.
        z: ``[l1, l2, α]`` — DEA lengths [m] and plate angle [rad], f64[3].

    Returns:
        ``(q, valid)``: ``q: f64[3]`` and a boolean scalar. ``valid`` is True
        when the circles intersect (strictly), the chosen intersection is the
        upper one and ``qy > 0``; where it is False, ``q`` is a finite
        placeholder and must not be used. Differentiable inside Q.
    """
    return q_of_z_trig(p, z[0], z[1], z[2], jnp.cos(z[2]), jnp.sin(z[2]))


def q_of_z_trig(p: Params, l1: Array, l2: Array, alpha: Array, cos_a: Array, sin_a: Array):
    """``q_of_z`` with ``cos α`` and ``sin α`` supplied (same results, see ``q_of_z``).

    The circles ‖(qx, qy) − c_i‖ = l_i have centres ``c_i = B_i − R(α)(s_i a, 0)``
    with ``s = model.SIDES = (−1, +1)``: ``c_1 = (a cos α − b, a sin α)`` and
    ``c_2 = −c_1``. Written in scalars (no stacks or small matrix products), so
    that the workspace grid kernel fuses into one elementwise loop.
    """
    cx, cy = p.a * cos_a - p.b, p.a * sin_a  # c_1; c_2 = -c_1
    ex, ey = -2.0 * cx, -2.0 * cy  # e = c_2 - c_1
    dist2 = ex * ex + ey * ey
    dist = jnp.sqrt(dist2)  # > 0 whenever a != b (validated in Params)
    along = (l1**2 - l2**2 + dist2) / (2.0 * dist)
    h2 = l1**2 - along**2
    ok_h = h2 > 0.0
    h = jnp.sqrt(jnp.where(ok_h, h2, 1.0))
    ux, uy = ex / dist, ey / dist
    # Normal pointing to the upper intersection in the working range; its
    # sign is fixed by the layout (a > b or a < b), which keeps the branch
    # continuous; 'upper' is then checked explicitly.
    sgn = jnp.sign(p.b - p.a)
    nx, ny = -sgn * uy, sgn * ux
    x = cx + along * ux + h * nx
    y = cy + along * uy + h * ny
    valid = ok_h & (ny > 0.0) & (y > 0.0)
    return jnp.stack([x, y, alpha]), valid


def q_of_z_unmasked(p: Params, z: Array) -> Array:
    """``q_of_z`` for use inside differentiable chains: q only (mask dropped)."""
    return q_of_z(p, z)[0]


def coordinate_jacobian(p: Params, q: Array) -> Array:
    """``∂z/∂q = [J(q); e3ᵀ]``: f64[3, 3]."""
    J = model.actuation_jacobian(p, q)
    return jnp.concatenate([J, jnp.array([[0.0, 0.0, 1.0]])], axis=0)


def inverse_jacobian(p: Params, q: Array) -> Array:
    """``A = ∂q/∂z = (∂z/∂q)⁻¹`` evaluated at q: f64[3, 3].

    ``∂z/∂q = [[B, c], [0, 1]]`` with ``B = J[:, :2]``, ``c = J[:, 2]``, so
    ``A = [[B⁻¹, −B⁻¹c], [0, 1]]`` in closed form (no LAPACK call).
    """
    J = model.actuation_jacobian(p, q)
    rhs = jnp.concatenate([jnp.eye(2), -J[:, 2:]], axis=1)
    top = model.solve_2x2(J[:, :2], rhs)  # [B⁻¹, −B⁻¹c]
    return jnp.concatenate([top, jnp.array([[0.0, 0.0, 1.0]])], axis=0)


def inverse_jacobian_z(p: Params, z: Array) -> Array:
    """``A = ∂q/∂z`` as the Jacobian of the analytic inverse map: f64[3, 3]."""
    return jax.jacfwd(q_of_z_unmasked, argnums=1)(p, z)


class CollocatedForm(NamedTuple):
    """The terms of eq. (2) at one state.

    Attributes:
        Mz: ``AᵀMA``, f64[3, 3] (symmetric positive definite on Q).
        Cz: ``AᵀMȦ``, f64[3, 3], the Coriolis/centrifugal matrix.
        Dz: ``AᵀDA``, f64[3, 3].
        Gz: ``AᵀG``, f64[3] (= ∇_z V(q(z))).
        zeta: ``Cz ż + Dz ż + Gz``, f64[3]; ``zeta[:2]`` is ζa, ``zeta[2]`` is ζu.
    """

    Mz: Array
    Cz: Array
    Dz: Array
    Gz: Array
    zeta: Array


def form_at_q(p: Params, q: Array, qd: Array) -> CollocatedForm:
    """Eq. (2) terms at a state given in q coordinates (``q̇ = A ż``).

    ``Ȧ = −A (d/dt ∂z/∂q) A`` uses the directional derivative of ``∂z/∂q``
    along ``q̇``, so no inverse map is needed.
    """
    A = inverse_jacobian(p, q)
    _, dJz = jax.jvp(lambda qq: coordinate_jacobian(p, qq), (q,), (qd,))
    Adot = -mm(mm(A, dJz), A)
    M = model.mass_matrix(p)
    Mz = mm(mm(A.T, M), A)
    Cz = mm(mm(A.T, M), Adot)
    Dz = mm(mm(A.T, model.damping_matrix(p, q)), A)
    Gz = mm(A.T, model.generalized_force(p, q))
    zd = mm(coordinate_jacobian(p, q), qd)
    return CollocatedForm(Mz, Cz, Dz, Gz, mm(Cz, zd) + mm(Dz, zd) + Gz)


def form(p: Params, z: Array, zd: Array) -> tuple[CollocatedForm, Array]:
    """Eq. (2) terms at a state given in z coordinates.

    Returns:
        ``(terms, valid)`` with ``valid`` the Q mask of ``q_of_z``.
    """
    q, valid = q_of_z(p, z)
    qd = mm(inverse_jacobian(p, q), zd)
    return form_at_q(p, q, qd), valid


def potential_z(p: Params, z: Array) -> Array:
    """``V(q(z))`` [J]; its gradient is ``Gz`` and its α-derivative is ``Gzu``."""
    return model.potential(p, q_of_z_unmasked(p, z))


def gz_of_z(p: Params, z: Array) -> Array:
    """``Gz(z) = ∇_z V(q(z))``: f64[3]; eq. (5) reads ``Gz = [u; 0]`` at equilibrium."""
    return jax.grad(potential_z, argnums=1)(p, z)
