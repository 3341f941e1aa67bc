"""Optimising input-space tasks in batches: Adam, then Levenberg–Marquardt; restarts and continuation."""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..._optimise import lanes as _lanes
from ..._optimise import lm as _lm
from ..._optimise.exported import exported
from ..._optimise.programs import Programs
from ..._progress import Progress
from ...model import Array, Params
from ._objective import loss, residuals, residuals_jacobian
from ._parametrization import (
    REST_TO_REST,
    TRACK_SINE,
    InputSpaceConfig,
    Task,
    _basis,
    _fit,
    initial_theta,
)


def _steps(duration: float, dt: float) -> int:
    return max(int(round(duration / dt)), 1)


PROGRAMS = Programs(maxsize=16)
"""The input-space planner's built programs, per (config, step count)."""


LANES = 8
"""Most tasks per vmapped Adam step of the input-space planner (``optimise_batch``): the cost per task
falls up to 8 lanes on a CPU (``docs/benchmarks.md``)."""


LM_LANES = 4
"""Most tasks per vmapped Levenberg–Marquardt call (Jacobian and trial) of the input-space planner.
The forward-mode Jacobian (2K = 32 tangents) gains less from lanes and, past 4, loses
(``docs/benchmarks.md``)."""


def program_config(cfg: InputSpaceConfig) -> InputSpaceConfig:
    """``cfg`` without the settings of the optimisation loop (step counts, restarts), which change no
    program: the key of the planner's programs."""
    return cfg._replace(adam_iter=0, max_iter=0, restarts=False)


def _compiled(p: Params, cfg: InputSpaceConfig, steps: int):
    """Jitted and vmapped over tasks (leading axis: task): ``(θ, opt state, task) ↦ (θ', state', loss,
    aux)`` (an Adam step), ``(θ, task) ↦ (residuals, aux)`` and ``(θ, task) ↦ (∂residuals/∂θ,
    (residuals, aux))``; cached per (config, steps) in the process, and between processes as
    exported programs (``dejax._optimise.exported``)."""
    def build():
        import optax  # here, not at the top: a plan that needs no input-space program never imports it

        opt = optax.adam(cfg.learning_rate)

        def step(theta, state, task, pp):
            (val, aux), g = jax.value_and_grad(lambda th: loss(pp, task, th, cfg, steps), has_aux=True)(theta)
            g = jnp.where(jnp.isfinite(g), g, 0.0)
            upd, state = opt.update(g, state, theta)
            return optax.apply_updates(theta, upd), state, val, aux

        def res(theta, task, pp):
            return residuals(pp, task, theta, cfg, steps)

        def jac(theta, task, pp):  # jax.jacfwd(residuals)'s (J, (r, aux)), through the state sensitivity
            return residuals_jacobian(pp, task, theta, cfg, steps)

        def batched(f, n, name):  # vmapped over every argument but the parameters; kept between runs
            return exported(jax.vmap(f, in_axes=(0,) * n + (None,)), name=f"input_space.{name}",
                            static=(cfg, steps))

        return (opt, batched(step, 3, "step"), batched(res, 2, "residuals"),
                batched(jac, 2, "jacobian"))

    cfg = program_config(cfg)
    opt, vstep, vres, vjac = PROGRAMS.get((cfg, steps), build)
    return (opt, lambda theta, state, tasks: vstep(theta, state, tasks, p),
            lambda theta, tasks: vres(theta, tasks, p), lambda theta, tasks: vjac(theta, tasks, p))


class InputSpaceResult(NamedTuple):
    """The tuned input plan of one task.

    Attributes:
        theta: input coefficients, f64[2, K].
        success: the refinement-step rollout ended at (q_end, 0) within tolerance without overshoot.
        iterations: optimiser steps taken (Adam steps, then Levenberg–Marquardt trial steps).
        adam_iterations: how many of those were Adam steps.
        history: ``{"loss", "settle", "overshoot", "track_deg"}`` per evaluated iterate (``track_deg``: a
            sine's max ``|α − α_ref|`` [deg], 0 rest to rest), f64[iterations + 1].
        wall_time_s: wall time of the optimisation [s] (of the whole batch, for ``optimise_batch``).
    """

    theta: np.ndarray
    success: bool
    iterations: int
    adam_iterations: int
    history: dict
    wall_time_s: float


def stack(tasks: list[Task]) -> Task:
    """Stack tasks along a new leading axis (for ``optimise_batch``), as NumPy arrays (``_lanes.stack``)."""
    return _lanes.stack(tasks)


