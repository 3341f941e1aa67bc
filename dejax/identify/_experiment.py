"""Experiments: the measured record ``(t, voltage, q)``, its validation, and synthetic records.

An experiment is a record of ``N`` samples: times ``t`` [s] (strictly increasing, any spacing),
the two DEA voltages ``voltage`` [V] applied from each sample to the next (zero-order hold), and
the measured configuration ``q = [qx, qy, α]`` [m, m, rad] at the samples.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import model
from ..model import Array, Params
from . import _simulate
from ._errors import IdentificationError

OUTPUTS = ("qx", "qy", "alpha")
"""Names of the measured outputs, in the column order of ``Experiment.q``."""


class Experiment(NamedTuple):
    """A measured (or synthesised) record of ``N`` samples. Build it with ``make_experiment``.

    Attributes:
        t: sample times [s], f64[N], strictly increasing.
        voltage: DEA voltages [V], f64[N, 2]; ``voltage[k]`` is held over ``[t_k, t_k+1)``.
        q: measured configurations ``[qx, qy, α]`` [m, m, rad], f64[N, 3].
    """

    t: np.ndarray
    voltage: np.ndarray
    q: np.ndarray


def make_experiment(t, voltage, q, *, v_max: float | None = None, source: str = "experiment") -> Experiment:
    """Validate a record and return it as an ``Experiment`` of float64 NumPy arrays.

    Args:
        t: sample times [s], shape (N,), finite and strictly increasing (any spacing).
        voltage: DEA voltages [V], shape (N, 2), finite, in ``[0, v_max]``.
        q: measured ``[qx, qy, α]`` [m, m, rad], shape (N, 3), finite.
        v_max: the largest allowed voltage [V]; None skips the upper bound.
        source: the name used in error messages (e.g. the file name).

    Returns:
        The validated ``Experiment``.

    Raises:
        IdentificationError: a wrong shape, fewer than 2 samples, a NaN or infinite value, a
            non-increasing time, or a voltage outside ``[0, v_max]``.
    """
    arrays = {}
    for name, value, tail in (("t", t, ()), ("voltage", voltage, (2,)), ("q", q, (3,))):
        try:
            a = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise IdentificationError(f"{source}: {name} is not numeric") from None
        if a.ndim != 1 + len(tail) or a.shape[1:] != tail:
            want = "(N,)" if not tail else f"(N, {tail[0]})"
            raise IdentificationError(f"{source}: {name} has shape {a.shape}; {want} is required")
        arrays[name] = a
    n = arrays["t"].shape[0]
    for name in ("voltage", "q"):
        if arrays[name].shape[0] != n:
            raise IdentificationError(f"{source}: {name} has {arrays[name].shape[0]} samples but t has {n}")
    if n < 2:
        raise IdentificationError(f"{source}: {n} sample(s); at least 2 are required")
    for name, a in arrays.items():
        bad = ~np.isfinite(a)
        if bad.any():
            row = int(np.argwhere(bad)[0][0])
            raise IdentificationError(f"{source}: {name} is not finite (NaN or inf) at sample {row}; "
                                      "finite numbers are required")
    dt = np.diff(arrays["t"])
    if (dt <= 0).any():
        k = int(np.argmax(dt <= 0))
        raise IdentificationError(f"{source}: t is not strictly increasing at sample {k + 1} "
                                  f"(t = {float(arrays['t'][k])!r} then {float(arrays['t'][k + 1])!r})")
    v = arrays["voltage"]
    if (v < 0).any() or (v_max is not None and (v > v_max).any()):
        k, i = (int(x) for x in np.argwhere((v < 0) | (v > (np.inf if v_max is None else v_max)))[0])
        allowed = "[0, inf)" if v_max is None else f"[0, {v_max:g}] V"
        raise IdentificationError(f"{source}: voltage v{i + 1} = {float(v[k, i])!r} V at sample {k} "
                                  f"is outside {allowed}")
    return Experiment(arrays["t"], v, arrays["q"])


def multistep_voltage(t, *, key: Array, v_max: float = 3000.0, side: int = 1, hold_s: Sequence[float] = (0.15, 0.4),
                      straighten_fraction: float = 0.4, tilt_fraction: float = 1.0) -> np.ndarray:
    """A random multistep excitation that keeps the bistable robot on one side.

    The voltages jump to new random levels after random holds (uniform in ``v``). The DEA that
    tilts the robot further from straight is kept to ``u ≤ tilt_fraction · û``; the one that
    straightens it to ``u ≤ straighten_fraction · û``, whose default keeps the default robot
    short of snap-through to the other side. Steps excite every mode; the first hold is at 0 V,
    where the robot starts at rest.

    Args:
        t: sample times [s], f64[N], increasing.
        key: a JAX PRNG key.
        v_max: the voltage bound v̂ [V].
        side: +1 for the pose with qx > 0 (α < 0; DEA 2 straightens it), −1 for the mirror.
        hold_s: the range (min, max) of the random hold times [s].
        straighten_fraction: the bound on the straightening DEA's input, as a fraction of û.
        tilt_fraction: the bound on the tilting DEA's input, as a fraction of û.

    Returns:
        Voltages f64[N, 2] [V] in ``[0, v_max]``.

    Raises:
        IdentificationError: side not ±1, or a hold range or a fraction out of range.
    """
    if side not in (1, -1):
        raise IdentificationError(f"side = {side!r}; +1 or -1 is required")
    lo, hi = (float(h) for h in hold_s)
    if not 0 < lo <= hi:
        raise IdentificationError(f"hold_s = {tuple(hold_s)!r}; 0 < min <= max is required")
    for name, frac in (("straighten_fraction", straighten_fraction), ("tilt_fraction", tilt_fraction)):
        if not 0 <= frac <= 1:
            raise IdentificationError(f"{name} = {frac!r}; a value in [0, 1] is required")
    t = np.asarray(t, dtype=np.float64)
    span = float(t[-1] - t[0])
    n_steps = math.ceil(span / lo) + 2
    k1, k2 = jax.random.split(key)
    holds = np.asarray(jax.random.uniform(k1, (n_steps,), minval=lo, maxval=hi))
    levels = np.array(jax.random.uniform(k2, (n_steps, 2)))
    straighten = 1 if side == 1 else 0  # index of the DEA that straightens the robot
    levels[:, straighten] *= math.sqrt(straighten_fraction)  # u ∝ v², so the voltage bound is √fraction v̂
    levels[:, 1 - straighten] *= math.sqrt(tilt_fraction)
    levels[0] = 0.0
    edges = t[0] + np.concatenate([[0.0], np.cumsum(holds)])
    idx = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, n_steps - 1)
    return np.clip(levels[idx] * v_max, 0.0, v_max)


def synthesize_experiment(params: Params, t, voltage, *, noise_q: Sequence[float] = (2e-5, 2e-5, math.radians(0.05)),
                          key: Array, q_guess=None, dt_max: float = 5e-5) -> Experiment:
    """Simulate a robot under measured-style voltages and add white sensor noise.

    The robot starts at rest at its equilibrium under ``voltage[0]`` nearest ``q_guess``; the
    voltages are held between samples and the motion integrated with RK4 substeps of at most
    ``dt_max``.

    Args:
        params: the (hidden) robot.
        t: sample times [s], f64[N], strictly increasing.
        voltage: voltages [V], f64[N, 2], in ``[0, params.v_max]``.
        noise_q: standard deviations of the Gaussian noise on qx, qy [m] and α [rad].
        key: a JAX PRNG key for the noise.
        q_guess: starting guess of the initial pose, f64[3]; default the 0 V pose with qx > 0.
        dt_max: the largest integration substep [s].

    Returns:
        The noisy ``Experiment``.

    Raises:
        IdentificationError: invalid ``t`` or ``voltage``, a negative noise level, or a start that
            is not a stable equilibrium.
    """
    zeros = np.zeros((np.shape(t)[0], 3))
    exp = make_experiment(t, voltage, zeros, v_max=float(params.v_max), source="synthetic experiment")
    noise = np.asarray(noise_q, dtype=np.float64)
    if noise.shape != (3,) or (noise < 0).any() or not np.isfinite(noise).all():
        raise IdentificationError(f"noise_q = {tuple(np.ravel(noise))!r}; three finite values >= 0 are required")
    if q_guess is None:
        q_guess = [0.4 * params.Lb, 0.9 * params.Lb, -0.42]
    u0 = model.input_from_voltage(params, jnp.asarray(exp.voltage[0]))
    q0 = _simulate.start_equilibrium(params, q_guess, exp.voltage[0])
    _simulate.check_stable_equilibrium(params, q0, u0, source="synthetic experiment")
    grid = _simulate.make_grid(exp.t, dt_max)
    q = _simulate.simulate_record(params, q0, np.zeros(3), exp.voltage, grid)
    q = q + noise * np.asarray(jax.random.normal(key, q.shape))
    return Experiment(exp.t, exp.voltage, q)
