"""The planning requests a user makes (``Quintic``, ``Sine``), ``plan``, ``plan_batch`` and ``PlanResult``."""

from __future__ import annotations

import dataclasses
import math
import os
from typing import NamedTuple, Sequence, Union

import numpy as np

from .. import _limits
from ..control import Gains
from ..model import Params
from ..simulate import Rollout
from ..workspace import Workspace, WorkspaceError, check_workspace
from ._common import PlanningError
from ._dispatch import auto_batch, auto_task, input_config, max_iter_override, verdict
from ._retry import run_task
from ._endpoints import ALPHA_TOL_DEG
from ._tasks import PARAMETRIZATIONS, TaskResult
from ._zero_dynamics import Plan
from .input_space import input_task
from .refinement import band_batch, batch_config, refine_task, task_specs

METHODS = ("gradient", "random")
"""``gradient``: optax / Levenberg–Marquardt refinement through differentiable closed-loop rollouts;
``random``: the paper's random hump retry."""

PLANNERS = ("auto",) + PARAMETRIZATIONS + ("input",)
"""What ``plan``'s ``parametrization`` accepts: ``auto`` picks per task (``docs/algorithms.md``)."""


@dataclasses.dataclass(frozen=True)
class Quintic:
    """A rest-to-rest move: α from ``alpha_start_deg`` to ``alpha_end_deg`` in ``duration_s``.

    Attributes:
        alpha_start_deg, alpha_end_deg: start and end angles [deg].
        duration_s: duration T [s], > 0.

    Raises:
        PlanningError: a value that is not a finite number, or a duration ≤ 0.
    """

    alpha_start_deg: float
    alpha_end_deg: float
    duration_s: float

    def __post_init__(self):
        _limits.check_quintic(self.alpha_start_deg, self.alpha_end_deg, self.duration_s, PlanningError)

    profile = "quintic"

    @property
    def label(self) -> str:
        """``"alpha A -> B deg rest to rest T=…"``: the request, not the profile a planner may follow."""
        return f"alpha {self.alpha_start_deg:g} -> {self.alpha_end_deg:g} deg rest to rest T={self.duration_s:g}"

    def arguments(self) -> tuple:
        """The planners' task tuple ``(profile, α_start, α_end, T, 0)`` [rad, rad, s, rad]."""
        return ("quintic", math.radians(self.alpha_start_deg), math.radians(self.alpha_end_deg),
                float(self.duration_s), 0.0)

    def alpha_span_deg(self) -> tuple[float, float]:
        return tuple(sorted((self.alpha_start_deg, self.alpha_end_deg)))

    def to_dict(self) -> dict:
        """The task as a batch file entry (``docs/files.md``)."""
        return {"profile": "quintic", "alpha_start_deg": self.alpha_start_deg,
                "alpha_end_deg": self.alpha_end_deg, "duration_s": self.duration_s}


@dataclasses.dataclass(frozen=True)
class Sine:
    """A swing: ``α(t) = center + amplitude_deg · sin(2π · frequency_hz · t)`` for ``duration_s``.

    Attributes:
        amplitude_deg: amplitude A [deg] (its sign sets the first direction).
        frequency_hz: frequency f [Hz], > 0.
        duration_s: duration T [s], > 0.
        center: centre C [deg].

    Raises:
        PlanningError: a value that is not a finite number, or a frequency or duration ≤ 0.
    """

    amplitude_deg: float
    frequency_hz: float
    duration_s: float
    center: float = 0.0

    def __post_init__(self):
        _limits.check_sine(self.amplitude_deg, self.frequency_hz, self.duration_s, self.center,
                           PlanningError)

    profile = "sine"

    @property
    def label(self) -> str:
        """``"alpha sine A deg F Hz c=C T=…"``."""
        return f"alpha sine {self.amplitude_deg:g} deg {self.frequency_hz:g} Hz c={self.center:g} T={self.duration_s:g}"

    def arguments(self) -> tuple:
        """The planners' task tuple ``(profile, A, f, T, C)`` [rad, Hz, s, rad]."""
        return ("sine", math.radians(self.amplitude_deg), float(self.frequency_hz), float(self.duration_s),
                math.radians(self.center))

    def alpha_span_deg(self) -> tuple[float, float]:
        return (self.center - abs(self.amplitude_deg), self.center + abs(self.amplitude_deg))

    def to_dict(self) -> dict:
        """The task as a batch file entry (``docs/files.md``)."""
        return {"profile": "sine", "amp_deg": self.amplitude_deg, "freq_hz": self.frequency_hz,
                "center_deg": self.center, "duration_s": self.duration_s}


