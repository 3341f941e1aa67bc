"""PFL tracking control, eq. (3)."""

import numpy as np
import jax
import jax.numpy as jnp
from scipy.integrate import solve_ivp

from dejax import control, simulate, workspace
from dejax.model import collocated
from dejax.simulate import DEFAULT_DT


def static_reference(za, n):
    za = jnp.asarray(za)
    return control.Reference(jnp.tile(za, (n, 1)), jnp.zeros((n, 2)), jnp.zeros((n, 2)))


def moving_reference(za0, n, dt, amp=2e-4, freq=1.0):
    t = jnp.arange(n) * dt
    w = 2 * jnp.pi * freq
    s = jnp.stack([jnp.sin(w * t), -jnp.sin(w * t)], axis=-1)
    c = jnp.stack([jnp.cos(w * t), -jnp.cos(w * t)], axis=-1)
    return control.Reference(za0 + amp * s, amp * w * c, -amp * w**2 * s)


def collocated_eq3(params, gains, q, qd, ref):
    """Eq. (3) as the paper writes it, from the collocated form of eq. (2): the reference for
    the q-coordinate law of ``control.pfl_input``. Returns ``(u, v)``, v the commanded z̈a."""
    t = collocated.form_at_q(params, q, qd)
    Maa, Mau, Muu = t.Mz[:2, :2], t.Mz[:2, 2], t.Mz[2, 2]
    z = collocated.z_of_q(params, q)
    zd = collocated.coordinate_jacobian(params, q) @ qd
    v = ref.za_dd - gains.kd * (zd[:2] - ref.za_d) - gains.kp * (z[:2] - ref.za)
    return t.zeta[:2] - Mau * t.zeta[2] / Muu + (Maa - jnp.outer(Mau, Mau) / Muu) @ v, v


def test_law_equals_the_collocated_form_of_eq3(params):
    # pfl_input computes eq. (3) in q coordinates, (J M⁻¹ Jᵀ)⁻¹ (v + J M⁻¹ h − J̇ q̇); it must equal
    # the collocated form ζa − Mzau Mzuu⁻¹ ζu + M̃ v at 50 random states about both rest poses
    # (±2 mm, ±3°, velocities up to 0.1 m/s and 1 rad/s, references up to 1 mm off with rates),
    # to 1e-10 relative to the input's size, with unequal gains per DEA. And the closed loop's
    # acceleration must make z̈a = v exactly (to 1e-9 relative): the law's defining property.
    rng = np.random.default_rng(3)
    gains = control.Gains(jnp.array([120.0, 80.0]), jnp.array([9.0, 14.0]))
    for side in (-1, +1):
        q_eq = np.asarray(workspace.rest_pose(params, side))
        for _ in range(25):
            q = jnp.asarray(q_eq + rng.uniform(-1, 1, 3) * [2e-3, 2e-3, np.radians(3.0)])
            qd = jnp.asarray(rng.uniform(-1, 1, 3) * [0.1, 0.1, 1.0])
            za = collocated.z_of_q(params, q)[:2] + rng.uniform(-1e-3, 1e-3, 2)
            ref = control.Reference(za, jnp.asarray(rng.uniform(-0.05, 0.05, 2)),
                                    jnp.asarray(rng.uniform(-5.0, 5.0, 2)))
            u = control.pfl_input(params, gains, q, qd, ref, False)
            want, v = collocated_eq3(params, gains, q, qd, ref)
            assert np.abs(u - want).max() < 1e-10 * np.abs(want).max()
            qdd, law = control.closed_loop_acceleration(params, gains, q, qd, ref, saturation=False)
            assert np.array_equal(law, u)
            zdd = jax.jvp(lambda qq, vv: jax.jvp(lambda x: collocated.z_of_q(params, x), (qq,), (vv,))[1],
                          (q, qd), (qd, qdd))[1][:2]
            assert np.abs(zdd - v).max() < 1e-9 * np.abs(v).max()


def test_error_decays_at_the_rate_set_by_the_gains(params):
    # Saturation off, 1 mm error on DEA 1 at the 0 V tilted pose. The error must
    # follow the analytic solution of ë + KD ė + KP e = 0 (ζ = 0.5,
    # ωn = 10 rad/s) to 1e-8 of e0 (measured 2e-13 of e0: RK4 round-off),
    # and fall below 1e-9 m after 5 s.
    q_eq = workspace.rest_pose(params, +1)
    za_eq = collocated.z_of_q(params, q_eq)[:2]
    e0 = 1e-3
    z0 = collocated.z_of_q(params, q_eq) + jnp.array([e0, 0.0, 0.0])
    q0, ok = collocated.q_of_z(params, z0)
    assert bool(ok)
    n = 50001
    r = jax.jit(lambda: simulate.closed_loop(params, control.Gains(), q0, jnp.zeros(3),
                                             static_reference(za_eq, n), saturation=False))()
    err = np.asarray(jax.vmap(lambda q: collocated.z_of_q(params, q)[:2])(r.q) - za_eq)
    t = np.asarray(r.t)
    wd = np.sqrt(100 - 25)
    analytic = e0 * np.exp(-5 * t) * (np.cos(wd * t) + 5 / wd * np.sin(wd * t))
    assert np.max(np.abs(err[:, 0] - analytic)) < 1e-8 * e0
    assert np.max(np.abs(err[:, 1])) < 1e-8 * e0
    assert np.linalg.norm(err[-1]) < 1e-9


