"""Gradient-based trajectory refinement (beyond the paper).

The paper retries random humps until the open-loop input stays in U. Here the
qy correction is tuned by gradient descent instead, through the whole chain:
band plan → zero dynamics (RK4) → inverse dynamics → PFL closed-loop rollout
(RK4), all differentiated by ``jax.grad`` (reverse mode, checkpointed scans).

The correction is richer than the paper's single hump, and linear in its
parameters, so the loss is smooth and has no singular directions:

    δqy(t) = h · e(s) Σ_k θ_k T_k(2s − 1),  s = t/T,  h = 1e-3 m,

with the envelope e = s³(1 − s)³ for a quintic (zero position, velocity and
acceleration at both ends for any θ: the move still starts and ends at rest
with a continuous input; K = 4 spans exactly the paper's 9th-order hump) and
e = s²(1 − s)² for a sinusoid (zero position and velocity: the start state is
unchanged, but the correction acts on the input from t = 0, where a sine that
starts in motion needs it). The loss is a sum of squares ``|r(θ)|²``
(``residuals``), dimensionless:

* ``w_plan``: squared violation of ``[δ, û − δ]`` by the planned input
  (δ = ``margin``·û), averaged over the samples;
* ``w_cl``: the same for the closed-loop law (unsaturated, so it has a
  gradient; the rollout itself saturates);
* ``w_track``: mean squared closed-loop task-space error (scales 1 mm, 10 mrad);
* ``w_end``: for quintic moves, the plan's final-state error (the qx slave
  must arrive at q_end, at rest);
* ``w_reg``: ``|θ|²``.

The optimiser: ``adam_iter`` steps of an optax optimiser (Adam by default),
then Levenberg–Marquardt on ``r(θ)`` (Jacobian by forward mode, K tangents).
By default ``adam_iter = 0``: LM from the first step (``docs/algorithms.md``
explains the choice).

Refinement runs at a coarser step (``RefineConfig.dt``) and stops for each
task as soon as its plan is feasible and tracked; the result is then
re-planned and re-tracked at the full step and reported from that.
Many tasks are refined in one vmapped, jitted call (``refine_batch``).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import control, simulate
from .._optimise import lanes as _lanes
from .._optimise import lm as _lm
from .._optimise.exported import exported
from .._optimise.programs import Programs
from .._progress import Progress
from ..model import Array, Params
from ._chebyshev import chebyshev_eval
from ._common import TimeFn, each_task
from ._tasks import TaskResult, TaskSpec, band_task, plan_spec, tracked, tracking_errors
from ._zero_dynamics import feasibility

CORRECTION_SCALE = 1e-3
"""Scale h of the qy correction [m]."""


_Q_SCALE = jnp.array([1e-3, 1e-3, 1e-2])  # task-space error scales [m, m, rad]


class RefineConfig(NamedTuple):
    """Refinement settings (static: one compilation per distinct config).

    Attributes:
        optimizer: name of an optax optimizer taking a learning rate (``adam``).
        learning_rate: its step size (θ is dimensionless).
        adam_iter: steps of that optimizer before Levenberg–Marquardt takes over (default 0:
            LM from the first step; ``docs/algorithms.md``).
        max_iter: largest number of steps in all (optimizer steps, then LM trial steps).
        basis: number K of correction basis functions (``config_for`` picks it per task).
        dt: step [s] of the plan and rollout inside the loss.
        margin: target distance δ from the input bounds, as a fraction of û.
        track_tol: closed-loop max task-space error that counts as tracked [m, rad].
        w_plan, w_cl, w_track, w_end, w_reg: loss weights. The closed-loop ones are small: while
            the plan leaves U the saturated rollout drifts off (errors of 0.1 rad), and larger
            weights let its error dominate the loss and stall the refinement; with them the plan
            terms lead, and once the plan is inside U the closed loop tracks it (errors ~1e-9 m).
    """

    optimizer: str = "adam"
    learning_rate: float = 0.2
    adam_iter: int = 0
    max_iter: int = 60
    basis: int = 6
    dt: float = 2.5e-4
    margin: float = 0.02
    track_tol: float = 1e-4
    w_plan: float = 1e3
    w_cl: float = 1.0
    w_track: float = 1e-3
    w_end: float = 1.0
    w_reg: float = 1e-6


SINE_BASIS_PER_PERIOD = 6
"""Correction basis functions per period of a sinusoid (``config_for``): the input violations
of a sine recur every period, and a global basis must resolve each of them."""


def basis_for(profile: str, duration: float, freq: float = 0.0) -> int:
    """The correction's K for one task: 6 for a quintic; for a sine of f Hz over T s,
    ``max(12, ⌈6 f T⌉)`` (at least six per period)."""
    if profile == "sine":
        return max(12, int(np.ceil(SINE_BASIS_PER_PERIOD * freq * duration)))
    return RefineConfig().basis


def config_for(tasks: list[tuple[str, float, float]], **overrides) -> RefineConfig:
    """A ``RefineConfig`` whose basis fits every task ``(profile, duration [s], freq [Hz])`` of a batch
    (the largest ``basis_for``); ``overrides`` replace other fields."""
    return RefineConfig(**{"basis": max(basis_for(*t) for t in tasks), **overrides})


def correction(theta: Array, duration: Array, kind: Array = 0) -> TimeFn:
    """The qy correction δqy(t) [m], 0 ≤ t ≤ T, for coefficients θ, f64[K], of a quintic (kind 0) or sine
    (kind 1). ``s = t/T`` is not clipped: a clip's derivative at its bound is ½ in JAX, which made
    the sine's δq̈y(0) a quarter of its value."""
    def f(t):
        s = t / duration
        b = s * (1.0 - s)
        envelope = jnp.where(kind == 0, b**3, b**2)
        return CORRECTION_SCALE * envelope * chebyshev_eval(theta, 2.0 * s - 1.0)

    return f


