"""The robustness setting: controller rate, measurement noise and the draws of plant mismatch.

The default setting (``DEFAULT_SETTING``), used wherever none is given:

* controller at 1 kHz, plant integrated at ≤ 1e-4 s between samples;
* measurement noise σ = 10 µm on qx, qy and 0.05° on α (Gaussian, independent per sample);
* plant parameters drawn uniformly within ±2 % of nominal on ``E_beam``, ``C10``, ``C20``,
  ``C30`` and ±5 % on ``m`` and ``Jp``, each independently;
* damping factors on ``c_DE``, ``d_x``, ``d_y``, ``d_alpha`` drawn log-uniformly in ×[0.5, 2]
  (a factor and its inverse equally likely), each independently;
* no amplifier lag; the state estimated by the TVLQR's Kalman filter.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp

from ..model import Array, Params

STIFFNESS_FIELDS = ("E_beam", "C10", "C20", "C30")
DAMPING_FIELDS = ("c_DE", "d_x", "d_y", "d_alpha")
_PARAM_FIELDS = tuple(f.name for f in dataclasses.fields(Params))


class MismatchError(ValueError):
    """A mismatch specification naming an unknown field or a level out of range."""


@dataclasses.dataclass(frozen=True)
class RobustnessSetting:
    """One robustness setting (module docstring gives the default).

    Attributes:
        rate_hz: controller rate f_c [Hz].
        noise_std: measurement noise σ on ``[qx, qy, α]`` [m, m, rad].
        mismatch: ``((field, fraction), ...)``: each field drawn uniformly in nominal × [1 − f, 1 + f].
        damping: ``(lo, hi)``: factors on ``damping_fields``, log-uniform in [lo, hi].
        damping_fields: the damping parameters the factors apply to.
        amplifier_tau: first-order amplifier lag τ [s]; 0 for none.
        estimator: ``"kalman"``, ``"difference"`` or ``"exact"`` (``simulate._sampled``).
        hold_s: a rest-to-rest plan is followed by this hold at its final state [s].
        plant_dt: largest plant RK4 step [s].
    """

    rate_hz: float = 1000.0
    noise_std: tuple = (1e-5, 1e-5, math.radians(0.05))
    mismatch: tuple = (("E_beam", 0.02), ("C10", 0.02), ("C20", 0.02), ("C30", 0.02), ("m", 0.05), ("Jp", 0.05))
    damping: tuple = (0.5, 2.0)
    damping_fields: tuple = DAMPING_FIELDS
    amplifier_tau: float = 0.0
    estimator: str = "kalman"
    hold_s: float = 0.2
    plant_dt: float = 1e-4

    def __post_init__(self):
        check_mismatch(self.mismatch)
        for name in self.damping_fields:
            if name not in _PARAM_FIELDS:
                raise MismatchError(f"damping field {name!r} is not a parameter; allowed: {', '.join(_PARAM_FIELDS)}")
        lo, hi = self.damping
        if not (0 < lo <= 1 <= hi < math.inf):
            raise MismatchError(f"damping factors {self.damping!r} must satisfy 0 < lo <= 1 <= hi")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise MismatchError(f"rate {self.rate_hz!r} Hz must be a finite number > 0")
        if len(self.noise_std) != 3 or any(not (s >= 0) for s in self.noise_std):
            raise MismatchError(f"noise {self.noise_std!r} must be 3 numbers >= 0 (m, m, rad)")

    def replace(self, **changes) -> RobustnessSetting:
        return dataclasses.replace(self, **changes)

    def scaled(self, scale: float, fields: tuple = STIFFNESS_FIELDS) -> RobustnessSetting:
        """The setting with the mismatch of ``fields`` set to ``±scale`` (a fraction; others unchanged)."""
        rest = tuple((k, v) for k, v in self.mismatch if k not in fields)
        return self.replace(mismatch=rest + tuple((k, float(scale)) for k in fields))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["mismatch"] = {k: v for k, v in self.mismatch}
        d["noise_std"] = list(self.noise_std)
        return d


def check_mismatch(mismatch) -> None:
    """Check ``((field, fraction), ...)``.

    Raises:
        MismatchError: an unknown field, a repeated one, or a fraction outside [0, 1).
    """
    seen = set()
    for item in mismatch:
        try:
            name, frac = item
            frac = float(frac)
        except (TypeError, ValueError):
            raise MismatchError(f"mismatch entry {item!r} must be (field, fraction)") from None
        if name not in _PARAM_FIELDS:
            raise MismatchError(f"mismatch field {name!r} is unknown; allowed: {', '.join(_PARAM_FIELDS)}")
        if name in seen:
            raise MismatchError(f"mismatch field {name!r} is given twice")
        if not (0.0 <= frac < 1.0):
            raise MismatchError(f"mismatch of {name} = ±{100 * frac:g} % must be in [0, 100) %")
        seen.add(name)


DEFAULT_SETTING = RobustnessSetting()
"""The documented default robustness setting (module docstring)."""


def parse_mismatch(items) -> tuple:
    """``["E_beam=±5", "m=3%"]`` (percent, sign optional) as ``(("E_beam", 0.05), ("m", 0.03))``.

    Raises:
        MismatchError: bad syntax, an unknown field or a bad level.
    """
    out = []
    for text in items:
        name, sep, val = str(text).partition("=")
        val = val.strip().lstrip("±+").rstrip("%").strip()
        try:
            frac = float(val) / 100.0
        except ValueError:
            frac = None
        if not sep or frac is None:
            raise MismatchError(f"mismatch {text!r} must be FIELD=±PCT, e.g. E_beam=±5")
        out.append((name.strip(), frac))
    check_mismatch(out)
    return tuple(out)


def sample_plants(nominal: Params, setting: RobustnessSetting, key: Array, n: int) -> Params:
    """Draw ``n`` perturbed plants (module docstring).

    Args:
        nominal: the nominal parameters.
        setting: the mismatch levels.
        key: ``jax.random`` key.
        n: number of plants.

    Returns:
        ``Params`` whose leaves are f64[n] (the unperturbed fields repeated).
    """
    return _sample_plants(nominal, key, tuple(map(tuple, setting.mismatch)), tuple(setting.damping), tuple(setting.damping_fields),
                          int(n))


@functools.partial(jax.jit, static_argnums=(2, 3, 4, 5))
def _sample_plants(nominal: Params, key: Array, mismatch: tuple, damping: tuple, damping_fields: tuple,
                   n: int) -> Params:
    """``sample_plants`` as one program per setting and count."""
    keys = jax.random.split(key, 2)
    fields = [k for k, _ in mismatch]
    levels = jnp.array([v for _, v in mismatch]) if fields else jnp.zeros(0)
    u = jax.random.uniform(keys[0], (n, len(fields)), minval=-1.0, maxval=1.0)
    rel = 1.0 + levels * u
    lo, hi = damping
    du = jax.random.uniform(keys[1], (n, len(damping_fields)))
    damp = jnp.exp(jnp.log(lo) + du * (jnp.log(hi) - jnp.log(lo)))
    values = {f.name: jnp.full((n,), getattr(nominal, f.name), float) for f in dataclasses.fields(Params)}
    for j, name in enumerate(fields):
        values[name] = values[name] * rel[:, j]
    for j, name in enumerate(damping_fields):
        values[name] = values[name] * damp[:, j]
    return Params(**values)


def fields_of(plants: Params) -> dict:
    """The batched parameters as ``{field: f64[n]}``."""
    return {f.name: getattr(plants, f.name) for f in dataclasses.fields(Params)}
