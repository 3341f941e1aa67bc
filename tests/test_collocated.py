"""Collocated coordinates: inverse map, decoupling identity, structure of eq. (2)."""

import numpy as np
import jax
import jax.numpy as jnp

from dejax import model
from dejax.model import collocated
from conftest import random_q


def test_inverse_map_roundtrip(params, rng):
    # q(z(q)) = q to 1e-12 relative (|q| ≈ 4e-2 m; the angle is passed through).
    qs = jnp.array(random_q(rng, 500))
    z = jax.vmap(lambda q: collocated.z_of_q(params, q))(qs)
    back, valid = jax.vmap(lambda zz: collocated.q_of_z(params, zz))(z)
    assert bool(valid.all())
    rel = np.linalg.norm(back - qs, axis=1) / np.linalg.norm(qs, axis=1)
    assert rel.max() < 1e-12


def test_outside_Q_is_masked_not_nan(params):
    L1 = params.L1
    bad = jnp.array([
        [1.0 * L1, 5.0 * L1, 0.0],     # circles do not intersect (|l1 - l2| > distance)
        [0.001 * L1, 0.001 * L1, 0.0],  # too short to reach
        [1.4 * L1, 1.4 * L1, 1.5],     # alpha beyond acos(b/a): the branch is no longer the upper one
    ])
    q, valid = jax.vmap(lambda zz: collocated.q_of_z(params, zz))(bad)
    assert not bool(valid.any())
    assert bool(jnp.isfinite(q).all())
    # gradients stay finite too
    g = jax.vmap(jax.grad(lambda zz: collocated.q_of_z(params, zz)[0].sum()))(bad)
    assert bool(jnp.isfinite(g).all())


def test_inverse_jacobian_two_ways(params, rng):
    # A from inverting ∂z/∂q and from differentiating the analytic inverse map.
    for q in random_q(rng, 10):
        q = jnp.array(q)
        A1 = collocated.inverse_jacobian(params, q)
        A2 = collocated.inverse_jacobian_z(params, collocated.z_of_q(params, q))
        np.testing.assert_allclose(A1, A2, rtol=1e-9, atol=1e-12)


def test_decoupling_identity(params, rng):
    # Aᵀ Jᵀ u = [u; 0] to 1e-12 relative to û.
    for q in random_q(rng, 20):
        q = jnp.array(q)
        u = jnp.array(rng.uniform(0, params.u_max, 2))
        A = collocated.inverse_jacobian(params, q)
        out = A.T @ model.actuation_jacobian(params, q).T @ u
        np.testing.assert_allclose(out, jnp.concatenate([u, jnp.zeros(1)]), atol=1e-12 * params.u_max)


def test_Mz_symmetric_positive_definite(params, rng):
    for q in random_q(rng, 20):
        t = collocated.form_at_q(params, jnp.array(q), jnp.zeros(3))
        Mz = np.asarray(t.Mz)
        np.testing.assert_allclose(Mz, Mz.T, rtol=1e-12, atol=1e-14 * np.abs(Mz).max())
        assert np.linalg.eigvalsh(Mz).min() > 0


def test_Mzdot_minus_2Cz_is_skew(params, rng):
    # Ṁz from a directional derivative of Mz(z) along ż (by jvp through the
    # analytic inverse map), independently of the Cz formula.
    def Mz_of_z(z):
        A = collocated.inverse_jacobian_z(params, z)
        return A.T @ model.mass_matrix(params) @ A

    for q in random_q(rng, 10):
        q = jnp.array(q)
        qd = jnp.array(rng.normal(0, [0.05, 0.02, 1.0]))
        t = collocated.form_at_q(params, q, qd)
        z = collocated.z_of_q(params, q)
        zd = collocated.coordinate_jacobian(params, q) @ qd
        _, Mzdot = jax.jvp(Mz_of_z, (z,), (zd,))
        S = np.asarray(Mzdot - 2 * t.Cz)
        np.testing.assert_allclose(S, -S.T, atol=1e-9 * np.abs(Mzdot).max())


def test_Gz_is_gradient_of_potential_in_z(params, rng):
    for q in random_q(rng, 10):
        q = jnp.array(q)
        t = collocated.form_at_q(params, q, jnp.zeros(3))
        g = collocated.gz_of_z(params, collocated.z_of_q(params, q))
        np.testing.assert_allclose(t.Gz, g, rtol=1e-9, atol=1e-12 * np.abs(g).max())


def test_collocated_dynamics_match_eq1(params, rng):
    # Eq. (2) assembled from the z-terms reproduces eq. (1): for a random state
    # and input, z̈ from Mz z̈ = [u; 0] − ζ equals d²z/dt² of the q-motion.
    for q in random_q(rng, 5):
        q = jnp.array(q)
        qd = jnp.array(rng.normal(0, [0.05, 0.02, 1.0]))
        u = jnp.array(rng.uniform(0, params.u_max, 2))
        qdd = model.forward_dynamics(params, q, qd, u)
        # z̈ = (∂z/∂q) q̈ + (d/dt ∂z/∂q) q̇
        Jz = collocated.coordinate_jacobian(params, q)
        _, dJz = jax.jvp(lambda qq: collocated.coordinate_jacobian(params, qq), (q,), (qd,))
        zdd_ref = Jz @ qdd + dJz @ qd
        t = collocated.form_at_q(params, q, qd)
        zdd = jnp.linalg.solve(t.Mz, jnp.concatenate([u, jnp.zeros(1)]) - t.zeta)
        np.testing.assert_allclose(zdd, zdd_ref, rtol=1e-8, atol=1e-10 * np.abs(zdd_ref).max())
