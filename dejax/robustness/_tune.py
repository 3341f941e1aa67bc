"""Robust feed-forward: re-tune a plan's inputs for the robot it will meet.

The plan's feed-forward at the control instants, ``u_ff[k]``, gets a smooth correction inside the
headroom band ``[ε û, (1 − ε) û]``:

    u'(t_k) = lo + (hi − lo) σ(logit((u_ff[k] − lo)/(hi − lo)) + e(t_k) Σ_j θ_ij φ_j(t_k)),

with Gaussian bumps ``φ_j`` evenly spread over the plan, and an envelope ``e`` that is 1 for a
sine and, for a rest-to-rest move, falls to 0 at its start and at its end and stays 0 over the
hold after it: the move keeps its own inputs at both ends (those of its end poses' equilibria). The reference follows the new inputs: ``x_ref'`` is the nominal one-period map rolled out
under ``u'`` (so the plan stays dynamically consistent on the control grid). The TVLQR gains and
filter of the original design are kept while tuning (the plan moves little) and redesigned at the
end. The loss is taken over a fixed batch of perturbed, noisy, sampled closed loops (the nominal
plant first), on the task's goal, normalised by its tolerances: the mean square plus, by
``worst``, the soft maximum (log-sum-exp) over the batch. Adam on ``θ`` (``jax.value_and_grad``
through the vmapped loops), keeping the iterate of lowest loss. With a screening (below), the
re-tuned plan is then judged on the screening's draws, which the batch does not hold, and kept only
if it succeeds there at least as often as the plan as given (``TuneResult.kept``); otherwise the
plan is returned as given.

The batch (``screened_plants``): a few random draws seldom hold the plants that fail, so by default
a screening Monte Carlo of the plan (``screen`` samples) first finds the mismatch field whose ends
hold the failures: the field with the highest failure rate among the samples whose factor lies in
the outer ``SCREEN_EDGE`` of its range at one end, relative to the failure rate of all samples
(with no failure, the worst 5 % count as failed). The batch is then drawn from the setting with
that field placed near the ends of its range: two thirds within the outer ``SCREEN_EDGE`` at the
end where the plan fails, a third at the other end. The screening runs at seed
``seed + SCREEN_SEED_OFFSET`` and the batch's draws and noise come from ``fold_in(PRNGKey(seed),
1)``, so that neither shares its draws with a ``robustness`` evaluation at a small seed.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import model
from .._progress import Progress
from ..control._tvlqr import PlanSamples, Tolerances, design_tvlqr, period_map, substeps
from ..simulate._rollout import plant_step
from ..simulate._sampled import SampledConfig, SampledTVLQR, sampled_closed_loop
from ._montecarlo import (
    ARRIVAL_TOL,
    REST_TOL,
    REST_WINDOW_S,
    GoalError,
    default_tolerances,
    equilibrium,
    error_ratio,
    goal_of_task,
)
from ._montecarlo import robustness as _robustness
from ._setting import DEFAULT_SETTING, RobustnessSetting, sample_plants

SCREEN_EDGE = 0.15
"""Share of a field's range, at each end, where ``screened_plants`` places the influential field."""

MIN_SCORE = 2.0
"""Least failure concentration (``influential_field``) for a field to shape the batch; below it the
batch is drawn at random. A heuristic, not a significance test: with 256 screening samples and a
few percent failing, an end holds some 6–12 failures of 30–40 samples."""

SCREEN_SEED_OFFSET = 1000
"""The screening Monte Carlo's seed is the tuning's ``seed`` plus this."""


class TuneResult(NamedTuple):
    """A robustly re-tuned plan.

    Attributes:
        plan: the new plan on the original fine grid (``PlanSamples``; the input held per period).
        u_ff: the new feed-forward at the control instants [N], f64[K, 2].
        theta: the correction's coefficients with the lowest loss met, f64[2, basis].
        loss: the loss at every iterate (the first before any step), f64[iterations + 1].
        field, score: the screening's pick (``screened_plants``); ``""`` and 0 without one.
        screen_rates: ``(before, after)``: the success rates of the plan as given and as re-tuned on
            the screening's draws (None without a screening).
        kept: whether the re-tuned plan is returned; False when it did worse than the plan as given
            on the screening's draws, and then ``plan`` is the plan as given and ``theta`` zero.
    """

    plan: PlanSamples
    u_ff: np.ndarray
    theta: np.ndarray
    loss: np.ndarray
    field: str = ""
    score: float = 0.0
    screen_rates: tuple | None = None
    kept: bool = True


