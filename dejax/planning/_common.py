"""Shared pieces of the planners: the error type and the time-function type.
"""

from __future__ import annotations

from typing import Callable

from ..model import Array

TimeFn = Callable[[Array], Array]


class PlanningError(ValueError):
    """A planning request that cannot be met (reported as a user error)."""


def each_task(build: Callable, tasks: list[tuple], numbers: list[int] | None = None) -> list:
    """``[build(*task) for task in tasks]``, a ``PlanningError`` re-raised as ``task i: …``.

    Args:
        build: sets up one task from its arguments.
        tasks: the tasks' argument tuples.
        numbers: each task's number in the message (default 0, 1, …).
    """
    out = []
    for i, task in zip(range(len(tasks)) if numbers is None else numbers, tasks):
        try:
            out.append(build(*task))
        except PlanningError as exc:
            raise PlanningError(f"task {i}: {exc}") from None
    return out
