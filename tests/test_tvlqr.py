"""TVLQR (``dejax.control._tvlqr``): ZOH linearisation, Riccati against SciPy, the exported schedule."""

from __future__ import annotations

import dataclasses

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from test_sampled import U0, P, make_plan

from dejax import model
from dejax.control import _tvlqr as tv
from dejax.io import _robustness as rio
from dejax.simulate import _sampled as sm


def test_zoh_linearization_matches_finite_differences():
    plan = make_plan()
    x = jnp.concatenate([plan.q[500], plan.qd[500]])
    u = plan.u[500]
    _, A, B = jax.jit(tv.zoh_linearization, static_argnums=(3, 4))(P, x, u, 1e-3, 10)
    xu = np.concatenate([np.asarray(x), np.asarray(u)])
    h = np.array([1e-7, 1e-7, 1e-6, 1e-5, 1e-5, 1e-4, 1e-5, 1e-5])
    steps = np.concatenate([np.diag(h), -np.diag(h)])
    vals = np.asarray(jax.jit(jax.vmap(lambda d: tv.period_map(P, xu[:6] + d[:6], xu[6:] + d[6:], 1e-3, 10)))(
        jnp.asarray(steps)))
    fd = ((vals[:8] - vals[8:]) / (2 * h[:, None])).T
    jac = np.concatenate([np.asarray(A), np.asarray(B)], axis=1)
    scale = np.abs(jac).max(axis=0) + 1e-12
    assert np.max(np.abs(jac - fd) / scale) < 1e-6


def test_the_schedule_is_linearised_in_blocks_of_one_program():
    # A plan of 301 control instants (two blocks of LINEARIZE_BLOCK = 256, the second padded) gets
    # the linearisation of each of its own samples, and the second plan length reuses the program.
    plan = make_plan(hold=0.2)
    t, x, u = tv.reference_at_rate(plan, 1000.0)
    assert x.shape[0] == 301 and 301 % tv.LINEARIZE_BLOCK
    tv._PROGRAMS.clear()
    S = tv.design_tvlqr(P, plan, rate_hz=1000.0)
    whole = jax.jit(jax.vmap(lambda xx, uu: tv.zoh_linearization(P, xx, uu, 1e-3, 10)))(x, u)
    for got, want in zip((S.x_pred, S.A, S.B), whole):
        assert got.shape == want.shape
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-13,
                                   atol=1e-13 * np.abs(np.asarray(want)).max())
    tv.design_tvlqr(P, make_plan(), rate_hz=1000.0)  # 151 instants
    (lin,) = [v for k, v in tv._PROGRAMS._items.items() if k[0] == "linearize"]
    assert len(lin._calls) == 1


def test_the_design_with_traced_parameters_is_one_traced_call():
    # Under an outer jit (the parameters traced) the linearisation is traced whole, not in blocks:
    # the same gains as the concrete design.
    plan = make_plan()
    want = tv.design_tvlqr(P, plan, rate_hz=1000.0)
    got = jax.jit(lambda p: tv.design_tvlqr(p, plan, rate_hz=1000.0))(P)
    for name in ("K", "A", "B", "L"):
        a = np.asarray(getattr(want, name))
        np.testing.assert_allclose(np.asarray(getattr(got, name)), a, rtol=1e-9, atol=1e-12 * np.abs(a).max())


def _equilibrium_system():
    q = make_plan().q[0]
    x = jnp.concatenate([q, jnp.zeros(3)])
    _, A, B = jax.jit(tv.zoh_linearization, static_argnums=(3, 4))(P, x, U0, 1e-3, 10)
    J = model.actuation_jacobian(P, q)
    Aa = np.zeros((8, 8))
    Aa[:6, :6], Aa[6:, :3], Aa[6:, 6:] = A, -1e-3 * np.asarray(J), np.eye(2)
    Ba = np.zeros((8, 2))
    Ba[:6] = B
    Q, R = (np.asarray(m) for m in tv.weights(P, tv.Tolerances()))
    return x, Aa, Ba, Q, R


def test_time_invariant_gains_agree_with_scipy_dare():
    x, Aa, Ba, Q, R = _equilibrium_system()
    Pd = scipy.linalg.solve_discrete_are(Aa, Ba, Q, R)
    Kd = np.linalg.solve(R + Ba.T @ Pd @ Ba, Ba.T @ Pd @ Aa)
    n = 3000
    A = jnp.broadcast_to(Aa, (n, 8, 8))
    B = jnp.broadcast_to(Ba, (n, 8, 2))
    riccati = jax.jit(tv.riccati)
    K_stat = np.asarray(riccati(A, B, jnp.asarray(Q), jnp.asarray(R), jnp.asarray(Pd)))
    assert np.max(np.abs(K_stat - Kd[None])) < 1e-6 * np.abs(Kd).max()
    K = np.asarray(riccati(A, B, jnp.asarray(Q), jnp.asarray(R), jnp.asarray(Q)))
    assert np.max(np.abs(K[0] - Kd)) < 1e-6 * np.abs(Kd).max()
    # design_tvlqr on a constant reference builds the same system (its Ki is minus the integral block)
    m = 40
    S = tv.design_tvlqr(P, (jnp.arange(m) * 1e-3, jnp.broadcast_to(x, (m, 6)), jnp.broadcast_to(U0, (m, 2))),
                        rate_hz=1000.0)
    Km = K[-m:]
    assert np.max(np.abs(np.asarray(S.K) - Km[:, :, :6])) < 1e-8 * np.abs(Kd).max()
    assert np.max(np.abs(np.asarray(S.Ki) + Km[:, :, 6:])) < 1e-8 * np.abs(Kd).max()