Task = Union[Quintic, Sine]


def task_from_dict(d: dict) -> Task:
    """A ``Quintic`` or ``Sine`` from a batch file entry (``Quintic.to_dict``, ``Sine.to_dict``).

    Raises:
        PlanningError: a missing or unknown key, or a bad value.
    """
    keys = {"quintic": ("alpha_start_deg", "alpha_end_deg", "duration_s"),
            "sine": ("amp_deg", "freq_hz", "center_deg", "duration_s")}
    if not isinstance(d, dict) or d.get("profile") not in keys:
        raise PlanningError("'profile' must be 'quintic' or 'sine'")
    need = keys[d["profile"]]
    extra = set(d) - set(need) - {"profile"}
    if extra:
        raise PlanningError(f"unknown key(s) {sorted(extra)}; allowed: {list(need)}")
    missing = [k for k in need if k not in d]
    if missing:
        raise PlanningError(f"missing key(s) {missing}")
    if d["profile"] == "quintic":
        return Quintic(d["alpha_start_deg"], d["alpha_end_deg"], d["duration_s"])
    return Sine(d["amp_deg"], d["freq_hz"], d["duration_s"], d["center_deg"])


class PlanResult(NamedTuple):
    """A planned and tracked task, with its verdict.

    Attributes:
        task: the request (``Quintic`` or ``Sine``).
        params: the robot it was planned for.
        success: the task's goal is met: u in U along the plan, the PFL closed loop within the
            tracking tolerance with its input in U, and the planner's goal (``goal``).
        feasible: u in U at every sample of the plan.
        goal: one line: the goal and how close the plan came to it.
        planner: which parametrization made the plan: ``band``, ``paper`` or ``input``.
        method: ``gradient`` or ``random``.
        plan: the planned trajectory (``t``, ``q``, ``qd``, ``qdd``, ``u``, ``z``, ``ref``).
        closed_loop: the PFL rollout on the plan (``simulate.Rollout``).
        tracking_max: max ``|q − q_planned|`` over the closed loop [m and rad mixed].
        iterations: planner iterations used.
        wall_time_s: planning wall time [s].
        details: the planners' full record (``planning.TaskResult``: path, history, report).
        seed: the random retry's seed.
        requested: the parametrization asked for (``auto`` or one planner).
    """

    task: Task
    params: Params
    success: bool
    feasible: bool
    goal: str
    planner: str
    method: str
    plan: Plan
    closed_loop: Rollout
    tracking_max: float
    iterations: int
    wall_time_s: float
    details: TaskResult
    seed: int = 0
    requested: str = "auto"

    @property
    def history(self):
        """The refinement's loss history (``{"loss": …, "violation": …}``), or None."""
        return self.details.history

    @property
    def stepped(self) -> bool:
        """The gradient planner took steps: its history holds more than the first evaluation (a plan
        accepted as it was planned, or a library entry that needed no step, has no history to show)."""
        h = self.history
        return h is not None and len(h.get("loss", ())) > 1

    def task_record(self) -> dict:
        """The task as a trajectory file stores it (its ``task`` attribute; angles in degrees)."""
        t = self.task
        a, b = ((t.alpha_start_deg, t.alpha_end_deg) if isinstance(t, Quintic)
                else (t.amplitude_deg, t.frequency_hz))
        return {"profile": t.profile, "a": a, "b": b, "center_deg": t.center if isinstance(t, Sine) else 0.0,
                "duration_s": t.duration_s, "seed": self.seed, "parametrization": self.requested}

    def save(self, path: str | os.PathLike, *, controller=None, inputs=()) -> None:
        """Write the trajectory file (``docs/files.md``), atomically.

        Args:
            path: the HDF5 file.
            controller: a ``control.GainSchedule`` to export as ``/controller`` (e.g.
                ``robustness.design_for_task``), for a lab to run on its own hardware.
            inputs: files the caller read, which ``path`` must not be.
        """
        from ..io import write_trajectory  # the I/O layer, imported only when asked to write

        write_trajectory(path, self.params, self.details, self.method, Gains().to_dict(),
                         extra={"task": self.task_record()}, attrs={"success": bool(self.success), "goal": self.goal},
                         inputs=inputs, controller=controller)