def _phase(n: int, n_plan: int) -> jnp.ndarray:
    """The plan's phase 0 … 1 at the ``n`` control samples, 1 over the hold after its ``n_plan``."""
    return jnp.minimum(jnp.arange(n) / max(n_plan - 1, 1), 1.0)


def _bumps(n: int, n_plan: int, basis: int) -> jnp.ndarray:
    s = _phase(n, n_plan)
    c = jnp.linspace(0.0, 1.0, basis)
    w = 1.0 / max(basis - 1, 1)
    return jnp.exp(-0.5 * ((s[None] - c[:, None]) / w) ** 2)  # f64[basis, n]


def _envelope(n: int, n_plan: int, rest: bool, ramp: float = 0.08) -> jnp.ndarray:
    s = _phase(n, n_plan)
    if not rest:
        return jnp.ones(n)

    def smooth(x):
        x = jnp.clip(x, 0.0, 1.0)
        return x**3 * (10 - 15 * x + 6 * x**2)

    return smooth(s / ramp) * smooth((1.0 - s) / ramp)


def _batch_key(seed: int) -> jnp.ndarray:
    """The key of the tuning batch's draws and noise (module docstring)."""
    return jax.random.fold_in(jax.random.PRNGKey(int(seed)), 1)


def _log_range(setting: RobustnessSetting, name: str) -> tuple[float, float]:
    """The range of a field's log-factor in ``setting``: ``log(1 ± f)`` of its mismatch plus the log of
    the damping factors if it is a damping field (``sample_plants`` applies both)."""
    f = dict(setting.mismatch).get(name, 0.0)
    lo, hi = math.log1p(-f), math.log1p(f)
    if name in setting.damping_fields:
        lo, hi = lo + math.log(setting.damping[0]), hi + math.log(setting.damping[1])
    return lo, hi


def _badness(result, goal) -> np.ndarray:
    """Each Monte-Carlo sample's largest error over its tolerance (> 1: failed on that error; a
    diverged sample 1e6), f64[S]."""
    bad = error_ratio(goal, result.errors)
    return np.where(np.isfinite(bad), bad, 1e6)


def screened_plants(nominal: model.Params, plan: PlanSamples, task: dict, *, samples: int, screen: int,
                    setting: RobustnessSetting = DEFAULT_SETTING, seed: int = 1, parametrization: str = "input",
                    tolerances: Tolerances | None = None) -> tuple[model.Params, str, float]:
    """The tuning batch of ``tune_feedforward`` (module docstring), f64[samples] leaves.

    Args:
        samples: plants in the batch (slot 0 is a placeholder for the nominal plant).
        screen: samples of the screening Monte Carlo (``robustness``, TVLQR, seed
            ``seed + SCREEN_SEED_OFFSET``).
        Others as ``tune_feedforward``.

    Returns:
        ``(plants, field, score)``: the batch, the influential field, and its failure concentration
        (the failure rate at its failing end over the overall rate; > 0 when the failing end is its
        top, < 0 when it is its bottom).
    """
    goal = goal_of_task(task, plan, parametrization)
    key = jax.random.split(_batch_key(seed))[0]  # tune_feedforward's key of the batch's draws
    return _screened(nominal, plan, task, goal, key, samples, screen, setting, seed, parametrization, tolerances)[:3]


def _screen(nominal, plan, task, screen, setting, seed, parametrization, tolerances, q_end=None):
    """The screening Monte Carlo of a plan (``robustness`` at seed ``seed + SCREEN_SEED_OFFSET``)."""
    return _robustness(nominal, plan, task, samples=screen, setting=setting, seed=int(seed) + SCREEN_SEED_OFFSET,
                       tolerances=tolerances, parametrization=parametrization, q_end=q_end)


def _screened(nominal, plan, task, goal, key, samples, screen, setting, seed, parametrization, tolerances):
    """``screened_plants``' ``(plants, field, score)`` (the draws from ``key``) and the screening's
    ``RobustnessResult``."""
    res = _screen(nominal, plan, task, screen, setting, seed, parametrization, tolerances)
    field, score = influential_field(nominal, setting, res.sample_params, _badness(res, goal))
    draws = sample_plants(nominal, setting, key, samples)
    if not field:
        return draws, "", 0.0, res
    return edge_batch(nominal, setting, draws, field, score), field, score, res