def _violation(u: Array, lo: Array, hi: Array) -> Array:
    """Violations of ``[lo, hi]`` below and above, normalised by ``hi − lo``, flattened (zero inside)."""
    w = hi - lo
    return jnp.concatenate([jax.nn.relu((lo - u) / w).ravel(), jax.nn.relu((u - hi) / w).ravel()])


class LossAux(NamedTuple):
    """Diagnostics of one loss evaluation.

    Attributes:
        plan_violation: mean squared violation of U by the planned input (in û²).
        cl_violation: the same for the closed-loop law.
        track_max: closed-loop max |q − q_plan| [m, rad mixed].
        end_error: scaled final-state error of the plan.
        success: planned u in U, closed loop tracked, everything finite.
    """

    plan_violation: Array
    cl_violation: Array
    track_max: Array
    end_error: Array
    success: Array


def residuals(p: Params, spec: TaskSpec, theta: Array, cfg: RefineConfig,
              steps: int) -> tuple[Array, LossAux]:
    """The residual vector r(θ) of one task, with ``loss = |r|²`` (module docstring), and its diagnostics.

    ``r`` stacks, each scaled so that its squares sum to its loss term: the planned and the
    (unsaturated) closed-loop inputs' violations of ``[δ, û − δ]`` per sample (their means,
    times ``w_plan`` and ``w_cl``), the scaled closed-loop errors (their mean, times
    ``w_track``), the quintic's final-state error (times ``w_end``) and ``√w_reg θ``.
    """
    r, aux, _, _, _ = _evaluate(p, spec, theta, cfg, steps)
    return r, aux


