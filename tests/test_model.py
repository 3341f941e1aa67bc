"""Model quantities against independent references (SymPy, finite differences)."""

import numpy as np
import pytest
import sympy as sp
import jax
import jax.numpy as jnp

from dejax import model
from conftest import random_q
from reference import sympy_potential


@pytest.fixture(scope="module")
def sym(params):
    return sympy_potential(params)


def test_potential_matches_sympy(params, sym, rng):
    # Tolerance: 1e-12 relative, float64 round-off of a sum of O(1e-2 J) terms.
    x, V, _ = sym
    f = sp.lambdify(x, V, "numpy")
    for q in random_q(rng, 20):
        assert float(model.potential(params, jnp.array(q))) == pytest.approx(f(*q), rel=1e-12)


def test_generalized_force_matches_sympy_gradient(params, sym, rng):
    # G = ∇V by autodiff against SymPy's symbolic gradient, 1e-9 relative to
    # the force scale (max |component|, a few newtons).
    x, V, _ = sym
    grad = sp.lambdify(x, [sp.diff(V, xi) for xi in x], "numpy")
    G = jax.jit(jax.vmap(lambda q: model.generalized_force(params, q)))
    qs = random_q(rng, 30)
    ours = np.asarray(G(jnp.array(qs)))
    ref = np.array([grad(*q) for q in qs])
    scale = np.abs(ref).max(axis=1, keepdims=True)
    assert np.max(np.abs(ours - ref) / scale) < 1e-9


def test_jacobian_matches_finite_differences(params, rng):
    # Central differences with h = 1e-7 (m or rad): truncation ~h² |l'''| ≈ 1e-12,
    # round-off ~ eps·l/h ≈ 1e-10; tolerance 1e-7 absolute on a unitless J.
    h = 1e-7
    for q in random_q(rng, 10):
        J = np.asarray(model.actuation_jacobian(params, jnp.array(q)))
        fd = np.stack([(np.asarray(model.actuator_lengths(params, jnp.array(q + h * e)))
                        - np.asarray(model.actuator_lengths(params, jnp.array(q - h * e)))) / (2 * h)
                       for e in np.eye(3)], axis=1)
        np.testing.assert_allclose(J, fd, atol=1e-7, rtol=0)


def test_jacobian_matches_sympy(params, sym, rng):
    x, _, lengths = sym
    Jsym = sp.lambdify(x, sp.Matrix(lengths).jacobian(sp.Matrix(x)), "numpy")
    for q in random_q(rng, 10):
        np.testing.assert_allclose(model.actuation_jacobian(params, jnp.array(q)),
                                   np.asarray(Jsym(*q), float), rtol=1e-12, atol=1e-14)


def test_stiffness_matches_finite_differences(params, rng):
    # K = ∂/∂q (G − Jᵀu) against central differences of that residual, h = 1e-8:
    # relative error ≤ 1e-5 of the largest entry (K spans 1e-2 … 1e4 N/m).
    h = 1e-8
    res = jax.jit(lambda q, u: model.generalized_force(params, q) - model.actuation_jacobian(params, q).T @ u)
    for q in random_q(rng, 6):
        u = rng.uniform(0, params.u_max, 2)
        K = np.asarray(model.stiffness(params, jnp.array(q), jnp.array(u)))
        fd = np.stack([(np.asarray(res(jnp.array(q + h * e), u)) - np.asarray(res(jnp.array(q - h * e), u))) / (2 * h)
                       for e in np.eye(3)], axis=1)
        assert np.max(np.abs(K - fd)) < 1e-5 * np.max(np.abs(K))
        np.testing.assert_allclose(K, K.T, atol=1e-9 * np.max(np.abs(K)))


def test_damping_is_symmetric_positive_definite(params, rng):
    for q in random_q(rng, 10):
        D = np.asarray(model.damping_matrix(params, jnp.array(q)))
        np.testing.assert_allclose(D, D.T, atol=1e-15)
        assert np.linalg.eigvalsh(D).min() > 0


def test_derived_constants(params):
    # design.md §2 numbers.
    assert params.EI == pytest.approx(1.3312e-4, rel=1e-12)
    assert params.beam_d == pytest.approx(7500, rel=1e-12)
    assert params.A0 == pytest.approx(7e-6, rel=1e-12)
    assert params.gamma == pytest.approx(7.0832e-8, rel=1e-4)
    assert params.u_max == pytest.approx(0.6375, rel=1e-3)
    assert params.L1 == pytest.approx(29.45e-3, rel=1e-3)


def test_voltage_roundtrip_and_sign(params):
    v = jnp.array([0.0, 1500.0, 3000.0])
    np.testing.assert_allclose(model.voltage_from_input(params, model.input_from_voltage(params, v)), v, rtol=1e-14)
    assert float(model.voltage_from_input(params, jnp.array(-0.1))) < 0  # infeasible stays visible
    assert float(model.input_from_voltage(params, params.v_max)) == pytest.approx(params.u_max, rel=1e-14)


def test_params_are_a_differentiable_pytree(params):
    q = jnp.array([0.01, 0.037, -0.3])
    leaves = jax.tree_util.tree_leaves(params)
    assert len(leaves) == len(params.to_dict())
    # d V / d m = g qy exactly.
    dV = jax.grad(lambda p: model.potential(p, q))(params)
    assert float(dV.m) == pytest.approx(params.g * 0.037, rel=1e-12)
    # vmap over a parameter: V is affine in m with slope g qy.
    ms = jnp.array([0.01, 0.02, 0.03])
    batched = jax.vmap(lambda m_: model.potential(params.replace(m=m_), q))(ms)
    np.testing.assert_allclose(np.diff(batched), 0.01 * params.g * 0.037, rtol=1e-9)


def test_small_linear_algebra_helpers_match_numpy(rng):
    # model.mm (multiply-and-sum products) and model.solve_2x2 (Cramer) against
    # NumPy's matmul and LAPACK solve: 1e-14 relative.
    for _ in range(20):
        a, b = rng.normal(size=(3, 3)), rng.normal(size=(3, 2))
        x, y = rng.normal(size=3), rng.normal(size=3)
        for got, want in ((model.mm(a, b), a @ b), (model.mm(a, x), a @ x), (model.mm(x, a), x @ a),
                          (model.mm(x, y), x @ y)):
            assert np.abs(np.asarray(got) - want).max() <= 1e-14 * np.abs(want).max()
        m = rng.normal(size=(2, 2)) + 2.0 * np.eye(2)
        for rhs in (rng.normal(size=2), rng.normal(size=(2, 3))):
            want = np.linalg.solve(m, rhs)
            assert np.abs(np.asarray(model.solve_2x2(jnp.asarray(m), jnp.asarray(rhs))) - want).max() \
                <= 1e-14 * np.abs(want).max() * np.linalg.cond(m)
