"""Gradient refinement: gradient against finite differences, recovery of an infeasible plan, batching."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dejax import planning, simulate
from dejax.planning import refinement

pytestmark = pytest.mark.slow

CFG = refinement.RefineConfig(dt=5e-4, max_iter=80)
CFG_LM = CFG._replace(adam_iter=2)  # hands over to Levenberg-Marquardt early
BAD = np.array([25.0, 0.0, -12.0, 0.0, 0.0, 0.0])  # a 0.4 mm qy correction: u leaves U (max ≈ 0.80 N)


@pytest.fixture(scope="module")
def specs(paper_workspace, params):
    ws = paper_workspace
    args = (ws["q"], ws["u"], ws["stable"])
    return [planning.band_task(params, *args, "quintic", np.radians(-24.27), np.radians(-15.0), 0.5),
            planning.band_task(params, *args, "sine", np.radians(3.0), 1.0, 0.5, np.radians(-18.0))]


def _loss_and_grad(params, spec, theta):
    """Loss and gradient from the refinement's own compiled step (no update: done=True)."""
    steps = refinement._steps(float(spec.duration), CFG.dt)
    opt, step = refinement.compiled_step(params, CFG, steps)
    th = jnp.asarray(theta, float)[None]
    _, _, val, aux, g = step(th, jax.vmap(opt.init)(th), refinement.stack([spec]), jnp.ones(1, bool))
    return float(val[0]), np.asarray(g[0]), aux


def _directions(k, n=2):
    """n fixed random unit directions in θ-space (the directional checks of jax.test_util.check_grads)."""
    v = np.random.default_rng(7).standard_normal((n, k))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_gradient_matches_central_differences(params, specs):
    # jax.grad through plan, zero dynamics, inverse dynamics and the closed loop: its
    # directional derivatives ∇L·v along two random unit directions and along the largest
    # gradient component's axis, against central differences of the forward-only loss (step
    # 1e-3 in θ): 1e-5 relative to |∇L|. (A wrong gradient component changes ∇L·v for
    # almost every v.)
    val, g, _ = _loss_and_grad(params, specs[0], BAD)
    assert np.isfinite(val) and np.isfinite(g).all() and np.abs(g).max() > 0
    check = refinement.compiled_check(params, CFG, refinement._steps(float(specs[0].duration), CFG.dt))
    one = refinement.stack([specs[0]])
    f = lambda th: float(check(jnp.asarray(th)[None], one)[0][0])  # noqa: E731
    assert np.isclose(f(BAD), val, rtol=1e-12)
    h = 1e-3
    dirs = np.vstack([_directions(len(BAD)), np.eye(len(BAD))[np.argmax(np.abs(g))]])
    for v in dirs:
        fd = (f(BAD + h * v) - f(BAD - h * v)) / (2 * h)
        assert abs(g @ v - fd) < 1e-5 * np.linalg.norm(g)


def test_jacobian_matches_central_differences(params, specs):
    # The Levenberg-Marquardt Jacobian (forward mode through the whole chain): J·v along two
    # random unit directions against central differences of the residuals (step 1e-4 in θ),
    # 1e-5 relative to the largest entry of J. And loss = |r|², the value the Adam step
    # differentiates, to 1e-12.
    steps = refinement._steps(float(specs[0].duration), CFG.dt)
    jac_fn = refinement.compiled_jacobian(params, CFG, steps)
    one = refinement.stack([specs[0]])
    j, (r, _) = jac_fn(jnp.asarray(BAD)[None], one)
    j, r = np.asarray(j[0]), np.asarray(r[0])
    assert np.isclose(r @ r, _loss_and_grad(params, specs[0], BAD)[0], rtol=1e-12)
    res = lambda th: np.asarray(jac_fn(jnp.asarray(th)[None], one)[1][0][0])  # noqa: E731
    h = 1e-4
    assert np.abs(j).max() > 0
    for v in _directions(len(BAD)):
        fd = (res(BAD + h * v) - res(BAD - h * v)) / (2 * h)
        assert np.abs(j @ v - fd).max() < 1e-5 * np.abs(j).max()


