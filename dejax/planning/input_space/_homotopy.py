"""Continuation in the end poses: from a library entry's ends to a task's, along the equilibrium surface.

A try from the nearest library entry starts from a plan that brings the robot from the entry's start
pose to the entry's end pose. A task whose end poses are held by very different static inputs (the
fixed-α slice of the equilibrium surface holds many poses, and the workspace's nearest one decides
which is the task's) lies outside that plan's basin even when its angles are close. The pose
continuation walks the ends from the entry's to the task's in steps small in the static inputs
(about ``HOMOTOPY_DU``), each an equilibrium on the slice of its interpolated angle, and plans each step by
Levenberg–Marquardt from the previous step's plan; the last step is the task itself. Each step is
planned at its own cap (``room_for_ends``), as the try from an entry is planned at the task's: θ
is carried across a change of cap as the library carries it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ...model import Params
from .._common import PlanningError
from .._endpoints import equilibrium_near
from ._parametrization import REST_TO_REST, Task, make_task

if TYPE_CHECKING:
    from ._library import Guess

MIRROR = np.array([-1.0, 1.0, -1.0])
"""The robot's mirror image of a configuration: qx → −qx, qy → qy, α → −α (the DEAs swap)."""

HOMOTOPY_DU = 0.1
"""The pose continuation takes ``⌈d / HOMOTOPY_DU⌉`` steps for a largest change ``d`` of an end pose's
static input [fraction of û] (the blend is linear in q, so the steps' input changes vary about d / K)."""

HOMOTOPY_MAX_STEPS = 8
"""The most steps of a pose continuation; a task farther from its entry goes straight to the restart chain."""

STEP_LIMIT = 2.0
"""A step that changes an end pose's input by more than ``STEP_LIMIT · HOMOTOPY_DU`` (its blend met the
slice on another branch) ends the continuation before it starts."""


def entry_ends(guess: Guess) -> tuple[np.ndarray, np.ndarray]:
    """The start and end poses [m, m, rad] of a guess's entry, mirrored where the guess is, f64[3] each."""
    m = MIRROR if guess.mirrored else np.ones(3)
    return m * np.asarray(guess.entry.q_start, float), m * np.asarray(guess.entry.q_end, float)


def input_distance(p: Params, a: Task, b: Task) -> float:
    """Largest difference between two tasks' end poses' static inputs, as a fraction of û."""
    du = np.concatenate([np.asarray(a.u_start) - np.asarray(b.u_start), np.asarray(a.u_end) - np.asarray(b.u_end)])
    return float(np.abs(du).max()) / float(p.u_max)


def pose_steps(p: Params, task: Task, guess: Guess) -> list[Task]:
    """The tasks of the pose continuation from a rest-to-rest guess's entry to ``task``.

    The ends of step ``k`` of ``K`` are the straight-line blend ``(1 − k/K) q_entry + (k/K) q_task`` of
    each end pose, moved onto its angle's slice (``equilibrium_near``); the duration is the task's, and
    the last step is ``task`` itself. ``K = ⌈d / HOMOTOPY_DU⌉`` for the largest change ``d`` of an end
    pose's static input between the entry and the task.

    Args:
        p: model parameters.
        task: a rest-to-rest task.
        guess: its guess from the library (``warm_start``), possibly mirrored.

    Returns:
        The ``K`` tasks, or ``[]`` where there is no continuation to make: a sine (task or entry);
        ``K ≤ 1`` (``d ≤ HOMOTOPY_DU``: the try from the entry was already one such step);
        ``K > HOMOTOPY_MAX_STEPS``; the entry's ends are not equilibria with u in U under ``p``; or a
        blend finds no equilibrium with u in U, or one whose inputs jump by more than ``STEP_LIMIT``
        steps.
    """
    if int(task.kind) != REST_TO_REST or guess.entry.sine is not None:
        return []
    q0, q1 = entry_ends(guess)
    T = float(task.duration)
    try:
        prev = make_task(p, q0, q1, T)
    except PlanningError:
        return []
    steps = math.ceil(input_distance(p, prev, task) / HOMOTOPY_DU)
    if steps <= 1 or steps > HOMOTOPY_MAX_STEPS:
        return []
    out = []
    for k in range(1, steps + 1):
        if k == steps:
            step = task
        else:
            s, ends = k / steps, []
            for a, b in ((q0, np.asarray(task.q_start)), (q1, np.asarray(task.q_end))):
                q = (1.0 - s) * a + s * b
                q = equilibrium_near(p, float(q[2]), q)
                if q is None:
                    return []
                ends.append(q)
            try:
                step = make_task(p, ends[0], ends[1], T)
            except PlanningError:
                return []
        if input_distance(p, prev, step) > STEP_LIMIT * HOMOTOPY_DU:
            return []
        out.append(step)
        prev = step
    return out