def influential_field(nominal: model.Params, setting: RobustnessSetting, sample_params: dict,
                      badness: np.ndarray) -> tuple[str, float]:
    """The field whose range ends hold the failures (module docstring).

    Args:
        sample_params: the sampled plants, ``{field: f64[S]}``; badness: each sample's largest error
            over its tolerance, f64[S] (> 1: failed).

    Returns:
        ``(field, score)``: the mismatch or damping field of ``setting`` with the highest failure
        rate in the outer ``SCREEN_EDGE`` of its (log-factor) range at one end over the overall
        rate, signed (> 0: the top end); ``("", 0.0)`` when no end reaches ``MIN_SCORE`` (e.g. when
        every sample fails, or the failures are spread evenly).
    """
    bad = np.asarray(badness, float)
    failed = bad > 1.0
    if not failed.any():  # the worst 5 % (by rank, ties in sample order)
        failed[np.argsort(bad, kind="stable")[-math.ceil(0.05 * bad.size):]] = True
    best, rho = "", 0.0
    for name in dict.fromkeys([k for k, _ in setting.mismatch] + list(setting.damping_fields)):
        lo, hi = _log_range(setting, name)
        if hi <= lo:
            continue
        pos = (np.log(np.asarray(sample_params[name]) / float(getattr(nominal, name))) - lo) / (hi - lo)
        for sign, mask in ((1.0, pos >= 1.0 - SCREEN_EDGE), (-1.0, pos <= SCREEN_EDGE)):
            if mask.any():
                score = float(failed[mask].mean() / failed.mean())
                if score > abs(rho):
                    best, rho = name, sign * score
    return (best, rho) if abs(rho) >= MIN_SCORE else ("", 0.0)


def edge_batch(nominal: model.Params, setting: RobustnessSetting, draws: model.Params, field: str,
               score: float) -> model.Params:
    """``draws`` (f64[S] leaves) with ``field`` of slots 1… placed near its range ends (module docstring).

    Two thirds of the ``S − 1`` plants are spread evenly over the outer ``SCREEN_EDGE`` of the range
    at the failing end (the top for ``score > 0``), the rest over the same share at the other end;
    slot 0 (the nominal plant's place in the tuning batch) is left as drawn.
    """
    lo, hi = _log_range(setting, field)
    n = int(np.asarray(getattr(draws, field)).shape[0]) - 1
    if n < 1:
        return draws
    n_fail = math.ceil(2 * n / 3)
    edge = np.concatenate([np.linspace(0.0, SCREEN_EDGE, n_fail), np.linspace(0.0, SCREEN_EDGE, n - n_fail)])
    at_top = np.arange(n) < n_fail if score > 0 else np.arange(n) >= n_fail
    logf = np.where(at_top, hi - edge * (hi - lo), lo + edge * (hi - lo))
    values = np.asarray(getattr(draws, field), float).copy()
    values[1:] = float(getattr(nominal, field)) * np.exp(logf)
    return dataclasses.replace(draws, **{field: jnp.asarray(values)})