def test_correction_envelopes():
    # A quintic's correction vanishes with its first two derivatives at both ends (the move
    # starts and ends at rest with a continuous input); a sine's with its first derivative
    # only (the start state is kept, the input is corrected from t = 0). Checked by autodiff
    # against 1e-12, and the second derivative at t = 0 of the sine's by its closed form.
    theta, T = jnp.array([1.0, -0.5, 0.25, 2.0]), 0.8
    for kind, order in ((0, 3), (1, 2)):
        f = refinement.correction(theta, T, kind)
        for t in (0.0, T):
            d = planning.derivatives(f, jnp.array(t))
            assert all(abs(float(x)) < 1e-12 for x in d[:order])
    d2 = planning.derivatives(refinement.correction(theta, T, 1), jnp.array(0.0))[2]
    cheb_at_minus_one = float(np.polynomial.chebyshev.chebval(-1.0, np.asarray(theta)))
    assert np.isclose(float(d2), refinement.CORRECTION_SCALE * 2.0 / T**2 * cheb_at_minus_one, rtol=1e-12)
    assert refinement.basis_for("quintic", 3.0) == 6
    assert refinement.basis_for("sine", 0.5, 1.0) == 12 and refinement.basis_for("sine", 3.0, 2.0) == 36
    assert refinement.config_for([("quintic", 1.0, 0.0), ("sine", 2.0, 2.0)], max_iter=5) == \
        refinement.RefineConfig(basis=24, max_iter=5)


THETA0 = np.stack([BAD, 0.5 * BAD])  # the starts of specs[0] and specs[1]


@pytest.fixture(scope="module")
def singles(params, specs):
    """Each task refined alone from THETA0 (Adam, then Levenberg-Marquardt)."""
    return [refinement.refine_batch(params, refinement.stack([s]), CFG_LM, theta0=THETA0[k:k + 1])
            for k, s in enumerate(specs)]


def _assert_refined(params, spec, r):
    """A one-task refinement's losses are finite up to its stop, and its θ re-planned and
    re-tracked at the full step is feasible, tracked to 1e-5 and its closed-loop u in U."""
    assert np.isfinite(r.loss_history[0, : r.iterations[0] + 1]).all()
    _, rep, _, emax, _, u_ok = refinement.verify(params, spec, r.theta[0])
    assert bool(rep.feasible) and emax < 1e-5 and u_ok


def test_infeasible_start_becomes_feasible(params, specs, singles):
    # From θ0 = BAD the planned input leaves U; two Adam steps, then Levenberg-Marquardt
    # bring it back inside, and the re-planned, re-tracked result at the full step is
    # feasible and tracked.
    spec, r = specs[0], singles[0]
    _, _, aux0 = _loss_and_grad(params, spec, BAD)
    assert not bool(aux0.success[0]) and float(aux0.plan_violation[0]) > 0
    assert bool(r.success_refine[0]) and CFG_LM.adam_iter < r.iterations[0] < CFG_LM.max_iter
    _assert_refined(params, spec, r)


def test_default_is_levenberg_marquardt_from_the_start(params, specs):
    # The default config takes no optax steps (adam_iter = 0): from θ0 = BAD, Levenberg-Marquardt
    # alone makes the plan feasible and tracked within 10 steps, and the result re-planned and
    # re-tracked at the full step is feasible.
    assert CFG.adam_iter == 0
    r = refinement.refine_batch(params, refinement.stack([specs[0]]), CFG, theta0=BAD[None])
    assert bool(r.success_refine[0]) and 1 <= r.iterations[0] <= 10
    _assert_refined(params, specs[0], r)


@pytest.mark.parametrize("lanes", [8, 1])
def test_batch_equals_per_task(params, specs, singles, lanes, monkeypatch):
    # Two different tasks (durations 0.5 s each, so the same step) refined in one vmapped call
    # (lanes=8), or in chunks of one task per call (lanes=1), give the per-task results to 1e-9,
    # through both the Adam and the Levenberg-Marquardt phase.
    monkeypatch.setattr(refinement, "STEP_LANES", lanes)
    monkeypatch.setattr(refinement, "LM_LANES", lanes)
    batch = refinement.refine_batch(params, refinement.stack(specs), CFG_LM, theta0=THETA0)
    assert batch.success_refine.all() and batch.iterations.max() > CFG_LM.adam_iter
    for k, one in enumerate(singles):
        assert one.iterations[0] == batch.iterations[k]
        assert np.abs(one.theta[0] - batch.theta[k]).max() <= 1e-9 * max(1.0, np.abs(one.theta[0]).max())


