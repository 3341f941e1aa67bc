"""Monte-Carlo robustness (``dejax.robustness``), its files and the ``dejax robustness`` command."""

from __future__ import annotations

import json
import math

import h5py
import jax.numpy as jnp
import numpy as np
import pytest
from test_sampled import P, make_plan

from dejax import robustness as rb
from dejax.cli import main
from dejax.io import _robustness as rio
from dejax.simulate._sampled import SampledConfig

TASK = {"profile": "quintic", "a": -24.68, "b": -23.0, "center_deg": 0.0, "duration_s": 0.15}
SMALL = rb.DEFAULT_SETTING.replace(hold_s=0.05)


def test_monte_carlo_is_seeded_and_deterministic():
    plan = make_plan()
    a = rb.robustness(P, plan, TASK, samples=4, setting=SMALL, seed=7)
    b = rb.robustness(P, plan, TASK, samples=4, setting=SMALL, seed=7)
    c = rb.robustness(P, plan, TASK, samples=4, setting=SMALL, seed=8)
    assert np.array_equal(a.alpha, b.alpha) and a.success_rate == b.success_rate
    assert not np.array_equal(a.alpha, c.alpha)
    assert a.success_rate == 1.0  # a gentle move, default setting
    assert set(a.errors) == {"qx_end", "qy_end", "alpha_end", "speed_xy", "speed_alpha"}


def test_zero_mismatch_batch_equals_the_nominal_plant():
    plan = make_plan()
    s = SMALL.replace(mismatch=(), damping=(1.0, 1.0), noise_std=(0.0, 0.0, 0.0))
    plants = rb.sample_plants(P, s, __import__("jax").random.PRNGKey(0), 3)
    for name, v in rb.fields_of(plants).items():
        assert np.all(np.asarray(v) == getattr(P, name))
    r = rb.robustness(P, plan, TASK, samples=3, setting=s)
    assert np.all(r.alpha == r.alpha[0])


def test_a_given_schedule_is_used_as_it_is_and_checked():
    # robustness(..., schedule=S) runs S itself (the same result as designing S in the call) for both
    # controllers; a schedule of another rate or length, or one given with tolerances, is refused.
    plan = make_plan()
    S = rb.make_controller("tvlqr", P, plan, SMALL, SMALL.hold_s, rb.default_tolerances(
        rb.goal_of_task(TASK, plan), plan))[1]
    for c in ("tvlqr", "pfl"):
        a = rb.robustness(P, plan, TASK, samples=2, setting=SMALL, controller=c)
        b = rb.robustness(P, plan, TASK, samples=2, setting=SMALL, controller=c, schedule=S)
        assert np.array_equal(a.alpha, b.alpha)
    with pytest.raises(rb.GoalError, match="not both"):
        rb.robustness(P, plan, TASK, samples=2, setting=SMALL, schedule=S, tolerances=rb.SIDE_TOLERANCES)
    with pytest.raises(rb.GoalError, match="is for 1000 Hz, not 2000 Hz"):
        rb.robustness(P, plan, TASK, samples=2, setting=SMALL.replace(rate_hz=2000.0), schedule=S)
    with pytest.raises(rb.GoalError, match="another plan or hold"):
        rb.robustness(P, plan, TASK, samples=2, setting=SMALL.replace(hold_s=0.1), schedule=S, controller="pfl")


