"""A task's end points are the equilibria at exactly the requested angles (dejax.planning._endpoints).

The reference for "is an equilibrium" is independent of the solver: central finite differences
of the potential and of the DEA lengths give ``∇V(q) − J(q)ᵀu``, which must vanish (relative to
the DEA force scale) for the solver's point and its static input.
"""

import jax.numpy as jnp
import numpy as np
import pytest

import dejax
from dejax import model, planning
from dejax.planning import input_space

H = 1e-7  # m or rad: central-difference step (truncation ~H², round-off ~1e-16/H of ~2.5 N)
FD_TOL = 1e-6  # relative: |∇V − Jᵀu| / force_scale of an equilibrium, by finite differences


@pytest.fixture(scope="module")
def params():
    return dejax.Params()


@pytest.fixture(scope="module")
def coarse(params):
    ws = dejax.compute_workspace(params, dejax.Grid(60, 60, 120), quiet=True)
    return np.asarray(ws.q), np.asarray(ws.stable)


def fd_residual(p, q, u):
    """``|∇V(q) − J(q)ᵀu| / force_scale`` by central differences (no autodiff, no solver)."""
    q = np.asarray(q, float)
    grad, jac = np.zeros(3), np.zeros((2, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = H
        grad[k] = (float(model.potential(p, jnp.asarray(q + e))) - float(model.potential(p, jnp.asarray(q - e)))) / (2 * H)
        jac[:, k] = (np.asarray(model.actuator_lengths(p, jnp.asarray(q + e)))
                     - np.asarray(model.actuator_lengths(p, jnp.asarray(q - e)))) / (2 * H)
    return float(np.linalg.norm(grad - jac.T @ u) / float(model.force_scale(p, jnp.asarray(q))))


@pytest.mark.parametrize("alpha_deg", [-24.27, -16.0, -10.0, 12.5, 24.27])
def test_equilibrium_at_hits_the_requested_angle_exactly(params, coarse, alpha_deg):
    q_ws, st = coarse
    a = np.radians(alpha_deg)
    guess = planning.nearest_equilibrium(q_ws, st, a)
    q = planning.equilibrium_at(params, q_ws, st, a)
    u = np.asarray(model.static_input(params, jnp.asarray(q)))
    assert q[2] == a
    # the grid's nearest point is measurably off the request; the solved one is not
    assert abs(np.degrees(guess[2] - a)) > 1e-3
    assert fd_residual(params, q, u) < FD_TOL
    assert np.all(u >= 0.0) and np.all(u <= float(params.u_max))
    # it is the slice point near the guess, not some far-away equilibrium
    assert np.abs(q[:2] - guess[:2]).max() < 2e-5


def test_equilibrium_next_to_a_0V_pose_stays_in_U(params):
    # From the 0 V rest pose a small change of α needs some input. On one side the slice point
    # nearest the pose has both inputs > 0; on the other it would make one negative, and the
    # solver walks along the slice to u_i = 0 instead.
    rest = np.asarray(model.rest_pose(params, 1))
    at_bound = []
    for delta_deg in (-0.05, 0.05):
        a = rest[2] + np.radians(delta_deg)
        q = planning.equilibrium_at(params, rest[None], np.ones(1, bool), a)
        u = np.asarray(model.static_input(params, jnp.asarray(q)))
        assert q[2] == a
        assert np.all(u >= -1e-12 * float(params.u_max)) and u.max() > 1e-4
        assert fd_residual(params, q, u) < FD_TOL
        at_bound.append(u.min() <= 1e-12)
    assert at_bound == [False, True]


def test_unreachable_angle_names_the_workspace_range(params, coarse):
    q_ws, st = coarse
    with pytest.raises(planning.PlanningError, match=r"span -2\d\.\d\d \.\. 2\d\.\d\d deg"):
        planning.equilibrium_at(params, q_ws, st, np.radians(40.0))


def test_every_planner_starts_and_ends_at_the_requested_angles(params, coarse):
    # The band task, the paper planner's start and the input-space task all use the exact ends.
    q_ws, st = coarse
    ws_u = np.zeros((len(q_ws), 2)) + 0.5 * float(params.u_max)  # only used as band-fit guesses' margins
    a, b = np.radians(-23.1), np.radians(-16.0)
    spec = planning.band_task(params, q_ws, ws_u, st, "quintic", a, b, 1.0)
    assert float(planning.pinned_centre(spec.band, spec.pins, spec.x0)[2]) == pytest.approx(a, abs=1e-12)
    assert float(planning.pinned_centre(spec.band, spec.pins, spec.x1)[2]) == pytest.approx(b, abs=1e-12)
    assert float(spec.q_end[2]) == b
    task = input_space.task_of(params, q_ws, ws_u, st, "quintic", a, np.radians(16.0), 2.0)
    assert float(task.q_start[2]) == a and float(task.q_end[2]) == np.radians(16.0)
    # a sine's centre: the band sine starts at the exact centre
    spec = planning.band_task(params, q_ws, ws_u, st, "sine", np.radians(4.0), 1.0, 2.0, np.radians(-15.0))
    assert float(spec.q_end[2]) == pytest.approx(np.radians(-15.0), abs=1e-12)
