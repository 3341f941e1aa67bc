"""Which planner plans a task: input space across the straight pose, else band refinement
with an input-space fallback (one task, or a batch).
"""

from __future__ import annotations

import numpy as np

from ..model import Params
from ._goals import Goal, goal
from ._tasks import TaskResult, tracked
from .input_space._parametrization import default_config
from .input_space._tasks import goal_met, input_batch, input_task
from .refinement import RefineConfig, band_batch, batch_config, refine_task, task_specs


def task_goal(task: tuple, r: TaskResult) -> Goal:
    """The task's own goal (``_goals.goal``), measured on a result's plan."""
    return goal(task, r.plan.t, r.plan.q, r.plan.qd)


def succeeded(r: TaskResult, task: tuple | None = None, track_tol: float = RefineConfig().track_tol) -> bool:
    """A planned, tracked task's verdict: u in U at every sample, the saturated closed loop within
    ``track_tol`` [m, rad] of the plan with its input in U, for an input-space plan its own arrival
    (``goal_met``), and, given the request ``task`` (``(profile, a, b, duration, center)``, rad, Hz,
    s), the task's goal measured against it (``task_goal``)."""
    ok = bool(r.report.feasible) and tracked(r, track_tol)
    if ok and r.parametrization == "input":
        ok = goal_met(r.path)[0]
    if ok and task is not None:
        ok = task_goal(task, r).met
    return ok


def verdict(r: TaskResult, task: tuple, track_tol: float = RefineConfig().track_tol) -> tuple[bool, str]:
    """``succeeded`` for the request ``task``, and a one-line note that names the goal and how close the
    plan came to it."""
    if bool(r.report.diverged):
        return False, "the zero dynamics diverged (qx blew up); no finite plan"
    g, on_plan = task_goal(task, r), tracked(r, track_tol)
    ok = bool(r.report.feasible) and on_plan and g.met
    parts = [g.note, f"u in U: {bool(r.report.feasible)} (margin {float(r.report.margin):.4f} N)",
             f"tracked within {track_tol:g}: {on_plan} (max |dq| {r.tracking_max:.3g})"]
    if r.parametrization == "input":
        met, note = goal_met(r.path)
        ok = ok and met
        parts.append("input space: " + note)
    return ok, "; ".join(parts)


def crosses_straight_pose(profile: str, a: float, b: float, center: float = 0.0) -> bool:
    """Whether a task's α range [rad] holds the straight pose α = 0 strictly inside: a quintic from
    a to b of opposite signs, or a sine ``center ± |a|`` about it."""
    lo, hi = (min(a, b), max(a, b)) if profile == "quintic" else (center - abs(a), center + abs(a))
    return lo < 0.0 < hi


def auto_task(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray, profile: str, a: float,
              b: float, duration: float, center: float = 0.0, cfg: RefineConfig | None = None,
              input_cfg=None, quiet: bool = True) -> TaskResult:
    """Gradient planning with the parametrization picked per task (``dejax plan``'s default,
    ``--parametrization auto``).

    A task whose α range holds the straight pose (``crosses_straight_pose``) is planned in input
    space (``input_task``): there every task-space chart's zero dynamics are unstable for
    every u in U, and no band or paper plan crosses it inside U (``docs/algorithms.md``, "Crossing the middle").
    Any other task is refined in the band parametrization (``refine_task``); if that plan does not
    ``succeeded``, the task is planned in input space as well, and that result is returned if it
    succeeds, else the band one. ``wall_time_s`` then counts both.

    Args:
        p, ws_q, ws_u, ws_stable, profile, a, b, duration, center: as ``refine_task`` (rad, Hz, s).
        cfg: band refinement settings (default ``config_for`` the task).
        input_cfg: input-space settings (default ``default_config`` for the task).
        quiet: no progress bars.

    Returns:
        A ``TaskResult`` whose ``parametrization`` says which planner made it (``"band"``
        or ``"input"``).
    """

    task = (profile, a, b, duration, center)
    cfg = cfg if cfg is not None else batch_config([task])
    input_cfg = input_cfg if input_cfg is not None else input_config(task)

    def in_input_space():
        return input_task(p, ws_q, ws_u, ws_stable, *task, input_cfg, quiet=quiet)

    if crosses_straight_pose(profile, a, b, center):
        return in_input_space()
    band = refine_task(p, ws_q, ws_u, ws_stable, *task, cfg, quiet=quiet)
    return band if succeeded(band, task, cfg.track_tol) else _fallback(band, in_input_space(), task, cfg.track_tol)


