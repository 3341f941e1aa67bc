"""Algorithm 2: profiles, zero dynamics, inverse dynamics, feasibility and tracking."""

import numpy as np
import pytest
import jax
import jax.numpy as jnp

from dejax import control, model, planning, simulate, workspace
from reference import input_error_by_finite_differences, zero_dynamics_relative_residual

pytestmark = pytest.mark.slow

DT = 1e-4


@pytest.fixture(scope="module")
def ws(paper_workspace):
    # The reproduce grid. The paper parametrization is sensitive to which
    # equilibria the qy fit sees: on a 120 x 120 x 240 grid the within-side
    # sinusoid below diverges (docs/algorithms.md).
    return paper_workspace


def side_move(params, ws, alpha_end_deg, duration):
    """A quintic from the 0 V pose with qx > 0 to the stable equilibrium nearest alpha_end on that side."""
    q = ws["q"][ws["stable"] & (ws["q"][:, 0] > 0)]
    qs = np.asarray(workspace.rest_pose(params, +1))
    qe = q[np.argmin(np.abs(q[:, 2] - np.radians(alpha_end_deg)))]
    fit = planning.fit_qy(planning.path_through_set(q, qs, qe), qs, qe)
    af = planning.quintic(qs[2], qe[2], duration)
    pl = planning.plan(params, af, lambda t: planning.qy_of_alpha(fit, af(t)), qs[0], duration, DT)
    return pl, qs, qe, fit


def test_derivatives_match_closed_form():
    # f = t² sin(ω t): f' and f'' in closed form; 1e-12 relative to their scale.
    w = 7.3
    f = lambda t: t**2 * jnp.sin(w * t)  # noqa: E731
    for t in (0.0, 0.13, 0.9, 2.4):
        v, d, dd = (float(x) for x in planning.derivatives(f, jnp.array(t)))
        s, c = np.sin(w * t), np.cos(w * t)
        exact = (t**2 * s, 2 * t * s + w * t**2 * c, 2 * s + 4 * w * t * c - w**2 * t**2 * s)
        scale = 1.0 + w**2 * t**2
        assert np.allclose((v, d, dd), exact, rtol=0, atol=1e-12 * scale)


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


def band_move(params, ws, alpha_end_deg, duration):
    """The same move in the band parametrization (no hump), from the workspace equilibrium nearest
    the 0 V pose (u = 0.018, 0.013 N: a start exactly at u = 0 leaves U by 2e-7 N in the first ms
    unless a hump lifts it)."""
    q = ws["q"][ws["stable"] & (ws["q"][:, 0] > 0)]
    qs = planning.nearest_equilibrium(q, np.ones(len(q), bool), np.radians(-24.27))
    qe = q[np.argmin(np.abs(q[:, 2] - np.radians(alpha_end_deg)))]
    lo, hi = sorted((qs[0], qe[0]))
    band = planning.fit_band(params, ws["q"], ws["u"], lo, hi)
    pins = planning.pin_band(band, np.stack([qs, qe]), width=min(planning.PIN_WIDTH, (hi - lo) / 4))
    pl = planning.plan_band(params, band, pins, planning.quintic(qs[0], qe[0], duration), lambda t: 0.0 * t,
                            qs[0], duration, DT)
    return pl, qs, qe, band, pins


MOVES = {"paper": side_move, "band": band_move}


@pytest.mark.parametrize("par", ["paper", "band"])
def test_zero_dynamics_residual_along_plan(params, ws, par):
    # J0ᵀ(M q̈ + D q̇ + G) ≤ 1e-8 relative to |J0|·max(|M q̈ + D q̇ + G|, DEA force scale) at every sample.
    pl, *_ = MOVES[par](params, ws, -15.0, 1.0)
    assert zero_dynamics_relative_residual(params, pl) < 1e-8


@pytest.mark.parametrize("par", ["paper", "band"])
def test_input_recomputed_by_finite_differences(params, ws, par):
    # q̇, q̈ from 6th-order central differences of the sampled q(t); then
    # u = (J Jᵀ)⁻¹ J (M q̈ + D q̇ + G) independently; agreement to 1e-6 of û.
    pl, *_ = MOVES[par](params, ws, -15.0, 1.0)
    assert input_error_by_finite_differences(params, pl, DT, 97) < 1e-6 * params.u_max


@pytest.mark.parametrize("par", ["paper", "band"])
@pytest.mark.parametrize("alpha_end, duration", [(-15.0, 1.0), (-8.0, 2.0)])
def test_within_side_moves_are_feasible_and_tracked(params, ws, alpha_end, duration, par):
    # u ∈ U at every sample, and the PFL closed loop (saturation on) from
    # q_start tracks the plan: max task-space error < 1e-5 (m, m, rad)
    # (measured ≤ 3e-13 paper, ≤ 4e-14 band).
    pl, qs, qe, *_ = MOVES[par](params, ws, alpha_end, duration)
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
    make = planning.paper_planner(params, planning.quintic(qs[2], qe[2], 1.0), fit, qs[0], 1.0, DT)
    r = planning.random_retry(params, planning.jit_attempt(params, make), max_iter=3)
    assert not bool(r.report.feasible)
    assert float(r.report.u_max) > params.u_max or float(r.report.u_min) < 0
    assert r.iterations == 3


