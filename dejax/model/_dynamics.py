"""The robot model of eq. (1): ``M q̈ + D(q) q̇ + G(q) = J(q)ᵀ u``.

Everything here is a pure function of ``(params, q, ...)``, written in JAX so
it can be jitted, vmapped over configurations and differentiated with respect
to both the state and the parameters (``Params`` is a pytree).

Conventions (``docs/model.md``), all SI units:

* ``q = [qx, qy, α]`` — plate centre position [m] and angle [rad] in the base
  frame; the backbone runs along +y, gravity acts along −y.
* Base attachment points ``B_i = (s_i b, 0)``; plate attachment points
  ``P_i = (qx, qy) + R(α) (s_i a, 0)`` with ``s = (−1, +1)``.
* ``l_DE,i = ‖P_i − B_i‖`` [m]; input ``u_i = γ v_i²`` [N] acts along the
  actuator and *relaxes* it, so the generalized input force is ``J(q)ᵀ u``.

Shapes are written jaxtyping-style in the docstrings: ``q: f64[3]``.
"""


from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._params import EPS0, SIDES, Array, Params  # noqa: F401

# --------------------------------------------------------------------------
# Kinematics
# --------------------------------------------------------------------------

def rotation(alpha: Array) -> Array:
    """Planar rotation matrix ``R(α)``: f64[2, 2]."""
    c, s = jnp.cos(alpha), jnp.sin(alpha)
    return jnp.array([[c, -s], [s, c]])


def attachment_points(p: Params, q: Array) -> tuple[Array, Array]:
    """Base points ``B`` and plate points ``P`` of both DEAs, f64[2, 2] each (row i = DEA i)."""
    s = jnp.array(SIDES)
    B = jnp.stack([s * p.b, jnp.zeros(2)], axis=-1)
    c, sn = jnp.cos(q[2]), jnp.sin(q[2])
    P = jnp.stack([q[0] + s * p.a * c, q[1] + s * p.a * sn], axis=-1)
    return B, P


def actuator_lengths(p: Params, q: Array) -> Array:
    """DEA lengths ``l_DE(q)`` [m]: f64[2] from ``q: f64[3]``."""
    B, P = attachment_points(p, q)
    return jnp.sqrt(jnp.sum((P - B) ** 2, axis=-1))


def actuation_jacobian(p: Params, q: Array) -> Array:
    """``J(q) = ∂l_DE/∂q``: f64[2, 3].

    In closed form: row i is ``[n_i, n_i · ∂P_i/∂α]`` with ``n_i`` the unit vector from
    ``B_i`` to ``P_i`` and ``∂P_i/∂α = s_i a (−sin α, cos α)`` (tests check it against SymPy
    and central differences). It is cheaper than ``jax.jacfwd`` of ``actuator_lengths``, which
    runs three tangents through every op (``docs/benchmarks.md``).
    """
    B, P = attachment_points(p, q)
    d = P - B
    n = d / jnp.sqrt(jnp.sum(d**2, axis=-1, keepdims=True))
    s = jnp.array(SIDES)
    lever = s * p.a * (n[:, 1] * jnp.cos(q[2]) - n[:, 0] * jnp.sin(q[2]))
    return jnp.concatenate([n, lever[:, None]], axis=1)


# --------------------------------------------------------------------------
# Inertia, damping, energy
# --------------------------------------------------------------------------

def mass_matrix(p: Params) -> Array:
    """Constant mass matrix ``M = diag(m, m, Jp)``: f64[3, 3]."""
    return jnp.diag(jnp.array([p.m, p.m, p.Jp]))


def damping_matrix(p: Params, q: Array) -> Array:
    """``D(q) = c_DE JᵀJ + diag(d_x, d_y, d_α)``, symmetric PSD: f64[3, 3]."""
    return _damping(p, actuation_jacobian(p, q))


def _damping(p: Params, J: Array) -> Array:
    """``damping_matrix`` from ``J(q)``, f64[2, 3], already evaluated."""
    return p.c_DE * mm(J.T, J) + jnp.diag(jnp.array([p.d_x, p.d_y, p.d_alpha]))


_K0 = ((12.0, -6.0), (-6.0, 4.0))
_G1 = ((-3.0 / 5.0, 1.0 / 20.0), (1.0 / 20.0, -1.0 / 15.0))
_G2 = ((1.0 / 700.0, -1.0 / 1400.0), (-1.0 / 1400.0, 11.0 / 6300.0))