def test_a_longer_run_is_the_plans_own_run_to_round_off():
    # length > N holds the schedule and the controller at their last sample past N and returns the
    # first N instants: the loop is causal and the noise of instant k does not depend on the length,
    # so each controller's rollouts and verdicts are the plan's own (to 1e-12 of the state).
    plan = make_plan()
    n = rb.design_for_task(P, plan, TASK, setting=SMALL).t.shape[0]
    for c in ("tvlqr", "pfl"):
        a = rb.robustness(P, plan, TASK, samples=3, setting=SMALL, controller=c, seed=2)
        b = rb.robustness(P, plan, TASK, samples=3, setting=SMALL, controller=c, seed=2, length=n + 37)
        assert a.alpha.shape == b.alpha.shape == (3, n)
        np.testing.assert_allclose(b.alpha, a.alpha, rtol=0, atol=1e-12)
        assert np.array_equal(a.success, b.success)
        for k in a.errors:
            np.testing.assert_allclose(b.errors[k], a.errors[k], rtol=1e-9, atol=1e-15)
    with pytest.raises(rb.GoalError, match=f"length = {n - 1} must be an integer >= the schedule's {n}"):
        rb.robustness(P, plan, TASK, samples=2, setting=SMALL, length=n - 1)


def test_runs_of_different_plans_and_starts_share_one_program():
    # The rest flag is an argument and the length is the caller's: two plans of different lengths,
    # one from rest and one from its plan's state (a sine), run in one compiled program.
    from dejax.robustness import _montecarlo as mc

    mc._EXECUTE.clear()
    short, long = make_plan(hold=0.03), make_plan()
    sine = {"profile": "sine", "a": 1.0, "b": 2.0, "center_deg": -23.0, "duration_s": 0.15}
    n = rb.design_for_task(P, long, TASK, setting=SMALL).t.shape[0]
    for plan, task in ((short, TASK), (long, sine)):
        rb.robustness(P, plan, task, samples=2, setting=SMALL, controller="tvlqr", length=n)
    (program,) = mc._EXECUTE._items.values()
    assert len(program._calls) == 1  # one signature: one program


def _loops(samples=4):
    """The default setting's sampled TVLQR and PFL loops of the test plan: (plan, schedule, controllers,
    config, plants, keys)."""
    import jax

    plan = make_plan()
    sched = rb.design_for_task(P, plan, TASK, setting=SMALL)
    ctrls = {c: rb.make_controller(c, P, plan, SMALL, SMALL.hold_s, schedule=sched)[0] for c in ("tvlqr", "pfl")}
    cfg = SampledConfig(rate_hz=SMALL.rate_hz, plant_dt=SMALL.plant_dt, estimator=SMALL.estimator,
                           amplifier_tau=SMALL.amplifier_tau, noise_std=tuple(SMALL.noise_std))
    plants = rb.sample_plants(P, SMALL, jax.random.PRNGKey(1), samples)
    return plan, sched, ctrls, cfg, plants, jax.random.split(jax.random.PRNGKey(2), samples)


def test_the_samples_shared_out_over_workers_are_the_one_call_loops(monkeypatch):
    # Eight samples on two workers (two calls of four, on two threads) against one call of eight: the
    # same loops, to round-off (XLA vectorises a batch of four and one of eight differently).
    from dejax._optimise import lanes
    from dejax.robustness import _montecarlo as mc

    _, sched, ctrls, cfg, plants, keys = _loops(8)
    one = rb.batch_rollouts(plants, keys, ctrls["tvlqr"], cfg, sched, True)
    monkeypatch.setattr(mc, "SPLIT_SAMPLES", 1)
    monkeypatch.setattr(lanes, "workers", lambda: 2)
    split = rb.batch_rollouts(plants, keys, ctrls["tvlqr"], cfg, sched, True)
    for a, b in zip(one, split):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-11 * max(1.0, np.abs(a).max()))


def test_rollouts_under_an_outer_jit_with_traced_settings_and_length():
    # Traced plants, noise level and rest flag, with and without a length: one traced call, the
    # concrete call's result.
    import dataclasses

    import jax

    _, sched, ctrls, cfg, plants, keys = _loops(2)
    n = sched.t.shape[0]
    for c in ("tvlqr", "pfl"):
        want = rb.batch_rollouts(plants, keys, ctrls[c], cfg, sched, True)
        for length in (None, n + 7):
            got = jax.jit(lambda pl, std, rest, _c=ctrls[c], _l=length: rb.batch_rollouts(
                pl, keys, _c, dataclasses.replace(cfg, noise_std=std), sched, rest, length=_l))(
                plants, jnp.asarray(cfg.noise_std), jnp.asarray(True))
            for a, b in zip(want, got):
                np.testing.assert_allclose(np.asarray(b), a, rtol=0, atol=1e-12 * max(1.0, np.abs(a).max()))