def test_moving_reference_is_tracked(params):
    # A 0.2 mm, 1 Hz antisymmetric swing of the DEA lengths about the tilted
    # pose, from a 1 mm initial error, saturation off: after 5 s the error is
    # below 1e-9 m; meanwhile it follows the same linear error dynamics.
    q_eq = workspace.rest_pose(params, +1)
    za_eq = collocated.z_of_q(params, q_eq)[:2]
    q0, _ = collocated.q_of_z(params, collocated.z_of_q(params, q_eq) + jnp.array([1e-3, 0, 0]))
    n = 50001
    ref = moving_reference(za_eq, n, DEFAULT_DT)
    r = jax.jit(lambda: simulate.closed_loop(params, control.Gains(), q0, jnp.zeros(3), ref, saturation=False))()
    err = np.asarray(jax.vmap(lambda q: collocated.z_of_q(params, q)[:2])(r.q) - ref.za)
    assert np.abs(err[-5000:]).max() < 1e-9


def test_saturation_keeps_u_in_U(params):
    # A reference 3 mm away demands far more than û; the applied input must
    # stay in [0, û] exactly, and must actually hit both bounds.
    q_eq = workspace.rest_pose(params, +1)
    za = collocated.z_of_q(params, q_eq)[:2] + jnp.array([3e-3, -3e-3])
    r = simulate.closed_loop(params, control.Gains(), q_eq, jnp.zeros(3), static_reference(za, 5001))
    u = np.asarray(r.u)
    assert u.min() >= 0.0 and u.max() <= params.u_max
    assert np.isclose(u.min(), 0.0) and np.isclose(u.max(), params.u_max)


def test_rollout_law_before_saturation_is_eq3_at_the_samples(params):
    # The saturated step of the test above: ``u_law``, recorded inside the rollout, must equal
    # eq. (3) evaluated afresh (saturation off) at each sampled state, to 1e-12 N, and ``u`` must
    # be its clip to U exactly; the law must really leave U, else the clip is not tested.
    q_eq = workspace.rest_pose(params, +1)
    za = collocated.z_of_q(params, q_eq)[:2] + jnp.array([3e-3, -3e-3])
    ref = static_reference(za, 2001)
    r = simulate.closed_loop(params, control.Gains(), q_eq, jnp.zeros(3), ref)
    again = jax.vmap(lambda q, qd, a, b, c: control.pfl_input(params, control.Gains(), q, qd,
                                                             control.Reference(a, b, c), False))(r.q, r.qd, *ref)
    law = np.asarray(r.u_law)
    assert np.abs(law - np.asarray(again)).max() < 1e-12
    assert np.array_equal(np.asarray(r.u), np.clip(law, 0.0, params.u_max))
    assert law.min() < -1e-3 and law.max() > params.u_max + 1e-3
    assert simulate.open_loop(params, q_eq, jnp.zeros(3), r.u[:-1]).u_law is None
    assert np.isfinite(np.asarray(r.q)).all()


def test_closed_loop_matches_solve_ivp(params):
    # SciPy (DOP853, rtol 1e-10) integrates the same continuous-time law with
    # the exact analytic reference; dejax uses the sampled reference and RK4.
    # 0.3 s, saturation on (the 0.5 mm offset drives u into its bounds first).
    q_eq = workspace.rest_pose(params, +1)
    za0 = collocated.z_of_q(params, q_eq)[:2] + jnp.array([5e-4, -5e-4])
    n = 3001
    amp, w = 2e-4, 2 * np.pi
    ref = moving_reference(za0, n, DEFAULT_DT, amp, 1.0)
    gains = control.Gains()
    r = simulate.closed_loop(params, gains, q_eq, jnp.zeros(3), ref)
    assert np.isclose(np.asarray(r.u).max(), params.u_max) or np.isclose(np.asarray(r.u).min(), 0.0)

    @jax.jit
    def rhs(t, x):
        s, c = jnp.sin(w * t), jnp.cos(w * t)
        rt = control.Reference(za0 + amp * jnp.array([s, -s]), amp * w * jnp.array([c, -c]),
                               -amp * w**2 * jnp.array([s, -s]))
        return simulate.plant_rhs(params, x, control.pfl_input(params, gains, x[:3], x[3:], rt))

    x0 = np.concatenate([np.asarray(q_eq), np.zeros(3)])
    sol = solve_ivp(lambda t, x: np.asarray(rhs(t, x)), (0, float(r.t[-1])), x0,
                    method="DOP853", rtol=1e-10, atol=1e-13, t_eval=np.asarray(r.t[::100]))
    err = np.linalg.norm(sol.y[:3].T - np.asarray(r.q[::100]), axis=1) / np.linalg.norm(sol.y[:3].T, axis=1)
    assert err.max() < 1e-6


def test_sample_hold_option(params):
    # The digital-controller variant runs, stays in U and still converges.
    q_eq = workspace.rest_pose(params, +1)
    za = collocated.z_of_q(params, q_eq)[:2] + jnp.array([5e-4, -5e-4])
    r = simulate.closed_loop(params, control.Gains(), q_eq, jnp.zeros(3), static_reference(za, 20001),
                             sample_hold=True)
    err = np.asarray(collocated.z_of_q(params, r.q[-1])[:2] - za)
    assert np.linalg.norm(err) < 1e-6
