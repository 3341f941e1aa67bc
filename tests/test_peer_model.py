"""The CasADi model of the peer benchmark (``scripts/_peer_model.py``) against ``dejax.model``.

Two independent codings of ``docs/model.md`` (CasADi's symbolic gradient against JAX's): they
must agree to round-off. Skipped when CasADi (the ``[bench]`` extra) is not installed.
"""

import pathlib
import sys

import jax.numpy as jnp
import numpy as np
import pytest

ca = pytest.importorskip("casadi")

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "scripts"))
import _peer_model

from dejax import model

RTOL = 1e-12


@pytest.fixture(scope="module")
def peer(params):
    return _peer_model.build(params)


def _states(params, rng, n=25):
    """Random states around the workspace: q, q̇ and u ∈ U."""
    q = np.column_stack([rng.uniform(-0.018, 0.018, n), rng.uniform(0.034, 0.041, n),
                         np.radians(rng.uniform(-28.0, 28.0, n))])
    qd = rng.normal(0.0, [0.05, 0.01, 2.0], (n, 3))
    u = rng.uniform(0.0, params.u_max, (n, 2))
    return q, qd, u


def _close(a, b, scale):
    """``|a − b| ≤ RTOL · scale`` elementwise (scale: the size of the terms that make up a and b)."""
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    assert np.all(np.abs(a - b) <= RTOL * scale), (a, b, np.abs(a - b).max() / scale)


def test_mass_matrix(params, peer):
    np.testing.assert_array_equal(np.asarray(peer.mass()["o0"]), np.asarray(model.mass_matrix(params)))


def test_kinematics_potential_and_force(params, peer, rng):
    for q in _states(params, rng)[0]:
        qj = jnp.asarray(q)
        _close(peer.lengths(q), model.actuator_lengths(params, qj), 0.05)
        _close(peer.jacobian(q), model.actuation_jacobian(params, qj), 1.0 + params.a)
        _close(peer.potential(q), model.potential(params, qj), float(abs(model.potential(params, qj))))
        # G is a small difference of the ≈ 2–3 N DEA tensions: relative to the force scale.
        scale = float(model.force_scale(params, qj)) * (1.0 + params.a)
        _close(peer.force(q), model.generalized_force(params, qj), scale)
        _close(peer.damping(q), model.damping_matrix(params, qj), params.c_DE + params.d_x)


def test_forward_dynamics_and_static_input(params, peer, rng):
    inv_m = np.asarray(model.inverse_mass(params))
    for q, qd, u in zip(*_states(params, rng)):
        qj = jnp.asarray(q)
        got = np.asarray(peer.accel(q, qd, u)).ravel()
        want = np.asarray(model.forward_dynamics(params, qj, jnp.asarray(qd), jnp.asarray(u)))
        # Each component of q̈ is M⁻¹ times forces of the DEA force scale and the damping forces.
        force = float(model.force_scale(params, qj)) + params.u_max + (params.c_DE + params.d_x) * np.abs(qd).sum()
        _close(got, want, inv_m * force * (1.0 + params.a))
        x = np.concatenate([q, qd])
        _close(np.asarray(peer.rhs(x, u)).ravel(), np.concatenate([qd, want]),
               np.concatenate([np.abs(qd) + 1.0, inv_m * force * (1.0 + params.a)]))
        _close(peer.static_input(q), model.static_input(params, qj), float(model.force_scale(params, qj)))


def test_rk4_interval_matches_dejax_open_loop(params, peer, rng):
    from dejax import simulate

    q, qd, u = _states(params, rng, 3)
    step = _peer_model.rk4_interval(peer, 10)
    for k in range(3):
        got = np.asarray(step(np.concatenate([q[k], qd[k]]), u[k], 10 * 1e-4)).ravel()
        r = simulate.open_loop(params, jnp.asarray(q[k]), jnp.asarray(qd[k]), jnp.tile(jnp.asarray(u[k]), (10, 1)),
                               1e-4)
        want = np.concatenate([np.asarray(r.q[-1]), np.asarray(r.qd[-1])])
        assert np.all(np.abs(got - want) <= 1e-10 * (np.abs(want) + 1e-3)), np.abs(got - want)