def tune_feedforward(nominal: model.Params, plan: PlanSamples, task: dict, *, setting: RobustnessSetting = DEFAULT_SETTING,
                     samples: int = 12, basis: int = 24, headroom: float = 0.0, iterations: int = 12,
                     learning_rate: float = 2e-3, worst: float = 1.0, seed: int = 1, parametrization: str = "input",
                     tolerances: Tolerances | None = None, distribution=None, screen: int = 256,
                     quiet: bool = True) -> TuneResult:
    """Re-tune a plan's feed-forward on a batch of perturbed sampled TVLQR closed loops (module docstring).

    Args:
        nominal: the model the plan is made for.
        plan: the plan (``PlanSamples`` on its fine grid).
        task: its task (``dejax plan``'s ``task`` attribute).
        setting: rate, noise and mismatch of the batch (the default setting by default).
        samples: batch size (the nominal plant plus ``samples − 1`` draws).
        basis: Gaussian bumps per input.
        headroom: ε, the band ``[ε û, (1 − ε) û]`` the inputs are kept in.
        iterations: Adam steps.
        learning_rate: Adam's step on θ.
        worst: weight of the soft maximum over the batch against the mean.
        seed: seeds the batch's plants and noise (use another seed than the evaluation's).
        parametrization: the plan's (as ``robustness``).
        tolerances: TVLQR design scales (default as ``robustness``).
        distribution: instead of the setting's mismatch, draw the batch's ``samples − 1`` perturbed
            plants from this (``.sample(key, n) -> Params``, as ``robustness``'s); no screening.
        screen: samples of the screening Monte Carlo that picks the batch (``screened_plants``);
            0 draws the batch from the setting at random.
        quiet: no progress bar.

    Returns:
        A ``TuneResult``; ``robustness(nominal, result.plan, task, q_end=plan.q[-1], ...)`` evaluates it
        against the original plan's target.

    Raises:
        GoalError: a bad option or task; ``control.RateError``: a bad rate.
    """
    import optax

    if not (0.0 <= headroom < 0.5):
        raise GoalError(f"headroom {headroom!r} must be in [0, 0.5)")
    if not (isinstance(samples, int) and samples >= 1 and isinstance(iterations, int) and iterations >= 0):
        raise GoalError(f"samples = {samples!r} and iterations = {iterations!r} must be integers >= 1 and >= 0")
    if not (isinstance(screen, int) and screen >= 0):
        raise GoalError(f"screen = {screen!r} must be an integer >= 0")
    goal = goal_of_task(task, plan, parametrization)
    rest = goal.kind == "rest"
    hold = setting.hold_s if rest else 0.0
    if tolerances is None:
        tolerances = default_tolerances(goal, plan)
    sched = design_tvlqr(nominal, plan, rate_hz=setting.rate_hz, hold_s=hold, tolerances=tolerances,
                         noise_std=setting.noise_std, plant_dt=setting.plant_dt)
    rate, n_sub = setting.rate_hz, substeps(setting.rate_hz, setting.plant_dt)
    period = 1.0 / rate
    n = sched.t.shape[0]
    umax = float(nominal.u_max)
    lo, hi = headroom * umax, (1.0 - headroom) * umax
    x0_ref = sched.x_ref[0]
    base = jnp.clip((sched.u_ff - lo) / (hi - lo), 1e-6, 1 - 1e-6)
    logit = jnp.log(base) - jnp.log1p(-base)
    n_plan = n - round(hold * rate)  # the control samples of the move; the hold follows
    phi = _bumps(n, n_plan, basis) * _envelope(n, n_plan, rest)[None]
    if rest:  # the ends stay at the plan's own inputs (its equilibria), not at their clip to the band
        env = _envelope(n, n_plan, True)[:, None]
        anchor = sched.u_ff
    key_p, key_n = jax.random.split(_batch_key(seed))
    picked, screened = ("", 0.0), None
    if distribution is not None:
        draws = distribution.sample(key_p, samples)
    elif screen > 0:
        draws, *picked, screened = _screened(nominal, plan, task, goal, key_p, samples, screen, setting, seed,
                                             parametrization, tolerances)
    else:
        draws = sample_plants(nominal, setting, key_p, samples)
    plants = jax.tree.map(lambda d, v: d.at[0].set(v), draws, nominal)
    keys = jax.random.split(key_n, samples)
    config = SampledConfig(rate_hz=rate, plant_dt=setting.plant_dt, estimator=setting.estimator,
                           amplifier_tau=setting.amplifier_tau, noise_std=tuple(setting.noise_std))
    t = sched.t
    inside = t <= goal.duration + 1e-9
    want = jnp.asarray(goal.alpha_at(np.asarray(t)))
    q_end = jnp.asarray(goal.q_end)
    n_win = max(1, round(REST_WINDOW_S * rate) + 1)

    def inputs(theta):
        u = lo + (hi - lo) * jax.nn.sigmoid(logit + (theta @ phi).T)
        return env * u + (1 - env) * anchor if rest else u

    def reference(u):
        def step(x, uk):
            return period_map(nominal, x, uk, period, n_sub), x
        xN, xs = jax.lax.scan(step, x0_ref, u[:-1])
        return jnp.concatenate([xs, xN[None]])

    def schedule_for(theta):
        u = inputs(theta)
        x = reference(u)
        lref = jax.vmap(model.actuator_lengths, in_axes=(None, 0))(nominal, x[:, :3])
        x_pred = jnp.concatenate([x[1:], x[-1:]])
        return dataclasses.replace(sched, x_ref=x, u_ff=u, l_ref=lref, x_pred=x_pred)

    def per_sample(theta):
        s = schedule_for(theta)
        ctrl = SampledTVLQR(nominal, s)

        def one(p, key):
            xs = (jnp.concatenate([equilibrium(p, x0_ref[:3], s.u_ff[0]), jnp.zeros(3)]) if rest else x0_ref)
            r = sampled_closed_loop(p, ctrl, xs, config=config, key=key, estimator=s, xhat0=s.x_ref[0])
            if rest:
                e = (r.q[-1] - q_end) / jnp.asarray(ARRIVAL_TOL)
                v = r.qd[-n_win:] / jnp.asarray([REST_TOL[0], REST_TOL[1], REST_TOL[2]])
                return jnp.sum(e**2) + jnp.mean(jnp.sum(v**2, axis=1))
            err = (r.q[:, 2] - want) / goal.sine_tol
            err = jnp.where(inside, err, 0.0)
            return jnp.mean(err**2) + 0.1 * jnp.log(jnp.mean(jnp.exp(jnp.clip(err**2, 0, 50.0))))

        return jax.vmap(one)(plants, keys)

    def loss(theta):
        v = per_sample(theta)
        v = jnp.where(jnp.isfinite(v), v, 1e6)
        return jnp.mean(v) + worst * (jax.nn.logsumexp(v) - math.log(samples))

    opt = optax.adam(learning_rate)
    vg = jax.jit(jax.value_and_grad(loss))

    @jax.jit
    def update(theta, state):
        val, g = vg(theta)
        upd, state = opt.update(g, state)
        return optax.apply_updates(theta, upd), state, val

    theta = jnp.zeros((2, basis))
    state = opt.init(theta)
    history, best = [], (math.inf, theta)
    bar = Progress(iterations + 1, "tune", unit="it", quiet=quiet)
    for _ in range(iterations):
        new_theta, state, val = update(theta, state)  # val is the loss at theta, before the step
        history.append(float(val))
        if float(val) < best[0]:
            best = (float(val), theta)
        theta = new_theta
        bar.update(1, f"loss {float(val):.3g}, best {best[0]:.3g}")
    last = float(jax.jit(loss)(theta))
    bar.update(1, f"loss {last:.3g}")
    bar.close()
    history.append(last)
    if last < best[0]:
        best = (last, theta)
    theta = best[1]
    u_ff = np.asarray(inputs(theta))
    new = _fine_plan(nominal, plan, u_ff, goal.duration, rate)
    rates, kept = None, True
    if screened is not None:  # held-out check: the screening's draws, not the batch's
        after = _screen(nominal, new, task, screen, setting, seed, parametrization, tolerances,
                        q_end=np.asarray(plan.q)[-1] if rest else None)
        rates = (float(screened.success_rate), float(after.success_rate))
        kept = rates[1] >= rates[0]
    if not kept:
        new, u_ff, theta = plan, np.asarray(sched.u_ff), jnp.zeros_like(theta)
    return TuneResult(new, u_ff, np.asarray(theta), np.asarray(history), str(picked[0]), float(picked[1]), rates,
                      kept)