def test_a_length_needs_a_controller_of_the_schedules_instants():
    import dataclasses

    plan, sched, ctrls, cfg, plants, keys = _loops(2)
    n = sched.t.shape[0]
    short = dataclasses.replace(ctrls["pfl"], ref=type(ctrls["pfl"].ref)(*(a[:-1] for a in ctrls["pfl"].ref)))
    with pytest.raises(ValueError, match=f"the controller has {n - 1} control instants, the schedule {n}"):
        rb.batch_rollouts(plants, keys, short, cfg, sched, True, length=n + 1)
    with pytest.raises(TypeError, match="cannot be run for a length"):
        rb.batch_rollouts(plants, keys, object(), cfg, sched, True, length=n + 1)


def test_mismatch_specs():
    assert rb.parse_mismatch(["E_beam=±5", "m=3%", "Jp=+2"]) == (("E_beam", 0.05), ("m", 0.03), ("Jp", 0.02))
    for bad, msg in ((["Foo=3"], "unknown"), (["E_beam"], "FIELD=±PCT"), (["m=150"], "must be in"),
                     (["m=1", "m=2"], "twice")):
        with pytest.raises(rb.MismatchError, match=msg):
            rb.parse_mismatch(bad)
    with pytest.raises(ValueError, match="damping factors"):
        rb.RobustnessSetting(damping=(2.0, 3.0))
    s = rb.DEFAULT_SETTING.scaled(0.1)
    assert dict(s.mismatch)["E_beam"] == 0.1 and dict(s.mismatch)["m"] == 0.05


def test_judge_rest_and_sine():
    t = np.arange(11) * 0.1
    q = np.zeros((2, 11, 3))
    q[1, -1, 0] = 2e-3  # 2 mm off at the end
    qd = np.zeros_like(q)
    u = np.full((2, 10, 2), 0.1)
    goal = rb.Goal("rest", np.zeros(3), 0.0, 0.0, 0.0, 0.5)
    ok, _, sat, u_in = rb.judge(goal, t, q, qd, u, u, float(P.u_max), 0.5)
    assert ok.tolist() == [True, False] and u_in.all() and (sat == 0).all()
    amp = math.radians(2.0)
    sine = rb.Goal("sine", np.zeros(3), amp, 1.0, 0.0, 1.0)
    q = np.zeros((1, 11, 3))
    q[0, :, 2] = amp * np.sin(2 * np.pi * t) + 0.9 * sine.sine_tol
    assert rb.judge(sine, t, q, qd[:1], u[:1], u[:1], float(P.u_max), 0.0)[0].tolist() == [True]
    q[0, 3, 2] += 0.2 * sine.sine_tol
    ok, errors, _, _ = rb.judge(sine, t, q, qd[:1], u[:1], u[:1], float(P.u_max), 0.0)
    assert ok.tolist() == [False]
    np.testing.assert_allclose(rb.error_ratio(sine, errors), [1.1], rtol=1e-12)