def test_refine_task_from_zero_is_feasible_at_once(params, paper_workspace, monkeypatch):
    # The API behind 'dejax plan --method gradient': a within-side sinusoid is feasible without any
    # correction. Its uncorrected plan is checked at the full step and returned as it is, with no
    # refinement program built; its one history entry is the loss at the full step (the refinement's
    # own loss function evaluated there: both are round-off, ~1e-27, since the plan is inside U and
    # tracked to ~1e-13), and its closed loop is tracking's own (to 1e-12 of |q|).
    ws = paper_workspace
    monkeypatch.setattr(refinement, "_compiled", lambda *a: pytest.fail("a refinement program was built"))
    r = refinement.refine_task(params, ws["q"], ws["u"], ws["stable"], "sine", np.radians(3.0), 1.0, 0.5,
                               np.radians(-18.0), CFG)
    assert r.iterations == 0 and bool(r.report.feasible) and r.tracking_max < 1e-5
    assert len(r.history["loss"]) == 1 and np.isfinite(r.history["loss"]).all()
    spec = planning.band_task(params, ws["q"], ws["u"], ws["stable"], "sine", np.radians(3.0), 1.0, 0.5,
                              np.radians(-18.0))
    full = int(round(0.5 / simulate.DEFAULT_DT))
    loss = jax.jit(lambda th: refinement.loss(params, spec, th, CFG, full))
    val, aux = loss(jnp.zeros(CFG.basis))
    assert abs(r.history["loss"][0] - float(val)) < 1e-20 and float(val) < 1e-20
    assert r.history["violation"][0] == float(aux.plan_violation) == 0.0
    # The same program at a θ that leaves U: its loss is the refinement's loss at the full step.
    _, _, _, val_bad, _ = refinement._verify_program(params, spec, BAD, CFG, full)
    ref_bad, _ = loss(jnp.asarray(BAD))
    assert float(ref_bad) > 1e-4 and np.isclose(float(val_bad), float(ref_bad), rtol=1e-10, atol=0)
    cl, emax, _, u_ok = planning.track(params, r.plan, 1e-4)
    scale = np.abs(np.asarray(cl.q)).max()
    assert np.abs(np.asarray(r.closed_loop.q) - np.asarray(cl.q)).max() < 1e-12 * scale
    assert np.isclose(r.tracking_max, emax, rtol=1e-9, atol=1e-15) and r.closed_loop_u_ok == u_ok


def test_refine_task_refines_a_first_guess_that_fails_at_the_full_step(params, paper_workspace):
    # A one-side quintic whose uncorrected plan leaves U (-20 -> -10 degrees in 0.2 s: u reaches
    # 0.69 N) is refined after that check and succeeds.
    ws = paper_workspace
    args = (ws["q"], ws["u"], ws["stable"], "quintic", np.radians(-20.0), np.radians(-10.0), 0.2)
    spec = planning.band_task(params, *args)
    _, rep0, _, _, _, _ = refinement.verify(params, spec, np.zeros(CFG.basis))
    r = refinement.refine_task(params, *args, cfg=CFG)
    assert not bool(rep0.feasible)
    assert r.iterations > 0 and bool(r.report.feasible) and r.tracking_max < 1e-5 and r.closed_loop_u_ok
    assert len(r.history["loss"]) == r.iterations + 1
    # With no iterations allowed, the uncorrected plan is the result, and no refinement program is built.
    r0 = refinement.refine_task(params, *args, cfg=CFG._replace(max_iter=0))
    assert r0.iterations == 0 and not bool(r0.report.feasible) and len(r0.history["loss"]) == 1


def test_crosses_straight_pose():
    # α ranges [rad] that hold α = 0 strictly inside, and ones that do not.
    assert planning.crosses_straight_pose("quintic", -0.3, 0.2) and planning.crosses_straight_pose("quintic", 0.2, -0.3)
    assert not planning.crosses_straight_pose("quintic", -0.3, -0.1)
    assert not planning.crosses_straight_pose("quintic", 0.0, 0.3)  # starts at the straight pose: not across
    assert planning.crosses_straight_pose("sine", 0.1, 1.0, 0.05)  # 0.05 ± 0.1
    assert planning.crosses_straight_pose("sine", -0.1, 1.0, 0.05)  # the sign of the amplitude does not matter
    assert not planning.crosses_straight_pose("sine", 0.1, 1.0, -0.2)


