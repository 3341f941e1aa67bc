"""Algorithm 2: profiles, zero dynamics, inverse dynamics, feasibility and tracking."""

import numpy as np
import pytest
import jax
import jax.numpy as jnp

from dejax import control, io, model, planning, simulate, workspace

DT = 1e-4


@pytest.fixture(scope="module")
def ws(tmp_path_factory, params):
    path = tmp_path_factory.mktemp("plan") / "ws.h5"
    # The reproduce grid. The paper parametrization is sensitive to which
    # equilibria the qy fit sees: on a 120 x 120 x 240 grid the within-side
    # sinusoid below diverges (see the README).
    workspace.build_workspace(params, workspace.Grid(200, 200, 400), path, quiet=True)
    return io.read_workspace(path)


def side_move(params, ws, alpha_end_deg, duration):
    """A quintic from the 0 V pose with qx > 0 to the stable equilibrium nearest alpha_end on that side."""
    q = ws["q"][ws["stable"] & (ws["q"][:, 0] > 0)]
    qs = np.asarray(workspace.rest_pose(params, +1))
    qe = q[np.argmin(np.abs(q[:, 2] - np.radians(alpha_end_deg)))]
    fit = planning.fit_qy(planning.path_through_set(q, qs, qe), qs, qe)
    af = planning.quintic(qs[2], qe[2], duration)
    pl = planning.plan(params, af, lambda t: planning.qy_of_alpha(fit, af(t)), qs[0], duration, DT)
    return pl, qs, qe, fit


def test_quintic_and_hump_boundary_conditions():
    T = 1.7
    f = planning.quintic(-0.4, 0.3, T)
    for t, val in ((0.0, -0.4), (T, 0.3)):
        v, d, dd = planning.derivatives(f, jnp.array(t))
        assert abs(float(v) - val) < 1e-12 and abs(float(d)) < 1e-12 and abs(float(dd)) < 1e-12
    h = planning.Hump(jnp.array(3e-5), jnp.array(0.37), jnp.array(0.12))
    hf = planning.hump_fn(h, T)
    for t in (0.0, T):
        assert np.abs(np.array(planning.derivatives(hf, jnp.array(t)))).max() < 1e-12
    v, d, _ = planning.derivatives(hf, jnp.array(0.37 * T))
    assert float(v) == pytest.approx(3e-5, rel=1e-12) and abs(float(d)) < 1e-12


def test_qy_fit_passes_through_the_ends(params, ws):
    _, qs, qe, fit = side_move(params, ws, -15.0, 1.0)
    for q in (qs, qe):
        assert abs(float(planning.qy_of_alpha(fit, jnp.array(q[2]))) - q[1]) < 1e-12


def test_zero_dynamics_residual_along_plan(params, ws):
    # J0ᵀ(M q̈ + D q̇ + G) ≤ 1e-8 relative to |J0|·|M q̈ + D q̇ + G| at every sample.
    pl, *_ = side_move(params, ws, -15.0, 1.0)

    def rel(q, qd, qdd):
        f = model.mass_matrix(params) @ qdd + model.damping_matrix(params, q) @ qd + model.generalized_force(params, q)
        j0 = planning.annihilator(params, q)
        return jnp.abs(j0 @ f) / (jnp.linalg.norm(j0) * jnp.linalg.norm(f))

    assert float(jax.vmap(rel)(pl.q, pl.qd, pl.qdd).max()) < 1e-8


def test_input_recomputed_by_finite_differences(params, ws):
    # q̇, q̈ from 6th-order central differences of the sampled q(t); then
    # u = (J Jᵀ)⁻¹ J (M q̈ + D q̇ + G) independently; agreement to 1e-6 of û.
    pl, *_ = side_move(params, ws, -15.0, 1.0)
    q = np.asarray(pl.q)
    c1 = np.array([-1 / 60, 3 / 20, -3 / 4, 0, 3 / 4, -3 / 20, 1 / 60]) / DT
    c2 = np.array([1 / 90, -3 / 20, 3 / 2, -49 / 18, 3 / 2, -3 / 20, 1 / 90]) / DT**2
    ks = np.arange(3, len(q) - 3, 97)
    for k in ks:
        win = q[k - 3:k + 4]
        qd, qdd = c1 @ win, c2 @ win
        J = np.asarray(model.actuation_jacobian(params, jnp.array(q[k])))
        f = (np.asarray(model.mass_matrix(params)) @ qdd
             + np.asarray(model.damping_matrix(params, jnp.array(q[k]))) @ qd
             + np.asarray(model.generalized_force(params, jnp.array(q[k]))))
        u = np.linalg.solve(J @ J.T, J @ f)
        assert np.abs(u - np.asarray(pl.u[k])).max() < 1e-6 * params.u_max


@pytest.mark.parametrize("alpha_end, duration", [(-15.0, 1.0), (-8.0, 2.0)])
def test_within_side_moves_are_feasible_and_tracked(params, ws, alpha_end, duration):
    # u ∈ U at every sample, and the PFL closed loop (saturation on) from
    # q_start tracks the plan: max task-space error < 1e-5 (m, m, rad).
    pl, qs, qe, _ = side_move(params, ws, alpha_end, duration)
    rep = planning.feasibility(params, pl)
    assert bool(rep.feasible), rep
    r = simulate.closed_loop(params, control.Gains(), pl.q[0], pl.qd[0], pl.ref, DT)
    err = np.abs(np.asarray(r.q - pl.q)).max()
    assert err < 1e-5
    assert np.abs(np.asarray(pl.q[-1]) - qe).max() < 1e-4  # arrives at the end equilibrium


def test_paper_crossing_is_infeasible_and_reported(params, ws):
    # The paper-faithful crossing (0 V pose to 0 V pose, monotone quintic in α,
    # qy fitted over A) needs inputs far outside U on this robot (design.md §3).
    qs = np.asarray(workspace.rest_pose(params, +1))
    qe = np.asarray(workspace.rest_pose(params, -1))
    fit = planning.fit_qy(planning.path_through_set(ws["q"], qs, qe), qs, qe)
    r = planning.random_retry(params, planning.quintic(qs[2], qe[2], 1.0), fit, qs[0], 1.0, DT, max_iter=3)
    assert not bool(r.report.feasible)
    assert float(r.report.u_max) > params.u_max or float(r.report.u_min) < 0
    assert r.iterations == 3


def test_within_side_sinusoid_is_feasible_and_tracked(params, ws):
    # 2°, 0.5 Hz about the stable pose nearest −20°, 2 s: u ∈ U, and the
    # closed loop tracks it to < 1e-5 (measured 3e-13).
    r = planning.run_task(params, ws["q"], ws["stable"], "sine", np.radians(2.0), 0.5, 2.0, np.radians(-20.0),
                          max_iter=5)
    assert bool(r.report.feasible), r.report
    assert r.closed_loop_u_ok and r.tracking_max < 1e-5


def test_unstable_start_is_reported_as_diverged_not_nan(params, ws):
    # A sine about the unstable straight pose: the zero dynamics blow up; the
    # report says so instead of returning NaN as a plan.
    r = planning.run_task(params, ws["q"], ws["stable"], "sine", np.radians(24.0), 0.5, 2.0, 0.0, max_iter=1)
    assert bool(r.report.diverged) and not bool(r.report.feasible)


def test_no_equilibrium_near_requested_angle_is_an_error(params, ws):
    with pytest.raises(planning.PlanningError, match="no equilibrium within"):
        planning.nearest_equilibrium(ws["q"], ws["stable"], np.radians(40.0))
