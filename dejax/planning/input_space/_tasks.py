"""Input-space tasks from workspace requests, planned, checked and tracked."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ... import model, simulate
from ..._optimise.exported import exported
from ...model import Array, Params
from .._common import PlanningError, each_task
from .._endpoints import equilibrium_at
from .._retry import NO_HUMP
from .._tasks import TaskResult, track
from .._zero_dynamics import Feasibility, Plan, feasibility, plan_from_samples
from ._homotopy import pose_steps
from ._library import BASIN_CHECK, SINE_CHECK, SINE_GAIN, continuation_config, in_basin, library_config, warm_start
from ._objective import end_error, end_tolerance
from ._optimise import (
    PROGRAMS,
    SINE_PLAN_SHARE,
    InputSpaceResult,
    _steps,
    optimise_batch,
    program_config,
    refit,
    restarts,
)
from ._parametrization import (
    REST_TO_REST,
    TRACK_SINE,
    InputSpaceConfig,
    Task,
    alpha_reference,
    make_task,
    rollout,
    sine_task,
)


def plan(p: Params, task: Task, theta: Array, cfg: InputSpaceConfig = InputSpaceConfig(),
         dt: float = simulate.DEFAULT_DT) -> Plan:
    """The plan of an input profile: the rollout at step dt, with q̈ from eq. (1) and u by inverse dynamics."""
    return _verified(p, task, theta, cfg, dt)[0]


def _verified(p: Params, task: Task, theta: Array, cfg: InputSpaceConfig, dt: float) -> tuple[Plan, Feasibility]:
    """``plan`` and its feasibility report, in one program per (config, step count), kept between
    runs (``dejax._optimise.exported``)."""
    steps, cfg = _steps(float(task.duration), dt), program_config(cfg)

    def build():
        def planned(p, task, theta):
            r = rollout(p, task, theta, cfg, steps)
            qdd = jax.vmap(lambda q, qd, u: model.forward_dynamics(p, q, qd, u))(r.q, r.qd, r.u)
            pl = plan_from_samples(p, r.t, r.q, r.qd, qdd)
            return pl, feasibility(p, pl)
        return exported(planned, name="input_space.plan", static=(cfg, steps))

    return PROGRAMS.get(("plan", cfg, steps), build)(p, task, jnp.asarray(theta, float))


def plan_record(task: dict, theta, config: dict) -> tuple[Task, np.ndarray, InputSpaceConfig]:
    """An input-space plan from its JSON-able parts, as a trajectory file stores them.

    Args:
        task: the ``Task`` fields as lists of numbers (``kind`` an integer).
        theta: the coefficients, f64[2, K].
        config: the ``InputSpaceConfig`` fields (tuples as lists).

    Returns:
        ``(task, θ, config)``, ready for ``plan``.
    """
    t = Task(**{k: jnp.asarray(v, float) for k, v in task.items()})
    cfg = {k: (tuple(v) if isinstance(v, list) else v) for k, v in config.items()}
    return t._replace(kind=jnp.asarray(int(task["kind"]))), np.asarray(theta, float), InputSpaceConfig(**cfg)


FIRST_GUESS = "first guess"
"""``InputPath.guess`` of a plan optimised from ``initial_theta`` (with its restarts)."""


class InputPath(NamedTuple):
    """What the ``input`` parametrization stores as its path: the coefficients, the task and
    how close the plan came to its goal: ``end_error`` (f64[6]) and, for a sine, ``track_deg``, the
    largest ``|α − α_ref|`` [deg] (NaN rest to rest); ``guess`` says where the optimisation that
    succeeded started: ``FIRST_GUESS``, the library entry's ``Guess.label``, or that label followed by
    ``"; pose continuation in K steps"`` (the last step, the task itself, started from step K − 1's θ)."""

    theta: np.ndarray
    task: Task
    config: InputSpaceConfig
    end_error: np.ndarray
    track_deg: float
    guess: str = FIRST_GUESS


def arrived(end_err: Array, cfg: InputSpaceConfig) -> bool:
    """The plan ends at q_end at rest: ``|end_error| ≤ end_tolerance(cfg)`` elementwise."""
    return bool(np.all(np.abs(np.asarray(end_err)) <= np.asarray(end_tolerance(cfg))))


def goal_met(path: InputPath) -> tuple[bool, str]:
    """Whether an input-space plan reached its goal, and a one-line note saying which goal."""
    if int(path.task.kind) == TRACK_SINE:
        ok = path.track_deg <= path.config.track_tol_deg
        return ok, (f"alpha within {path.config.track_tol_deg:g} deg of the sine: {ok} "
                    f"(max |alpha - alpha_ref| = {path.track_deg:.3f} deg)")
    ok = arrived(path.end_error, path.config)
    return ok, f"arrives at q_end at rest: {ok}"


def task_of(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray, profile: str, a: float,
            b: float, duration: float, center: float = 0.0) -> Task:
    """The input-space ``Task`` of a workspace move (arguments as ``input_task``).

    Raises:
        PlanningError: for a bad profile, duration or frequency, or ends outside the workspace.
    """
    if profile == "quintic":
        return make_task(p, equilibrium_at(p, ws_q, ws_stable, a), equilibrium_at(p, ws_q, ws_stable, b),
                         duration)
    if profile == "sine":
        return sine_task(p, ws_q, ws_u, ws_stable, a, b, center, duration)
    raise PlanningError(f"unknown profile {profile!r}; allowed: quintic, sine")


def input_task(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray, profile: str, a: float,
               b: float, duration: float, center: float = 0.0, cfg: InputSpaceConfig = InputSpaceConfig(),
               dt: float = simulate.DEFAULT_DT, quiet: bool = True, library: tuple | None = None) -> TaskResult:
    """Plan a move in input space, then track it with PFL.

    Args:
        p: model parameters.
        ws_q, ws_u, ws_stable: the workspace's equilibria, inputs and stability flags.
        profile: ``"quintic"``: rest to rest between the equilibria at α = a and α = b [rad]
            (``equilibrium_at``); ``"sine"``: follow α = center + a·sin(2π·b·t) (a [rad],
            b [Hz], center [rad]) from the band parametrization's start (``sine_task``).
        duration: T [s].
        cfg: settings; a rest-to-rest task that fails with them is restarted (``restarts``).
        dt: step of the final plan and closed loop [s].
        quiet: no progress bar.
        library: solved crossings to start a task from (``warm_start``): None = the
            shipped library, ``()`` = none (every task from the first guess), or a user's own
            (``read_library``).

    Returns:
        A ``TaskResult`` with ``parametrization = "input"``; ``path`` is an ``InputPath``
        whose config is the one that succeeded (else ``cfg``), ``history`` that run's, and
        ``iterations`` and ``wall_time_s`` the totals over the runs.

    Raises:
        PlanningError: for a bad profile, duration or frequency, or ends outside the workspace.
    """
    task = task_of(p, ws_q, ws_u, ws_stable, profile, a, b, duration, center)
    return _solve(p, [task], [cfg], dt, quiet, library)[0]


def input_batch(p: Params, ws_q: np.ndarray, ws_u: np.ndarray, ws_stable: np.ndarray, tasks: list[tuple],
                cfgs: list[InputSpaceConfig], dt: float = simulate.DEFAULT_DT, quiet: bool = True,
                numbers: list[int] | None = None, library: tuple | None = None) -> list[TaskResult]:
    """``input_task`` for many tasks: the tasks of one kind, config and step count are optimised together
    (``optimise_batch``), restarts included; the pose continuations (``pose_steps``) of tasks whose
    library try failed run one task after another.

    Args:
        p, ws_q, ws_u, ws_stable, dt, quiet, library: as ``input_task``.
        tasks: ``(profile, a, b, duration, center)`` per task, as ``input_task``'s arguments.
        cfgs: the settings of each task.
        numbers: each task's number in error messages (default 0, 1, …; a caller planning part of
            its batch here passes the tasks' places in the whole batch).

    Returns:
        One ``TaskResult`` per task, as ``input_task``'s; ``wall_time_s`` is that of the
        batches the task ran in.

    Raises:
        PlanningError: ``task i: …`` for a task that cannot be set up (checked for every
            task before anything runs).
    """
    built = each_task(lambda *task: task_of(p, ws_q, ws_u, ws_stable, *task), tasks, numbers)
    return _solve(p, built, list(cfgs), dt, quiet, library)


END_ROOM = 0.02
"""How far [fraction of û] ``room_for_ends`` keeps the cap above the end poses' largest static input."""


def room_for_ends(p: Params, task: Task, cfg: InputSpaceConfig) -> InputSpaceConfig:
    """``cfg`` with its cap ``u_frac`` raised, where needed, to ``END_ROOM`` above the largest static
    input of the task's start and end poses, at most to û itself (``u_frac = 1``): a cap below what
    an end pose needs to be held makes the task impossible, and one barely above it leaves the
    planner no room to bring the robot to rest there, whatever headroom either buys elsewhere."""
    need = float(np.max(np.concatenate([np.asarray(task.u_start), np.asarray(task.u_end)]))) / float(p.u_max)
    cap = max(cfg.u_frac, min(need + END_ROOM, 1.0))
    return cfg if cap == cfg.u_frac else cfg._replace(u_frac=cap)


def _solve(p: Params, tasks: list[Task], cfgs: list[InputSpaceConfig], dt: float,
           quiet: bool, library: tuple | None = None) -> list[TaskResult]:
    """Optimise the tasks in groups of one (kind, config, step count), each group through its restart
    chain, then re-plan each at dt and track it. Each config first gets ``room_for_ends``; a task
    near a solved crossing of the shipped library (``warm_start``) is first tried from it
    (``library_config``), and goes on to the chain only if that try fails (a sine: ends farther
    than ``SINE_PLAN_SHARE`` of its tolerance from the sine, as in the chain); a failed rest-to-rest
    try whose loss has fallen by ``BASIN_DROP`` (checked every ``BASIN_CHECK`` steps) is continued at
    once (``continuation_config``), and one that still fails is walked from the entry's end poses to
    the task's (``pose_steps``) before the chain."""
    cfgs = [room_for_ends(p, t, c) for t, c in zip(tasks, cfgs)]
    groups: dict = {}
    for i, (t, c) in enumerate(zip(tasks, cfgs)):
        groups.setdefault((int(t.kind), c, _steps(float(t.duration), c.dt)), []).append(i)
    chosen: list = [None] * len(tasks)
    labels = [FIRST_GUESS] * len(tasks)
    iterations, wall = np.zeros(len(tasks), int), np.zeros(len(tasks))

    def run(ks: list[int], c: InputSpaceConfig, theta0, stand_ins: list[Task] | None = None) -> list[InputSpaceResult]:
        """Optimise the tasks ks with c (or, on their behalf, ``stand_ins``: a pose continuation's
        steps), adding to their totals of steps and time."""
        out = optimise_batch(p, [tasks[i] for i in ks] if stand_ins is None else stand_ins, c, theta0, quiet=quiet)
        for i, r in zip(ks, out):
            iterations[i], wall[i] = iterations[i] + r.iterations, wall[i] + r.wall_time_s
        return out

    def try_entry(ks: list[int], c: InputSpaceConfig, guesses: dict) -> dict:
        """The tries of the tasks ks from their library guesses with c: ``{i: (result, config)}``, LM
        from the start in chunks up to ``c.max_iter``. Rest to rest, chunks of ``BASIN_CHECK`` steps: a
        task that has not arrived but whose loss has fallen by ``BASIN_DROP`` over its chunks so far is
        continued along the basin's valley (``continuation_config``) from its last iterate at once. A
        sine, chunks of ``SINE_CHECK`` steps: one whose chunk brought it less than ``SINE_GAIN``
        nearer the sine while within ``SINE_PLAN_SHARE`` of its tolerance ends there (``_sine_flat``).
        A task whose LM stalled (stopped short of its chunk) is not run again. A try's result holds the
        history of all its chunks; a continuation's, its own."""
        theta0 = np.stack([guesses[i].theta for i in ks])
        if c.adam_iter > 0:
            return {i: (r, c) for i, r in zip(ks, run(ks, c, theta0))}
        rest_to_rest = int(tasks[ks[0]].kind) == REST_TO_REST
        theta, hists = dict(zip(ks, theta0)), {i: [] for i in ks}
        more, out, active, done = continuation_config(c), {}, list(ks), 0
        while active:
            n = min(BASIN_CHECK if rest_to_rest else SINE_CHECK, max(c.max_iter - done, 0))
            deeper, stalled = [], []
            for i, r in zip(active, run(active, c._replace(max_iter=n), np.stack([theta[i] for i in active]))):
                hists[i].append(r.history)  # a later chunk's first record re-evaluates its start: left out
                whole = {k: np.concatenate([np.asarray(h[k], float)[(j > 0):] for j, h in enumerate(hists[i])])
                         for k in r.history}
                out[i], theta[i] = (r._replace(history=whole), c), np.asarray(r.theta)
                if rest_to_rest and not r.success and in_basin(whole["loss"]):
                    deeper.append(i)
                elif not r.success and (r.iterations < n or (not rest_to_rest and _sine_flat(tasks[i], r, c))):
                    stalled.append(i)
            active = [i for i in active if not out[i][0].success and i not in deeper and i not in stalled]
            done += n
            if deeper:
                out.update({i: (r, more) for i, r in zip(deeper, run(deeper, more, np.stack([theta[i] for i in deeper])))})
            if done >= c.max_iter:
                break
        return out

    def walk(i: int, guess, cfg: InputSpaceConfig) -> tuple | None:
        """The pose continuation of task i from its guess's entry (``pose_steps``), each step LM from the
        last one's θ with the step's ``room_for_ends``: ``((result, config), label)`` of its last step
        (task i itself), or None when it is not needed, not possible, or a step fails."""
        steps, theta = pose_steps(p, tasks[i], guess), guess.theta
        if not steps:
            return None
        for step in steps:
            c = library_config(room_for_ends(p, step, cfg), guess.entry)
            r = run([i], c, theta[None], [step])[0]
            if not r.success:
                return None
            theta = np.asarray(r.theta)
        return (r, c), f"{guess.label}; pose continuation in {len(steps)} steps"

    for (_, cfg, _), members in groups.items():
        attempts = restarts(tasks[members[0]], cfg)
        guesses = {i: g for i in members if (g := warm_start(tasks[i], cfg, library)) is not None}
        def try_key(i):  # the tries run together: one config and one step count at the try's own loss step
            return guesses[i].config, _steps(float(tasks[i].duration), guesses[i].config.dt)

        for key in dict.fromkeys(try_key(i) for i in guesses):  # first, LM from the nearest entry
            c, ks = key[0], [i for i in guesses if try_key(i) == key]
            out = try_entry(ks, c, guesses)
            for i, (r, ci) in out.items():
                if r.success or _sine_close_enough(tasks[i], r, ci):
                    chosen[i], labels[i] = (r, ci), guesses[i].label
        for i in [i for i in guesses if chosen[i] is None]:  # pose_steps is empty for a sine
            walked = walk(i, guesses[i], cfg)
            if walked is not None:
                chosen[i], labels[i] = walked
        pending = [i for i in members if chosen[i] is None]
        final: list[dict] = []  # per try: task → its final θ
        for n, (c, warm) in enumerate(attempts):
            if not pending:
                break
            theta0 = None if warm is None else np.stack([refit(final[warm][i], attempts[warm].config, c)
                                                         for i in pending])
            out = run(pending, c, theta0)
            final.append({i: r.theta for i, r in zip(pending, out)})
            for i, r in zip(pending, out):
                if n == 0 or r.success or _closer_to_sine(tasks[i], r, chosen[i][0]):
                    chosen[i] = (r, c)
            pending = [i for i, r in zip(pending, out) if not (r.success or _sine_close_enough(tasks[i], r, c))]
    return [_input_result(p, t, res, c, int(n), float(w), dt, g)
            for t, (res, c), n, w, g in zip(tasks, chosen, iterations, wall, labels)]


def _sine_track_deg(res: InputSpaceResult) -> float:
    """A result's smallest max ``|α − α_ref|`` over its evaluated iterates [deg] (that of the iterate a
    sine returns when it misses ``track_stop``); infinite when none was recorded."""
    track = np.asarray(res.history.get("track_deg", []), float)
    return float(np.nanmin(track)) if np.isfinite(track).any() else float("inf")


def _sine_close_enough(task: Task, res: InputSpaceResult, cfg: InputSpaceConfig) -> bool:
    """A sine whose optimisation stopped short of ``track_stop`` but whose result (its iterate closest
    to the sine) uses at most ``SINE_PLAN_SHARE`` of its tolerance: it needs no restart."""
    return int(task.kind) == TRACK_SINE and _sine_track_deg(res) <= SINE_PLAN_SHARE * cfg.track_tol_deg


def _sine_flat(task: Task, res: InputSpaceResult, cfg: InputSpaceConfig) -> bool:
    """A sine's chunk of steps (``res``, its history from the chunk's start) that brought its closest max
    ``|α − α_ref|`` no nearer the sine than at the chunk's start (the next chunk, from the same
    iterate with the same damping, would repeat it), or less than ``SINE_GAIN`` nearer while ending
    ``_sine_close_enough``."""
    track = np.asarray(res.history.get("track_deg", []), float)
    if track.size == 0 or not np.isfinite(track[0]):
        return False
    best = _sine_track_deg(res)
    return best >= track[0] or (_sine_close_enough(task, res, cfg) and best > (1.0 - SINE_GAIN) * track[0])


def _closer_to_sine(task: Task, res: InputSpaceResult, than: InputSpaceResult) -> bool:
    """A sine's restart result lies closer to the sine than the result it would replace."""
    return int(task.kind) == TRACK_SINE and _sine_track_deg(res) < _sine_track_deg(than)


def _input_result(p: Params, task: Task, res: InputSpaceResult, cfg: InputSpaceConfig, iterations: int,
                  wall_s: float, dt: float, guess: str = FIRST_GUESS) -> TaskResult:
    """The ``TaskResult`` of an optimised task: re-planned at dt, checked and tracked."""
    pl, rep = _verified(p, task, res.theta, cfg, dt)
    cl, emax, erms, u_ok = track(p, pl, dt)
    end = np.asarray(end_error(task, pl.q[-1], pl.qd[-1]))
    track_deg = (float(np.degrees(np.abs(np.asarray(pl.q[:, 2] - alpha_reference(task, pl.t))).max()))
                 if int(task.kind) == TRACK_SINE else float("nan"))
    return TaskResult(pl, rep, NO_HUMP, iterations, wall_s, "input",
                               InputPath(res.theta, task, cfg, end, track_deg, guess), cl, emax, erms, u_ok, res.history)
