"""``dejax.reproduce``'s planning stage: cases planned concurrently, handed back in order."""

from __future__ import annotations

import itertools
import threading
import time

import pytest

from dejax import _reproduce as R
from dejax._optimise import lanes


def _jobs():
    return [(stem, par) for _, _, stem in R.CASES
            for par in ("band", "paper") + (("input",) if stem in ("fig4", "fig5") else ())]


def test_cases_are_planned_concurrently_and_yielded_in_order(monkeypatch):
    # A fake planner whose first jobs take longest: the results still come back in CASES order,
    # each with its own task and settings, and on the CPU's workers (two at once here).
    monkeypatch.setattr(lanes, "workers", lambda: 2)
    running, most, lock = [0], [0], threading.Lock()

    def fake(p, ws, task, *, method, parametrization, max_iter, quiet):
        with lock:
            running[0] += 1
            most[0] = max(most[0], running[0])
        time.sleep(0.05 if parametrization == "band" else 0.01)
        with lock:
            running[0] -= 1
        return (task, method, parametrization, max_iter, quiet)

    monkeypatch.setattr(R, "plan", fake)
    got = list(R._planned(None, None, quiet=True))
    assert [(stem, par) for _, par, stem, _ in got] == _jobs()
    tasks = {stem: task for _, task, stem in R.CASES}
    for label, par, stem, (task, method, parametrization, max_iter, quiet) in got:
        assert task == tasks[stem] and parametrization == par and quiet
        assert (method, max_iter) == (("gradient", None) if par == "input" else ("random", R.REPRODUCE_MAX_ITER))
    assert most[0] == 2


def test_a_failing_case_stops_the_stage_and_cancels_the_queued_ones(monkeypatch):
    monkeypatch.setattr(lanes, "workers", lambda: 2)
    started, count = [], itertools.count()

    def fake(p, ws, task, *, parametrization, **_):
        first = next(count) == 0  # atomic: one worker is first
        started.append(parametrization)
        time.sleep(0.02)
        if first:
            raise RuntimeError("first case failed")
        return None

    monkeypatch.setattr(R, "plan", fake)
    with pytest.raises(RuntimeError, match="first case failed"):
        list(R._planned(None, None, quiet=True))
    lanes.shutdown()
    assert len(started) < len(_jobs())  # the queued cases were not planned
