"""Robot parameters: the ``Params`` pytree, its validation, and JSON files.

Every number of the model is a field of ``Params`` in SI units. ``Params`` is
registered as a JAX pytree (every field a leaf), so functions of it can be
jitted, vmapped over robots and differentiated in any parameter.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
from typing import Any

import jax

from .. import _config  # noqa: F401  (enables float64)

Array = jax.Array

EPS0 = 8.8541878128e-12
"""Vacuum permittivity [F/m]."""

SIDES = (-1.0, 1.0)
"""Side signs ``s_i`` of DEA 1 (left) and DEA 2 (right)."""


def _default_L1() -> float:
    # Unstretched DEA length chosen so that λ = 1.4 in the straight pose
    # (docs/model.md): L1 = ‖(a − b, Lb)‖ / 1.4 with a = 15 mm, b = 5 mm, Lb = 40 mm.
    return math.hypot(0.015 - 0.005, 0.040) / 1.4


@dataclasses.dataclass(frozen=True)
class Params:
    """Every number of the robot model (``docs/model.md``), SI units.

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
            γ = N ε0 εr W0/(2 z0) ≈ 7.0834e-8 N/V².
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
    # Derived quantities must be finite and > 0 too (e.g. u_max = gamma v_max^2 overflows for v_max = 1e308).
    for derived, names in _DERIVED:
        try:
            value = float(getattr(p, derived))
        except (OverflowError, ZeroDivisionError):
            value = math.inf
        if not (math.isfinite(value) and value > 0):
            # name the fields that differ from the defaults (those the user set), else all
            names = [n for n in names if getattr(p, n) != _DEFAULTS[n]] or names
            given = ", ".join(f"{n}={getattr(p, n)!r}" for n in names)
            raise ParamsError(f"parameter{'s' if len(names) > 1 else ''} {given} give{'' if len(names) > 1 else 's'} "
                              f"{derived}={value!r}; it must be finite and > 0 (a value is out of range)")


_DERIVED = (
    ("EI", ("E_beam", "w_beam", "t_beam")),
    ("beam_d", ("Lb", "t_beam")),
    ("A0", ("n_layers", "W0", "z0")),
    ("gamma", ("n_layers", "eps_r", "W0", "z0")),
    ("u_max", ("n_layers", "eps_r", "W0", "z0", "v_max")),
)
"""Derived quantities ``validate_params`` checks, with the fields they come from."""

_DEFAULTS = {f.name: (f.default_factory() if f.default is dataclasses.MISSING else f.default)
             for f in dataclasses.fields(Params)}


def load_params(path: str | pathlib.Path) -> Params:
    """Read and validate a JSON parameter file.

    The file is a JSON object whose keys are a subset of ``Params`` field
    names (SI units); missing keys keep their defaults.

    Raises:
        ParamsError: unreadable file, unknown key, non-numeric or invalid value.
    """
    path = pathlib.Path(path)
    if path.exists() and not path.is_file():
        raise ParamsError(f"parameter file {str(path)!r} is not a regular file (a directory, device or pipe?)")
    try:
        raw: Any = json.loads(path.read_text())
    except OSError as exc:
        raise ParamsError(f"cannot read parameter file {str(path)!r}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ParamsError(f"parameter file {str(path)!r} is not a text (JSON) file") from None
    except json.JSONDecodeError as exc:
        raise ParamsError(f"parameter file {str(path)!r} is not valid JSON: {exc.msg} (line {exc.lineno})") from None
    except RecursionError:
        raise ParamsError(f"parameter file {str(path)!r} is nested too deeply to be a parameter file") from None
    except ValueError as exc:  # e.g. an integer literal beyond Python's digit limit
        raise ParamsError(f"parameter file {str(path)!r} holds an unreadable number ({exc})") from None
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
        try:
            float(value)
        except OverflowError:
            raise ParamsError(f"parameter {key}={str(value)[:12]}... ({len(str(value))} digits) in {source} is "
                              "out of range; a finite number is required") from None
    return Params(**{k: float(v) for k, v in raw.items()})


def save_params(p: Params, path: str | pathlib.Path) -> None:
    """Write every parameter to a JSON file readable by ``load_params``."""
    pathlib.Path(path).write_text(json.dumps(p.to_dict(), indent=2, sort_keys=True) + "\n")
