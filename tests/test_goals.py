"""Each task's goal, measured against the request (dejax.planning._goals), on hand-made plans."""

import numpy as np

from dejax import planning

T = np.linspace(0.0, 2.0, 2001)


def sine_plan(amp_deg, freq, center_deg, offset_deg=0.0):
    alpha = np.radians(center_deg + amp_deg * np.sin(2 * np.pi * freq * T) + offset_deg * np.sin(7 * T))
    q = np.stack([np.zeros_like(T), np.zeros_like(T), alpha], axis=1)
    return q, np.gradient(q, T, axis=0)


def test_sine_goal_is_measured_against_the_requested_sine():
    task = ("sine", np.radians(5.0), 1.0, 2.0, np.radians(-15.0))
    q, qd = sine_plan(5.0, 1.0, -15.0)
    g = planning.goal(task, T, q, qd)
    assert g.met and g.deviation_deg < 1e-9 and "within 0.25 deg" in g.note
    # 0.3 deg off somewhere: missed, and the note says by how much
    q, qd = sine_plan(5.0, 1.0, -15.0, offset_deg=0.3)
    g = planning.goal(task, T, q, qd)
    assert not g.met and abs(g.deviation_deg - 0.3) < 1e-3 and "= 0.300 deg" in g.note
    # a sine about a moved centre misses the request by the move
    q, qd = sine_plan(5.0, 1.0, -15.3)
    assert not planning.goal(task, T, q, qd).met
    # the tolerance is 5 % of a small amplitude: 0.1 deg for 2 deg
    assert planning.sine_tolerance_deg(2.0) == 0.1 and planning.sine_tolerance_deg(-10.0) == 0.25
    q, qd = sine_plan(2.0, 1.0, -15.0, offset_deg=0.15)
    assert not planning.goal(("sine", np.radians(2.0), 1.0, 2.0, np.radians(-15.0)), T, q, qd).met


def test_move_goal_needs_both_ends_and_rest():
    task = ("quintic", np.radians(-24.0), np.radians(-15.0), 2.0, 0.0)
    s = T / T[-1]
    alpha = np.radians(-24.0 + 9.0 * (10 * s**3 - 15 * s**4 + 6 * s**5))
    q = np.stack([np.zeros_like(T), np.zeros_like(T), alpha], axis=1)
    qd = np.zeros_like(q)
    g = planning.goal(task, T, q, qd)
    assert g.met and g.deviation_deg < 1e-9 and "max |alpha - quintic| = 0.00 deg" in g.note
    for d0, d1, v, met in [(0.2, 0.0, 0.0, True), (0.3, 0.0, 0.0, False), (0.0, -0.3, 0.0, False),
                           (0.0, 0.0, 2e-3, False), (0.0, 0.0, 5e-4, True)]:
        qq, vv = q.copy(), qd.copy()
        qq[0, 2] += np.radians(d0)
        qq[-1, 2] += np.radians(d1)
        vv[-1, 0] = v
        assert planning.goal(task, T, qq, vv).met == met, (d0, d1, v)
    qq = q.copy()
    qq[5, 1] = np.nan
    assert not planning.goal(task, T, qq, qd).met