def test_error_ratio_is_the_largest_error_over_its_tolerance():
    # Rest: each error over its own tolerance (ARRIVAL_TOL, REST_TOL), the largest; at 1 exactly the
    # goal is met; a diverged sample (inf) fails. A sine of amplitude 0 has a zero tolerance: met by a
    # zero error only.
    names = ("qx_end", "qy_end", "alpha_end", "speed_xy", "speed_alpha")
    tols = (*rb.ARRIVAL_TOL, rb.REST_TOL[0], rb.REST_TOL[2])
    rest = rb.Goal("rest", np.zeros(3), 0.0, 0.0, 0.0, 0.5)
    for k, (name, tol) in enumerate(zip(names, tols)):
        errors = {n: np.array([0.5 * s, 0.0, 0.0]) for n, s in zip(names, tols)}
        errors[name] = np.array([3.0 * tol, tol, np.inf])
        np.testing.assert_allclose(rb.error_ratio(rest, errors), [3.0, 1.0, np.inf], rtol=1e-12)
    flat = rb.Goal("sine", np.zeros(3), 0.0, 1.0, 0.0, 1.0)
    assert flat.sine_tol == 0.0
    assert rb.error_ratio(flat, {"alpha_track": np.array([0.0, 1e-9])}).tolist() == [0.0, np.inf]


def _trajectory_file(path):
    plan = make_plan()
    with h5py.File(path, "w") as f:
        f.attrs["params"] = P.to_json()
        f.attrs["task"] = json.dumps(TASK)
        f["t"] = np.asarray(plan.t)
        for name in ("q", "qd", "qdd", "u"):
            f[f"planned/{name}"] = np.asarray(getattr(plan, name))
    return path


def test_cli_robustness_and_bad_input(tmp_path, capsys):
    traj = _trajectory_file(tmp_path / "T.h5")
    before = traj.read_bytes()
    out = tmp_path / "R.h5"
    for argv, msg in ((["--mismatch", "Foo=3"], "mismatch field 'Foo' is unknown"),
                      (["--rate", "0"], "must be a number > 0"),
                      (["--rate", "3000"], "does not divide"),
                      (["--controller", "stored"], "no gain schedule"),
                      (["--mismatch-from", str(tmp_path / "missing.h5")], "--mismatch-from")):
        assert main(["robustness", str(traj), "--samples", "2", "--out", str(out), *argv]) == 2
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1
        assert not out.exists() and not (tmp_path / "R.h5.partial").exists()
    assert main(["robustness", str(traj), "--samples", "2", "--out", str(out), "--quiet"]) == 0
    assert traj.read_bytes() == before
    r = rio.read_robustness(out)
    assert 0.0 <= r["success_rate"] <= 1.0 and r["samples"] == 2
    assert r["params/E_beam"].shape == (2,) and r["alpha"].shape[0] == 2 and "percentiles/alpha_end" in r
    assert (tmp_path / "R.png").exists()


def test_screening_picks_the_field_whose_range_ends_fail():
    # Failures placed by hand: at the top of d_x's range, then at the bottom of E_beam's; the batch
    # then puts two thirds of its perturbed plants in the failing end's outer SCREEN_EDGE, the rest
    # in the other end's, and leaves slot 0 and every other field as drawn.
    jax = pytest.importorskip("jax")
    s = rb.DEFAULT_SETTING
    plants = rb.sample_plants(P, s, jax.random.PRNGKey(3), 512)
    fields = rb.fields_of(plants)
    dx = np.asarray(fields["d_x"]) / P.d_x
    e = np.asarray(fields["E_beam"]) / P.E_beam
    field, score = rb.influential_field(P, s, fields, np.where(dx > 1.85, 2.0, 0.1))
    assert field == "d_x" and score > 3.0
    field, score = rb.influential_field(P, s, fields, np.where(e < 0.984, 1.5, 0.2))
    assert field == "E_beam" and score < -3.0
    # no failure at all: the worst 5 % stand in for the failures
    field, score = rb.influential_field(P, s, fields, 0.5 * (dx > 1.9) + 0.01)
    assert field == "d_x" and score > 0
    # every sample failing, or failures spread evenly: no field stands out, the batch stays random
    assert rb.influential_field(P, s, fields, np.full(512, 3.0)) == ("", 0.0)
    assert rb.influential_field(P, s, fields, np.where(np.arange(512) % 4 == 0, 2.0, 0.1)) == ("", 0.0)
    # a field both mismatched and damped spans both ranges
    both = s.replace(mismatch=(("d_x", 0.5),))
    plants2 = rb.fields_of(rb.sample_plants(P, both, jax.random.PRNGKey(5), 512))
    f2 = np.asarray(plants2["d_x"]) / P.d_x
    assert rb.influential_field(P, both, plants2, np.where(f2 > 2.4, 2.0, 0.1))[0] == "d_x"
    draws = rb.sample_plants(P, s, jax.random.PRNGKey(4), 12)
    batch = rb.edge_batch(P, s, draws, "E_beam", -4.0)
    f = np.asarray(batch.E_beam) / P.E_beam
    pos = (np.log(f) - np.log(0.98)) / (np.log(1.02) - np.log(0.98))
    assert f[0] == np.asarray(draws.E_beam)[0] / P.E_beam
    assert (pos[1:] <= rb.SCREEN_EDGE + 1e-12).sum() == 8 and (pos[1:] >= 1 - rb.SCREEN_EDGE - 1e-12).sum() == 3
    assert np.isclose(pos[1], 0.0) and np.isclose(pos[9], 1.0)
    for name in ("d_x", "m", "C10"):
        assert np.array_equal(np.asarray(getattr(batch, name)), np.asarray(getattr(draws, name)))