def input_config(task: tuple, **overrides):
    """``default_config`` for ``task = (profile, a, b, duration, center)``, with ``overrides``
    replacing its fields."""

    profile, a, _, duration, _ = task
    return default_config(profile, a if profile == "sine" else 0.0, duration)._replace(**overrides)


def _fallback(band: TaskResult, other: TaskResult, task: tuple, track_tol: float) -> TaskResult:
    """After a band result that did not ``succeeded``: the input-space result ``other`` if it succeeds, else
    ``band``, with ``wall_time_s`` counting both."""
    chosen = other if succeeded(other, task, track_tol) else band
    return chosen._replace(wall_time_s=band.wall_time_s + other.wall_time_s)


def max_iter_override(max_iter: int | None) -> dict:
    """``{"max_iter": max_iter}``, or no override (``{}``) for None: a ``--max-iter`` for either planner's config."""
    return {} if max_iter is None else {"max_iter": max_iter}


def auto_batch(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray, tasks: list[tuple],
               cfg: RefineConfig | None = None, max_iter: int | None = None,
               quiet: bool = True) -> list[TaskResult]:
    """``auto_task`` for many tasks (``dejax plan --batch``), with the band tasks refined together.

    Every task not across the straight pose is band-refined in one ``band_batch`` (vmapped, jitted
    steps); the ones across it, and the band tasks that do not ``succeeded``, are then planned in
    input space as ``auto_task`` does (``default_config``), those of one kind, config and
    step count together (``input_batch``).

    Args:
        p, ws_q, ws_u, ws_stable: as ``auto_task``.
        tasks: ``(profile, a, b, duration, center)`` per task, as ``auto_task``'s arguments (rad, Hz, s).
        cfg: band refinement settings (default ``batch_config`` of the band tasks).
        max_iter: replaces ``max_iter`` in the default settings of both planners.
        quiet: no progress bars.

    Returns:
        One ``TaskResult`` per task. A band result's ``wall_time_s`` is the whole batch's
        refinement; an input-space result's is that of the input-space batches it ran in (a
        fallback's adds the band batch's).

    Raises:
        PlanningError: ``task i: …`` for a task that cannot be set up (checked for every
            task before anything is refined).
    """
    iters = max_iter_override(max_iter)
    specs = task_specs(p, ws_q, ws_u, ws_stable, tasks)
    cross = [crosses_straight_pose(t[0], t[1], t[2], t[4]) for t in tasks]
    band_idx = [i for i, c in enumerate(cross) if not c]
    cfg = cfg if cfg is not None else batch_config([tasks[i] for i in band_idx] or tasks, **iters)
    results: list = [None] * len(tasks)
    if band_idx:
        for i, r in zip(band_idx, band_batch(p, [specs[i] for i in band_idx], cfg, quiet)):
            results[i] = r
    need = [i for i, c in enumerate(cross) if c or not succeeded(results[i], tasks[i], cfg.track_tol)]
    if need:

        others = input_batch(p, ws_q, ws_u, ws_stable, [tasks[i] for i in need],
                                      [input_config(tasks[i], **iters) for i in need], quiet=quiet, numbers=need)
        for i, other in zip(need, others):
            results[i] = other if cross[i] else _fallback(results[i], other, tasks[i], cfg.track_tol)
    return results
