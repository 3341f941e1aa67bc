"""The paper's planner (Algorithm 2) with its random hump retry.
"""

from __future__ import annotations

import functools
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..model import Params
from ._common import PlanningError, TimeFn
from ._endpoints import equilibrium_at, equilibrium_with, nearest_equilibrium
from ._paper_fit import QyFit, fit_qy, path_through_set, qy_of_alpha
from ._profiles import Hump, derivatives, hump_fn, quintic, sinusoid
from ._tasks import (
    PARAMETRIZATIONS,
    TaskResult,
    TaskSpec,
    band_task,
    plan_spec,
    track,
)
from ._zero_dynamics import Feasibility, Plan, feasibility, plan


class RetryResult(NamedTuple):
    plan: Plan
    report: Feasibility
    hump: Hump
    iterations: int
    wall_time_s: float


NO_HUMP = Hump(jnp.array(0.0), jnp.array(0.5), jnp.array(0.2))
"""Iteration 0 of the retry loop: the plan without a correction."""


def random_humps(seed: int, max_height: float = 1e-4):
    """The retry loop's seeded hump draws: height uniform in ``±max_height`` [m],
    peak in (0.1, 0.9) and width in (0.05, 0.3) of the duration."""
    rng = np.random.default_rng(seed)
    while True:
        yield Hump(jnp.array(rng.uniform(-max_height, max_height)), jnp.array(rng.uniform(0.1, 0.9)),
                   jnp.array(rng.uniform(0.05, 0.3)))


def jit_attempt(p: Params, make_plan: Callable[[Hump], Plan]) -> Callable[[Hump], tuple[Plan, Feasibility]]:
    """One retry attempt, jitted: ``h ↦ (plan, feasibility)``."""
    return jax.jit(lambda h: (lambda pl: (pl, feasibility(p, pl)))(make_plan(h)))


@functools.partial(jax.jit, static_argnums=(3,))
def band_attempt(p: Params, spec: "TaskSpec", h: Hump, steps: int) -> tuple[Plan, Feasibility]:
    """A band plan with hump h and its feasibility; compiled once per step count, shared by all tasks."""
    pl = plan_spec(p, spec, hump_fn(h, spec.duration), steps=steps)
    return pl, feasibility(p, pl)


def random_retry(p: Params, attempt: Callable[[Hump], tuple[Plan, Feasibility]], max_iter: int = 50,
                 seed: int = 0, max_height: float = 1e-4) -> RetryResult:
    """Algorithm 2's main loop: random humps until ``u(t) ∈ U`` or ``max_iter``.

    Iteration 0 is the plan without a hump (``NO_HUMP``); each further one
    draws from ``random_humps(seed, max_height)``.

    Args:
        p: model parameters.
        attempt: ``h ↦ (plan, feasibility)`` (``jit_attempt`` or ``band_attempt``).
        max_iter: largest number of random humps.
        seed: seed of the draws (reproducible).
        max_height: largest hump height [m].

    Returns:
        The first feasible plan, or the one with the largest input margin
        when none was feasible, with its hump, iterations and wall time.
    """
    draws = random_humps(seed, max_height)
    t0 = time.perf_counter()
    best = None
    for it in range(max_iter + 1):
        h = NO_HUMP if it == 0 else next(draws)
        pl, rep = attempt(h)
        if best is None or float(rep.margin) > float(best[1].margin):
            best = (pl, rep, h)
        if bool(rep.feasible):
            break
    return RetryResult(best[0], best[1], best[2], it, time.perf_counter() - t0)


def paper_planner(p: Params, alpha_fn: TimeFn, fit: QyFit, qx0: float, duration: float, dt: float,
                  qxd0: float = 0.0) -> Callable[[Hump], Plan]:
    """The paper's plan as a function of the hump: ``qy = P10(α) + hump``, qx from eq. (6)."""
    def make(h: Hump) -> Plan:
        hf = hump_fn(h, duration)
        return plan(p, alpha_fn, lambda t: qy_of_alpha(fit, alpha_fn(t)) + hf(t), qx0, duration, dt, qxd0)

    return make