def _quadratic_form(m, x: Array, y: Array) -> Array:
    """``[x, y] m [x, y]ᵀ`` for a constant symmetric 2 × 2 ``m``, written out in scalars.

    Scalar arithmetic (no ``stack`` / ``@``) lets XLA fuse the whole grid
    kernel of ``workspace`` into one elementwise loop.
    """
    return m[0][0] * x * x + 2.0 * m[0][1] * x * y + m[1][1] * y * y


def beam_energy(p: Params, q: Array) -> Array:
    """Backbone strain energy ``V_b`` [J] of the beam constraint model (``docs/model.md``)."""
    ut = -q[0] / p.Lb
    ua = (q[1] - p.Lb) / p.Lb
    bend = 0.5 * _quadratic_form(_K0, ut, q[2])
    stretch = ua - _quadratic_form(_G1, ut, q[2])
    d = p.beam_d
    return p.EI / p.Lb * (bend + 0.5 * d * stretch**2 / (1.0 + d * _quadratic_form(_G2, ut, q[2])))


def yeoh_energy_density(p: Params, stretch: Array) -> Array:
    """Yeoh strain-energy density ``W(λ)`` [J/m³] for uniaxial incompressible stretch λ."""
    i1m3 = stretch**2 + 2.0 / stretch - 3.0
    return p.C10 * i1m3 + p.C20 * i1m3**2 + p.C30 * i1m3**3


def dea_energy(p: Params, q: Array) -> Array:
    """Elastic energy of both DEAs ``Σ A0 L1 W(l_i/L1)`` [J]."""
    lam = actuator_lengths(p, q) / p.L1
    return p.A0 * p.L1 * jnp.sum(yeoh_energy_density(p, lam))


def dea_tensions(p: Params, q: Array) -> Array:
    """Elastic tension of each DEA ``A0 W'(λ_i)`` [N]: f64[2] (positive when stretched)."""
    lam = actuator_lengths(p, q) / p.L1
    return p.A0 * jax.vmap(jax.grad(yeoh_energy_density, argnums=1), in_axes=(None, 0))(p, lam)


def force_scale(p: Params, q: Array) -> Array:
    """The DEA force scale ``Σ_i |A0 W'(λ_i)|`` [N] used for relative residuals."""
    return jnp.sum(jnp.abs(dea_tensions(p, q)))


def potential(p: Params, q: Array) -> Array:
    """Potential ``V(q) = V_b + Σ A0 L1 W(λ_i) + m g qy`` [J]."""
    return beam_energy(p, q) + dea_energy(p, q) + p.m * p.g * q[1]


def passive_force(p: Params, q: Array) -> Array:
    """Backbone and gravity part of G, ``∇(V_b + m g qy)`` [N, N, N m]: f64[3].

    The DEA part of G is ``Jᵀ ∂V_DEA/∂l``, so it drops out of anything
    projected on the annihilator J0; using this part alone avoids cancelling
    the ≈ 2.5 N DEA pre-tensions against each other.
    """
    return jax.grad(lambda qq: beam_energy(p, qq) + p.m * p.g * qq[1])(q)


def mm(a: Array, b: Array) -> Array:
    """``a @ b`` for the model's small (≤ 3 × 3) matrices and vectors, as multiply-and-sum.

    Written elementwise so that XLA fuses it with its neighbours. Inside the
    closed-loop and zero-dynamics scans a ``dot`` would be a separate kernel
    per product, and on the CPU backend those per-kernel costs, not the
    arithmetic, set the time per step.
    """
    if a.ndim == 1 and b.ndim == 1:
        return jnp.sum(a * b)
    if b.ndim == 1:
        return jnp.sum(a * b, axis=-1)
    if a.ndim == 1:
        return jnp.sum(a[:, None] * b, axis=0)
    return jnp.sum(a[:, :, None] * b[None, :, :], axis=1)


def solve_2x2(a: Array, b: Array) -> Array:
    """``a⁻¹ b`` for a 2 × 2 matrix by Cramer's rule: f64[2] (or f64[2, n] for b f64[2, n]).

    Closed form instead of ``jnp.linalg.solve``: no LAPACK call, so under
    ``vmap`` and inside scans it fuses with its neighbours. Used for the
    well-conditioned ``J Jᵀ`` (SPD on Q) and the 2 × 2 block of ``[J; e3ᵀ]``.
    """
    det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    return jnp.stack([a[1, 1] * b[0] - a[0, 1] * b[1], a[0, 0] * b[1] - a[1, 0] * b[0]]) / det


def static_input(p: Params, q: Array) -> Array:
    """Input that holds q at rest, ``u = (J Jᵀ)⁻¹ J G(q)`` [N]: f64[2] (exact on the equilibrium set)."""
    J = actuation_jacobian(p, q)
    return solve_2x2(mm(J, J.T), mm(J, generalized_force(p, q)))


