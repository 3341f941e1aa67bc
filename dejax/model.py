"""The robot model of eq. (1): ``M q̈ + D(q) q̇ + G(q) = J(q)ᵀ u``.

Everything here is a pure function of ``(params, q, ...)``, written in JAX so
it can be jitted, vmapped over configurations and differentiated with respect
to both the state and the parameters (``Params`` is a pytree).

Conventions (design.md §2), all SI units:

* ``q = [qx, qy, α]`` — plate centre position [m] and angle [rad] in the base
  frame; the backbone runs along +y, gravity acts along −y.
* Base attachment points ``B_i = (s_i b, 0)``; plate attachment points
  ``P_i = (qx, qy) + R(α) (s_i a, 0)`` with ``s = (−1, +1)``.
* ``l_DE,i = ‖P_i − B_i‖`` [m]; input ``u_i = γ v_i²`` [N] acts along the
  actuator and *relaxes* it, so the generalized input force is ``J(q)ᵀ u``.

Shapes are written jaxtyping-style in the docstrings: ``q: f64[3]``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
from typing import Any

import jax
import jax.numpy as jnp

from . import _config  # noqa: F401  (enables float64)

Array = jax.Array

EPS0 = 8.8541878128e-12
"""Vacuum permittivity [F/m]."""

SIDES = (-1.0, 1.0)
"""Side signs ``s_i`` of DEA 1 (left) and DEA 2 (right)."""


def _default_L1() -> float:
    # Unstretched DEA length chosen so that λ = 1.4 in the straight pose
    # (design.md §2): L1 = ‖(a − b, Lb)‖ / 1.4 with a = 15 mm, b = 5 mm, Lb = 40 mm.
    return math.hypot(0.015 - 0.005, 0.040) / 1.4


@dataclasses.dataclass(frozen=True)
class Params:
    """Every number of the robot model (design.md §2), SI units.

    The instance is a JAX pytree whose leaves are all fields, so functions of
    ``params`` can be jitted, vmapped and differentiated with respect to any
    parameter. Build one with ``Params()`` for the documented defaults, or
    ``load_params(path)`` for a lab's identified values (validated).

    Geometry:
        Lb: backbone (beam) length [m]. Default 40 mm.
        a: half-width of the plate attachment points [m]. Default 15 mm.
        b: half-width of the base attachment points [m]. Default 5 mm.
            ``a != b`` is required: with ``a == b`` the inverse map z → q is
            singular at α = 0.
        L1: unstretched DEA length [m]. Default ‖(a − b, Lb)‖/1.4 ≈ 29.45 mm,
            i.e. stretch λ = 1.4 in the straight pose.

    Backbone (Awtar & Sen beam constraint model, clamped at the base):
        E_beam: Young's modulus [Pa]. Default 39 MPa (soft TPU-like strip).
        w_beam: strip width [m]. Default 10 mm.
        t_beam: strip thickness [m]. Default 1.6 mm, so EI = 1.3312e-4 N m²
            and the axial factor d = 12 Lb²/t² = 7500.

    Dielectric elastomer actuators (Yeoh model, incompressible, uniaxial):
        C10, C20, C30: Yeoh coefficients [Pa]. Defaults 180.7, −16.7 and
            6.6 kPa (Elastosil 2030).
        z0: dielectric film thickness [m]. Default 35 µm.
        n_layers: number of dielectric layers N [-]. Default 2.
        W0: rolled film width [m]. Default 100 mm. The cross-section is
            A0 = N W0 z0 = 7e-6 m².
        eps_r: relative permittivity [-]. Default 2.8, so
            γ = N ε0 εr W0/(2 z0) = 7.0832e-8 N/V².
        v_max: maximum voltage v̂ [V]. Default 3 kV, so û = γ v̂² ≈ 0.6375 N.

    Plate:
        m: plate mass [kg]. Default 20 g.
        Jp: plate moment of inertia about its centre [kg m²]. Default 2.7e-6.
        g: gravitational acceleration [m/s²]. Default 9.81.

    Damping ``D(q) = c_DE J(q)ᵀJ(q) + diag(d_x, d_y, d_alpha)``:
        c_DE: DEA viscous coefficient [N s/m]. Default 0.1.
        d_x, d_y: plate translational damping [N s/m]. Default 0.2 each.
        d_alpha: plate rotational damping [N m s]. Default 2e-5.
        These are not identified values (the paper does not publish them);
        they give damping ratios of about 0.1–0.3 in the slow modes at the
        0 V tilted pose (see ``scripts/modal_analysis.py``) and are documented
        as a guess.
    """

    Lb: float = 0.040
    a: float = 0.015
    b: float = 0.005
    L1: float = dataclasses.field(default_factory=_default_L1)
    E_beam: float = 39e6
    w_beam: float = 0.010
    t_beam: float = 1.6e-3
    C10: float = 180.7e3
    C20: float = -16.7e3
    C30: float = 6.6e3
    z0: float = 35e-6
    n_layers: float = 2.0
    W0: float = 0.100
    eps_r: float = 2.8
    v_max: float = 3000.0
    m: float = 0.020
    Jp: float = 2.7e-6
    g: float = 9.81
    c_DE: float = 0.1
    d_x: float = 0.2
    d_y: float = 0.2
    d_alpha: float = 2e-5

    def __post_init__(self):
        # Only validate concrete numbers: JAX rebuilds the pytree with tracers
        # and arrays under jit/vmap/grad, which must pass through untouched.
        values = [getattr(self, f.name) for f in dataclasses.fields(self)]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            validate_params(self)

    def to_dict(self) -> dict[str, float]:
        """All parameters as plain floats, keyed by field name."""
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def to_json(self) -> str:
        """JSON of every parameter (the ``params`` attribute of output files)."""
        return json.dumps(self.to_dict(), sort_keys=True)

    def replace(self, **changes: float) -> "Params":
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)

    # Derived quantities. Properties keep a single source of truth.
    @property
    def EI(self):
        """Backbone bending stiffness E w t³/12 [N m²]."""
        return self.E_beam * self.w_beam * self.t_beam**3 / 12.0

    @property
    def beam_d(self):
        """Axial factor d = 12 Lb²/t² of the beam constraint model [-]."""
        return 12.0 * self.Lb**2 / self.t_beam**2

    @property
    def A0(self):
        """DEA cross-section N W0 z0 [m²]."""
        return self.n_layers * self.W0 * self.z0

    @property
    def gamma(self):
        """Electrostatic force per squared volt γ = N ε0 εr W0/(2 z0) [N/V²]."""
        return self.n_layers * EPS0 * self.eps_r * self.W0 / (2.0 * self.z0)

    @property
    def u_max(self):
        """Input bound û = γ v̂² [N]."""
        return self.gamma * self.v_max**2


jax.tree_util.register_dataclass(
    Params, data_fields=[f.name for f in dataclasses.fields(Params)], meta_fields=[]
)

_POSITIVE = (
    "Lb", "a", "b", "L1", "E_beam", "w_beam", "t_beam", "C10", "z0", "n_layers",
    "W0", "eps_r", "v_max", "m", "Jp",
)
_NONNEGATIVE = ("g", "c_DE", "d_x", "d_y", "d_alpha")


class ParamsError(ValueError):
    """A parameter set that is not a valid robot model."""


def validate_params(p: Params) -> None:
    """Raise ``ParamsError`` naming the first invalid value and what is allowed."""
    for name, value in p.to_dict().items():
        if not math.isfinite(value):
            raise ParamsError(f"parameter {name}={value!r} is not finite; a finite number is required")
    for name in _POSITIVE:
        if getattr(p, name) <= 0:
            raise ParamsError(f"parameter {name}={getattr(p, name)!r} must be > 0")
    for name in _NONNEGATIVE:
        if getattr(p, name) < 0:
            raise ParamsError(f"parameter {name}={getattr(p, name)!r} must be >= 0")
    if abs(p.a - p.b) <= 1e-9 * max(p.a, p.b):
        raise ParamsError(
            f"parameters a={p.a!r} and b={p.b!r} are equal; a != b is required "
            "(with a == b the inverse map z -> q is singular at alpha = 0)"
        )
    if p.t_beam >= p.Lb:
        raise ParamsError(f"parameter t_beam={p.t_beam!r} must be smaller than Lb={p.Lb!r}")


def load_params(path: str | pathlib.Path) -> Params:
    """Read and validate a JSON parameter file.

    The file is a JSON object whose keys are a subset of ``Params`` field
    names (SI units); missing keys keep their defaults.

    Raises:
        ParamsError: unreadable file, unknown key, non-numeric or invalid value.
    """
    path = pathlib.Path(path)
    try:
        raw: Any = json.loads(path.read_text())
    except OSError as exc:
        raise ParamsError(f"cannot read parameter file {str(path)!r}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ParamsError(f"parameter file {str(path)!r} is not valid JSON: {exc.msg} (line {exc.lineno})") from None
    return params_from_dict(raw, source=str(path))


def params_from_dict(raw: Any, source: str = "parameters") -> Params:
    """Validate a mapping of parameter names to numbers and build ``Params``."""
    if not isinstance(raw, dict):
        raise ParamsError(f"{source} must be a JSON object of parameter names to numbers")
    known = {f.name for f in dataclasses.fields(Params)}
    for key, value in raw.items():
        if key not in known:
            raise ParamsError(f"unknown parameter {key!r} in {source}; allowed: {', '.join(sorted(known))}")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamsError(f"parameter {key}={value!r} in {source} must be a number")
    return Params(**{k: float(v) for k, v in raw.items()})


def save_params(p: Params, path: str | pathlib.Path) -> None:
    """Write every parameter to a JSON file readable by ``load_params``."""
    pathlib.Path(path).write_text(json.dumps(p.to_dict(), indent=2, sort_keys=True) + "\n")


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
    and central differences). ``jax.jacfwd`` of ``actuator_lengths`` runs three tangents
    through every op instead: a 2000-step closed-loop rollout took 8 % longer with it in 32
    lanes and 13 % alone (2-core CPU, medians of 5, three rounds).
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
    """Backbone strain energy ``V_b`` [J] of the beam constraint model (design.md §2)."""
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


def stiffness(p: Params, q: Array, u: Array) -> Array:
    """Open-loop stiffness ``K(q, u) = ∂/∂q [G(q) − J(q)ᵀu]`` at constant input: f64[3, 3].

    It is symmetric (the constant-input force ``Jᵀu`` derives from the
    potential ``uᵀ l_DE(q)``); an equilibrium is stable when all its
    eigenvalues are positive.
    """
    def residual(qq):
        return generalized_force(p, qq) - actuation_jacobian(p, qq).T @ u

    return jax.jacfwd(residual)(q)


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
    vmapped function. Measured on the 2-core CPU, a plan's samples (eq. 6's q̈ of the slave,
    the input and the reference at the 2001 samples of a 0.5 s plan) took 51 → 30 ms in 32
    vmapped plans and 2.1 → 1.5 ms alone with J evaluated once (minimums of 15, both ways in
    one process). Inside a scan it can be the other way (``planning._slave_acceleration``).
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
    """
    return jnp.sign(u) * jnp.sqrt(jnp.abs(u) / p.gamma)
