"""Monte-Carlo robustness: N perturbed, noisy, sampled closed loops of one plan in one vmapped call.

Success is judged on the true plant state at the control instants, on the task's own goal:

* rest-to-rest (a quintic in α): after the plan's end the controller holds its final state for
  ``setting.hold_s``. *Arrived*: at the last sample ``|qx − qx*|, |qy − qy*| ≤ 1 mm`` and
  ``|α − α*| ≤ 1°`` (``q*`` the plan's final configuration). *At rest*: over the last
  ``REST_WINDOW_S`` of the hold, ``|q̇x|, |q̇y| ≤ 10 mm/s`` and ``|α̇| ≤ 10 °/s`` at every sample.
* sine: ``|α(t_k) − α*(t_k)| ≤ min(0.25°, 5 % of A)`` at every control sample of the plan, with no
  initial transient allowed. ``α*`` is the requested sine ``c + A sin 2πf t``, whatever planned it.

For both, the commanded input must lie in U at every sample (the law is clipped to U, so this
holds by construction; ``saturated_share`` reports the share of samples where the law was clipped)
and the rollout must stay finite. A rest-to-rest plan starts each plant at rest in its own
equilibrium under the first feed-forward input (Newton from the plan's first configuration): the
robot is where the true plant rests, not where the model says it would; a sine starts at the
plan's initial state.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import control, model
from .._optimise import lanes
from .._optimise.exported import exported
from .._optimise.programs import Programs
from ..control._tvlqr import GainSchedule, PlanSamples, Tolerances, design_tvlqr
from ..model import Array, Params
from ..simulate._sampled import (
    SampledConfig,
    SampledPFL,
    SampledTVLQR,
    sampled_closed_loop,
    sampled_pfl,
)
from ._setting import DEFAULT_SETTING, RobustnessSetting, fields_of, sample_plants

CONTROLLERS = ("tvlqr", "pfl")
ARRIVAL_TOL = (1e-3, 1e-3, math.radians(1.0))
REST_TOL = (1e-2, 1e-2, math.radians(10.0))
REST_WINDOW_S = 0.05
SINE_TOLERANCES = Tolerances(q=(3e-3, 3e-3, 1e-4), qd=(3e-1, 3e-1, 3e-1), integral=1e-2, input_fraction=0.4,
                             process_std=(1e-7, 1e-7, 1e-6, 1e-3, 1e-3, 3e-2), disturbance_std=3e-5)
"""TVLQR scales for a sine, which is judged on α alone at every sample: α held 50 times tighter
than at rest (``Tolerances()``, where the at-rest test penalises chasing the angle noise), qx and
qy 30 times looser, and the integral action so loosely weighted that it is all but off (a swing
has no static offset to remove, and an integral wound up while the input is clipped throws the
swing off). The filter's process noise on α̇ (and so its prior on α̇) is 3 times ``Tolerances()``'s:
a backbone whose stiffness differs from the model's bends the swing's α̇ away from the model's
prediction, and a filter that trusts the model too much then lags the measured angle. The filter
also estimates an input disturbance (a random walk of 3e-5 N per period), which the law cancels:
on a fast swing a damping that differs from the model's acts as a slowly changing force
(``docs/execution.md``)."""


CROSSING_TOLERANCES = Tolerances(q=(1e-3, 1e-3, 5e-3), qd=(1e-1, 1e-1, 5e-1), integral=1e-4)
"""TVLQR scales for a rest-to-rest move across the straight pose: qx, qy and the velocities 10 times
looser than ``Tolerances()`` and the integral 50 times, so that the law does not spend the input
on sub-millimetre offsets of qx, qy (judged at 1 mm) against the bound of a 0 V end pose, where
it is clipped and its integral winds up (``docs/execution.md``)."""


SIDE_TOLERANCES = Tolerances(process_std=(1e-7, 1e-7, 1e-6, 1e-5, 1e-5, 1e-4))
"""TVLQR scales for a rest-to-rest move on one side: ``Tolerances()`` with the filter's velocity
process noise 100 times smaller, so that the filter takes the velocity from the model rather than
from the differenced angle noise; with ``Tolerances()`` the noise-driven velocity estimate kept the
robot from coming to rest under the default setting (``docs/execution.md``)."""


def default_tolerances(goal: Goal, plan: PlanSamples) -> Tolerances:
    """The TVLQR scales for a task: ``SINE_TOLERANCES`` for a sine, ``CROSSING_TOLERANCES`` for a
    rest-to-rest plan whose start and end α [rad] lie on opposite sides of the straight pose, and
    ``SIDE_TOLERANCES`` for any other."""
    if goal.kind == "sine":
        return SINE_TOLERANCES
    a0, a1 = float(np.asarray(plan.q)[0, 2]), float(np.asarray(goal.q_end)[2])
    return CROSSING_TOLERANCES if a0 * a1 < 0 else SIDE_TOLERANCES


class GoalError(ValueError):
    """A task description the robustness analysis cannot judge."""


class Goal(NamedTuple):
    """The task a plan is judged on.

    Attributes:
        kind: ``"rest"`` or ``"sine"``.
        q_end: the rest-to-rest target configuration [m, m, rad], f64[3] (zeros for a sine).
        amp, freq, center: the sine ``α = center + amp sin(2π freq t)`` [rad, Hz, rad] (0 for rest).
        duration: the plan's duration [s].
        alpha_ref: ``(t f64[M], α f64[M])``: judge a sine on this planned α(t) instead of the sine; or None.
    """

    kind: str
    q_end: Any
    amp: float
    freq: float
    center: float
    duration: float
    alpha_ref: Any = None

    @property
    def sine_tol(self) -> float:
        """The sine tolerance ``min(0.25°, 5 % of the amplitude)`` [rad]."""
        return min(math.radians(0.25), 0.05 * abs(self.amp))

    def to_dict(self) -> dict:
        d = self._asdict()
        d["q_end"] = np.asarray(self.q_end).tolist()
        d["alpha_ref"] = "planned alpha" if self.alpha_ref is not None else "requested sine"
        return d

    def alpha_at(self, t):
        """The α the sine is judged on at times ``t`` [s] (numpy) [rad]."""
        if self.alpha_ref is not None:
            return np.interp(t, *self.alpha_ref)
        return self.center + self.amp * np.sin(2 * np.pi * self.freq * t)


def goal_of_task(task: dict, plan: PlanSamples, parametrization: str = "input", q_end=None) -> Goal:
    """The goal of a trajectory file's ``task`` attribute (``dejax plan`` or a batch file's task).

    A sine is judged against the requested sine, whatever planned it (``parametrization``, the
    file's root attribute, is accepted for the record only). ``q_end`` [m, m, rad] replaces the
    plan's final configuration as a rest-to-rest target (for a re-tuned plan: the original's).

    Raises:
        GoalError: neither a quintic nor a sine task.
    """
    prof = task.get("profile")
    T = float(np.asarray(plan.t)[-1])
    if prof == "quintic":
        target = np.asarray(plan.q)[-1] if q_end is None else np.asarray(q_end, float)
        return Goal("rest", target, 0.0, 0.0, 0.0, T)
    if prof == "sine":
        amp = task.get("a", task.get("amp_deg"))
        freq = task.get("b", task.get("freq_hz"))
        center = task.get("center_deg", 0.0)
        if amp is None or freq is None:
            raise GoalError(f"sine task {task!r} has no amplitude and frequency")
        return Goal("sine", np.zeros(3), math.radians(float(amp)), float(freq), math.radians(float(center)), T, None)
    raise GoalError(f"task profile {prof!r} is unknown; the robustness analysis judges 'quintic' or 'sine' tasks")


class RobustnessResult(NamedTuple):
    """A Monte-Carlo robustness run.

    Attributes:
        success_rate: share of successful samples.
        success: per sample, bool[S].
        errors: per-sample errors (f64[S] each): ``qx_end``, ``qy_end`` [m], ``alpha_end`` [rad],
            ``speed_xy``, [m/s], ``speed_alpha`` [rad/s] (rest), or ``alpha_track`` [rad] (sine).
        saturated_share: per sample, share of control samples where the law was clipped, f64[S].
        u_in_U: per sample, every commanded input in U, bool[S].
        t: control instants [s], f64[N]; alpha: the true α at them, f64[S, N].
        sample_params: the sampled plants, ``{field: f64[S]}``.
        nominal: the nominal ``Params``; controller: ``"tvlqr"`` or ``"pfl"``; setting; goal (dict).
        sweep: ``{"scale", "success_rate", ...}`` of ``mismatch_sweep`` or None.
    """

    success_rate: float
    success: Any
    errors: dict
    saturated_share: Any
    u_in_U: Any
    t: Any
    alpha: Any
    sample_params: dict
    nominal: Params
    controller: str
    setting: RobustnessSetting
    goal: dict
    sweep: dict | None = None


def equilibrium(p: Params, q0: Array, u: Array, iters: int = 12) -> Array:
    """The equilibrium of ``p`` under the constant input ``u`` nearest ``q0`` (``model.solve_equilibrium``): f64[3]."""
    return model.solve_equilibrium(p, q0, u, iters)


def _execute(plants, keys, controller, config, estimator, x0, rest):
    def one(p, key):
        xs = jnp.where(rest, jnp.concatenate([equilibrium(p, x0[:3], estimator.u_ff[0]), jnp.zeros(3)]), x0)
        r = sampled_closed_loop(p, controller, xs, config=config, key=key, estimator=estimator,
                                xhat0=estimator.x_ref[0])
        return r.q, r.qd, r.u, r.u_law

    return jax.vmap(one)(plants, keys)


_EXECUTE = Programs(maxsize=8)
"""``_execute`` per static setting of the execution config, kept between runs as exported programs
(the noise level and the rest flag are arguments)."""


_SCHEDULE_SAMPLES = ("t", "x_ref", "u_ff", "K", "Ki", "l_ref", "x_pred", "A", "B", "L", "Ld")
"""The ``GainSchedule`` fields with one entry per control instant (``u_max`` and the rate have none)."""


def _held_array(a, n: int, length: int, traced: bool):
    """``a`` (leading axis n) extended to ``length`` by repeating its last entry; NumPy on the host
    unless the call is traced."""
    xp = jnp if traced else np
    a = xp.asarray(a)
    return xp.concatenate([a, xp.repeat(a[-1:], length - n, axis=0)])


def _held_schedule(s: GainSchedule, n: int, length: int, traced: bool) -> GainSchedule:
    """A schedule of n instants held at its last sample up to ``length`` instants."""
    return dataclasses.replace(s, **{f: _held_array(getattr(s, f), n, length, traced) for f in _SCHEDULE_SAMPLES})


def _held_controller(c, n: int, length: int, traced: bool):
    """A ``SampledPFL`` (its reference) or ``SampledTVLQR`` (its schedule) held up to ``length`` instants."""
    if isinstance(c, SampledPFL):
        return dataclasses.replace(c, ref=type(c.ref)(*(_held_array(a, n, length, traced) for a in c.ref)))
    return dataclasses.replace(c, schedule=_held_schedule(c.schedule, n, length, traced))


def _prefix_stable_noise(keys) -> bool:
    """The noise ``normal(key, (n, 3))`` of these keys has the same first rows for every n: JAX's
    threefry keys with ``jax_threefry_partitionable`` on (its default), raw or typed."""
    if jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key):
        impl = str(jax.random.key_impl(keys))
    else:
        impl = str(jax.config.jax_default_prng_impl)
    return "threefry" in impl and bool(jax.config.jax_threefry_partitionable)


SPLIT_SAMPLES = 16
"""On the CPU, a batch of at least this many samples per worker (``lanes.workers()``) is run as that
many concurrent calls, one per core: one vmapped call runs its scans on one core."""


def batch_rollouts(plants: Params, keys: Array, controller, config: SampledConfig, schedule: GainSchedule,
                   rest, *, length: int | None = None):
    """The sampled closed loops of a batch of plants and noise keys, in jitted, vmapped calls.

    On the CPU a batch of at least ``SPLIT_SAMPLES`` per worker is shared out over the workers'
    cores (``lanes.map_chunks``); each sample's loop is the same, to round-off, whatever batch it
    runs in. Under
    an outer ``jax.jit`` (any argument traced) it is one call traced into the caller's program.

    Args:
        plants: ``Params`` with leaves f64[S]; keys: S ``jax.random`` keys, shape (S, 2) or typed.
        controller: ``SampledTVLQR`` or ``SampledPFL`` on the schedule's N control instants;
            config: the execution.
        schedule: the gain schedule whose filter estimates the state and whose ``x_ref[0]``,
            ``u_ff[0]`` give the initial state.
        rest: start at each plant's equilibrium (rest-to-rest) instead of ``x_ref[0]`` (bool; an
            argument of the program, not a constant).
        length: run this many control instants (≥ N) and return the first N: the schedule and
            the controller's reference are held at their last sample past N. The loop is causal
            and, with JAX's default threefry keys (``jax_threefry_partitionable`` on), the noise of
            instant k does not depend on the length, so the result is the one of N instants to
            round-off; calls of different N but one ``length`` share one compiled program.

    Returns:
        ``(q f64[S, N, 3], q̇ f64[S, N, 3], u f64[S, N-1, 2], u_law f64[S, N-1, 2])`` (NumPy
        arrays, unless traced).

    Raises:
        GoalError: ``length`` not an integer or below N. ValueError: a controller of another
            number of instants than the schedule, or ``length`` above N with keys whose noise
            depends on the length. TypeError: ``length`` above N with another kind of controller.
    """
    n = int(schedule.t.shape[0])
    if length is not None and not (isinstance(length, (int, np.integer)) and length >= n):
        raise GoalError(f"length = {length!r} must be an integer >= the schedule's {n} control instants")
    length = n if length is None else int(length)
    if length > n:
        if not isinstance(controller, (SampledPFL, SampledTVLQR)):
            raise TypeError(f"controller {type(controller).__name__} cannot be run for a length: "
                            "a SampledPFL or SampledTVLQR can")
        if controller.instants != n:
            raise ValueError(f"the controller has {controller.instants} control instants, the schedule {n}")
        if not _prefix_stable_noise(keys):
            raise ValueError("length > the schedule's instants needs JAX's threefry keys with "
                             "jax_threefry_partitionable on (the default): with these keys the noise of "
                             "each instant depends on the length")
    config = dataclasses.replace(config, noise_std=jnp.asarray(config.noise_std, float))  # an argument, not a constant
    static = dataclasses.replace(config, noise_std=None)  # the config's static settings

    def build():
        return exported(_execute, name="robustness.execute", static=static)

    run = _EXECUTE.get(static, build)
    leaves = jax.tree.leaves((plants, keys, controller, schedule, config, rest))
    traced = any(isinstance(a, jax.core.Tracer) for a in leaves)
    if length > n:
        controller = _held_controller(controller, n, length, traced)
        held = _held_schedule(schedule, n, length, traced)
    else:
        held = schedule
    x0, rest = schedule.x_ref[0], jnp.asarray(rest, bool)

    def call(_, pl, ks):
        return run(pl, ks, controller, config, held, x0, rest)

    S, w = int(keys.shape[0]), lanes.workers()
    plain_keys = not jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key)
    if not traced and plain_keys and w > 1 and S >= SPLIT_SAMPLES * w:
        out = lanes.map_chunks(call, np.arange(S), S, -(-S // w), plants, keys)
    else:
        out = call(None, plants, keys)
        if not traced:
            out = tuple(np.asarray(a) for a in out)
    q, qd, u, w_ = out
    if length == n:
        return q, qd, u, w_
    return q[:, :n], qd[:, :n], u[:, : n - 1], w_[:, : n - 1]


def judge(goal: Goal, t, q, qd, u, u_law, u_max: float, hold_s: float) -> tuple:
    """Success and errors of a batch of rollouts (module docstring); numpy in, numpy out.

    Returns:
        ``(success bool[S], errors {name: f64[S]}, saturated_share f64[S], u_in_U bool[S])``.
    """
    q, qd, u, u_law, t = (np.asarray(a) for a in (q, qd, u, u_law, t))
    finite = np.isfinite(q).all(axis=(1, 2)) & np.isfinite(qd).all(axis=(1, 2))
    u_in = (u >= 0.0).all(axis=(1, 2)) & (u <= u_max * (1 + 1e-12)).all(axis=(1, 2)) & np.isfinite(u).all(axis=(1, 2))
    sat = ((u_law < 0.0) | (u_law > u_max)).any(axis=2).mean(axis=1)
    if goal.kind == "rest":
        err = np.abs(q[:, -1] - np.asarray(goal.q_end)[None])
        n_win = max(1, round(REST_WINDOW_S / (t[1] - t[0])) + 1)
        sp = np.abs(qd[:, -n_win:])
        errors = {"qx_end": err[:, 0], "qy_end": err[:, 1], "alpha_end": err[:, 2],
                  "speed_xy": sp[:, :, :2].max(axis=(1, 2)), "speed_alpha": sp[:, :, 2].max(axis=1)}
    else:
        inside = t <= goal.duration + 1e-9
        want = goal.alpha_at(t[inside])
        errors = {"alpha_track": np.abs(q[:, inside, 2] - want[None]).max(axis=1)}
    errors = {k: np.where(finite, v, np.inf) for k, v in errors.items()}
    return (error_ratio(goal, errors) <= 1.0) & finite & u_in, errors, sat, u_in


_REST_TOLERANCES = {"qx_end": ARRIVAL_TOL[0], "qy_end": ARRIVAL_TOL[1], "alpha_end": ARRIVAL_TOL[2],
                    "speed_xy": REST_TOL[0], "speed_alpha": REST_TOL[2]}


def error_ratio(goal: Goal, errors: dict) -> np.ndarray:
    """Each sample's largest error over its tolerance, f64[S]: at most 1 where the goal is met (u ∈ U
    aside), inf for a diverged sample.

    Args:
        goal: the task's goal.
        errors: ``judge``'s errors, ``{name: f64[S]}``.

    A zero tolerance (a sine of amplitude 0) is met by a zero error only (ratio 0, else inf).
    """
    def over(x, tol):
        x = np.asarray(x, float)
        return x / tol if tol > 0 else np.where(x <= 0.0, 0.0, np.inf)

    if goal.kind == "sine":
        return over(errors["alpha_track"], goal.sine_tol)
    return np.max([over(errors[k], tol) for k, tol in _REST_TOLERANCES.items()], axis=0)


def design_for_task(nominal: Params, plan: PlanSamples, task: dict, *, rate_hz: float | None = None,
                    setting: RobustnessSetting = DEFAULT_SETTING) -> GainSchedule:
    """The TVLQR gain schedule ``dejax plan --controller tvlqr`` exports for a task.

    A rest-to-rest task gets ``setting.hold_s`` of hold, a sine none; the weights are
    ``default_tolerances``. The filter assumes ``setting.noise_std``.

    Args:
        nominal: the model; plan: the plan; task: its ``task`` attribute.
        rate_hz: controller rate [Hz] (default ``setting.rate_hz``).
        setting: the robustness setting the schedule is made for.

    Raises:
        GoalError: an unknown task profile; ``control.RateError``: a bad rate.
    """
    goal = goal_of_task(task, plan)
    rest = goal.kind == "rest"
    return design_tvlqr(nominal, plan, rate_hz=setting.rate_hz if rate_hz is None else rate_hz,
                        hold_s=setting.hold_s if rest else 0.0, tolerances=default_tolerances(goal, plan),
                        noise_std=setting.noise_std, plant_dt=setting.plant_dt)


def make_controller(kind: str, nominal: Params, plan: PlanSamples, setting: RobustnessSetting, hold_s: float,
                    tolerances: Tolerances | None = None, schedule: GainSchedule | None = None) -> tuple:
    """The digital controller and the gain schedule (its filter) for a plan.

    Args:
        schedule: a schedule to use instead of designing one (at ``setting.rate_hz``, on the plan's
            control samples with its hold); not with ``tolerances``.

    Raises:
        GoalError: an unknown controller, a schedule of another rate or length, or both
            ``tolerances`` and ``schedule``; ``control.RateError`` for a bad rate.
    """
    if kind not in CONTROLLERS:
        raise GoalError(f"controller {kind!r} is unknown; allowed: {', '.join(CONTROLLERS)}")
    if schedule is None:
        sched = design_tvlqr(nominal, plan, rate_hz=setting.rate_hz, hold_s=hold_s,
                             tolerances=tolerances or Tolerances(), noise_std=setting.noise_std,
                             plant_dt=setting.plant_dt)
    elif tolerances is not None:
        raise GoalError("pass tolerances (to design a schedule) or a schedule, not both")
    elif abs(schedule.rate_hz - setting.rate_hz) > 1e-9 * setting.rate_hz:
        raise GoalError(f"the stored schedule is for {schedule.rate_hz:g} Hz, not {setting.rate_hz:g} Hz")
    else:
        sched = schedule
    if kind == "tvlqr":
        return SampledTVLQR(nominal, sched), sched
    ctrl = sampled_pfl(nominal, plan, rate_hz=setting.rate_hz, gains=control.Gains(), hold_s=hold_s)
    if ctrl.instants != sched.t.shape[0]:
        raise GoalError(f"the schedule has {sched.t.shape[0]} control samples, the plan (with its hold) "
                        f"{ctrl.instants}: it was made for another plan or hold")
    return ctrl, sched


def robustness(nominal: Params, plan: PlanSamples, task: dict, *, samples: int = 256, controller: str = "tvlqr",
               setting: RobustnessSetting = DEFAULT_SETTING, seed: int = 0, distribution=None,
               schedule: GainSchedule | None = None, tolerances: Tolerances | None = None,
               parametrization: str = "input", q_end=None, length: int | None = None) -> RobustnessResult:
    """Monte-Carlo robustness of a plan: ``samples`` perturbed, noisy, sampled closed loops.

    Args:
        nominal: the model the plan and the controller are made for.
        plan: the plan (``control.PlanSamples``, e.g. ``io._robustness.read_plan(path).plan``).
        task: the plan's task (``{"profile": "quintic" | "sine", ...}`` as ``dejax plan`` stores it).
        samples: number of Monte-Carlo samples S ≥ 1.
        controller: ``"tvlqr"`` (stabilising) or ``"pfl"`` (the paper's eq. 3, sampled).
        setting: rate, noise and mismatch (default ``DEFAULT_SETTING``).
        seed: seeds the plant draws and the noise (same seed, same result).
        distribution: instead of the setting's mismatch, draw plants from this (an object with
            ``.sample(key, n) -> Params``, e.g. ``identify.ParameterDistribution``).
        schedule: a TVLQR schedule to use (e.g. read from a file) instead of designing one; it
            must be at ``setting.rate_hz``.
        tolerances: the TVLQR design scales when one is designed; by default ``default_tolerances``
            (not with ``schedule``).
        parametrization: the plan's parametrization (``band``, ``paper`` or ``input``; the trajectory
            file's root attribute), for the record: every sine is judged against the request.
        q_end: rest-to-rest target configuration, f64[3] (default: the plan's final one).
        length: control instants each loop is run for (``batch_rollouts``), at least the
            schedule's; plans of different lengths run with one ``length`` share one compiled
            program. The result is that of the plan's own length, to round-off.

    Returns:
        A ``RobustnessResult``.

    Raises:
        GoalError: unknown controller or task, or ``length`` below the schedule's control
        instants; ``control.RateError``: bad rate; ``MismatchError``: bad setting;
        ValueError: ``samples < 1``.
    """
    if not (isinstance(samples, (int, np.integer)) and samples >= 1):
        raise GoalError(f"samples = {samples!r} must be an integer >= 1")
    goal = goal_of_task(task, plan, parametrization, q_end)
    hold = setting.hold_s if goal.kind == "rest" else 0.0
    if tolerances is None and schedule is None:
        tolerances = default_tolerances(goal, plan)
    ctrl, sched = make_controller(controller, nominal, plan, setting, hold, tolerances, schedule)
    key_p, key_n = jax.random.split(jax.random.PRNGKey(int(seed)))
    plants = (distribution.sample(key_p, samples) if distribution is not None
              else sample_plants(nominal, setting, key_p, samples))
    keys = jax.random.split(key_n, samples)
    config = SampledConfig(rate_hz=setting.rate_hz, plant_dt=setting.plant_dt, estimator=setting.estimator,
                           amplifier_tau=setting.amplifier_tau, noise_std=tuple(setting.noise_std))
    q, qd, u, w = batch_rollouts(plants, keys, ctrl, config, sched, goal.kind == "rest", length=length)
    t = np.asarray(sched.t)
    ok, errors, sat, u_in = judge(goal, t, q, qd, u, w, float(nominal.u_max), hold)
    return RobustnessResult(float(ok.mean()), ok, errors, sat, u_in, t, np.asarray(q[:, :, 2]),
                            {k: np.asarray(v) for k, v in fields_of(plants).items()}, nominal, controller, setting,
                            goal.to_dict())


def mismatch_sweep(nominal: Params, plan: PlanSamples, task: dict, scales, *, samples: int = 64,
                   controller: str = "tvlqr", setting: RobustnessSetting = DEFAULT_SETTING, seed: int = 0,
                   fields: tuple = ("E_beam", "C10", "C20", "C30"), parametrization: str = "input",
                   q_end=None) -> dict:
    """Success rate against the mismatch level of ``fields`` (the rest of ``setting`` unchanged).

    Args:
        scales: mismatch fractions (e.g. ``[0, 0.02, 0.05, 0.1]`` for 0 to ±10 %).
        q_end: rest-to-rest target configuration (as ``robustness``).

    Returns:
        ``{"scale": f64[M], "success_rate": f64[M]}``.
    """
    rates = [robustness(nominal, plan, task, samples=samples, controller=controller,
                        setting=setting.scaled(float(s), fields), seed=seed,
                        parametrization=parametrization, q_end=q_end).success_rate for s in scales]
    return {"scale": np.asarray(scales, float), "success_rate": np.asarray(rates, float)}