def _check_reachable(workspace: Workspace, task: Task) -> None:
    lo, hi = workspace.alpha_range_deg()
    names = ("alpha start", "alpha end") if isinstance(task, Quintic) else ("center - amp", "center + amp")
    values = ((task.alpha_start_deg, task.alpha_end_deg) if isinstance(task, Quintic) else task.alpha_span_deg())
    for name, val in zip(names, values):
        if not (lo - ALPHA_TOL_DEG <= val <= hi + ALPHA_TOL_DEG):
            raise PlanningError(f"{name} = {val:.3f} deg is outside the workspace's range {lo:.2f} .. {hi:.2f} deg")


def _check(params: Params, workspace: Workspace, tasks: Sequence[Task], numbered: bool = False) -> None:
    if not isinstance(workspace, Workspace):
        raise PlanningError(f"workspace must be a dejax.Workspace, got {type(workspace).__name__}")
    try:
        check_workspace(workspace, params)
    except WorkspaceError as exc:
        raise PlanningError(str(exc)) from None
    for i, task in enumerate(tasks):
        if not isinstance(task, (Quintic, Sine)):
            raise PlanningError(f"task {i}: must be a dejax.Quintic or dejax.Sine, got {type(task).__name__}")
        try:
            _check_reachable(workspace, task)
        except PlanningError as exc:
            raise PlanningError(f"task {i}: {exc}" if numbered else str(exc)) from None


def _result(task: Task, params: Params, r: TaskResult, method: str, seed: int, requested: str) -> PlanResult:
    ok, note = verdict(r, task.arguments())
    return PlanResult(task, params, ok, bool(r.report.feasible), note, r.parametrization, method, r.plan,
                      r.closed_loop, float(r.tracking_max), int(r.iterations), float(r.wall_time_s), r, seed,
                      requested)