def _fine_plan(p: model.Params, plan: PlanSamples, u_ff: np.ndarray, duration: float, rate: float) -> PlanSamples:
    """The plan on its own fine grid under ``u_ff`` held per control period (nominal model)."""
    t = np.asarray(plan.t)
    dt = float(t[1] - t[0])
    stride = round(1.0 / (rate * dt))
    steps = t.size - 1
    u = np.repeat(u_ff[: steps // stride], stride, axis=0)
    u = np.concatenate([u, u_ff[steps // stride: steps // stride + 1]])
    x0 = jnp.concatenate([jnp.asarray(plan.q[0]), jnp.asarray(plan.qd[0])])

    @jax.jit
    def roll(x0, u):
        def step(x, uk):
            return plant_step(p, x, uk, dt), x
        xN, xs = jax.lax.scan(step, x0, u[:-1])
        xs = jnp.concatenate([xs, xN[None]])
        qdd = jax.vmap(model.forward_dynamics, in_axes=(None, 0, 0, 0))(p, xs[:, :3], xs[:, 3:], u)
        return xs, qdd

    xs, qdd = roll(x0, jnp.asarray(u))
    return PlanSamples(t, np.asarray(xs[:, :3]), np.asarray(xs[:, 3:]), np.asarray(qdd), u)
