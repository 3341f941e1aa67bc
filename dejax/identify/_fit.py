"""Identification: fit the simulated to the measured response over named parameters (Levenberg–Marquardt).

The fitted parameters are ``θ_i = log(p_i / p_start,i)``: each keeps the sign of its starting
value, every ``θ_i`` has the same scale (relative change), and θ = 0 is the starting model. The
residual is the simulation error ``(q̂_k − q_k) / scale_j`` of each output j at each sample, with
``scale`` the sensor noise levels if given, else each measured output's standard deviation. The
Jacobian ``∂r/∂θ`` is forward-mode (``jax.jacfwd``: k tangents through the rollout), and the
damped Gauss–Newton loop runs on the host, so that it reports each iteration and stops on
Ctrl-C with the best fit so far.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
import time
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import model
from ..model import Array, Params
from ..simulate import DEFAULT_DT
from . import _simulate, _stats
from ._errors import IdentificationError
from ._experiment import OUTPUTS, Experiment, make_experiment
from ._stats import ParameterDistribution

DEFAULT_PARAMS = Params()
"""The starting model when none is given: the built-in defaults."""

INITIAL_STATES = ("equilibrium", "rest", "difference")
"""How the simulation starts (see ``identify``)."""

NOT_FITTABLE = ("v_max",)
"""``Params`` fields that do not enter the simulated response (the voltages are measured)."""


@dataclasses.dataclass(frozen=True)
class LMConfig:
    """Options of the Levenberg–Marquardt loop.

    Attributes:
        max_iter: the most accepted steps.
        lambda0: the first damping, relative to ``diag(JᵀJ)``.
        ftol: stop when an accepted step lowers the cost by less than this fraction.
        xtol: stop when an accepted step changes every ``log p`` by less than this.
        max_step: the largest change of any ``log p`` in one step (a trust bound).
        lambda_max: give up (not converged) once the damping grows past this.
    """

    max_iter: int = 50
    lambda0: float = 1e-3
    ftol: float = 1e-10
    xtol: float = 1e-9
    max_step: float = 1.0
    lambda_max: float = 1e10


class IdentificationResult(NamedTuple):
    """The outcome of ``identify``.

    Attributes:
        params: the fitted model (``Params``; the start with the named fields replaced).
        names: the fitted fields, k names.
        values: the fitted values, f64[k] (SI units of each field).
        start_values: the starting values, f64[k].
        std_errors: standard errors of the values, f64[k] (value × relative error).
        rel_std_errors: standard errors of ``log p`` (≈ relative standard errors), f64[k].
        correlation: the parameters' correlation matrix, f64[k, k].
        cov_log: covariance of ``log(p/p_fit)``, f64[k, k].
        identified: bool[k], whether the record identifies each parameter.
        unidentifiable: one-line messages on what the record does not determine.
        fit_percent: the FIT per output ``(qx, qy, α)`` [%], f64[3].
        residual_rms: RMS of ``q − q̂`` per output [m, m, rad], f64[3].
        noise_estimate: the residual standard deviation per output [m, m, rad], f64[3].
        q: the simulated configurations with the fitted model, f64[N, 3].
        q0, qd0: the simulation's initial state, f64[3] each.
        iterations: accepted Levenberg–Marquardt steps.
        evaluations: residual-and-Jacobian evaluations.
        cost_history: the cost ``½‖r‖²`` after each accepted step (first entry: the start), f64[iterations+1].
        converged: whether a stopping tolerance was met.
        interrupted: whether Ctrl-C stopped the fit (the result is the best fit so far).
        message: why the loop stopped.
        start_params: the starting model.
        distribution: the fitted ``ParameterDistribution`` (nominal = ``params``, mean 0, ``cov_log``).
    """

    params: Params
    names: tuple[str, ...]
    values: np.ndarray
    start_values: np.ndarray
    std_errors: np.ndarray
    rel_std_errors: np.ndarray
    correlation: np.ndarray
    cov_log: np.ndarray
    identified: np.ndarray
    unidentifiable: tuple[str, ...]
    fit_percent: np.ndarray
    residual_rms: np.ndarray
    noise_estimate: np.ndarray
    q: np.ndarray
    q0: np.ndarray
    qd0: np.ndarray
    iterations: int
    evaluations: int
    cost_history: np.ndarray
    converged: bool
    interrupted: bool
    message: str
    start_params: Params
    distribution: ParameterDistribution


def fittable_names() -> tuple[str, ...]:
    """The ``Params`` fields ``identify`` can fit."""
    return tuple(f.name for f in dataclasses.fields(Params) if f.name not in NOT_FITTABLE)


def with_log_params(start: Params, names: Sequence[str], theta: Array) -> Params:
    """``start`` with field ``names[i]`` multiplied by ``exp(theta[i])`` (traceable)."""
    return dataclasses.replace(start, **{n: getattr(start, n) * jnp.exp(theta[i]) for i, n in enumerate(names)})


def _initial_state(p, q_meas, t, voltage, initial_state, q_star):
    if initial_state == "equilibrium":
        return _simulate.implicit_equilibrium(p, q_star, model.input_from_voltage(p, voltage[0])), jnp.zeros(3)
    if initial_state == "difference":
        return q_meas[0], (q_meas[1] - q_meas[0]) / (t[1] - t[0])
    return q_meas[0], jnp.zeros(3)


def _residual(theta, start, names, t, voltage, q_meas, weights, dt, n, q_star, n_max, uniform, initial_state):
    p = with_log_params(start, names, theta)
    q0, qd0 = _initial_state(p, q_meas, t, voltage, initial_state, q_star)
    grid = _simulate.SubstepGrid(dt, n, n_max, uniform)
    q_sim = _simulate.simulate(p, q0, qd0, voltage, grid)
    first = 0 if initial_state == "equilibrium" else 1  # the measured start is not a residual
    r = ((q_sim[first:] - q_meas[first:]) * weights).ravel()
    return r, (r, q_sim, q0, qd0)


@functools.partial(jax.jit, static_argnames=("names", "n_max", "uniform", "initial_state"))
def _evaluate(theta, start, t, voltage, q_meas, weights, dt, n, q_star, *, names, n_max, uniform, initial_state):
    """The residual f64[M], its Jacobian f64[M, k], the simulated q and initial state, in one pass.

    ``q_star`` is the model's equilibrium at ``theta`` under the first voltages (used with
    ``initial_state="equilibrium"``).
    """
    jac, (r, q_sim, q0, qd0) = jax.jacfwd(_residual, has_aux=True)(
        theta, start, names, t, voltage, q_meas, weights, dt, n, q_star, n_max, uniform, initial_state)
    return r, jac, q_sim, q0, qd0


def _q_star(start, names, theta, q_meas0, v0):
    p = with_log_params(start, names, jnp.asarray(theta, jnp.float64))
    return _simulate.start_equilibrium(p, q_meas0, v0)


def residual_function(experiment: Experiment, *, fit: Sequence[str], params: Params = DEFAULT_PARAMS,
                      noise_q: Sequence[float] | None = None, initial_state: str = "equilibrium",
                      dt_max: float = DEFAULT_DT):
    """The scaled residual ``r(θ)`` that ``identify`` minimises, as a function of ``θ = log(p/p_start)``.

    For checks and other optimisers (e.g. SciPy's ``least_squares``); arguments as in ``identify``.

    Returns:
        ``(residual, jacobian)``: functions of ``theta`` f64[k] returning NumPy arrays f64[M]
        (a primal-only rollout) and f64[M, k] (``jax.jacfwd``), each jitted.

    Raises:
        IdentificationError: as ``identify`` for the data, names and options.
    """
    names, args, static, _ = _prepare(experiment, fit, params, noise_q, initial_state, dt_max)
    evaluate = _evaluator(names, args, static)
    start, _, voltage, q_meas = args[:4]

    def residual(theta):
        theta = jnp.asarray(theta, jnp.float64)
        q_star = _q_star(start, names, theta, q_meas[0], voltage[0])
        return np.asarray(_evaluate_residual(theta, *args, q_star, **static))

    def jacobian(theta):
        return evaluate(theta)[1]

    return residual, jacobian


@functools.partial(jax.jit, static_argnames=("names", "n_max", "uniform", "initial_state"))
def _evaluate_residual(theta, start, t, voltage, q_meas, weights, dt, n, q_star, *, names, n_max, uniform,
                       initial_state):
    return _residual(theta, start, names, t, voltage, q_meas, weights, dt, n, q_star, n_max, uniform,
                     initial_state)[0]


def _evaluator(names, args, static):
    start, _, voltage, q_meas = args[:4]

    def evaluate(theta):
        theta = jnp.asarray(theta, jnp.float64)
        q_star = _q_star(start, names, theta, q_meas[0], voltage[0])
        out = _evaluate(theta, *args, q_star, **static)
        return tuple(np.asarray(a) for a in out)

    return evaluate


def _check_names(fit, params) -> tuple[str, ...]:
    names = tuple(fit)
    allowed = fittable_names()
    if not names:
        raise IdentificationError("no parameter to fit; name at least one of: " + ", ".join(allowed))
    for name in names:
        if not isinstance(name, str) or name not in allowed:
            raise IdentificationError(f"unknown parameter {name!r} to fit; allowed: {', '.join(allowed)}")
        if getattr(params, name) == 0:
            raise IdentificationError(f"parameter {name} starts at 0; a log-parametrised fit needs a nonzero start")
    dup = sorted({x for x in names if names.count(x) > 1})
    if dup:
        raise IdentificationError(f"parameter {dup[0]!r} is named more than once")
    return names


def _prepare(experiment, fit, params, noise_q, initial_state, dt_max):
    names = _check_names(fit, params)
    exp = make_experiment(*experiment, v_max=float(params.v_max))
    if initial_state not in INITIAL_STATES:
        raise IdentificationError(f"initial_state = {initial_state!r}; one of {', '.join(INITIAL_STATES)} is required")
    if noise_q is None:
        scale = exp.q.std(axis=0)
        if (scale <= 0).any():
            j = int(np.argmax(scale <= 0))
            raise IdentificationError(f"measured {OUTPUTS[j]} is constant; give noise_q to scale the residuals")
    else:
        scale = np.asarray(noise_q, dtype=np.float64)
        if scale.shape != (3,) or not (np.isfinite(scale).all() and (scale > 0).all()):
            raise IdentificationError(f"noise_q = {tuple(np.ravel(scale))!r}; three finite values > 0 are required")
    grid = _simulate.make_grid(exp.t, dt_max)
    args = (_simulate.as_f64(params), jnp.asarray(exp.t), jnp.asarray(exp.voltage), jnp.asarray(exp.q),
            jnp.asarray(1.0 / scale), jnp.asarray(grid.dt), jnp.asarray(grid.n))
    static = {"names": names, "n_max": grid.n_max, "uniform": grid.uniform, "initial_state": initial_state}
    return names, args, static, exp


def _check_start(exp: Experiment, params: Params, tolerance) -> None:
    tol = np.asarray(tolerance, dtype=np.float64)
    if tol.shape != (3,) or not (tol > 0).all():
        raise IdentificationError(f"start_tolerance = {tuple(np.ravel(tol))!r}; three values > 0 are required")
    q_eq = _simulate.start_equilibrium(params, exp.q[0], exp.voltage[0])
    u0 = model.input_from_voltage(params, jnp.asarray(exp.voltage[0]))
    _simulate.check_stable_equilibrium(params, q_eq, u0, source="data", q_near=exp.q[0], tolerance=tol)


def identify(experiment: Experiment, *, fit: Sequence[str], params: Params = DEFAULT_PARAMS,
             noise_q: Sequence[float] | None = None, initial_state: str = "equilibrium",
             dt_max: float = DEFAULT_DT, config: LMConfig = LMConfig(),
             start_tolerance: Sequence[float] = (3e-3, 3e-3, math.radians(5.0)),
             min_samples_per_parameter: int = 20, max_rel_std_error: float = 0.5,
             max_correlation: float = 0.99, quiet: bool = False, stream=None) -> IdentificationResult:
    """Identify robot parameters from a measured experiment.

    The measured voltages drive the model (held between samples; RK4 substeps ≤ ``dt_max``)
    and Levenberg–Marquardt minimises the scaled simulation error in q over ``θ = log(p/p_start)``
    of the named fields. The Jacobian is ``jax.jacfwd`` of the rollout. At the end, the
    Gauss–Newton covariance (one noise variance per output, estimated from the residuals) gives
    standard errors and correlations, and the record's blind spots are reported.

    Args:
        experiment: the record (``Experiment``, or any ``(t, voltage, q)`` triple; validated).
        fit: names of the ``Params`` fields to fit (see ``fittable_names``).
        params: the starting model; its other fields are held fixed.
        noise_q: sensor noise levels ``(σx [m], σy [m], σα [rad])`` to scale the residuals; None
            scales each output by its measured standard deviation.
        initial_state: ``"equilibrium"`` (default): at rest at the current model's equilibrium
            under the first voltages nearest the first measured q (it moves with θ, and the first
            sample is fitted too); ``"rest"``: at rest at the first measured q; ``"difference"``:
            at the first measured q with the velocity of the first difference.
        dt_max: the largest RK4 substep [s].
        config: the Levenberg–Marquardt options.
        start_tolerance: how far (m, m, rad) the first measured q may be from the starting model's
            equilibrium under the first voltages.
        min_samples_per_parameter: the record needs at least this many samples per fitted parameter.
        max_rel_std_error: a parameter whose relative standard error exceeds this is reported
            as not identified.
        max_correlation: pairs of parameters correlated beyond this are reported.
        quiet: no progress lines.
        stream: where progress goes (default ``sys.stderr``).

    Returns:
        An ``IdentificationResult``. On Ctrl-C during the iterations it holds the best fit so
        far, with ``interrupted=True`` (Ctrl-C before the first evaluation has finished, e.g.
        while compiling, raises ``KeyboardInterrupt``).

    Raises:
        IdentificationError: invalid data (see ``make_experiment``), voltages above
            ``params.v_max``, an unknown, repeated or zero-valued parameter, too few samples,
            a start far from a stable equilibrium of the starting model, or bad options.
    """
    if not (isinstance(config.max_iter, int) and config.max_iter >= 0):
        raise IdentificationError(f"max_iter = {config.max_iter!r}; a whole number >= 0 is required")
    names, args, static, exp = _prepare(experiment, fit, params, noise_q, initial_state, dt_max)
    k = len(names)
    need = int(min_samples_per_parameter) * k
    if exp.t.shape[0] < need:
        raise IdentificationError(f"{exp.t.shape[0]} samples for {k} parameter(s); at least "
                                  f"{min_samples_per_parameter} per parameter ({need}) are required")
    _check_start(exp, params, start_tolerance)
    stream = sys.stderr if stream is None else stream

    evaluate = _evaluator(names, args, static)

    def log(msg):
        if not quiet:
            print(msg, file=stream, flush=True)

    best = evaluate(np.zeros(k))
    # (θ, its evaluation, its cost, accepted steps): replaced as one tuple, so that Ctrl-C at any
    # point leaves a consistent best fit
    state = (np.zeros(k), best, 0.5 * float(best[0] @ best[0]), 0)
    history, lam, evaluations, converged, interrupted = [state[2]], config.lambda0, 1, False, False
    message = "max_iter reached"
    t0 = time.perf_counter()
    log(f"identify: {k} parameter(s) {', '.join(names)} from {exp.t.shape[0]} samples; start cost {state[2]:.6g}")
    if not np.isfinite(state[2]):
        raise IdentificationError("the starting model's simulation of the record is not finite")
    try:
        while state[3] < config.max_iter:
            theta, (r, jac, *_), cost, iterations = state
            h, g = jac.T @ jac, jac.T @ r
            d = np.diag(h) + 1e-12 * max(float(np.max(np.diag(h))), 1e-300)
            step = np.linalg.solve(h + lam * np.diag(d), -g)
            step *= min(1.0, config.max_step / max(float(np.max(np.abs(step))), 1e-300))
            trial = evaluate(theta + step)
            evaluations += 1
            trial_cost = 0.5 * float(trial[0] @ trial[0])
            if not (np.isfinite(trial_cost) and trial_cost < cost):
                lam *= 4.0
                if lam > config.lambda_max:
                    message = "stalled: no step lowers the cost"
                    converged = bool(np.max(np.abs(g)) <= 1e-8 * max(cost, 1e-300))
                    break
                continue
            state = (theta + step, trial, trial_cost, iterations + 1)
            history.append(trial_cost)
            lam = max(lam / 3.0, 1e-12)
            log(f"identify: iteration {state[3]:3d}  cost {trial_cost:.8g}  max|dlog p| {np.max(np.abs(step)):.2e}  "
                f"damping {lam:.1e}  {time.perf_counter() - t0:6.1f} s")
            decrease = (cost - trial_cost) / cost
            if decrease < config.ftol or np.max(np.abs(step)) < config.xtol:
                converged, message = True, ("cost decrease below ftol" if decrease < config.ftol
                                            else "step below xtol")
                break
    except KeyboardInterrupt:
        interrupted, message = True, "interrupted (Ctrl-C): best fit so far"
        log("identify: interrupted; keeping the best fit so far")
    theta, best, _, iterations = state
    history = history[: iterations + 1]
    return _result(exp, params, names, theta, best, history, iterations, evaluations, converged, interrupted,
                   message, max_rel_std_error, max_correlation)


def _result(exp, start, names, theta, best, history, iterations, evaluations, converged, interrupted, message,
            max_rel_std_error, max_correlation) -> IdentificationResult:
    r, jac, q_sim, q0, qd0 = best
    fitted = with_log_params(start, names, jnp.asarray(theta))
    fitted = Params(**{f: float(v) for f, v in fitted.to_dict().items()})
    cov = _stats.covariance(jac, r, 3)
    identified, msgs = _stats.identifiability(names, cov, max_rel_std_error=max_rel_std_error,
                                              max_correlation=max_correlation)
    values = np.array([getattr(fitted, n) for n in names])
    rel = np.sqrt(np.clip(np.diag(cov.cov), 0.0, None))
    err = exp.q - q_sim
    dist = ParameterDistribution(names, fitted, np.zeros(len(names)), cov.cov)
    return IdentificationResult(
        params=fitted, names=names, values=values, start_values=np.array([getattr(start, n) for n in names]),
        std_errors=np.abs(values) * rel, rel_std_errors=rel, correlation=_stats.correlation(cov.cov),
        cov_log=cov.cov, identified=identified, unidentifiable=msgs,
        fit_percent=_stats.fit_percent(exp.q, q_sim), residual_rms=np.sqrt(np.mean(err**2, axis=0)),
        noise_estimate=err.std(axis=0), q=q_sim, q0=q0, qd0=qd0, iterations=iterations, evaluations=evaluations,
        cost_history=np.array(history), converged=converged, interrupted=interrupted, message=message,
        start_params=start, distribution=dist)


def summary(result: IdentificationResult) -> str:
    """A few lines for people: each parameter with its standard error (or "not identified"), the FIT."""
    lines = [f"{'parameter':>10s} {'start':>13s} {'fitted':>13s} {'std error':>22s}"]
    for i, n in enumerate(result.names):
        se = (f"{result.std_errors[i]:.3g} ({100 * result.rel_std_errors[i]:.2g} %)" if result.identified[i]
              else "not identified")
        lines.append(f"{n:>10s} {result.start_values[i]:13.6g} {result.values[i]:13.6g} {se:>22s}")
    lines.append("FIT [%] qx {:.2f}, qy {:.2f}, alpha {:.2f}; residual rms {:.3g} mm, {:.3g} mm, {:.3g} deg".format(
        *result.fit_percent, 1e3 * result.residual_rms[0], 1e3 * result.residual_rms[1],
        math.degrees(result.residual_rms[2])))
    lines.append(f"{result.iterations} iterations, {result.message}")
    lines.extend(f"note: {m}" for m in result.unidentifiable)
    return "\n".join(lines)