def _evaluate(p: Params, spec: TaskSpec, theta: Array, cfg: RefineConfig, steps: int):
    """``residuals``' ``(r, aux)``, with the plan, its ``Feasibility`` report and its closed-loop rollout
    (``simulate.Rollout``), at ``steps`` steps of ``T / steps``."""
    pl = plan_spec(p, spec, correction(theta, spec.duration, spec.kind), steps=steps)
    dt = spec.duration / steps
    gains = control.Gains()
    cl = simulate.closed_loop(p, gains, pl.q[0], pl.qd[0], pl.ref, dt)
    raw = cl.u_law  # the unsaturated law along the (saturated) closed loop
    d = cfg.margin * p.u_max
    r_plan = _violation(pl.u, d, p.u_max - d) / np.sqrt(pl.u.size)
    r_cl = _violation(raw, d, p.u_max - d) / np.sqrt(raw.size)
    err = ((cl.q - pl.q) / _Q_SCALE).ravel() / np.sqrt(cl.q.size)
    end = jnp.where(spec.kind == 0, jnp.concatenate([(pl.q[-1] - spec.q_end) / _Q_SCALE, pl.qd[-1] / _Q_SCALE]),
                    0.0)
    r = jnp.concatenate([np.sqrt(cfg.w_plan) * r_plan, np.sqrt(cfg.w_cl) * r_cl, np.sqrt(cfg.w_track) * err,
                         np.sqrt(cfg.w_end) * end, np.sqrt(cfg.w_reg) * theta])
    rep = feasibility(p, pl)
    track_max = jnp.max(jnp.abs(cl.q - pl.q))
    ok = rep.feasible & (track_max < cfg.track_tol) & jnp.all(jnp.isfinite(r))
    return r, LossAux(jnp.sum(r_plan**2), jnp.sum(r_cl**2), track_max, jnp.sum(end**2), ok), pl, rep, cl


def loss(p: Params, spec: TaskSpec, theta: Array, cfg: RefineConfig, steps: int) -> tuple[Array, LossAux]:
    """The refinement loss ``|residuals|²`` of one task and its diagnostics."""
    r, aux = residuals(p, spec, theta, cfg, steps)
    return jnp.sum(r**2), aux


class RefineResult(NamedTuple):
    """Refinement of a batch of tasks (leading axis: task).

    Attributes:
        theta: final correction coefficients, f64[B, K].
        iterations: steps taken until success (or ``max_iter``): optimizer steps, then LM trial steps, i64[B].
        loss_history, violation_history: loss and planned-input violation per
            iteration, f64[B, max_iter + 1] (NaN after a task stopped).
        success_refine: success at the refinement step ``cfg.dt``, bool[B].
        wall_time_s: wall time of the whole batch (compilation included only
            when ``warm`` was false), float.
    """

    theta: np.ndarray
    iterations: np.ndarray
    loss_history: np.ndarray
    violation_history: np.ndarray
    success_refine: np.ndarray
    wall_time_s: float


def stack(specs: list[TaskSpec]) -> TaskSpec:
    """Stack task specs along a new leading axis (for ``refine_batch``), as NumPy arrays (``_lanes.stack``)."""
    return _lanes.stack(specs)


def _steps(duration_s: float, dt: float) -> int:
    return max(int(np.ceil(duration_s / dt)), 8)


def _make_step(p: Params, cfg: RefineConfig, steps: int):
    import optax  # here, not at the top: a plan that needs no optimizer step never imports it

    opt = getattr(optax, cfg.optimizer)(cfg.learning_rate)
    vg = jax.value_and_grad(lambda th, sp: loss(p, sp, th, cfg, steps), has_aux=True)

    def one(theta, state, spec, done):
        (val, aux), g = vg(theta, spec)
        finite = jnp.all(jnp.isfinite(g)) & jnp.isfinite(val)
        g = jnp.where(finite, g, 0.0)  # a diverged rollout gives no step, never a NaN
        upd, new_state = opt.update(g, state, theta)
        stop = done | aux.success
        theta_new = jnp.where(stop, theta, optax.apply_updates(theta, upd))
        new_state = jax.tree_util.tree_map(lambda a, b: jnp.where(stop, a, b), state, new_state)
        return theta_new, new_state, val, aux, g

    static = (p, cfg, steps)
    check = exported(jax.vmap(lambda th, sp: loss(p, sp, th, cfg, steps)), name="refine.check", static=static)

    def with_res(theta, spec):
        r, aux = residuals(p, spec, theta, cfg, steps)
        return r, (r, aux)

    jac = exported(jax.vmap(jax.jacfwd(with_res, has_aux=True)), name="refine.jacobian", static=static)
    return opt, exported(jax.vmap(one), name="refine.step", static=static), check, jac


