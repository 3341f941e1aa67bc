"""Gradient refinement: gradient against finite differences, recovery of an infeasible plan, batching."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dejax import io, planning, refine, workspace

CFG = refine.RefineConfig(dt=5e-4, max_iter=80)
BAD = np.array([25.0, 0.0, -12.0, 0.0, 0.0, 0.0])  # a 0.4 mm qy correction: u leaves U (max ≈ 0.80 N)


@pytest.fixture(scope="module")
def specs(tmp_path_factory, params):
    path = tmp_path_factory.mktemp("refine") / "ws.h5"
    workspace.build_workspace(params, workspace.Grid(200, 200, 400), path, quiet=True)
    ws = io.read_workspace(path)
    args = (ws["q"], ws["u"], ws["stable"])
    return [planning.band_task(params, *args, "quintic", np.radians(-24.27), np.radians(-15.0), 0.5),
            planning.band_task(params, *args, "sine", np.radians(3.0), 1.0, 0.5, np.radians(-18.0))]


def _loss_and_grad(params, spec, theta):
    """Loss and gradient from the refinement's own compiled step (no update: done=True)."""
    steps = refine._steps(float(spec.duration), CFG.dt)
    opt, step = refine.compiled_step(params, CFG, steps)
    th = jnp.asarray(theta, float)[None]
    _, _, val, aux, g = step(th, jax.vmap(opt.init)(th), refine.stack([spec]), jnp.ones(1, bool))
    return float(val[0]), np.asarray(g[0]), aux


def test_gradient_matches_central_differences(params, specs):
    # jax.grad through plan, zero dynamics, inverse dynamics and the closed
    # loop, against central differences (step 1e-3 in θ): 1e-5 relative to |∇L|.
    val, g, _ = _loss_and_grad(params, specs[0], BAD)
    assert np.isfinite(val) and np.isfinite(g).all() and np.abs(g).max() > 0
    h = 1e-3
    fd = np.array([(_loss_and_grad(params, specs[0], BAD + h * e)[0] - _loss_and_grad(params, specs[0], BAD - h * e)[0])
                   / (2 * h) for e in np.eye(len(BAD))])
    assert np.abs(g - fd).max() < 1e-5 * np.abs(g).max()


def test_infeasible_start_becomes_feasible(params, specs):
    # From θ0 = BAD the planned input leaves U; Adam brings it back inside and
    # the re-planned, re-tracked result at the full step is feasible and tracked.
    spec = specs[0]
    _, _, aux0 = _loss_and_grad(params, spec, BAD)
    assert not bool(aux0.success[0]) and float(aux0.plan_violation[0]) > 0
    r = refine.refine_batch(params, refine.stack([spec]), CFG, theta0=BAD[None])
    assert bool(r.success_refine[0]) and 0 < r.iterations[0] < CFG.max_iter
    assert np.isfinite(r.loss_history[0, : r.iterations[0] + 1]).all()
    _, rep, _, emax, _, u_ok = refine.verify(params, spec, r.theta[0])
    assert bool(rep.feasible) and emax < 1e-5 and u_ok


@pytest.mark.parametrize("lanes", [8, 1])
def test_batch_equals_per_task(params, specs, lanes, monkeypatch):
    # Two different tasks (durations 0.5 s each, so the same step) refined in one vmapped call
    # (lanes=8), or in chunks of one task per call (lanes=1), give the per-task results to 1e-9.
    monkeypatch.setattr(refine, "STEP_LANES", lanes)
    theta0 = np.stack([BAD, 0.5 * BAD])
    batch = refine.refine_batch(params, refine.stack(specs), CFG, theta0=theta0)
    for k, spec in enumerate(specs):
        one = refine.refine_batch(params, refine.stack([spec]), CFG, theta0=theta0[k:k + 1])
        assert one.iterations[0] == batch.iterations[k]
        assert np.abs(one.theta[0] - batch.theta[k]).max() <= 1e-9 * max(1.0, np.abs(one.theta[0]).max())


def test_refine_task_from_zero_is_feasible_at_once(params, tmp_path):
    # The API behind 'dejax plan --method gradient': a within-side sinusoid is
    # feasible without any correction, so it stops at iteration 0.
    path = tmp_path / "ws.h5"
    workspace.build_workspace(params, workspace.Grid(200, 200, 400), path, quiet=True)
    ws = io.read_workspace(path)
    r = refine.refine_task(params, ws["q"], ws["u"], ws["stable"], "sine", np.radians(3.0), 1.0, 0.5,
                           np.radians(-18.0), CFG)
    assert r.iterations == 0 and bool(r.report.feasible) and r.tracking_max < 1e-5
    assert len(r.history["loss"]) == 1 and np.isfinite(r.history["loss"]).all()