def optimise(p: Params, task: Task, cfg: InputSpaceConfig = InputSpaceConfig(), theta0: Array | None = None,
             quiet: bool = True) -> InputSpaceResult:
    """Tune the input coefficients: Adam, then Levenberg–Marquardt, stopping at the first success.

    Adam (``cfg.adam_iter`` steps at most) finds the basin: from the first guess the
    Gauss–Newton model is poor and LM alone stalls in a local minimum. The loss is a sum of
    squares whose Jacobian is badly conditioned (``cond(JᵀJ)`` ≈ 1e8–1e10 near the solution:
    the backbone's stiff axial mode against the slow swing), so Adam then creeps; LM's
    Gauss–Newton steps (``J`` by forward mode, 2K tangents) finish in a few tens of steps
    instead. With ``cfg.adam_iter = 0`` (a continuation from a good ``theta0``), LM from the
    start. This is ``optimise_batch`` of one task.

    Args:
        p: model parameters.
        task: the crossing (``make_task``).
        cfg: settings.
        theta0: first guess, f64[2, K]; default ``initial_theta``.
        quiet: no progress bar.

    Returns:
        The best iterate: the first successful one; else, for a sine, the evaluated iterate closest
        to the sine (smallest max ``|α − α_ref|``), and for a move the one of lowest loss.
    """
    return optimise_batch(p, [task], cfg, None if theta0 is None else np.asarray(theta0, float)[None], quiet)[0]


def optimise_batch(p: Params, tasks: list[Task], cfg: InputSpaceConfig = InputSpaceConfig(),
                   theta0: Array | None = None, quiet: bool = True) -> list[InputSpaceResult]:
    """``optimise`` for tasks of one step count, vmapped (at most ``LANES`` tasks per Adam call and
    ``LM_LANES`` per Levenberg–Marquardt call).

    Each task runs as it would alone (its own Adam state, its own Levenberg–Marquardt damping)
    and stops at its own first success, up to rounding: a vmapped call rounds differently from a
    one-task call, and over hundreds of steps of a Jacobian with ``cond(JᵀJ)`` up to 1e10 a
    path can part from the one-task path (``docs/benchmarks.md``, "Batched input-space planning").

    Args:
        p: model parameters.
        tasks: the tasks; their durations must give the same number of steps at ``cfg.dt``.
        cfg: settings.
        theta0: first guesses, f64[B, 2, K]; default ``initial_theta`` of each task.
        quiet: no progress bar.

    Returns:
        One ``InputSpaceResult`` per task, each with the batch's wall time.

    Raises:
        ValueError: for tasks of different step counts.
    """
    counts = {_steps(float(t.duration), cfg.dt) for t in tasks}
    if len(counts) != 1:
        raise ValueError(f"optimise_batch takes tasks of one step count at dt = {cfg.dt:g} s, got {sorted(counts)}")
    steps, b = counts.pop(), len(tasks)
    opt, step, res_fn, jac_fn = _compiled(p, cfg, steps)
    batch = stack(tasks)
    theta = (np.stack([np.asarray(initial_theta(p, t, cfg)) for t in tasks]) if theta0 is None
             else np.asarray(theta0, float))
    hist = [{"loss": [], "settle": [], "overshoot": [], "track_deg": []} for _ in range(b)]

    closest = np.full(b, np.inf)  # a sine's smallest max |α − α_ref| over the evaluated iterates [deg] …
    closest_theta = theta.copy()  # … and that iterate

    def record(ks, val, aux, th):
        deg = np.asarray(aux.track_deg, float)
        better = np.isfinite(deg) & (deg < closest[ks])
        closest[ks[better]], closest_theta[ks[better]] = deg[better], np.asarray(th)[better]
        for m, k in enumerate(ks):
            for name, v in (("loss", val), ("settle", aux.settle), ("overshoot", aux.overshoot),
                            ("track_deg", aux.track_deg)):
                hist[k][name].append(float(v[m]))

    bar = Progress(cfg.max_iter, "crossing (input space)", " it", quiet=quiet)

    def progress(succ, lm=""):
        last = min(h["loss"][-1] for h in hist)
        bar.update(1, f"loss {last:.3g}{lm}" if b == 1 else f"{int(succ.sum())}/{b} at goal, best loss {last:.3g}{lm}")

    def adam_step(ks, th, st):
        def call(idx, t, s):
            new, new_s, val, aux = step(jnp.asarray(t), s, _lanes.take(batch, idx))
            return new, new_s, val, aux.success, aux
        return _lanes.map_chunks(call, ks, b, LANES, th, st)

    residuals_of = _lanes.over(res_fn, batch, b, LM_LANES)

    def evaluate(ks, th):
        r, aux = residuals_of(ks, th)
        return np.array([rm @ rm for rm in r]), aux

    t0 = time.perf_counter()
    adam_iter = min(cfg.adam_iter, cfg.max_iter)
    if adam_iter > 0:
        theta, success, iters, best, _ = _lanes.descend(
            theta, jax.vmap(opt.init)(jnp.asarray(theta)), np.ones(b, bool), adam_step, adam_iter,
            lambda ks, it, val, aux, th: record(ks, val, aux, th),
            lambda it, succ: it < adam_iter and progress(succ))
        theta = np.where(success[:, None, None], theta, best)  # LM from each failed task's best Adam iterate
    else:  # LM from the start (a continuation, ``restarts``): iteration 0 is a forward check
        val, aux = evaluate(np.arange(b), theta)
        record(np.arange(b), val, aux, theta)
        success, iters = np.asarray(aux.success, bool), np.zeros(b, int)
    adam_steps = iters.copy()
    if not success.all() and cfg.max_iter > adam_iter:
        theta, lm_ok, lm_stop = _lm.run(theta, ~success, _lanes.over(jac_fn, batch, b, LM_LANES), evaluate,
                                        adam_iter, cfg.max_iter,
                                        lambda ks, it, acc, val, aux, th: record(ks, val, aux, th),
                                        lambda it, succ: progress(success | succ, " (LM)"))
        iters = np.where(success, iters, lm_stop)
        success = success | lm_ok
    # A sine that did not get within track_stop of its tolerance returns the iterate closest to the
    # sine by the goal's own measure, max |α − α_ref|, which need not be the one of lowest loss.
    sine = np.array([int(t.kind) == TRACK_SINE for t in tasks]) & ~success & np.isfinite(closest)
    theta = np.where(sine[:, None, None], closest_theta, theta)
    bar.update(cfg.max_iter - bar.done)
    bar.close()
    wall = time.perf_counter() - t0
    return [InputSpaceResult(theta[k], bool(success[k]), int(iters[k]), int(adam_steps[k]),
                           {n: np.asarray(v) for n, v in hist[k].items()}, wall) for k in range(b)]