def _numpy_lengths(p, q):
    """``l_DE(q)`` written out again in NumPy (geometry of the model docstring)."""
    s = np.array([-1.0, 1.0])
    bx = s * p.b
    px = q[0] + s * p.a * np.cos(q[2])
    py = q[1] + s * p.a * np.sin(q[2])
    return np.hypot(px - bx, py)


def test_time_invariant_disturbance_filter_agrees_with_scipy_dare():
    # The filter with an input disturbance, x⁺ = A x + B (u + d), d⁺ = d, measured y = q: on a
    # constant system its gains tend to the steady-state Kalman gain of the dual Riccati equation.
    x, Aa, Ba, _, _ = _equilibrium_system()
    A, B = Aa[:6, :6], Ba[:6]
    F = np.block([[A, B], [np.zeros((2, 6)), np.eye(2)]])
    C = np.eye(3, 8)
    tol = tv.Tolerances(disturbance_std=3e-5)
    Qn = np.diag(np.concatenate([np.asarray(tol.process_std), [3e-5, 3e-5]]) ** 2)
    Rm = np.diag(np.array([1e-5, 1e-5, 8.7e-4]) ** 2)
    Pp = scipy.linalg.solve_discrete_are(F.T, C.T, Qn, Rm)  # the predicted covariance
    Ls = Pp @ C.T @ np.linalg.inv(C @ Pp @ C.T + Rm)
    n = 4000
    L = np.asarray(jax.jit(tv.kalman_gains)(jnp.broadcast_to(F, (n, 8, 8)), jnp.asarray(Qn), jnp.asarray(Rm),
                                            jnp.asarray(Pp)))
    assert np.max(np.abs(L[-1] - Ls) / (np.abs(Ls).max(axis=1, keepdims=True) + 1e-300)) < 1e-6
    # The design builds that system: its gains are those of this filter from its prior (the
    # measurement variance on q, the process variance on q̇ and on d).
    m = 200
    S = tv.design_tvlqr(P, (jnp.arange(m) * 1e-3, jnp.broadcast_to(x, (m, 6)), jnp.broadcast_to(U0, (m, 2))),
                        rate_hz=1000.0, tolerances=tol, noise_std=(1e-5, 1e-5, 8.7e-4))
    F = np.block([[np.asarray(S.A[0]), np.asarray(S.B[0])], [np.zeros((2, 6)), np.eye(2)]])
    P0 = np.diag(np.concatenate([[1e-5, 1e-5, 8.7e-4], np.asarray(tol.process_std[3:]), [3e-5, 3e-5]]) ** 2)
    want = np.asarray(tv.kalman_gains(jnp.broadcast_to(F, (m, 8, 8)), jnp.asarray(Qn), jnp.asarray(Rm), jnp.asarray(P0)))
    got = np.concatenate([np.asarray(S.L), np.asarray(S.Ld)], axis=1)
    assert np.max(np.abs(got - want)) <= 1e-9 * np.abs(want).max()
    assert np.abs(np.asarray(S.Ld)).max() > 0
    S0 = tv.design_tvlqr(P, make_plan(), rate_hz=1000.0)  # none by default
    assert np.array_equal(np.asarray(S0.Ld), np.zeros((S0.L.shape[0], 2, 3)))