PROGRAMS = Programs(maxsize=16)
"""The refinement's built programs, per (params, config, step count)."""


def _compiled(p: Params, cfg: RefineConfig, steps: int):
    key = (p, cfg._replace(adam_iter=0, max_iter=0), steps)  # the iteration counts do not change the code
    return PROGRAMS.get(key, lambda: _make_step(p, cfg, steps))


def compiled_step(p: Params, cfg: RefineConfig, steps: int):
    """The optimizer and the jitted, vmapped step ``(θ, state, specs, done) ↦ (θ', state', loss, aux, ∇loss)``,
    cached per (params, config, step count)."""
    return _compiled(p, cfg, steps)[:2]


def compiled_check(p: Params, cfg: RefineConfig, steps: int):
    """The jitted, vmapped forward-only loss ``(θ, specs) ↦ (loss, aux)`` (no gradient), cached likewise."""
    return _compiled(p, cfg, steps)[2]


def compiled_jacobian(p: Params, cfg: RefineConfig, steps: int):
    """The jitted, vmapped ``(θ, specs) ↦ (∂r/∂θ, (r, aux))`` of ``residuals`` (forward mode), cached likewise."""
    return _compiled(p, cfg, steps)[3]


STEP_LANES = 32
"""Most tasks per vmapped Adam step (and forward check): the cost per task falls up to 32 lanes on a
CPU (``docs/benchmarks.md``)."""


LM_LANES = 16
"""Most tasks per vmapped Levenberg–Marquardt call (Jacobian and trial check). The forward-mode
Jacobian gains less from lanes than a step and, past 16, loses (``docs/benchmarks.md``)."""


def refine_batch(p: Params, specs: TaskSpec, cfg: RefineConfig = RefineConfig(),
                 theta0: Array | None = None, quiet: bool = True) -> RefineResult:
    """Refine a batch of tasks with vmapped, jitted steps (at most ``STEP_LANES`` tasks per Adam
    call and ``LM_LANES`` per Levenberg–Marquardt call).

    ``cfg.adam_iter`` optimizer steps, then Levenberg–Marquardt trial steps up to
    ``cfg.max_iter`` in all, each task with its own damping; every task stops at its
    first success (or when LM stalls).

    Args:
        p: model parameters.
        specs: stacked ``TaskSpec`` (``stack``), leading axis B.
        cfg: settings.
        theta0: initial coefficients f64[B, K] (zeros: the plan without correction).
        quiet: no progress bar.

    Returns:
        A ``RefineResult``. Each task stops changing at its first success.
    """
    b = int(specs.duration.shape[0])
    steps = _steps(float(np.max(specs.duration)), cfg.dt)
    opt, step = compiled_step(p, cfg, steps)
    check = compiled_check(p, cfg, steps)
    theta = np.zeros((b, cfg.basis)) if theta0 is None else np.array(theta0, float)
    iters = np.full(b, cfg.max_iter)
    loss_h = np.full((b, cfg.max_iter + 1), np.nan)
    viol_h = np.full((b, cfg.max_iter + 1), np.nan)
    bar = Progress(cfg.max_iter + 1, "refine", unit="it", quiet=quiet)
    t0 = time.perf_counter()
    # Iteration 0 is a forward-only look: tasks already feasible never pay for a gradient.
    val, aux = _lanes.over(check, specs, b, STEP_LANES)(np.arange(b), theta)
    loss_h[:, 0], viol_h[:, 0] = val, aux.plan_violation
    done = np.array(aux.success)
    iters[done] = 0

    def adam_step(ks, th, st):  # the step evaluates θ_it; a task that succeeds there is not moved
        def call(idx, t, s):
            th_new, st_new, v, a, _ = step(jnp.asarray(t), s, _lanes.take(specs, idx), np.zeros(len(idx), bool))
            return th_new, st_new, v, a.success, a
        return _lanes.map_chunks(call, ks, b, STEP_LANES, th, st)

    def record(ks, it, v, a, _theta):
        loss_h[ks, it], viol_h[ks, it] = v, a.plan_violation

    def progress(it, succ):
        bar.update(1, f"{int((done | succ).sum())}/{b} feasible")

    adam_iter = min(cfg.adam_iter, cfg.max_iter)
    best = theta
    if adam_iter > 0:  # (with none, LM starts from the check: no gradient is spent on iteration 0)
        theta, succ, stop, best, _ = _lanes.descend(theta, jax.vmap(opt.init)(jnp.asarray(theta)), ~done,
                                                    adam_step, adam_iter, record, progress)
        iters[succ] = stop[succ]
        done |= succ
    else:
        progress(0, done)
    if not done.all() and cfg.max_iter > adam_iter:
        # LM from each unfinished task's best iterate so far (Adam's loss need not fall monotonically).
        start = np.where(done[:, None], theta, best)
        theta = _levenberg_marquardt(p, specs, cfg, steps, start, done, iters, loss_h, viol_h, adam_iter, bar)
    bar.update(cfg.max_iter + 1 - bar.done, f"{int(done.sum())}/{b} feasible")  # the bar ends full
    bar.close()
    return RefineResult(np.asarray(theta), iters, loss_h, viol_h, done, time.perf_counter() - t0)