def generalized_force(p: Params, q: Array) -> Array:
    """``G(q) = ∇V(q)`` [N, N, N m]: f64[3]."""
    return jax.grad(potential, argnums=1)(p, q)


def static_residual(p: Params, q: Array, u: Array) -> Array:
    """``G(q) − J(q)ᵀu`` [N, N, N m]: f64[3], zero at an equilibrium under the constant input ``u``."""
    return generalized_force(p, q) - actuation_jacobian(p, q).T @ u


def stiffness(p: Params, q: Array, u: Array) -> Array:
    """Open-loop stiffness ``K(q, u) = ∂/∂q [G(q) − J(q)ᵀu]`` at constant input: f64[3, 3].

    It is symmetric (the constant-input force ``Jᵀu`` derives from the
    potential ``uᵀ l_DE(q)``); an equilibrium is stable when all its
    eigenvalues are positive.
    """
    return jax.jacfwd(static_residual, argnums=1)(p, q, u)


def kinetic_energy(p: Params, qd: Array) -> Array:
    """``T = ½ q̇ᵀ M q̇`` [J]."""
    return 0.5 * qd @ mass_matrix(p) @ qd


def total_energy(p: Params, q: Array, qd: Array) -> Array:
    """Mechanical energy ``T + V`` [J]."""
    return kinetic_energy(p, qd) + potential(p, q)


def inverse_mass(p: Params) -> Array:
    """The diagonal of ``M⁻¹``, ``[1/m, 1/m, 1/Jp]``: f64[3]."""
    return 1.0 / jnp.array([p.m, p.m, p.Jp])


def bias_force(p: Params, q: Array, qd: Array) -> Array:
    """The input-free forces of eq. (1), ``h = D(q) q̇ + G(q)`` [N, N, N m]: f64[3]."""
    return bias_force_at(p, actuation_jacobian(p, q), q, qd)


def bias_force_at(p: Params, J: Array, q: Array, qd: Array) -> Array:
    """``bias_force`` with ``J(q)``, f64[2, 3], already evaluated (the same arithmetic).

    For callers that need J as well: XLA does not merge the repeated evaluations of J inside a
    vmapped function, so evaluating J once speeds up a plan's samples (``docs/benchmarks.md``).
    Inside a scan it can be the other way (``planning._zero_dynamics._slave_acceleration``).
    """
    return mm(_damping(p, J), qd) + generalized_force(p, q)


def forward_dynamics(p: Params, q: Array, qd: Array, u: Array) -> Array:
    """Eq. (1) solved for ``q̈ = M⁻¹(Jᵀu − D q̇ − G)``: f64[3]."""
    return inverse_mass(p) * (mm(actuation_jacobian(p, q).T, u) - bias_force(p, q, qd))


def inverse_dynamics(p: Params, q: Array, qd: Array, qdd: Array) -> Array:
    """Input that produces a given motion: ``u = (J Jᵀ)⁻¹ J (M q̈ + D q̇ + G)``: f64[2].

    Exact when the motion satisfies the zero dynamics (eq. 6); otherwise it is
    the least-squares input.
    """
    J = actuation_jacobian(p, q)
    return inverse_dynamics_at(p, J, bias_force_at(p, J, q, qd), qdd)


def inverse_dynamics_at(p: Params, J: Array, h: Array, qdd: Array) -> Array:
    """``inverse_dynamics`` from ``J(q)`` and ``h = D q̇ + G`` already evaluated: f64[2] [N]."""
    return solve_2x2(mm(J, J.T), mm(J, mm(mass_matrix(p), qdd) + h))


# --------------------------------------------------------------------------
# Inputs and voltages
# --------------------------------------------------------------------------

def input_from_voltage(p: Params, v: Array) -> Array:
    """``u = γ v²`` [N] from voltage [V]."""
    return p.gamma * v**2


def voltage_from_input(p: Params, u: Array) -> Array:
    """Signed equivalent voltage ``sign(u) √(|u|/γ)`` [V].

    A feasible input (``u ≥ 0``) gives the voltage to apply. A negative input
    cannot be produced by a DEA; it maps to a *negative* number so that an
    infeasible plan stays visible rather than being silently clipped to 0 V.
    A NumPy ``u`` with concrete parameters gives a NumPy result (no device program is compiled).
    """
    xp = np if isinstance(u, np.ndarray) and isinstance(p.gamma, (float, int, np.ndarray, np.generic)) else jnp
    return xp.sign(u) * xp.sqrt(xp.abs(u) / p.gamma)
