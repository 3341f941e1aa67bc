"""The public API as a research script uses it: no private name, no file read back that it did not need."""

import dataclasses

import numpy as np
import pytest

import dejax

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def ws(params):
    return dejax.compute_workspace(params, dejax.Grid(100, 100, 200))


def test_compute_workspace_in_memory_equals_the_streamed_file(params, tmp_path):
    # compute_workspace (memory sink) and io.stream_workspace (HDF5 sink) run the same driver:
    # the same rows bit for bit, and Workspace.save / load_workspace round-trip them.
    from dejax import io

    grid = dejax.Grid(30, 30, 80)
    mem = dejax.compute_workspace(params, grid, levels=1, chunk_points=4000)
    io.stream_workspace(tmp_path / "s.h5", params, grid, levels=1, chunk_points=4000)
    streamed = dejax.load_workspace(tmp_path / "s.h5")
    mem.save(tmp_path / "m.h5")
    loaded = dejax.load_workspace(tmp_path / "m.h5", params=params)
    assert len(mem) > 0 and mem.counts == streamed.counts == loaded.counts
    for name in mem.rows:
        np.testing.assert_array_equal(mem[name], streamed[name])
        np.testing.assert_array_equal(mem[name], loaded[name])
    assert loaded.grid == grid and loaded.levels == 1 and loaded.complete and loaded.params == params


def test_research_script(params, ws, tmp_path):
    # Two robots, a move and a sine, a batch, save and load: the public names only.
    stiff = dataclasses.replace(params, E_beam=1.05 * params.E_beam)
    ws_stiff = dejax.compute_workspace(stiff, dejax.Grid(40, 40, 80))
    assert len(ws_stiff) > 0 and ws_stiff.params == stiff
    move = dejax.plan(params, ws, dejax.Quintic(-24.27, -15.0, 0.5), max_iter=5)
    sine = dejax.plan(params, ws, dejax.Sine(3.0, 1.0, 0.5, center=-18.0), max_iter=5)
    for r in (move, sine):
        assert r.planner == "band" and r.feasible and r.success and r.tracking_max < 1e-5
        u = np.asarray(r.plan.u)
        assert (u >= 0).all() and (u <= params.u_max).all()
        assert "u in U: True" in r.goal
    batch = dejax.plan_batch(params, ws, [move.task, sine.task], max_iter=5)
    assert [r.success for r in batch] == [True, True]
    # the batch refines the same tasks to the same plans as one at a time (round-off)
    for one, many in zip((move, sine), batch):
        assert np.abs(np.asarray(one.plan.q) - np.asarray(many.plan.q)).max() < 1e-12
    move.save(tmp_path / "move.h5")
    back = dejax.load_plan(tmp_path / "move.h5")
    np.testing.assert_array_equal(back["planned"]["q"], np.asarray(move.plan.q))
    assert back["attrs"]["success"] and back["attrs"]["goal"] == move.goal and back["params"] == params


def test_plan_refuses_at_once(params, ws):
    # A workspace for other parameters, a shard, an empty workspace, tasks out of range or malformed.
    other = dataclasses.replace(params, m=1.1 * params.m)
    with pytest.raises(dejax.PlanningError, match="other parameters than those given .*differs in: m"):
        dejax.plan(other, ws, dejax.Quintic(-24.27, -15.0, 0.5))
    shard = dataclasses.replace(ws, shard=(1, 4))
    with pytest.raises(dejax.PlanningError, match="shard 1/4"):
        dejax.plan(params, shard, dejax.Quintic(-24.27, -15.0, 0.5))
    empty = dataclasses.replace(ws, rows={k: v[:0] for k, v in ws.rows.items()})
    with pytest.raises(dejax.PlanningError, match="no feasible equilibrium"):
        dejax.plan(params, empty, dejax.Quintic(-24.27, -15.0, 0.5))
    with pytest.raises(dejax.PlanningError, match="alpha end = 40.000 deg is outside"):
        dejax.plan(params, ws, dejax.Quintic(-24.27, 40.0, 0.5))
    with pytest.raises(dejax.PlanningError, match="task 1: center \\+ amp"):
        dejax.plan_batch(params, ws, [dejax.Quintic(-24.27, -15.0, 0.5), dejax.Sine(10.0, 1.0, 1.0, center=20.0)])
    for bad, match in [(lambda: dejax.Quintic(-24.0, -15.0, 0.0), "duration_s=0.0 must be > 0"),
                       (lambda: dejax.Quintic(-24.0, float("nan"), 1.0), "alpha_end_deg=nan must be finite"),
                       (lambda: dejax.Sine(5.0, -1.0, 1.0), "frequency_hz=-1.0 must be > 0"),
                       (lambda: dejax.Sine("5", 1.0, 1.0), "amplitude_deg='5' must be a number")]:
        with pytest.raises(dejax.PlanningError, match=match):
            bad()
    with pytest.raises(dejax.PlanningError, match="unknown method 'newton'"):
        dejax.plan(params, ws, dejax.Quintic(-24.27, -15.0, 0.5), method="newton")
    with pytest.raises(dejax.PlanningError, match="use method 'random' with the paper"):
        dejax.plan(params, ws, dejax.Quintic(-24.27, -15.0, 0.5), parametrization="paper")