def _levenberg_marquardt(p, specs, cfg, steps, theta, done, iters, loss_h, viol_h, it0, bar) -> np.ndarray:
    """LM trial steps ``it0 + 1 … max_iter`` (``_lm.run``) for the tasks not ``done``, ``LM_LANES`` per
    call (``done``, ``iters`` and the histories are updated in place). Returns θ."""
    b = len(done)
    jacobian = _lanes.over(compiled_jacobian(p, cfg, steps), specs, b, LM_LANES)
    evaluate = _lanes.over(compiled_check(p, cfg, steps), specs, b, LM_LANES)

    def record(ks, it, acc, val, aux, _trial):  # a rejected trial leaves the task where it was
        loss_h[ks, it] = np.where(acc, val, loss_h[ks, it - 1])
        viol_h[ks, it] = np.where(acc, aux.plan_violation, viol_h[ks, it - 1])

    def progress(it, succ):
        bar.update(1, f"{int((done | succ).sum())}/{b} feasible (LM)")

    theta, succ, stop = _lm.run(theta, ~done, jacobian, evaluate, it0, cfg.max_iter, record, progress)
    iters[succ] = stop[succ]
    done |= succ
    return theta


def _verify_program(p: Params, spec: TaskSpec, theta: Array, cfg: RefineConfig, steps: int):
    """``(plan, feasibility, rollout, loss, aux)`` of ``_evaluate`` at ``steps`` steps, in one program per
    (config, step count)."""
    key_cfg = RefineConfig(margin=cfg.margin, track_tol=cfg.track_tol, w_plan=cfg.w_plan, w_cl=cfg.w_cl,
                           w_track=cfg.w_track, w_end=cfg.w_end, w_reg=cfg.w_reg)  # those it reads

    def build():
        def run(p, spec, theta):
            r, aux, pl, rep, cl = _evaluate(p, spec, theta, key_cfg, steps)
            return pl, rep, cl, jnp.sum(r**2), aux
        return exported(run, name="refine.verify", static=(key_cfg, steps))

    return PROGRAMS.get(("verify", key_cfg, steps), build)(p, spec, theta)


def _verified(p: Params, spec: TaskSpec, theta: Array, cfg: RefineConfig, dt: float):
    """``verify``'s six results, then the loss and its ``LossAux`` at the full step."""
    pl, rep, cl, val, aux = _verify_program(p, spec, np.asarray(theta, float), cfg,
                                            int(round(float(spec.duration) / dt)))
    emax, erms, u_ok = tracking_errors(pl, cl, p.u_max)
    return pl, rep, cl, emax, erms, u_ok, float(val), aux


