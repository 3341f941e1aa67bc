"""Rollouts: energy balance, agreement with SciPy's solve_ivp, jit/vmap/grad."""

import numpy as np
import pytest
import jax
import jax.numpy as jnp
from scipy.integrate import solve_ivp

from dejax import model, simulate, workspace
from dejax.simulate import DEFAULT_DT


@pytest.fixture(scope="module")
def undamped(params):
    return params.replace(c_DE=0.0, d_x=0.0, d_y=0.0, d_alpha=0.0)


def energies(p, r):
    E = jax.vmap(lambda q, qd: model.total_energy(p, q, qd))(r.q, r.qd)
    T = jax.vmap(lambda qd: model.kinetic_energy(p, qd))(r.qd)
    return np.asarray(E), np.asarray(T)


def test_energy_conserved_without_damping_or_input(undamped):
    # Released from rest 3.6 mm / 4° away from the 0 V tilted pose; 1 s at the
    # default step. Measured drift: 4e-8 of E(0) and 3e-6 of max T.
    q0 = jnp.array([0.012, 0.037, -0.35])
    n = int(round(1.0 / DEFAULT_DT))
    r = jax.jit(lambda: simulate.open_loop(undamped, q0, jnp.zeros(3), jnp.zeros((n, 2))))()
    E, T = energies(undamped, r)
    assert T.max() > 1e-4  # it really moves (≈ 0.47 mJ peak)
    assert np.max(np.abs(E - E[0])) < 1e-6 * abs(E[0])
    assert np.max(np.abs(E - E[0])) < 1e-5 * T.max()


def test_energy_never_increases_with_damping(params):
    # With damping and zero input, E(t_k+1) ≤ E(t_k) at every step, up to
    # round-off (1e-13 of E). Start from the unstable straight pose, perturbed,
    # so that it snaps through to a side.
    q0 = workspace.rest_pose(params, 0) + jnp.array([1e-4, 0.0, 0.0])
    r = jax.jit(lambda: simulate.open_loop(params, q0, jnp.zeros(3), jnp.zeros((10000, 2))))()
    E, T = energies(params, r)
    assert np.all(np.diff(E) <= 1e-13 * abs(E[0]))
    assert E[-1] < E[0] - 1e-4  # it dissipated the snap-through energy
    assert abs(float(r.q[-1, 2])) > np.radians(20)  # and ended tilted


def scipy_open_loop(p, q0, qd0, u_pieces, t_piece):
    """Reference: DOP853 at rtol 1e-10 over each piece of constant input."""
    f = jax.jit(lambda x, u: simulate.plant_rhs(p, x, u))
    x = np.concatenate([q0, qd0])
    out = [x]
    for u in u_pieces:
        sol = solve_ivp(lambda t, xx: np.asarray(f(xx, u)), (0, t_piece), x,
                        method="DOP853", rtol=1e-10, atol=1e-13)
        x = sol.y[:, -1]
        out.append(x)
    return np.array(out)


def test_open_loop_matches_solve_ivp(params, rng):
    # 20 pieces of constant random input, 25 steps each (0.05 s total) from an
    # off-equilibrium start; q agrees to better than 1e-6 (relative to |q|).
    q0 = np.array([0.010, 0.037, -0.30])
    qd0 = np.array([0.01, 0.0, 0.5])
    u_pieces = rng.uniform(0, params.u_max, (20, 2))
    steps = 25
    r = simulate.open_loop(params, jnp.array(q0), jnp.array(qd0), jnp.repeat(jnp.array(u_pieces), steps, axis=0))
    ref = scipy_open_loop(params, q0, qd0, u_pieces, steps * DEFAULT_DT)
    ours = np.asarray(r.q[::steps])
    err = np.linalg.norm(ours - ref[:, :3], axis=1) / np.linalg.norm(ref[:, :3], axis=1)
    assert err.max() < 1e-6


