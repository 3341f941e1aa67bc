"""The shipped library of solved crossings (``planning.input_space._library``): lookup, mirror, files, entries."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from dejax import model
from dejax.planning import input_space
from dejax.planning.input_space import MIRROR, _library  # MIRROR: qx → −qx, qy → qy, α → −α


def _entry(a_deg, b_deg, T, basis=16, seed=0):
    theta = np.random.default_rng(seed).normal(size=(2, basis))
    return _library.Crossing(np.array([0.0, 0.035, np.radians(a_deg)]), np.array([0.0, 0.035, np.radians(b_deg)]), T,
                             input_space.InputSpaceConfig(basis=basis), theta)


def _task(a_deg, b_deg, T):
    q0, q1 = np.array([0.0, 0.035, np.radians(a_deg)]), np.array([0.0, 0.035, np.radians(b_deg)])
    return input_space.Task(jnp.asarray(q0), jnp.asarray(q1), jnp.zeros(2), jnp.zeros(2), jnp.asarray(T))


def test_model_is_mirror_symmetric(params, rng):
    # The premise of mirroring an entry: eq. (1) at the mirrored state with the DEAs swapped gives
    # the mirrored acceleration, and the mirrored equilibrium's static input is the swapped one.
    for _ in range(5):
        q = np.array([0.01 * rng.normal(), 0.035 + 0.002 * rng.normal(), 0.3 * rng.normal()])
        qd, u = 0.05 * rng.normal(size=3), rng.uniform(0.0, params.u_max, 2)
        a = np.asarray(model.forward_dynamics(params, jnp.asarray(q), jnp.asarray(qd), jnp.asarray(u)))
        b = np.asarray(model.forward_dynamics(params, jnp.asarray(MIRROR * q), jnp.asarray(MIRROR * qd),
                                              jnp.asarray(u[::-1])))
        np.testing.assert_allclose(b, MIRROR * a, rtol=1e-12, atol=1e-12 * np.abs(a).max())


def test_nearest_picks_the_closest_entry_directly_or_mirrored():
    entries = (_entry(-24.27, 24.27, 2.0), _entry(-14.0, 24.27, 2.0, seed=1), _entry(-20.0, 20.0, 1.0, seed=2))
    e, mirrored, d = _library.nearest(_task(-23.0, 23.5, 2.0), entries)
    assert e is entries[0] and not mirrored and d == pytest.approx(1.27 + 0.77)
    # Right to left: the mirror of -14 -> 24.27 is 14 -> -24.27.
    e, mirrored, d = _library.nearest(_task(15.0, -24.0, 2.2), entries)
    assert e is entries[1] and mirrored and d == pytest.approx(1.0 + 0.27)
    # The duration must be within DURATION_RATIO: a 1 s task gets the 1 s entry, a 0.5 s one none.
    assert _library.nearest(_task(-24.0, 24.0, 1.0), entries)[0] is entries[2]
    assert _library.nearest(_task(-24.0, 24.0, 0.5), entries) is None
    # Too far: more than MAX_DISTANCE_DEG in |Δα_start| + |Δα_end|.
    assert _library.nearest(_task(-5.0, 5.0, 2.0), entries) is None
    # A sine never gets a rest-to-rest entry.
    sine = _sine_task(24.0, 0.5, 0.0, 2.0)
    assert _library.nearest(sine, entries) is None


def _sine_entry(amp_deg, f, c_deg, T, basis=37, seed=0):
    theta = np.random.default_rng(seed).normal(size=(2, basis))
    q = np.array([0.0, 0.035, np.radians(c_deg)])
    return _library.Crossing(q, q, T, input_space.InputSpaceConfig(basis=basis, u_frac=0.98), theta,
                             (np.radians(amp_deg), f, np.radians(c_deg)))


def _sine_task(amp_deg, f, c_deg, T):
    return _task(c_deg, c_deg, T)._replace(kind=jnp.asarray(input_space.TRACK_SINE), amp=jnp.asarray(np.radians(amp_deg)),
                                           freq=jnp.asarray(f), center=jnp.asarray(np.radians(c_deg)))


def test_a_sine_try_from_the_library_ends_at_a_chunk_that_brings_it_no_nearer():
    # _sine_flat: a chunk that ends within SINE_PLAN_SHARE of the tolerance (0.25 deg for this
    # config) and brought the closest max |alpha - alpha_ref| less than SINE_GAIN nearer the sine
    # than at its start ends the try; a chunk still gaining, or one farther than that share, does not.
    from dejax.planning.input_space import _tasks

    task, cfg = _sine_task(22.0, 0.25, 0.0, 3.0), input_space.InputSpaceConfig(track_tol_deg=0.25)
    share = input_space.SINE_PLAN_SHARE * cfg.track_tol_deg

    def chunk(track_deg):
        return input_space.InputSpaceResult(np.zeros((2, 4)), False, len(track_deg) - 1, 0,
                                            {"track_deg": np.asarray(track_deg, float)}, 0.0)

    start = 0.062
    assert _tasks._sine_flat(task, chunk([start, 0.0615, 0.0612]), cfg)  # 1 % nearer: flat
    assert not _tasks._sine_flat(task, chunk([start, 0.06, 0.05]), cfg)  # 19 % nearer: still gaining
    slow_far = [2 * share, 1.99 * share]
    assert not _tasks._sine_flat(task, chunk(slow_far), cfg)  # flat, but farther than the share


def test_nearest_sine_entry_directly_or_mirrored_within_its_frequency_and_duration():
    entries = (_entry(-24.27, 24.27, 2.0), _sine_entry(24.0, 0.5, 0.0, 2.0), _sine_entry(5.0, 1.0, -15.0, 2.0, seed=1))
    e, mirrored, d = _library.nearest(_sine_task(22.5, 0.5, 1.0, 2.0), entries)
    assert e is entries[1] and not mirrored and d == pytest.approx(2.5)
    # -24 deg about 0 is the mirror image of +24 deg about 0; 5 deg about +15 that of 5 deg about -15
    # only with the amplitude's sign flipped too (-5 deg about +15).
    e, mirrored, d = _library.nearest(_sine_task(-24.0, 0.5, 0.0, 2.0), entries)
    assert e is entries[1] and mirrored and d == pytest.approx(0.0, abs=1e-12)
    e, mirrored, d = _library.nearest(_sine_task(-5.0, 1.0, 15.0, 2.0), entries)
    assert e is entries[2] and mirrored and d == pytest.approx(0.0, abs=1e-12)
    assert _library.nearest(_sine_task(5.0, 1.0, 15.0, 2.0), entries) is None  # 10 deg from the mirror, 30 from the entry
    # Frequency and duration within SINE_RATIO, amplitude and centre within MAX_SINE_DISTANCE_DEG.
    assert _library.nearest(_sine_task(24.0, 0.53, 0.0, 2.1), entries)[0] is entries[1]
    assert _library.nearest(_sine_task(24.0, 0.6, 0.0, 2.0), entries) is None
    assert _library.nearest(_sine_task(24.0, 0.5, 0.0, 2.5), entries) is None
    assert _library.nearest(_sine_task(19.0, 0.5, 0.0, 2.0), entries) is None
    # A rest-to-rest task never gets a sine entry.
    assert _library.nearest(_task(-1.0, 1.0, 2.0), entries[1:]) is None


def test_warm_start_from_a_sine_entry_takes_its_cap_only_where_the_restarts_would():
    e = _sine_entry(24.0, 0.5, 0.0, 2.0)
    cfg = input_space.default_config("sine", np.radians(24.0), 2.0)  # 25 bumps, cap 0.85, restarts on
    g = _library.warm_start(_sine_task(-24.0, 0.5, 0.0, 2.0), cfg, (e,))
    np.testing.assert_array_equal(g.theta, e.theta[::-1])
    assert g.label == "library: sine -24.00 deg 0.5 Hz about +0.00 deg T=2 s (mirrored), 0.00 deg away"
    assert g.config == cfg._replace(basis=37, u_frac=0.98, adam_iter=0, max_iter=_library.LIBRARY_ITER,
                                    restarts=False, dt=_library.library_step(cfg.dt))
    assert g.config.u_frac == input_space.SINE_RESTART_U_FRAC
    # Without restarts the task's own cap holds; an entry above the restarts' cap never lifts it.
    assert _library.warm_start(_sine_task(24.0, 0.5, 0.0, 2.0), cfg._replace(restarts=False), (e,)).config.u_frac == 0.85
    high = e._replace(config=e.config._replace(u_frac=1.0))
    assert _library.warm_start(_sine_task(24.0, 0.5, 0.0, 2.0), cfg, (high,)).config.u_frac == 0.85
    # An entry below the task's cap is tried at its own (θ is relative to the cap), restarts or not.
    low = e._replace(config=e.config._replace(u_frac=0.8))
    for c in (cfg, cfg._replace(restarts=False)):
        assert _library.warm_start(_sine_task(24.0, 0.5, 0.0, 2.0), c, (low,)).config.u_frac == 0.8


def test_warm_start_swaps_the_dea_rows_of_a_mirrored_entry_and_keeps_its_basis():
    e = _entry(-24.27, 24.27, 2.0, basis=32)._replace(
        config=input_space.InputSpaceConfig(basis=32, w_end=0.1, u_frac=0.97))
    cfg = input_space.default_config("quintic")  # 16 bumps, the task's cap 0.85
    g = _library.warm_start(_task(-24.27, 24.27, 2.0), cfg, (e,))
    np.testing.assert_array_equal(g.theta, e.theta)
    assert g.label == "library: alpha -24.27 -> +24.27 deg T=2 s, 0.00 deg away"
    # The try keeps the task's settings but the entry's basis and terminal weight, LM only.
    assert g.config == cfg._replace(basis=32, w_end=0.1, adam_iter=0, max_iter=_library.LIBRARY_ITER,
                                    restarts=False, dt=_library.library_step(cfg.dt))
    g = _library.warm_start(_task(24.0, -24.27, 2.0), cfg, (e,))
    np.testing.assert_array_equal(g.theta, e.theta[::-1])
    assert g.mirrored and g.label == "library: alpha +24.27 -> -24.27 deg T=2 s (mirrored), 0.27 deg away"


def test_library_step_doubles_the_loss_step_up_to_its_largest():
    # The try from an entry integrates at twice the task's loss step, at most LIBRARY_STEP_MAX, never finer
    # than the task's own: 5e-4 -> 1e-3, 2.5e-4 -> 5e-4, 1e-3 -> 1e-3, 2e-3 -> 2e-3 (a user's coarser step).
    assert _library.LIBRARY_STEP_FACTOR == 2.0 and _library.LIBRARY_STEP_MAX == 1e-3
    for dt, want in ((5e-4, 1e-3), (2.5e-4, 5e-4), (1e-3, 1e-3), (2e-3, 2e-3), (8e-4, 1e-3)):
        assert _library.library_step(dt) == want, dt
    assert input_space.default_config("quintic").dt == 5e-4  # the cold chain's own step


def test_library_file_round_trip_and_a_bad_file(tmp_path):
    entries = [_entry(-24.27, 24.27, 2.0), _entry(-14.0, 20.0, 3.0, basis=32, seed=3), _sine_entry(24.0, 0.5, 0.0, 2.0)]
    path = tmp_path / "lib.json"
    _library.write_library(path, entries)
    back = _library.read_library(path)
    assert len(back) == 3
    for a, b in zip(entries, back):
        assert (a.duration, a.config, a.sine) == (b.duration, b.config, b.sine)
        for f in ("q_start", "q_end", "theta"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert _library.read_library(tmp_path / "none.json") == ()
    path.write_text(json.dumps({"rows": []}))
    with pytest.raises(ValueError, match="lib.json is not a crossing library"):
        _library.read_library(path)


@pytest.mark.slow
def test_shipped_entries_are_verified_plans_and_their_mirrors_too(params):
    # Every shipped entry, re-planned at the closed loop's step between its own end poses, is
    # inside U and arrives at rest (its goal); the mirrored task planned from the swapped rows is
    # the mirror image of the plan, to round-off.
    from dejax.planning._zero_dynamics import feasibility

    entries = [e for e in _library.shipped() if e.sine is None]
    assert len(entries) >= 5
    assert {np.sign(e.alpha_start) for e in entries} == {-1.0}  # left to right; right to left by mirror
    for e in entries:
        task = input_space.make_task(params, e.q_start, e.q_end, e.duration)
        pl = input_space.plan(params, task, e.theta, e.config)
        assert bool(feasibility(params, pl).feasible)
        end = np.asarray(input_space.end_error(task, pl.q[-1], pl.qd[-1]))
        assert input_space.arrived(end, e.config), (np.degrees(e.alpha_start), np.degrees(e.alpha_end), e.duration)
    e = entries[0]
    task = input_space.make_task(params, e.q_start, e.q_end, e.duration)
    mirror = input_space.make_task(params, e.q_start * MIRROR, e.q_end * MIRROR, e.duration)
    np.testing.assert_allclose(np.asarray(mirror.u_start), np.asarray(task.u_start)[::-1], rtol=1e-12)
    a = input_space.plan(params, task, e.theta, e.config)
    b = input_space.plan(params, mirror, e.theta[::-1], e.config)
    np.testing.assert_allclose(np.asarray(b.q), np.asarray(a.q) * MIRROR, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(b.u), np.asarray(a.u)[:, ::-1], rtol=0, atol=1e-12 * params.u_max)


@pytest.mark.slow
def test_a_crossing_next_to_an_entry_is_solved_from_it(params, paper_workspace):
    # -23.5 -> 24 deg in 2 s is 1.04 deg (in total) from the shipped Fig. 4 entry: the try from the
    # library arrives within its LIBRARY_ITER steps; the plan is checked at 1e-4 s. (With the loss's
    # RK4 step halved to 2.5e-4 s it needs its continuation: tests/test_roundoff.py.)
    ws = paper_workspace
    cfg = input_space.default_config("quintic")
    r = input_space.input_task(params, ws["q"], ws["u"], ws["stable"], "quintic", np.radians(-23.5), np.radians(24.0),
                               2.0, 0.0, cfg)
    assert input_space.goal_met(r.path)[0] and bool(r.report.feasible) and r.tracking_max < 1e-4
    assert r.iterations <= _library.LIBRARY_ITER and r.path.config.adam_iter == 0
    assert r.path.guess.startswith("library: alpha -24.27 -> +24.27 deg T=2 s")
    assert _library.nearest(r.path.task, _library.shipped())[2] < 1.5


@pytest.mark.slow
def test_shipped_sine_entries_are_closer_to_their_sine_than_the_plan_may_be(params, paper_workspace):
    # Each shipped sine, re-planned at the closed loop's step from the paper grid's start, is inside U
    # and within SINE_PLAN_SHARE of its tolerance of the sine (a fifth of it for the Fig. 5 entry);
    # its mirror image plans the mirrored sine, to round-off.
    from dejax.planning._zero_dynamics import feasibility

    ws = paper_workspace
    sines = [e for e in _library.shipped() if e.sine is not None]
    assert sines
    for e in sines:
        amp, f, c = e.sine
        task = input_space.task_of(params, ws["q"], ws["u"], ws["stable"], "sine", amp, f, e.duration, c)
        tol = input_space.default_config("sine", amp, e.duration).track_tol_deg
        pl = input_space.plan(params, task, e.theta, e.config)
        assert bool(feasibility(params, pl).feasible)
        err = np.degrees(np.abs(np.asarray(pl.q[:, 2] - input_space.alpha_reference(task, pl.t)))).max()
        fig5 = np.isclose(np.degrees(amp), 24.0) and f == 0.5 and e.duration == 2.0
        assert err <= (0.2 if fig5 else input_space.SINE_PLAN_SHARE) * tol, (np.degrees(amp), f, err)
        mirror = input_space.task_of(params, ws["q"], ws["u"], ws["stable"], "sine", -amp, f, e.duration, -c)
        b = input_space.plan(params, mirror, e.theta[::-1], e.config)
        np.testing.assert_allclose(np.asarray(b.q), np.asarray(pl.q) * MIRROR, rtol=0, atol=1e-9)


@pytest.mark.slow
def test_fig5_and_its_mirror_image_are_planned_from_the_sine_entry(params, paper_workspace):
    # Fig. 5 (24 deg, 0.5 Hz, 2 s) and the mirrored sine (-24 deg) in one batch: both start from the
    # shipped entry (the mirror with the DEA rows swapped) at its cap, within LIBRARY_ITER steps, and
    # meet the goal; the two plans are mirror images.
    ws = paper_workspace
    cfg = input_space.default_config("sine", np.radians(24.0), 2.0)
    a, b = input_space.input_batch(params, ws["q"], ws["u"], ws["stable"],
                                   [("sine", np.radians(s * 24.0), 0.5, 2.0, 0.0) for s in (1, -1)], [cfg, cfg])
    for r, label in ((a, "library: sine +24.00 deg 0.5 Hz about +0.00 deg T=2 s, 0.00 deg away"),
                     (b, "library: sine -24.00 deg 0.5 Hz about +0.00 deg T=2 s (mirrored), 0.00 deg away")):
        assert r.path.guess == label and r.iterations <= _library.LIBRARY_ITER
        assert input_space.goal_met(r.path)[0] and bool(r.report.feasible) and r.tracking_max < 1e-4
        assert r.path.config.u_frac > cfg.u_frac and r.path.track_deg <= 0.2 * cfg.track_tol_deg
    np.testing.assert_allclose(np.asarray(b.plan.q), np.asarray(a.plan.q) * MIRROR, rtol=0, atol=1e-9)
