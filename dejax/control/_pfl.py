"""Partial-feedback-linearization tracking control, eq. (3).

    u = ζa − Mzau Mzuu⁻¹ ζu + M̃ (z̈a* − KD ż̃a − KP z̃a),
    M̃ = Mzaa − Mzau Mzuu⁻¹ Mzua   (Schur complement of Mzuu),

with ``z̃a = za − za*``. Substituting into eq. (2) gives the linear error
dynamics ``z̃̈a + KD z̃̇a + KP z̃a = 0`` on the actuated coordinates, as long
as the input is not saturated. The physical input is then clipped to
``U = [0, û]²``.

The law is computed in q coordinates. With ``za = l_DE(q)``, ``z̈a = J q̈ + J̇ q̇``
and ``q̈ = M⁻¹(Jᵀu − h)``, ``h = D q̇ + G``, so the input that gives ``z̈a = v``,
``v = z̈a* − KD z̃̇a − KP z̃a``, is

    u = (J M⁻¹ Jᵀ)⁻¹ (v + J M⁻¹ h − J̇ q̇).

It is unique (``J M⁻¹ Jᵀ`` is SPD), so it is eq. (3): ``J M⁻¹ Jᵀ`` is the
actuated block of ``Mz⁻¹ = (∂z/∂q) M⁻¹ (∂z/∂q)ᵀ``, the inverse of ``M̃``. It
needs no ``A = ∂q/∂z``, ``Ȧ`` or 3 × 3 products, and ``J``, ``h`` serve the
plant as well (``closed_loop_acceleration``).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .. import model
from ..model import Array, Params, mm


@dataclasses.dataclass(frozen=True)
class Gains:
    """Diagonal PD gains of eq. (3); the paper uses ``KP = 100 I``, ``KD = 10 I``.

    Attributes:
        kp: proportional gains [1/s²], f64[2] or a scalar.
        kd: derivative gains [1/s], f64[2] or a scalar.
    """

    kp: Array | float = 100.0
    kd: Array | float = 10.0

    def to_dict(self) -> dict:
        return {"KP": jnp.broadcast_to(jnp.asarray(self.kp), (2,)).tolist(),
                "KD": jnp.broadcast_to(jnp.asarray(self.kd), (2,)).tolist()}


jax.tree_util.register_dataclass(Gains, data_fields=["kp", "kd"], meta_fields=[])


class Reference(NamedTuple):
    """Actuated-coordinate reference at one instant: ``za*``, ``ża*``, ``z̈a*``, f64[2] each [m, m/s, m/s²]."""

    za: Array
    za_d: Array
    za_dd: Array


def saturate(p: Params, u: Array) -> Array:
    """Clip an input to the feasible set ``U = [0, û]²``."""
    return jnp.clip(u, 0.0, p.u_max)


def _law(p: Params, gains: Gains, q: Array, qd: Array, ref: Reference) -> tuple[Array, Array, Array]:
    """Eq. (3) before saturation, with the Jacobian ``J(q)`` and the bias force ``h(q, q̇)`` it used."""
    J = model.actuation_jacobian(p, q)
    h = model.bias_force(p, q, qd)
    minv = model.inverse_mass(p)
    zd_a, jd_qd = jax.jvp(lambda qq: mm(model.actuation_jacobian(p, qq), qd), (q,), (qd,))  # ża = J q̇, J̇ q̇
    err = model.actuator_lengths(p, q) - ref.za
    err_d = zd_a - ref.za_d
    v = ref.za_dd - gains.kd * err_d - gains.kp * err
    lam = mm(J * minv, J.T)  # J M⁻¹ Jᵀ = (Mz⁻¹)aa, the inverse of the Schur complement M̃
    return model.solve_2x2(lam, v + mm(J, minv * h) - jd_qd), J, h


def pfl_input(p: Params, gains: Gains, q: Array, qd: Array, ref: Reference,
              saturation: bool = True) -> Array:
    """Eq. (3) at the state ``(q, q̇)``.

    Evaluated in q coordinates, as the input that gives ``z̈a = v`` (module docstring): the
    same law as the collocated form, without the inverse Jacobian ``A = ∂q/∂z`` and its
    derivative (tests check it against ``collocated.form_at_q``).

    Args:
        p: model parameters.
        gains: PD gains.
        q, qd: plant state, f64[3] each.
        ref: actuated reference at this instant.
        saturation: clip the result to U (a Python bool, static under jit).

    Returns:
        The input ``u``, f64[2] [N].
    """
    u = _law(p, gains, q, qd, ref)[0]
    return saturate(p, u) if saturation else u


def closed_loop_acceleration(p: Params, gains: Gains, q: Array, qd: Array, ref: Reference,
                             saturation: bool = True) -> tuple[Array, Array]:
    """The plant's ``q̈`` (eq. 1) under eq. (3), and the law before saturation.

    One evaluation of ``J``, ``D q̇ + G`` serves both the law and the plant.

    Returns:
        ``(q̈ f64[3], u_law f64[2] [N])``; the plant gets ``u_law`` clipped to U when ``saturation``.
    """
    u, J, h = _law(p, gains, q, qd, ref)
    applied = saturate(p, u) if saturation else u
    return model.inverse_mass(p) * (mm(J.T, applied) - h), u
