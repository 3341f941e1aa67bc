"""Partial-feedback-linearization tracking control, eq. (3).

    u = ζa − Mzau Mzuu⁻¹ ζu + M̃ (z̈a* − KD ż̃a − KP z̃a),
    M̃ = Mzaa − Mzau Mzuu⁻¹ Mzua   (Schur complement of Mzuu),

with ``z̃a = za − za*``. Substituting into eq. (2) gives the linear error
dynamics ``z̃̈a + KD z̃̇a + KP z̃a = 0`` on the actuated coordinates, as long
as the input is not saturated. The physical input is then clipped to
``U = [0, û]²``.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import collocated
from .model import Array, Params, mm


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


def pfl_input(p: Params, gains: Gains, q: Array, qd: Array, ref: Reference,
              saturation: bool = True) -> Array:
    """Eq. (3) at the state ``(q, q̇)``.

    Args:
        p: model parameters.
        gains: PD gains.
        q, qd: plant state, f64[3] each.
        ref: actuated reference at this instant.
        saturation: clip the result to U (a Python bool, static under jit).

    Returns:
        The input ``u``, f64[2] [N].
    """
    terms = collocated.form_at_q(p, q, qd)
    Mz, zeta = terms.Mz, terms.zeta
    z = collocated.z_of_q(p, q)
    zd = mm(collocated.coordinate_jacobian(p, q), qd)
    Maa, Mau, Muu = Mz[:2, :2], Mz[:2, 2], Mz[2, 2]
    schur = Maa - jnp.outer(Mau, Mau) / Muu
    err, err_d = z[:2] - ref.za, zd[:2] - ref.za_d
    v = ref.za_dd - gains.kd * err_d - gains.kp * err
    u = zeta[:2] - Mau * zeta[2] / Muu + mm(schur, v)
    return saturate(p, u) if saturation else u