def test_auto_task_picks_the_planner(params, monkeypatch):
    # planning.auto_task's routing, with both planners replaced by stand-ins that record their calls:
    # a crossing goes to input space only; a band success is returned as is; a band failure falls
    # back to input space, whose result is returned only if it succeeds, with both wall times.
    from dejax.planning import _dispatch as dispatch, input_space

    calls = []

    from conftest import stand_in_result as fake

    outcome = {}
    monkeypatch.setattr(dispatch, "refine_task", lambda *a, **k: calls.append("band") or fake("band", outcome["band"], 1.0))
    monkeypatch.setattr(dispatch, "input_task",
                        lambda *a, **k: calls.append("input") or fake("input", outcome["input"], 10.0))
    monkeypatch.setattr(dispatch, "goal_met", lambda path: (True, ""))
    monkeypatch.setattr(dispatch, "task_goal", lambda task, r: planning.Goal(True, 0.0, ""))  # no plan behind
    ws = (None, None, None)
    cases = [(("quintic", -0.3, 0.2), True, False, ["input"], "input", 10.0),
             (("quintic", -0.3, -0.1), True, True, ["band"], "band", 1.0),
             (("quintic", -0.3, -0.1), False, True, ["band", "input"], "input", 11.0),
             (("sine", 0.05, 1.0), False, False, ["band", "input"], "band", 11.0)]
    for (prof, a, b), band_ok, input_ok, want_calls, want_par, want_wall in cases:
        calls.clear()
        outcome.update(band=band_ok, input=input_ok)
        r = planning.auto_task(params, *ws, prof, a, b, 1.0, -0.2, refinement.RefineConfig(), input_space.InputSpaceConfig())
        assert calls == want_calls and r.parametrization == want_par and r.wall_time_s == want_wall


def test_auto_batch_routes_like_auto_task(params, monkeypatch):
    # planning.auto_batch with stand-ins for the band batch and the input-space planner: the tasks
    # across the straight pose skip the band batch and go to input space; the others are refined in
    # one band_batch call; a band failure falls back to input space (the crossings and the
    # fallbacks in one input_batch call), kept only if it succeeds, with both wall times.
    from conftest import stand_in_result as fake
    from dejax.planning import _dispatch as dispatch

    tasks = [("quintic", -0.3, -0.1, 1.0, 0.0),   # band ok
             ("quintic", -0.3, 0.2, 1.0, 0.0),    # across: input
             ("quintic", 0.1, 0.3, 1.0, 0.0),     # band fails, input ok
             ("sine", 0.05, 1.0, 1.0, -0.2)]      # band fails, input fails: band kept
    band_ok, input_ok = {-0.1: True, 0.3: False, 1.0: False}, {0.2: True, 0.3: True, 1.0: False}
    batches, inputs = [], []
    monkeypatch.setattr(dispatch, "task_specs", lambda p, q, u, s, ts: [t[2] for t in ts])  # spec := b
    monkeypatch.setattr(dispatch, "band_batch", lambda p, specs, cfg, quiet: batches.append(specs)
                        or [fake("band", band_ok[b], 1.0) for b in specs])
    monkeypatch.setattr(dispatch, "input_batch", lambda p, q, u, s, ts, cfgs, **k: inputs.append(
                        ([t[2] for t in ts], k["numbers"])) or [fake("input", input_ok[t[2]], 10.0) for t in ts])
    monkeypatch.setattr(dispatch, "goal_met", lambda path: (True, ""))
    monkeypatch.setattr(dispatch, "task_goal", lambda task, r: planning.Goal(True, 0.0, ""))  # no plan behind
    rs = planning.auto_batch(params, None, None, None, tasks)
    # one input-space batch; its errors would name the tasks' places in the whole batch
    assert batches == [[-0.1, 0.3, 1.0]] and inputs == [([0.2, 0.3, 1.0], [1, 2, 3])]
    assert [r.parametrization for r in rs] == ["band", "input", "input", "band"]
    assert [r.wall_time_s for r in rs] == [1.0, 10.0, 11.0, 11.0]