def test_open_loop_long_constant_input_matches_solve_ivp(params):
    # 1 s under a constant input of 0.5 û on DEA 2 (the tilt softens).
    q0 = np.asarray(workspace.rest_pose(params, +1))
    u = np.array([0.0, 0.5 * params.u_max])
    r = simulate.open_loop(params, jnp.array(q0), jnp.zeros(3), jnp.tile(jnp.array(u), (10000, 1)))
    ref = scipy_open_loop(params, q0, np.zeros(3), [u], 1.0)
    assert np.linalg.norm(np.asarray(r.q[-1]) - ref[-1, :3]) < 1e-6 * np.linalg.norm(ref[-1, :3])


def test_rollouts_vmap_and_grad(params):
    q0 = workspace.rest_pose(params, +1)
    u = jnp.full((200, 2), 0.2 * params.u_max)

    def final_alpha(scale):
        return simulate.open_loop(params, q0, jnp.zeros(3), scale * u).q[-1, 2]

    g = jax.grad(final_alpha)(1.0)
    h = 1e-5
    fd = (final_alpha(1.0 + h) - final_alpha(1.0 - h)) / (2 * h)
    assert np.isfinite(g) and g == pytest.approx(float(fd), rel=1e-6)

    starts = jnp.stack([q0, q0 + jnp.array([1e-4, 0, 0])])
    batched = jax.vmap(lambda s: simulate.open_loop(params, s, jnp.zeros(3), u).q[-1])(starts)
    single = simulate.open_loop(params, starts[1], jnp.zeros(3), u).q[-1]
    np.testing.assert_allclose(batched[1], single, rtol=1e-14, atol=1e-17)


def test_the_rolled_rk4_step_is_the_written_out_formula(params):
    # rk4_stages rolls the four stages into one loop; its step must be the classical formula's,
    # here on the plant (eq. 1 under a fixed input) from a moving state, to 1e-13 of the state.
    x = jnp.array([0.012, 0.037, -0.35, 0.05, -0.02, 1.3])
    u = jnp.array([0.1, 0.4])
    dt = 1e-3

    def f(xx):
        return simulate.plant_rhs(params, xx, u)

    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    want = np.asarray(x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4))
    got = np.asarray(jax.jit(lambda xx: simulate.rk4_step(f, xx, dt))(x))
    assert np.abs(got - want).max() <= 1e-13 * np.abs(want).max()
    assert np.abs(got - np.asarray(x)).max() > 1e-4  # the step moved the state


def test_rk4_stages_passes_each_stage_its_argument_and_returns_the_first_stage_aux():
    # With ẋ = g(t), the stage arguments the step's times t, t + dt/2, t + dt, RK4 is Simpson's rule.
    t0, dt = 0.3, 0.2

    def f(x, t):
        return jnp.cos(3.0 * t) * jnp.ones_like(x), jnp.array([t, 2.0 * t])

    ts = t0 + dt * jnp.array([0.0, 0.5, 1.0])
    x1, aux = simulate.rk4_stages(f, jnp.zeros(2), dt, ts)
    simpson = dt / 6.0 * (np.cos(3 * t0) + 4 * np.cos(3 * (t0 + dt / 2)) + np.cos(3 * (t0 + dt)))
    np.testing.assert_allclose(np.asarray(x1), simpson, rtol=0, atol=1e-16)
    np.testing.assert_array_equal(np.asarray(aux), [t0, 2 * t0])  # stage 1's, not stage 4's
    g = jax.grad(lambda d: simulate.rk4_stages(f, jnp.zeros(2), d, t0 + d * jnp.array([0.0, 0.5, 1.0]))[0][0])(dt)
    eps = 1e-6
    fd = (simulate.rk4_stages(f, jnp.zeros(2), dt + eps, t0 + (dt + eps) * jnp.array([0.0, 0.5, 1.0]))[0][0]
          - simulate.rk4_stages(f, jnp.zeros(2), dt - eps, t0 + (dt - eps) * jnp.array([0.0, 0.5, 1.0]))[0][0]) / (2 * eps)
    assert abs(float(g) - float(fd)) <= 1e-8 * abs(float(fd))  # differentiable through the rolled loop
