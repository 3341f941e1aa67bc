"""Crossing outcomes that do not hang on round-off: the same task succeeds with the loss's RK4 step
halved, and under a perturbation of the model at the size of a change of summation order."""

import dataclasses

import numpy as np
import pytest

from dejax.planning import input_space
from dejax.planning.input_space import _library

# -23.5 -> 24 deg in 2 s is 1.04 deg (in total) from the shipped Fig. 4 entry; at the loss's default
# step it is solved from it (tests/test_library.py). How the try and its continuation
# (_library.BASIN_DROP) fare with the step halved is in docs/benchmarks.md, "Round-off".
NEIGHBOUR = (np.radians(-23.5), np.radians(24.0), 2.0)


def _plan(params, ws, cfg):
    a, b, T = NEIGHBOUR
    return input_space.input_task(params, ws["q"], ws["u"], ws["stable"], "quintic", a, b, T, 0.0, cfg)


def _assert_meets_goal(r):
    """Arrives at rest, u in U at 1e-4 s, and the PFL loop within 1e-4 of the plan."""
    assert input_space.goal_met(r.path)[0] and bool(r.report.feasible) and r.tracking_max < 1e-4


def _assert_solved(r):
    _assert_meets_goal(r)
    assert r.path.guess.startswith("library: alpha -24.27 -> +24.27 deg T=2 s"), r.path.guess  # not the cold chain
    assert r.iterations <= _library.LIBRARY_ITER + _library.CONTINUE_ITER


@pytest.mark.slow
def test_a_crossing_next_to_an_entry_is_solved_with_the_loss_step_halved(params, paper_workspace):
    # The plan is judged at the closed loop's 1e-4 s step as always; only the loss's RK4 step changes:
    # the task's 2.5e-4 s instead of 5e-4 s, so the try from the entry integrates at 5e-4 s instead of
    # 1e-3 s (input_space.library_step).
    cfg = input_space.default_config("quintic")._replace(dt=2.5e-4)
    _assert_solved(_plan(params, paper_workspace, cfg))


@pytest.mark.slow
def test_a_crossing_next_to_an_entry_is_solved_on_a_model_perturbed_by_round_off(params, paper_workspace):
    # E_beam and the C_i scaled by 1 + 4 eps: the model is the same to round-off (1e-15 relative, the
    # size of a change of summation order in G), but every rollout of the loss rounds differently. A
    # guard on the path's sensitivity to round-off, whichever part of the planner solves it.
    eps = 4 * np.finfo(float).eps
    p = dataclasses.replace(params, **{f: getattr(params, f) * (1 + eps) for f in ("E_beam", "C10", "C20", "C30")})
    assert p != params
    _assert_solved(_plan(p, paper_workspace, input_space.default_config("quintic")))


def test_in_basin_needs_the_loss_to_fall_by_basin_drop():
    drop = _library.BASIN_DROP
    assert _library.in_basin([2000.0, 500.0, 2000.0 / drop])
    assert not _library.in_basin([2000.0, 500.0, 2.0 * 2000.0 / drop])
    assert not _library.in_basin([2000.0])  # no step taken
    assert not _library.in_basin([np.inf, 1.0])  # a diverged guess has no basin to speak of
    assert _library.in_basin([2000.0, np.nan, 1.0])  # a diverged trial is skipped


@pytest.mark.slow
@pytest.mark.parametrize("dt", [5e-4, 2.5e-4])
def test_the_suite_1s_crossing_is_walked_from_the_library_at_both_loss_steps(params, paper_workspace, dt):
    # The suite's -24.66 -> 14.18 deg in 1 s ends at poses held by inputs 0.4-0.6 u_max away from those of
    # the nearest entry (-24.27 -> 24.27 deg, 1 s): the try from the entry fails, and the pose
    # continuation (input_space.pose_steps) reaches it; before, it failed from the library and from the
    # cold chain alike at 5e-4 s (docs/benchmarks.md, "Round-off"). The walk's steps integrate at
    # input_space.library_step(dt): 1e-3 s and 5e-4 s.
    cfg = input_space.default_config("quintic")._replace(dt=dt)
    r = input_space.input_task(params, paper_workspace["q"], paper_workspace["u"], paper_workspace["stable"],
                               "quintic", np.radians(-24.66), np.radians(14.18), 1.0, 0.0, cfg)
    _assert_meets_goal(r)
    assert r.path.guess.startswith("library: alpha -24.27 -> +24.27 deg T=1 s"), r.path.guess
    assert "pose continuation" in r.path.guess, r.path.guess
