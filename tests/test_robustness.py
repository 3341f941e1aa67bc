"""Monte-Carlo robustness (``dejax.robustness``), its files and the ``dejax robustness`` command."""

from __future__ import annotations

import json
import math

import h5py
import numpy as np
import pytest
from test_sampled import P, make_plan

from dejax import robustness as rb
from dejax.cli import main
from dejax.io import _robustness as rio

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
    assert rb.judge(sine, t, q, qd[:1], u[:1], u[:1], float(P.u_max), 0.0)[0].tolist() == [False]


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