def test_cli_robustness_tune(tmp_path, capsys):
    # --tune: the re-tuned plan is judged and stored with its schedule, the file's own plan is judged
    # on the same draws; the re-tuned inputs stay in U. --tune needs the TVLQR designed here.
    traj = _trajectory_file(tmp_path / "T.h5")
    out = tmp_path / "R.h5"
    for argv in (["--tune", "0"], ["--tune", "--controller", "pfl"]):
        assert main(["robustness", str(traj), "--samples", "2", "--out", str(out), *argv]) == 2
        err = capsys.readouterr().err
        assert "--tune" in err and err.count("\n") == 1 and not out.exists()
    assert main(["robustness", str(traj), "--samples", "4", "--tune", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "untuned plan:" in text and "re-tuned plan (2 steps" in text
    r = rio.read_robustness(out)
    plan = rio.read_plan(traj).plan
    back = rio.read_plan(out, group="tuned")  # a lab reads the re-tuned plan like a trajectory file's
    tuned = back.plan
    assert back.task == TASK and back.parametrization == rio.read_plan(traj).parametrization
    u = np.asarray(tuned.u)
    assert u.shape == np.asarray(plan.u).shape and np.array_equal(tuned.t, plan.t) and r["tuned/loss"].shape == (3,)
    assert (u >= 0).all() and (u <= P.u_max).all()
    # a move keeps its own end input (the envelope is 0 at its end and over the hold)
    np.testing.assert_array_equal(u[-1], np.asarray(plan.u)[-1])
    assert r["tuned/controller/K"].shape[1:] == (2, 6) and 0.0 <= r["untuned_success_rate"] <= 1.0
    # the file's result is the stored plan's, judged on the original end pose, on the same draws
    with h5py.File(out) as f:
        q_end = f["tuned"].attrs["q_end"]
        kept, rates = bool(f["tuned"].attrs["kept"]), f["tuned"].attrs["screen_success_rates"]
    # kept only if it did at least as well on the screening's draws; else the file's own plan, as it is
    assert rates.shape == (2,) and kept == (rates[1] >= rates[0])
    if not kept:
        np.testing.assert_array_equal(u, np.asarray(plan.u))
    np.testing.assert_array_equal(q_end, np.asarray(plan.q)[-1])
    again = rb.robustness(P, tuned, TASK, samples=4, q_end=q_end)
    np.testing.assert_allclose(r["alpha"], again.alpha, rtol=0, atol=1e-12)
    own = rb.robustness(P, plan, TASK, samples=4)
    np.testing.assert_array_equal(r["params/E_beam"], own.sample_params["E_beam"])
    assert r["untuned_success_rate"] == own.success_rate
