"""The pose continuation (``planning.input_space._homotopy``): its steps lie on the equilibrium
surface, and the planner walks them from a library entry when the try from the entry fails."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from dejax import model, workspace
from dejax.planning import input_space
from dejax.planning._endpoints import STATIC_TOL, equilibrium_near
from dejax.planning.input_space import _homotopy, _library

T = 1.0


@pytest.fixture(scope="module")
def suite_task(params):
    """The benchmark suite's 1 s crossing -24.66° → 14.18° between its exact end poses, and an entry
    between the 0 V poses (±24.27°) whose ends are held by very different inputs."""
    qs = equilibrium_near(params, np.radians(-24.66), np.array([15.4153e-3, 35.8964e-3, 0.0]))
    qe = equilibrium_near(params, np.radians(14.18), np.array([-13.8063e-3, 36.8451e-3, 0.0]))
    assert qs is not None and qe is not None
    task = input_space.make_task(params, qs, qe, T)
    cfg = input_space.default_config("quintic")
    theta = np.stack([np.linspace(0.0, 1.0, 32), np.linspace(-1.0, 0.5, 32)])  # rows differ: a swap shows
    entry = input_space.Crossing(np.asarray(workspace.rest_pose(params, 1)), np.asarray(workspace.rest_pose(params, -1)),
                                 T, cfg._replace(basis=32, w_end=0.1), theta)
    return task, entry, cfg


def test_equilibrium_near_lands_on_the_slice(params):
    # From a guess 0.1 mm off the 14.18 deg pose: an equilibrium at exactly the requested angle, with
    # u in U; from a guess at 80 deg, where no equilibrium holds the backbone with u in U: None.
    q = equilibrium_near(params, np.radians(14.18), np.array([-13.9e-3, 36.9e-3, 0.3]))
    assert q is not None and q[2] == np.radians(14.18)
    assert _relative_static_residual(params, q) <= STATIC_TOL
    u = np.asarray(model.static_input(params, jnp.asarray(q)))
    assert u.min() >= 0.0 and u.max() <= params.u_max
    assert equilibrium_near(params, np.radians(80.0), np.array([-13.9e-3, 36.9e-3, 0.0])) is None


def _relative_static_residual(p, q):
    q = jnp.asarray(q)
    u = model.static_input(p, q)
    return float(jnp.linalg.norm(model.static_residual(p, q, u)) / model.force_scale(p, q))


def test_pose_steps_walk_on_the_equilibrium_surface(params, suite_task):
    # ⌈d / HOMOTOPY_DU⌉ steps; the last is the task itself; each step's ends are equilibria (relative
    # static residual ≤ STATIC_TOL) at the blended angle (to 1e-15 rad) with u in U, and no step moves
    # an end's input by more than 1.5 HOMOTOPY_DU (the blend is linear in q, not in u).
    task, entry, cfg = suite_task
    guess = input_space.warm_start(task, cfg, (entry,))
    assert guess is not None and not guess.mirrored
    start = input_space.make_task(params, *_homotopy.entry_ends(guess), T)
    d = _homotopy.input_distance(params, start, task)
    assert d > 0.5  # the entry's end pose needs 0.03 û, the task's 0.59 û
    steps = _homotopy.pose_steps(params, task, guess)
    assert len(steps) == math.ceil(d / _homotopy.HOMOTOPY_DU) and steps[-1] is task
    prev = start
    for k, s in enumerate(steps, 1):
        for q, a, b in ((s.q_start, start.q_start, task.q_start), (s.q_end, start.q_end, task.q_end)):
            w = k / len(steps)
            assert abs(float(q[2]) - ((1 - w) * float(a[2]) + w * float(b[2]))) <= 1e-15
            assert _relative_static_residual(params, q) <= STATIC_TOL
        u = np.concatenate([np.asarray(model.static_input(params, s.q_start)), np.asarray(model.static_input(params, s.q_end))])
        assert u.min() >= 0.0 and u.max() <= params.u_max  # unclipped (make_task clips to U)
        assert 0.0 < _homotopy.input_distance(params, prev, s) <= 1.5 * _homotopy.HOMOTOPY_DU
        prev = s


def test_pose_steps_of_a_mirrored_entry_are_mirror_images(params, suite_task):
    task, entry, cfg = suite_task
    m = _homotopy.MIRROR
    mirrored = input_space.make_task(params, m * np.asarray(task.q_start), m * np.asarray(task.q_end), T)
    guess = input_space.warm_start(mirrored, cfg, (entry,))
    assert guess.mirrored
    direct = _homotopy.pose_steps(params, task, input_space.warm_start(task, cfg, (entry,)))
    steps = _homotopy.pose_steps(params, mirrored, guess)
    assert len(steps) == len(direct)
    for s, t in zip(steps, direct):
        np.testing.assert_allclose(np.asarray(s.q_start), m * np.asarray(t.q_start), rtol=0, atol=1e-13)
        np.testing.assert_allclose(np.asarray(s.u_end), np.asarray(t.u_end)[::-1], rtol=0, atol=1e-12)


def test_no_pose_steps_near_the_entry_or_too_far(params, suite_task, monkeypatch):
    task, entry, cfg = suite_task
    guess = input_space.warm_start(task, cfg, (entry,))
    k = len(_homotopy.pose_steps(params, task, guess))
    assert k > 2
    own = input_space.make_task(params, entry.q_start, entry.q_end, T)
    assert _homotopy.pose_steps(params, own, input_space.warm_start(own, cfg, (entry,))) == []  # d = 0
    # A task one step from the entry (0 < d <= HOMOTOPY_DU): the try from the entry was that step.
    ends = [equilibrium_near(params, float(q[2]), q) for q in
            ((11 * np.asarray(entry.q_start) + np.asarray(task.q_start)) / 12,
             (11 * np.asarray(entry.q_end) + np.asarray(task.q_end)) / 12)]
    near = input_space.make_task(params, ends[0], ends[1], T)
    assert 0.0 < _homotopy.input_distance(params, own, near) <= _homotopy.HOMOTOPY_DU
    assert _homotopy.pose_steps(params, near, input_space.warm_start(near, cfg, (entry,))) == []
    monkeypatch.setattr(_homotopy, "HOMOTOPY_MAX_STEPS", k)
    assert len(_homotopy.pose_steps(params, task, guess)) == k
    monkeypatch.setattr(_homotopy, "HOMOTOPY_MAX_STEPS", k - 1)
    assert _homotopy.pose_steps(params, task, guess) == []
    monkeypatch.setattr(_homotopy, "HOMOTOPY_MAX_STEPS", 8)
    monkeypatch.setattr(_homotopy, "STEP_LIMIT", 1.0)  # the first step moves the inputs by 0.14 u_max
    assert _homotopy.pose_steps(params, task, guess) == []


def test_no_pose_steps_for_a_sine(params, suite_task):
    task, entry, cfg = suite_task
    guess = input_space.warm_start(task, cfg, (entry,))
    sine = guess._replace(entry=entry._replace(sine=(0.4, 0.5, 0.0)))
    assert _homotopy.pose_steps(params, task, sine) == []
    assert _homotopy.pose_steps(params, task._replace(kind=jnp.asarray(input_space.TRACK_SINE)), guess) == []


@pytest.mark.parametrize("failing_step, mirrored", [(None, False), (3, False), (None, True)])
def test_a_failed_library_try_walks_the_poses_before_the_chain(params, suite_task, monkeypatch, failing_step,
                                                               mirrored):
    # The try from the entry fails outside its basin: the planner walks the pose steps, the first from
    # the entry's θ, each later one from the last step's. All succeed: the task is planned by the last step (the path names the entry, the
    # continuation, and the last step's config). One fails: the walk stops there and the chain starts
    # from the first guess.
    task, entry, cfg = suite_task
    if mirrored:  # right to left: the entry's mirror image, θ's rows swapped
        m = _homotopy.MIRROR
        task = input_space.make_task(params, m * np.asarray(task.q_start), m * np.asarray(task.q_end), T)
    n = len(_homotopy.pose_steps(params, task, input_space.warm_start(task, cfg, (entry,))))
    first = entry.theta[::-1] if mirrored else entry.theta
    seen = []
    chunks = _library.LIBRARY_ITER // _library.BASIN_CHECK  # the try from the entry, never in its basin

    def fake_optimise_batch(p, ts, c, theta0=None, quiet=True):
        seen.append((c.max_iter, c.basis, None if theta0 is None else np.array(theta0[0]), np.asarray(ts[0].q_end)))
        walk = len(seen) - chunks  # <= 0: the try's chunks; 1..n: the walk
        th = np.full((2, c.basis), float(len(seen)))
        ok = 1 <= walk <= n and walk != failing_step
        hist = {"loss": np.array([1.0, 0.5])}  # a fall far short of BASIN_DROP
        return [input_space.InputSpaceResult(th, ok, c.max_iter if walk <= 0 else 5, 0, hist, 1.0)]

    monkeypatch.setattr(input_space._tasks, "optimise_batch", fake_optimise_batch)
    ws_q = np.stack([np.asarray(task.q_start), np.asarray(task.q_end)])
    r = input_space.input_task(params, ws_q, None, np.ones(2, bool), "quintic", float(task.q_start[2]),
                               float(task.q_end[2]), T, cfg=cfg, library=(entry,))
    np.testing.assert_array_equal(seen[0][2], first)
    assert [s[:2] for s in seen[:chunks]] == [(_library.BASIN_CHECK, 32)] * chunks
    walked = seen[chunks:chunks + (n if failing_step is None else failing_step)]
    for k, (max_iter, basis, theta0, q_end) in enumerate(walked, 1):
        assert (max_iter, basis) == (_library.LIBRARY_ITER, 32)
        want = first if k == 1 else np.full((2, 32), float(chunks + k - 1))  # the entry's, then the last step's
        np.testing.assert_array_equal(theta0, want)
    if failing_step is None:
        np.testing.assert_allclose(walked[-1][3], np.asarray(task.q_end), rtol=0, atol=1e-15)  # the task
    if failing_step is None:
        assert len(seen) == chunks + n and r.iterations == _library.LIBRARY_ITER + 5 * n
        assert r.path.guess.endswith(f"pose continuation in {n} steps")
        assert r.path.config == input_space.library_config(input_space.room_for_ends(params, task, cfg), entry)
    else:
        assert seen[chunks + failing_step][2] is None  # the chain's first try, from the first guess
        assert r.path.guess == input_space.FIRST_GUESS
        assert r.iterations == _library.LIBRARY_ITER + 5 * (len(seen) - chunks)  # the walk's steps count too