def test_within_side_sinusoid_is_feasible_and_tracked(params, ws):
    # 2°, 0.5 Hz about the stable pose nearest −20°, 2 s: u ∈ U, and the
    # closed loop tracks it to < 1e-5 (measured 3e-13).
    r = planning.run_task(params, ws["q"], ws["u"], ws["stable"], "sine", np.radians(2.0), 0.5, 2.0,
                          np.radians(-20.0), max_iter=5, parametrization="paper")
    assert bool(r.report.feasible), r.report
    assert r.closed_loop_u_ok and r.tracking_max < 1e-5


def test_unstable_start_is_reported_as_diverged_not_nan(params, ws):
    # Fig. 5 in the paper parametrization: the zero dynamics blow up; the
    # report says so instead of returning NaN as a plan.
    r = planning.run_task(params, ws["q"], ws["u"], ws["stable"], "sine", np.radians(24.0), 0.5, 2.0, 0.0,
                          max_iter=1, parametrization="paper")
    assert bool(r.report.diverged) and not bool(r.report.feasible)


def test_no_equilibrium_near_requested_angle_is_an_error(params, ws):
    with pytest.raises(planning.PlanningError, match="no equilibrium within"):
        planning.nearest_equilibrium(ws["q"], ws["stable"], np.radians(40.0))


def test_band_centreline_is_exact_statics_and_interpolated(params, ws):
    # Every centre point is an equilibrium (|F| ≤ 1e-12 of |J0|·|G_b + G_g|),
    # its static input is in U, the Chebyshev interpolant matches exact points
    # between the nodes to 1e-9 m, and the pinned path hits both ends to 1e-12.
    _, qs, qe, band, pins = band_move(params, ws, -8.0, 2.0)
    assert float(band.interp_error) < 1e-9
    assert float(band.margin) > 0.05  # N: the centre keeps well inside U
    xs = np.linspace(float(band.lo), float(band.hi), 7)
    guess = np.asarray(jax.vmap(lambda x: planning.band_centre(band, x))(jnp.asarray(xs)))[:, 1:]
    q, res = planning._band._centre_points(params, jnp.asarray(xs), jnp.asarray(guess))
    assert float(res.max()) <= 1.0
    for qq in np.asarray(q):
        F = planning.unactuated_balance(params, jnp.array(qq))
        scale = np.linalg.norm(planning.annihilator(params, jnp.array(qq))) * np.linalg.norm(
            model.passive_force(params, jnp.array(qq)))
        assert abs(float(F)) <= 1e-12 * scale
        u = np.asarray(model.static_input(params, jnp.array(qq)))
        assert (u > 0).all() and (u < params.u_max).all()
    for qq in (qs, qe):
        assert np.abs(np.asarray(planning.pinned_centre(band, pins, jnp.array(qq[0]))) - qq)[1:].max() < 1e-12


def test_chebyshev_jet_matches_numpy_chebder():
    # The exact derivative series against NumPy's chebder/chebval (an independent
    # implementation), on 48 random coefficients per row: 1e-12 of the largest value.
    C = np.polynomial.chebyshev
    c = np.random.default_rng(7).normal(size=(3, 48))
    for x in (-1.0, -0.61, 0.0, 0.33, 1.0):
        got = planning.chebyshev_jet(jnp.asarray(c), jnp.array(x))
        for order, g in enumerate(got):
            want = np.array([C.chebval(x, C.chebder(row, order)) if order else C.chebval(x, row) for row in c])
            assert np.abs(np.asarray(g) - want).max() <= 1e-12 * np.abs(want).max()


def test_pinned_centre_jet_matches_autodiff(params, ws):
    # Position, rate and acceleration of the pinned centreline along a quintic
    # station against nested forward-mode autodiff of pinned_centre: 1e-10 relative.
    _, qs, qe, band, pins = band_move(params, ws, -8.0, 2.0)
    xf = planning.quintic(float(qs[0]), float(qe[0]), 2.0)
    f = lambda s: planning.pinned_centre(band, pins, xf(s))  # noqa: E731
    got, want = [], []
    for t in (0.0, 0.37, 1.1, 2.0):
        tt = jnp.array(t)
        got.append(np.array(planning.pinned_centre_jet(band, pins, *planning.derivatives(xf, tt))))
        want.append(np.array([f(tt), jax.jacfwd(f)(tt), jax.jacfwd(jax.jacfwd(f))(tt)]))
    got, want = np.array(got), np.array(want)  # [time, order, coordinate]
    scale = np.abs(want).max(axis=(0, 2), keepdims=True)  # per derivative order
    assert (np.abs(got - want) <= 1e-10 * scale).all()
    # Vectorised over time, as plan_band evaluates it (f64[coordinate, time] per order).
    ts = jnp.array([0.0, 0.37, 1.1, 2.0])
    vec = np.array(planning.pinned_centre_jet(band, pins, *planning.derivatives(xf, ts))).transpose(2, 0, 1)
    assert (np.abs(vec - want) <= 1e-10 * scale).all()