@pytest.mark.parametrize("disturbance_std", [0.0, 3e-5])
def test_exported_schedule_run_by_an_independent_loop(tmp_path, disturbance_std):
    # On a plant 3 % stiffer than the law's model, so that the disturbance estimate has work to do.
    plan = make_plan()
    S = tv.design_tvlqr(P, plan, rate_hz=1000.0, hold_s=0.05, tolerances=tv.Tolerances(disturbance_std=disturbance_std))
    plant = dataclasses.replace(P, E_beam=1.03 * P.E_beam)
    path = tmp_path / "T.h5"
    with h5py.File(path, "w") as f:
        rio.write_controller(f, S)
    with pytest.raises(Exception, match="already holds"), h5py.File(path, "a") as f:
        rio.write_controller(f, S)
    back = rio.read_controller(path)
    assert back.rate_hz == 1000.0 and np.array_equal(np.asarray(back.K), np.asarray(S.K))
    assert np.array_equal(np.asarray(back.Ld), np.asarray(S.Ld))
    lib = jax.jit(lambda: sm.sampled_closed_loop(plant, sm.SampledTVLQR(P, back), S.x_ref[0]))()
    # The lab's loop: NumPy law and filter from the file; the plant is the library's one-period map.
    with h5py.File(path, "r") as f:
        g = {k: f["controller"][k][()] for k in rio.SCHEDULE_FIELDS}
        rate, umax = float(f["controller"].attrs["rate_hz"]), float(f["controller"].attrs["u_max"])
    step = jax.jit(lambda x, u: tv.period_map(plant, x, u, 1.0 / rate, tv.substeps(rate)))
    x = np.asarray(S.x_ref[0])
    xpred, dpred, s = g["x_ref"][0].copy(), np.zeros(2), np.zeros(2)
    qs, ds = [x[:3]], []
    for k in range(len(g["t"]) - 1):
        xhat = xpred + g["L"][k] @ (x[:3] - xpred[:3])
        dhat = dpred + g["Ld"][k] @ (x[:3] - xpred[:3])
        u = np.clip(g["u_ff"][k] + g["K"][k] @ (g["x_ref"][k] - xhat) + g["Ki"][k] @ s - dhat, 0.0, umax)
        s = s + (g["l_ref"][k] - _numpy_lengths(P, xhat[:3])) / rate
        xpred = g["x_pred"][k] + g["A"][k] @ (xhat - g["x_ref"][k]) + g["B"][k] @ (u + dhat - g["u_ff"][k])
        dpred = dhat
        x = np.asarray(step(jnp.asarray(x), jnp.asarray(u)))
        qs.append(x[:3])
        ds.append(dhat)
    assert np.max(np.abs(np.array(qs) - np.asarray(lib.q))) < 1e-10
    assert (np.abs(np.array(ds)).max() > 1e-4 * P.u_max) == (disturbance_std > 0)


def test_the_disturbance_estimate_finds_an_input_bias_and_the_law_cancels_it():
    # Held at an equilibrium (constant schedule), the plant is driven by u + d_true, a constant bias
    # the model does not know. The loop is written here: the plant is the one-period map at
    # u + d_true, the filter and law those of the docs (execution.md §2). d̂ must converge to d_true
    # (sign and size), and the pose must stay where the schedule holds it.
    x, *_ = _equilibrium_system()
    m = 600
    S = tv.design_tvlqr(P, (jnp.arange(m) * 1e-3, jnp.broadcast_to(x, (m, 6)), jnp.broadcast_to(U0, (m, 2))),
                        rate_hz=1000.0, tolerances=tv.Tolerances(disturbance_std=1e-3))
    d_true = np.array([0.01, -0.008])
    step = jax.jit(lambda x, u: tv.period_map(P, x, u, 1e-3, tv.substeps(1000.0)))
    g = {k: np.asarray(getattr(S, k)) for k in ("x_ref", "u_ff", "K", "Ki", "x_pred", "A", "B", "L", "Ld", "l_ref")}
    xt, xpred, dpred, s = np.asarray(x), g["x_ref"][0].copy(), np.zeros(2), np.zeros(2)
    for k in range(m - 1):
        xhat = xpred + g["L"][k] @ (xt[:3] - xpred[:3])
        dhat = dpred + g["Ld"][k] @ (xt[:3] - xpred[:3])
        u = np.clip(g["u_ff"][k] + g["K"][k] @ (g["x_ref"][k] - xhat) + g["Ki"][k] @ s - dhat, 0.0, float(P.u_max))
        s = s + (g["l_ref"][k] - _numpy_lengths(P, xhat[:3])) * 1e-3
        xpred = g["x_pred"][k] + g["A"][k] @ (xhat - g["x_ref"][k]) + g["B"][k] @ (u + dhat - g["u_ff"][k])
        dpred = dhat
        xt = np.asarray(step(jnp.asarray(xt), jnp.asarray(u + d_true)))
    np.testing.assert_allclose(dhat, d_true, rtol=0.02)
    assert np.abs(xt[:3] - np.asarray(x[:3])).max() < 1e-3 * np.abs(np.asarray(x[:3])).max()


def test_a_schedule_written_without_a_disturbance_gain_reads_as_none(tmp_path):
    S = tv.design_tvlqr(P, make_plan(), rate_hz=1000.0)
    path = tmp_path / "old.h5"
    with h5py.File(path, "w") as f:
        rio.write_controller(f, S)
        del f["controller/Ld"]
    back = rio.read_controller(path)
    assert np.array_equal(np.asarray(back.Ld), np.zeros((S.L.shape[0], 2, 3)))
    with h5py.File(path, "a") as f:
        del f["controller/L"]
    with pytest.raises(Exception, match=r"incomplete \(missing \['L'\]\)"):
        rio.read_controller(path)


def test_bad_rates():
    plan = make_plan()
    for bad, msg in ((0.0, "must be a finite number > 0"), (-1.0, "must be a finite number > 0"),
                     (3000.0, "does not divide"), (7.0, "does not divide"), ("x", "is not a number")):
        with pytest.raises(tv.RateError, match=msg) as exc:
            tv.design_tvlqr(P, plan, rate_hz=bad)
        assert "\n" not in str(exc.value)
    with pytest.raises(tv.RateError, match="not a whole number"):
        tv.control_grid(np.arange(2506) * 1e-4, 1000.0)