RESTART_W_END = 0.1
"""``w_end`` of the terminal-term restart (``restarts``)."""


SINE_RESTART_U_FRAC = 0.98
"""The cap of a sine's restart (``restarts``): the planner's default before headroom was kept."""


SINE_PLAN_SHARE = 0.5
"""The share of a sine's tolerance (``track_tol_deg``) its plan may use at a cap below
``SINE_RESTART_U_FRAC``: a sine whose result ends farther from the sine is restarted at that cap
(``restarts``), and the result closer to the sine is kept. The rest of the tolerance is all the
feedback of a sampled controller has (the trade is measured in ``docs/execution.md``, §5)."""


class Attempt(NamedTuple):
    """One try of ``input_task``'s restart chain (``restarts``).

    Attributes:
        config: its settings.
        warm_from: the index of an earlier try whose final iterate, refitted to this basis
            (``refit``), is the start; None: the first guess (``initial_theta``).
    """

    config: InputSpaceConfig
    warm_from: int | None = None


def refit(theta: Array, cfg_from: InputSpaceConfig, cfg_to: InputSpaceConfig) -> np.ndarray:
    """Coefficients in ``cfg_to``'s basis whose bump sum fits ``theta``'s in ``cfg_from``'s, f64[2, K_to]
    (least squares on ``8 K_to`` samples; exact when the bases are equal)."""
    s = jnp.linspace(0.0, 1.0, 8 * max(cfg_from.basis, cfg_to.basis))
    return np.asarray(_fit(cfg_to, s, jnp.asarray(theta) @ _basis(cfg_from, s).T))


def restarts(task: Task, cfg: InputSpaceConfig) -> list[Attempt]:
    """The tries ``input_task`` makes on a task, in turn, until one succeeds: ``cfg``; then, if
    ``cfg.restarts``, for a sine planned with a cap below ``SINE_RESTART_U_FRAC`` whose result ends
    farther than ``SINE_PLAN_SHARE`` of its tolerance from the sine (``track_tol_deg``, not merely
    ``track_stop``) one restart: ``cfg`` from the first guess with that cap, less headroom for the
    feedback in exchange for precision (its final iterate at the lower cap lies in another basin),
    of the two the result closer to the sine kept; and, rest to rest, three restarts:

    1. ``cfg`` with the terminal term (``w_end = RESTART_W_END``), from the first guess;
    2. a continuation of 1: its final iterate refitted to twice the bumps, the same loss,
       Levenberg–Marquardt from the start for ``cfg.max_iter // 2`` steps (150 by default);
    3. ``cfg`` with twice the bumps and twice the steps, from the first guess.

    The landscape is rough, and which change reaches a solution depends on the task: on the
    benchmark suite's cross quintics each of the three solves a task the others do not, and the
    continuation finishes a try that ended near its goal with its loss still falling
    (``docs/algorithms.md``, "Restarts").
    """
    if not cfg.restarts:
        return [Attempt(cfg)]
    if int(task.kind) != REST_TO_REST:
        if cfg.u_frac >= SINE_RESTART_U_FRAC:
            return [Attempt(cfg)]
        return [Attempt(cfg), Attempt(cfg._replace(u_frac=SINE_RESTART_U_FRAC, restarts=False))]
    terminal = cfg._replace(w_end=RESTART_W_END, restarts=False)
    return [Attempt(cfg), Attempt(terminal),
            Attempt(terminal._replace(basis=2 * cfg.basis, adam_iter=0, max_iter=max(1, cfg.max_iter // 2)), 1),
            Attempt(cfg._replace(basis=2 * cfg.basis, max_iter=2 * cfg.max_iter, restarts=False))]