def task_planner(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray, profile: str, a: float,
                 b: float, duration: float, center: float = 0.0, dt: float = 1e-4,
                 parametrization: str = "band") -> tuple[Callable[[Hump], tuple[Plan, Feasibility]], object]:
    """One task's retry attempt ``h ↦ (plan, feasibility)`` (jitted), and its fitted path.

    Args:
        p: model parameters.
        ws_q, ws_u, ws_stable: the workspace's equilibria, inputs and stability flags.
        profile: ``"quintic"`` (a, b = α_start, α_end [rad]) or ``"sine"``
            (a, b = amplitude [rad], frequency [Hz]; ``center`` [rad]).
        duration: T [s].
        dt: step [s].
        parametrization: one of ``PARAMETRIZATIONS``.

    Raises:
        PlanningError: for a bad duration, profile or parametrization, or
            angles with no equilibrium nearby.
    """
    if not duration > 0:
        raise PlanningError(f"duration={duration!r} must be > 0 s")
    if parametrization not in PARAMETRIZATIONS:
        raise PlanningError(f"unknown parametrization {parametrization!r}; allowed: {', '.join(PARAMETRIZATIONS)}")
    if parametrization == "band":
        spec = band_task(p, ws_q, ws_u, ws_stable, profile, a, b, duration, center)
        steps = int(round(duration / dt))
        # The task's parameters and band are constants of its program (``band_attempt`` takes them as
        # arguments, one program for all tasks), which XLA folds: each attempt runs several times faster.
        return jit_attempt(p, lambda h: plan_spec(p, spec, hump_fn(h, spec.duration), steps=steps)), spec.band
    if profile == "quintic":
        q_start = equilibrium_at(p, ws_q, ws_stable, a)
        q_end = equilibrium_at(p, ws_q, ws_stable, b)
        lo_q, hi_q = q_start, q_end
    elif profile == "sine":
        if not b > 0:
            raise PlanningError(f"sine frequency {b!r} must be > 0 Hz")
        q_start = equilibrium_at(p, ws_q, ws_stable, center)
        lo_q = nearest_equilibrium(ws_q, ws_stable, center - abs(a))
        hi_q = nearest_equilibrium(ws_q, ws_stable, center + abs(a))
    else:
        raise PlanningError(f"unknown profile {profile!r}; allowed: quintic, sine")

    # The paper's parametrization.
    alpha_fn = quintic(q_start[2], q_end[2], duration) if profile == "quintic" else sinusoid(a, b, q_start[2])
    path = path_through_set(ws_q, lo_q, hi_q)
    fit = fit_qy(path, lo_q, hi_q)
    if profile == "sine":  # start on the fitted qy(α), at exactly the requested centre, where it has one
        try:
            q_start = equilibrium_with(p, float(qy_of_alpha(fit, jnp.asarray(center))), center, float(q_start[0]))
        except PlanningError:
            pass  # the fit misses the equilibria at the centre: start at the one nearest the workspace's
    # A sinusoid starts moving: start q̇x on the equilibrium set's slope
    # dqx/dα (local least-squares line through the path near α(0)) times α̇(0).
    _, alpha_d0, _ = derivatives(alpha_fn, jnp.array(0.0))
    near = path[np.argsort(np.abs(path[:, 2] - q_start[2]))[:7]]
    slope = np.polyfit(near[:, 2], near[:, 0], 1)[0] if len(near) >= 2 else 0.0
    return jit_attempt(p, paper_planner(p, alpha_fn, fit, float(q_start[0]), duration, dt,
                                        float(slope * alpha_d0))), fit


def run_task(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray, profile: str, a: float,
             b: float, duration: float, center: float = 0.0, dt: float = 1e-4, max_iter: int = 50,
             seed: int = 0, parametrization: str = "band") -> TaskResult:
    """Plan one task with the random hump retry, then track it with PFL.

    Arguments as ``task_planner``, plus ``max_iter`` and ``seed`` of ``random_retry``.
    """
    attempt, path = task_planner(p, ws_q, ws_u, ws_stable, profile, a, b, duration, center, dt, parametrization)
    res = random_retry(p, attempt, max_iter=max_iter, seed=seed)
    cl, emax, erms, u_ok = track(p, res.plan, dt)
    return TaskResult(res.plan, res.report, res.hump, res.iterations, res.wall_time_s, parametrization, path,
                      cl, emax, erms, u_ok)