def test_band_beats_paper_where_the_qy_fit_fails(params, ws):
    # A 5 deg, 1 Hz sinusoid about -15 deg: the paper's qy fit needs inputs
    # outside U (measured -0.40 .. 1.48 N); along the band they stay inside
    # (measured 0.20 .. 0.56 N), and the closed loop tracks to < 1e-5.
    args = (ws["q"], ws["u"], ws["stable"], "sine", np.radians(5.0), 1.0, 2.0, np.radians(-15.0))
    paper = planning.run_task(params, *args, max_iter=0, parametrization="paper")
    band = planning.run_task(params, *args, max_iter=0, parametrization="band")
    assert not bool(paper.report.feasible)
    assert bool(band.report.feasible) and float(band.report.margin) > 0.05
    assert band.closed_loop_u_ok and band.tracking_max < 1e-5


# Quintic Hermite basis on s ∈ [0, 1] (numpy.polyval order, highest power first):
# value/rate/acceleration at s = 0 (h0*) and at s = 1 (h1*).
_H = np.array([
    [-6, 15, -10, 0, 0, 1], [-3, 8, -6, 0, 1, 0], [-0.5, 1.5, -1.5, 0.5, 0, 0],
    [6, -15, 10, 0, 0, 0], [-3, 7, -4, 0, 0, 0], [0.5, -1, 0.5, 0, 0, 0]], float)


_H_DERIV = [np.stack([np.polyder(c, d) if d else c for c in _H]) for d in range(3)]  # d-th derivatives


def _hermite5(t, t0, h, y0, y1):
    """Value, rate and acceleration at t of the quintic Hermite interpolant of (y, ẏ, ÿ) samples y0, y1."""
    s = (t - t0) / h
    ys = np.stack([y0[0], h * y0[1], h**2 * y0[2], y1[0], h * y1[1], h**2 * y1[2]])  # f64[6, ...]
    return [np.tensordot(np.polyval(hd.T, s), ys, 1) / h**d
            for d, hd in enumerate(_H_DERIV)]


def test_closed_loop_on_a_plan_matches_solve_ivp(params, ws):
    # The PFL closed loop (saturation on) on a band plan, started 0.2 mm off
    # in qx, against SciPy's DOP853 (rtol 1e-10) with the same law and a
    # quintic-Hermite reference through the plan's samples: < 1e-6 relative.
    from scipy.integrate import solve_ivp

    pl, *_ = band_move(params, ws, -15.0, 1.0)
    n = 2000  # 0.2 s
    q0 = np.asarray(pl.q[0]) + np.array([2e-4, 0.0, 0.0])
    ours = simulate.closed_loop(params, control.Gains(), jnp.asarray(q0), pl.qd[0],
                                control.Reference(*(a[:n + 1] for a in pl.ref)), DT)
    za, zd, zdd = (np.asarray(a) for a in pl.ref)

    def ref_at(t):
        k = min(int(t / DT), n - 1)
        v = _hermite5(t, k * DT, DT, (za[k], zd[k], zdd[k]), (za[k + 1], zd[k + 1], zdd[k + 1]))
        return control.Reference(*v)  # numpy: the jitted law takes it without a conversion per call

    law = jax.jit(lambda x, r: simulate.plant_rhs(params, x, control.pfl_input(params, control.Gains(), x[:3],
                                                                                x[3:], r, True)))
    sol = solve_ivp(lambda t, x: np.asarray(law(jnp.asarray(x), ref_at(t))), (0.0, n * DT),
                    np.concatenate([q0, np.asarray(pl.qd[0])]), method="DOP853", rtol=1e-10, atol=1e-13,
                    t_eval=np.arange(0, n + 1, 200) * DT, max_step=DT)
    got = np.asarray(ours.q)[::200]
    err = np.abs(got - sol.y[:3].T).max(axis=0) / np.abs(sol.y[:3]).max(axis=1)
    assert err.max() < 1e-6


def test_each_task_names_the_failing_task():
    # planning.each_task (refinement.task_specs, input_space.input_batch): results in order; the first
    # PlanningError re-raised with the task's number (its place, or the given numbers).
    def build(x):
        if x < 0:
            raise planning.PlanningError(f"x={x} must be >= 0")
        return 2 * x

    assert planning.each_task(build, [(1,), (2,)]) == [2, 4]
    with pytest.raises(planning.PlanningError, match=r"^task 1: x=-1 must be >= 0$"):
        planning.each_task(build, [(1,), (-1,), (-2,)])
    with pytest.raises(planning.PlanningError, match=r"^task 7: x=-1"):
        planning.each_task(build, [(1,), (-1,)], numbers=[4, 7])
