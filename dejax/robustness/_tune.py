"""Robust feed-forward: re-tune a plan's inputs for the robot it will meet.

The plan's feed-forward at the control instants, ``u_ff[k]``, gets a smooth correction inside the
headroom band ``[ε û, (1 − ε) û]``:

    u'(t_k) = lo + (hi − lo) σ(logit((u_ff[k] − lo)/(hi − lo)) + e(t_k) Σ_j θ_ij φ_j(t_k)),

with Gaussian bumps ``φ_j`` evenly spread over the plan, and an envelope ``e`` that is 0 at both
ends of a rest-to-rest move (so it still starts and ends at rest at its equilibria) and 1 for a
sine. The reference follows the new inputs: ``x_ref'`` is the nominal one-period map rolled out
under ``u'`` (so the plan stays dynamically consistent on the control grid). The TVLQR gains and
filter of the original design are kept while tuning (the plan moves little) and redesigned at the
end. The loss is taken over a fixed batch of perturbed, noisy, sampled closed loops (the nominal
plant first), on the task's goal, normalised by its tolerances: the mean square plus, by
``worst``, the soft maximum (log-sum-exp) over the batch. Adam on ``θ`` (``jax.value_and_grad``
through the vmapped loops), keeping the iterate of lowest loss.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import model
from ..control._tvlqr import PlanSamples, Tolerances, design_tvlqr, period_map, substeps
from ..simulate._rollout import plant_step
from ..simulate._sampled import SampledConfig, SampledTVLQR, sampled_closed_loop
from ._montecarlo import (
    ARRIVAL_TOL,
    REST_TOL,
    GoalError,
    default_tolerances,
    equilibrium,
    goal_of_task,
)
from ._setting import DEFAULT_SETTING, RobustnessSetting, sample_plants


class TuneResult(NamedTuple):
    """A robustly re-tuned plan.

    Attributes:
        plan: the new plan on the original fine grid (``PlanSamples``; the input held per period).
        u_ff: the new feed-forward at the control instants [N], f64[K, 2].
        theta: the correction's coefficients with the lowest loss met, f64[2, basis].
        loss: the loss at every iterate (the first before any step), f64[iterations + 1].
    """

    plan: PlanSamples
    u_ff: np.ndarray
    theta: np.ndarray
    loss: np.ndarray


def _bumps(n: int, basis: int) -> jnp.ndarray:
    s = jnp.linspace(0.0, 1.0, n)
    c = jnp.linspace(0.0, 1.0, basis)
    w = 1.0 / max(basis - 1, 1)
    return jnp.exp(-0.5 * ((s[None] - c[:, None]) / w) ** 2)  # f64[basis, n]


def _envelope(n: int, rest: bool, ramp: float = 0.08) -> jnp.ndarray:
    s = jnp.linspace(0.0, 1.0, n)
    if not rest:
        return jnp.ones(n)

    def smooth(x):
        x = jnp.clip(x, 0.0, 1.0)
        return x**3 * (10 - 15 * x + 6 * x**2)

    return smooth(s / ramp) * smooth((1.0 - s) / ramp)


def tune_feedforward(nominal: model.Params, plan: PlanSamples, task: dict, *, setting: RobustnessSetting = DEFAULT_SETTING,
                     samples: int = 8, basis: int = 16, headroom: float = 0.05, iterations: int = 40,
                     learning_rate: float = 0.1, worst: float = 0.1, seed: int = 1, parametrization: str = "input",
                     tolerances: Tolerances | None = None) -> TuneResult:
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
    phi = _bumps(n, basis) * _envelope(n, rest)[None]
    if rest:  # the ends stay at the plan's own inputs (its equilibria), not at their clip to the band
        env = _envelope(n, True)[:, None]
        anchor = sched.u_ff
    key_p, key_n = jax.random.split(jax.random.PRNGKey(int(seed)))
    draws = sample_plants(nominal, setting, key_p, samples)
    plants = jax.tree.map(lambda d, v: d.at[0].set(v), draws, nominal)
    keys = jax.random.split(key_n, samples)
    config = SampledConfig(rate_hz=rate, plant_dt=setting.plant_dt, estimator=setting.estimator,
                           amplifier_tau=setting.amplifier_tau, noise_std=tuple(setting.noise_std))
    t = sched.t
    inside = t <= goal.duration + 1e-9
    want = jnp.asarray(goal.alpha_at(np.asarray(t)))
    q_end = jnp.asarray(goal.q_end)
    n_win = max(1, round(0.05 * rate) + 1)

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
    for _ in range(iterations):
        new_theta, state, val = update(theta, state)  # val is the loss at theta, before the step
        history.append(float(val))
        if float(val) < best[0]:
            best = (float(val), theta)
        theta = new_theta
    last = float(jax.jit(loss)(theta))
    history.append(last)
    if last < best[0]:
        best = (last, theta)
    theta = best[1]
    u_ff = np.asarray(inputs(theta))
    return TuneResult(_fine_plan(nominal, plan, u_ff, goal.duration, rate), u_ff, np.asarray(theta),
                      np.asarray(history))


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