def plan(params: Params, workspace: Workspace, task: Task, *, method: str = "gradient",
         parametrization: str = "auto", max_iter: int | None = None, seed: int = 0,
         quiet: bool = True) -> PlanResult:
    """Algorithm 2: plan a task inside U, then track it with the PFL controller.

    Args:
        params: the robot.
        workspace: its equilibria (``compute_workspace`` or ``load_workspace``), for these ``params``.
        task: a ``Quintic`` or a ``Sine``.
        method: ``gradient`` (default) or ``random`` (the paper's hump retry).
        parametrization: ``auto`` (default: input space for a task whose α range holds the straight
            pose, else the band refinement with an input-space fallback), ``band``, ``paper``
            (``method="random"`` only) or ``input`` (``method="gradient"`` only).
        max_iter: iterations of the planner that runs (default: that planner's own).
        seed: the random retry's seed.
        quiet: no progress bars on stderr.

    Returns:
        A ``PlanResult``.

    Raises:
        PlanningError: a workspace for other parameters, a shard, an empty workspace, a task outside
            the workspace's α range, or an option that does not fit the method.
    """
    from .._cache import enable_cache

    enable_cache()
    if method not in METHODS:
        raise PlanningError(f"unknown method {method!r}; allowed: {', '.join(METHODS)}")
    if parametrization not in PLANNERS:
        raise PlanningError(f"unknown parametrization {parametrization!r}; allowed: {', '.join(PLANNERS)}")
    if max_iter is not None and (isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer))
                                 or max_iter < 0):
        raise PlanningError(f"max_iter={max_iter!r} must be an integer >= 0")
    _check(params, workspace, [task])
    _limits.check_max_iter(max_iter, PlanningError)
    _limits.check_seed(seed, PlanningError)
    _limits.check_plan_memory([task.duration_s], PlanningError)
    _limits.check_resolved(np.degrees(workspace.q[:, 2]), task.alpha_span_deg(), ALPHA_TOL_DEG, PlanningError)
    requested = parametrization
    if parametrization == "auto" and method == "random":
        parametrization = "band"  # the retry has no input-space variant
    if parametrization == "input" and method != "gradient":
        raise PlanningError("the input parametrization tunes the inputs by gradient descent; use it with "
                            "method 'gradient'")
    if method == "gradient" and parametrization == "paper":
        raise PlanningError("the gradient method refines the band parametrization; use method 'random' with "
                            "the paper parametrization")
    args = (params, workspace.q, workspace.u, workspace.stable, *task.arguments())
    if method == "gradient":
        iters = max_iter_override(max_iter)
        band_cfg, in_cfg = batch_config([task.arguments()], **iters), input_config(task.arguments(), **iters)
        if parametrization == "auto":
            r = auto_task(*args, band_cfg, in_cfg, quiet=quiet)
        elif parametrization == "input":
            r = input_task(*args, in_cfg, quiet=quiet)
        else:
            r = refine_task(*args, band_cfg, quiet=quiet)
    else:
        r = run_task(*args, max_iter=50 if max_iter is None else max_iter, seed=seed,
                     parametrization=parametrization)
    return _result(task, params, r, method, seed, requested)


def plan_batch(params: Params, workspace: Workspace, tasks: Sequence[Task], *, parametrization: str = "auto",
               max_iter: int | None = None, quiet: bool = True) -> list[PlanResult]:
    """Plan many tasks by gradient: the band tasks refined together in vmapped calls.

    Args:
        params, workspace: as ``plan``.
        tasks: ``Quintic`` and ``Sine`` requests.
        parametrization: ``auto`` (default: crossings and band failures in input space, batched
            too) or ``band``.
        max_iter: iterations of each planner (default: their own).
        quiet: no progress bars.

    Returns:
        One ``PlanResult`` per task, in order.

    Raises:
        PlanningError: as ``plan``, as ``task i: …`` for the first task that cannot be set up.
    """
    from .._cache import enable_cache

    enable_cache()
    tasks = list(tasks)
    if not tasks:
        raise PlanningError("no tasks given")
    if parametrization not in ("auto", "band"):
        raise PlanningError(f"plan_batch plans with parametrization 'auto' or 'band', not {parametrization!r}")
    _check(params, workspace, tasks, numbered=True)
    _limits.check_max_iter(max_iter, PlanningError)
    _limits.check_plan_memory([t.duration_s for t in tasks], PlanningError)
    for i, t in enumerate(tasks):
        _limits.check_resolved(np.degrees(workspace.q[:, 2]), t.alpha_span_deg(), ALPHA_TOL_DEG, PlanningError,
                               f"task {i}: ")
    rows = [t.arguments() for t in tasks]
    wsa = (workspace.q, workspace.u, workspace.stable)
    if parametrization == "auto":
        results = auto_batch(params, *wsa, rows, max_iter=max_iter, quiet=quiet)
    else:
        results = band_batch(params, task_specs(params, *wsa, rows),
                             batch_config(rows, **max_iter_override(max_iter)), quiet)
    return [_result(t, params, r, "gradient", 0, parametrization) for t, r in zip(tasks, results)]