def verify(p: Params, spec: TaskSpec, theta: Array, dt: float = simulate.DEFAULT_DT):
    """Re-plan one refined task at the full step and track it.

    The plan has ``round(T / dt)`` steps of ``T / round(T / dt)`` s, and the PFL closed loop (saturation
    on) runs at the same steps from the plan's start.

    Args:
        p, spec: model parameters and the task.
        theta: correction coefficients, f64[K].
        dt: the full step [s].

    Returns:
        ``(plan, feasibility, rollout, max error, RMS error, closed-loop u in U)``.
    """
    return _verified(p, spec, theta, RefineConfig(), dt)[:6]


class Correction(NamedTuple):
    """The refined qy correction of a task (stored like the retry loop's hump)."""

    theta: Array
    scale_m: float


def refine_task(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray, profile: str, a: float,
                b: float, duration: float, center: float = 0.0, cfg: RefineConfig = RefineConfig(),
                quiet: bool = True) -> TaskResult:
    """Plan one task in the band parametrization with gradient refinement, then track it.

    The uncorrected plan (θ = 0) is first checked at the full step; if it is feasible and tracked (or
    ``cfg.max_iter`` is 0) it is returned as it is (``iterations`` 0, its history the one evaluation at
    the full step), and otherwise the task is refined (``band_batch``; ``wall_time_s`` counts the check
    too).

    Arguments as ``task_planner``; ``cfg`` sets the refinement.
    """
    spec = band_task(p, ws_q, ws_u, ws_stable, profile, a, b, duration, center)
    t0 = time.perf_counter()
    theta0 = np.zeros(cfg.basis)
    pl, rep, cl, emax, erms, u_ok, val, aux = _verified(p, spec, theta0, cfg, simulate.DEFAULT_DT)
    first = TaskResult(pl, rep, Correction(theta0, CORRECTION_SCALE), 0, time.perf_counter() - t0, "band", spec.band,
                       cl, emax, erms, u_ok, {"loss": np.array([val]), "violation": np.array([float(aux.plan_violation)])})
    if (bool(rep.feasible) and tracked(first, cfg.track_tol)) or cfg.max_iter == 0:
        return first
    r = band_batch(p, [spec], cfg, quiet)[0]
    return r._replace(wall_time_s=r.wall_time_s + first.wall_time_s)


def task_specs(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray,
               tasks: list[tuple]) -> list[TaskSpec]:
    """The band ``TaskSpec`` of each task ``(profile, a, b, duration, center)`` (``band_task``'s
    arguments: rad, Hz, s).

    Raises:
        PlanningError: ``task i: …`` for the first task that cannot be set up.
    """
    return each_task(lambda *task: band_task(p, ws_q, ws_u, ws_stable, *task), tasks)


def batch_config(tasks: list[tuple], **overrides) -> RefineConfig:
    """``config_for`` a list of tasks ``(profile, a, b, duration, center)``."""
    return config_for([(t[0], t[3], t[2] if t[0] == "sine" else 0.0) for t in tasks], **overrides)


def band_batch(p: Params, specs: list[TaskSpec], cfg: RefineConfig,
               quiet: bool = True) -> list[TaskResult]:
    """Refine band tasks together (``refine_batch``), then re-plan and track each at the full step (``verify``).

    Returns:
        One ``TaskResult`` per spec, each with the whole batch's refinement wall time.
    """
    r = refine_batch(p, stack(specs), cfg, quiet=quiet)
    results = []
    for k, spec in enumerate(specs):
        pl, rep, cl, emax, erms, u_ok = verify(p, spec, r.theta[k])
        n = int(r.iterations[k]) + 1
        results.append(TaskResult(
            pl, rep, Correction(r.theta[k], CORRECTION_SCALE), int(r.iterations[k]), r.wall_time_s, "band",
            spec.band, cl, emax, erms, u_ok, {"loss": r.loss_history[k, :n], "violation": r.violation_history[k, :n]}))
    return results
