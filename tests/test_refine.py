"""Gradient refinement: gradient against finite differences, recovery of an infeasible plan, batching."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dejax import io, planning, refine, workspace

CFG = refine.RefineConfig(dt=5e-4, max_iter=80)
CFG_LM = CFG._replace(adam_iter=2)  # hands over to Levenberg-Marquardt early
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


def test_jacobian_matches_central_differences(params, specs):
    # The Levenberg-Marquardt Jacobian (forward mode through the whole chain) against central
    # differences of the residuals (step 1e-4 in θ): 1e-5 relative to the largest entry. And
    # loss = |r|², the value the Adam step differentiates.
    steps = refine._steps(float(specs[0].duration), CFG.dt)
    jac_fn = refine.compiled_jacobian(params, CFG, steps)
    one = refine.stack([specs[0]])
    j, (r, _) = jac_fn(jnp.asarray(BAD)[None], one)
    j, r = np.asarray(j[0]), np.asarray(r[0])
    assert np.isclose(r @ r, _loss_and_grad(params, specs[0], BAD)[0], rtol=1e-12)
    res = lambda th: np.asarray(jac_fn(jnp.asarray(th)[None], one)[1][0][0])  # noqa: E731
    h = 1e-4
    fd = np.stack([(res(BAD + h * e) - res(BAD - h * e)) / (2 * h) for e in np.eye(len(BAD))], axis=1)
    assert np.abs(j).max() > 0 and np.abs(j - fd).max() < 1e-5 * np.abs(j).max()


def test_correction_envelopes():
    # A quintic's correction vanishes with its first two derivatives at both ends (the move
    # starts and ends at rest with a continuous input); a sine's with its first derivative
    # only (the start state is kept, the input is corrected from t = 0). Checked by autodiff
    # against 1e-12, and the second derivative at t = 0 of the sine's by its closed form.
    theta, T = jnp.array([1.0, -0.5, 0.25, 2.0]), 0.8
    for kind, order in ((0, 3), (1, 2)):
        f = refine.correction(theta, T, kind)
        for t in (0.0, T):
            d = planning.derivatives(f, jnp.array(t))
            assert all(abs(float(x)) < 1e-12 for x in d[:order])
    d2 = planning.derivatives(refine.correction(theta, T, 1), jnp.array(0.0))[2]
    cheb_at_minus_one = float(np.polynomial.chebyshev.chebval(-1.0, np.asarray(theta)))
    assert np.isclose(float(d2), refine.CORRECTION_SCALE * 2.0 / T**2 * cheb_at_minus_one, rtol=1e-12)
    assert refine.basis_for("quintic", 3.0) == 6
    assert refine.basis_for("sine", 0.5, 1.0) == 12 and refine.basis_for("sine", 3.0, 2.0) == 36
    assert refine.config_for([("quintic", 1.0, 0.0), ("sine", 2.0, 2.0)], max_iter=5) == \
        refine.RefineConfig(basis=24, max_iter=5)


def test_infeasible_start_becomes_feasible(params, specs):
    # From θ0 = BAD the planned input leaves U; two Adam steps, then Levenberg-Marquardt
    # bring it back inside, and the re-planned, re-tracked result at the full step is
    # feasible and tracked.
    spec = specs[0]
    _, _, aux0 = _loss_and_grad(params, spec, BAD)
    assert not bool(aux0.success[0]) and float(aux0.plan_violation[0]) > 0
    r = refine.refine_batch(params, refine.stack([spec]), CFG_LM, theta0=BAD[None])
    assert bool(r.success_refine[0]) and CFG_LM.adam_iter < r.iterations[0] < CFG_LM.max_iter
    assert np.isfinite(r.loss_history[0, : r.iterations[0] + 1]).all()
    _, rep, _, emax, _, u_ok = refine.verify(params, spec, r.theta[0])
    assert bool(rep.feasible) and emax < 1e-5 and u_ok


@pytest.mark.parametrize("lanes", [8, 1])
def test_batch_equals_per_task(params, specs, lanes, monkeypatch):
    # Two different tasks (durations 0.5 s each, so the same step) refined in one vmapped call
    # (lanes=8), or in chunks of one task per call (lanes=1), give the per-task results to 1e-9,
    # through both the Adam and the Levenberg-Marquardt phase.
    monkeypatch.setattr(refine, "STEP_LANES", lanes)
    theta0 = np.stack([BAD, 0.5 * BAD])
    batch = refine.refine_batch(params, refine.stack(specs), CFG_LM, theta0=theta0)
    assert batch.success_refine.all() and batch.iterations.max() > CFG_LM.adam_iter
    for k, spec in enumerate(specs):
        one = refine.refine_batch(params, refine.stack([spec]), CFG_LM, theta0=theta0[k:k + 1])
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
