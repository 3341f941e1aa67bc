"""Model identification: the ZOH simulation, the fit, its statistics, the report and the CLI.

Every fit here uses one record length and one set of fitted names, so the jitted
residual-and-Jacobian program compiles once for the whole module.
"""

import dataclasses
import hashlib
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dejax import cli, identify, model, simulate
from dejax.identify import _simulate
from dejax.io._experiment import read_experiment, write_experiment
from dejax.io._identify import read_parameter_distribution, read_report

FS, DURATION = 250.0, 2.0                      # a short record: 500 samples
NAMES = ("E_beam", "C10", "c_DE", "d_alpha")
NOISE = (2e-5, 2e-5, math.radians(0.05))       # 20 µm, 0.05°


def hidden_params():
    """A robot whose stiffness differs by 5–6 % and damping by ×1.3–1.5 from the defaults."""
    p = model.Params()
    return dataclasses.replace(p, E_beam=p.E_beam * 1.055, C10=p.C10 * 0.94, c_DE=p.c_DE * 1.5,
                               d_alpha=p.d_alpha * 1.3)


@pytest.fixture(scope="module")
def record():
    t = np.arange(int(FS * DURATION)) / FS
    v = identify.multistep_voltage(t, key=jax.random.PRNGKey(3), hold_s=(0.1, 0.3))
    return identify.synthesize_experiment(hidden_params(), t, v, noise_q=NOISE, key=jax.random.PRNGKey(4), dt_max=1e-4)


@pytest.fixture(scope="module")
def fitted(record):
    return identify.identify(record, fit=NAMES, params=model.Params(), quiet=True)


# --- simulation -------------------------------------------------------------------------------

def test_zoh_matches_open_loop_on_a_uniform_grid(record):
    p = model.Params()
    q0 = np.asarray(_simulate.start_equilibrium(p, record.q[0], record.voltage[0]))
    grid = _simulate.make_grid(record.t, simulate.DEFAULT_DT)
    assert grid.uniform and grid.n_max == 40
    q = _simulate.simulate_record(p, q0, np.zeros(3), record.voltage, grid)
    u = model.input_from_voltage(p, jnp.repeat(jnp.asarray(record.voltage[:-1]), 40, axis=0))
    ref = jax.jit(simulate.open_loop, static_argnums=4)(p, jnp.asarray(q0), jnp.zeros(3), u, 1e-4)
    np.testing.assert_allclose(q, np.asarray(ref.q[::40]), rtol=0, atol=1e-12)


def test_zoh_matches_a_fine_ode_solve_on_nonuniform_samples():
    from scipy.integrate import solve_ivp

    p = model.Params()
    rng = np.random.default_rng(0)
    dt = rng.uniform(1.5e-3, 4e-3, 30)                     # nonuniform: 1.5–4 ms
    t = np.concatenate([[0.0], np.cumsum(dt)])
    v = np.repeat(rng.uniform(0, 1, (7, 2)) * [3000.0, 1900.0], 5, axis=0)[: t.size]
    v[0] = 0.0
    q0 = np.asarray(_simulate.start_equilibrium(p, [0.016, 0.036, -0.42], v[0]))
    grid = _simulate.make_grid(t, 1e-4)
    assert not grid.uniform
    q = _simulate.simulate_record(p, q0, np.zeros(3), v, grid)
    rhs = jax.jit(lambda x, u: simulate.plant_rhs(p, x, u))
    x, ref = np.concatenate([q0, np.zeros(3)]), [q0]
    for k in range(t.size - 1):
        u = model.input_from_voltage(p, jnp.asarray(v[k]))
        sol = solve_ivp(lambda _, xx, u=u: np.asarray(rhs(jnp.asarray(xx), u)), (t[k], t[k + 1]), x,
                        method="DOP853", rtol=1e-11, atol=1e-14)
        x = sol.y[:, -1]
        ref.append(x[:3])
    err = np.abs(q - np.array(ref)).max(axis=0)
    assert np.abs(np.array(ref)[:, 2] - q0[2]).max() > 0.05   # it moved (> 3°)
    assert (err[:2] < 1e-9).all() and err[2] < 1e-8, err        # RK4 at ≤ 0.1 ms: ~1e-10


def test_irregular_grid_is_refused():
    t = np.concatenate([np.arange(100) * 1e-3, [0.2]])        # one 100 ms gap among 1 ms intervals
    with pytest.raises(identify.IdentificationError, match="resample"):
        _simulate.make_grid(t, 1e-4)


# --- the fit ----------------------------------------------------------------------------------

def test_recovers_hidden_parameters(fitted):
    hid = hidden_params()
    assert fitted.converged and not fitted.interrupted
    err = {n: fitted.values[i] / getattr(hid, n) - 1 for i, n in enumerate(NAMES)}
    assert abs(err["E_beam"]) < 5e-3 and abs(err["C10"]) < 5e-3, err
    for i, n in enumerate(NAMES):   # every error within 4 standard errors (honest uncertainty)
        assert abs(math.log(fitted.values[i] / getattr(hid, n))) < 4 * fitted.rel_std_errors[i], (n, err)
    assert (fitted.fit_percent > 90).all(), fitted.fit_percent
    np.testing.assert_allclose(fitted.noise_estimate, NOISE, rtol=0.2)   # residual = sensor noise
    assert fitted.identified.all() and fitted.cost_history[-1] < 1e-2 * fitted.cost_history[0]


def test_fit_is_deterministic(record, fitted):
    again = identify.identify(record, fit=NAMES, params=model.Params(), quiet=True)
    assert np.array_equal(again.values, fitted.values) and np.array_equal(again.cov_log, fitted.cov_log)
    assert np.array_equal(again.q, fitted.q)


def test_jacobian_matches_central_differences(record):
    residual, jacobian = identify.residual_function(record, fit=NAMES, params=model.Params(), noise_q=NOISE)
    theta = np.array([0.03, -0.04, 0.2, 0.1])
    jac = jacobian(theta)
    r = residual(theta)
    h = 1e-6
    plus = [residual(theta + h * e) for e in np.eye(4)]
    minus = [residual(theta - h * e) for e in np.eye(4)]
    fd = np.column_stack([(a - b) / (2 * h) for a, b in zip(plus, minus)])
    scale = np.abs(jac).max(axis=0)
    assert (np.abs(jac - fd).max(axis=0) < 1e-5 * scale).all(), np.abs(jac - fd).max(axis=0) / scale
    g = jac.T @ r                                          # the gradient of ½‖r‖²
    g_fd = np.array([(0.5 * a @ a - 0.5 * b @ b) / (2 * h) for a, b in zip(plus, minus)])
    np.testing.assert_allclose(g, g_fd, rtol=1e-5)


def test_interrupt_keeps_the_best_fit_so_far(record):
    class Stop:
        """A progress stream that presses Ctrl-C at the second iteration's line."""
        lines = 0

        def write(self, s):
            if "iteration" in s:
                Stop.lines += 1
                if Stop.lines == 2:
                    raise KeyboardInterrupt

        def flush(self):
            pass

    res = identify.identify(record, fit=NAMES, params=model.Params(), stream=Stop())
    assert res.interrupted and not res.converged and res.iterations == 2
    assert res.cost_history.size == 3 and res.cost_history[-1] < res.cost_history[0]
    # the returned model is the one whose simulation is reported
    assert res.q.shape == record.q.shape and np.isfinite(res.fit_percent).all()


# --- statistics -------------------------------------------------------------------------------

def test_fit_percent_on_a_hand_example():
    y = np.array([[0.0, 1.0], [2.0, 1.0], [4.0, 4.0]])
    y_hat = np.array([[1.0, 1.0], [2.0, 1.0], [3.0, 4.0]])
    # output 0: ‖e‖ = √2, ‖y − 2‖ = √8 → 100 (1 − 1/2) = 50; output 1: exact → 100
    np.testing.assert_allclose(identify.fit_percent(y, y_hat), [50.0, 100.0])
    assert identify.fit_percent(y, np.full_like(y, y.mean(axis=0)))[0] == pytest.approx(0.0)


def test_covariance_matches_linear_regression_and_monte_carlo():
    rng = np.random.default_rng(1)
    m, k = 300, 3
    x = rng.normal(size=(m, k))
    x[:, 2] += 0.8 * x[:, 0]                   # correlated regressors
    sig = np.array([0.5, 2.0, 1.0])[np.arange(m) % 3]   # three "outputs" of different noise
    beta = np.array([1.0, -2.0, 0.5])
    est, cov_pred = [], None
    for trial in range(2000):
        y = x @ beta + sig * rng.normal(size=m)
        b, *_ = np.linalg.lstsq(x, y, rcond=None)
        est.append(b)
        if trial == 0:
            c = identify.covariance(x, x @ b - y, 3)
            # equal-variance closed form when every output has the same variance
            c_eq = identify.covariance(x, np.tile([1.0, -1.0], m // 2), 3)
            s2 = m / (m - k)
            np.testing.assert_allclose(c_eq.cov, s2 * np.linalg.inv(x.T @ x), rtol=1e-10)
            cov_pred = c.cov
            np.testing.assert_allclose(c.noise_var, [0.25, 4.0, 1.0], rtol=0.3)
    emp = np.cov(np.array(est).T)
    np.testing.assert_allclose(np.sqrt(np.diag(cov_pred)), np.sqrt(np.diag(emp)), rtol=0.15)
    np.testing.assert_allclose(identify.correlation(cov_pred), identify.correlation(emp), atol=0.1)


def test_unidentifiable_combinations_are_flagged():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(60, 1))
    jac = np.hstack([a, 2 * a, rng.normal(size=(60, 1)), np.zeros((60, 1))])   # col 1 = 2 × col 0; col 3 dead
    cov = identify.covariance(jac, rng.normal(size=60), 3)
    ok, msgs = identify.identifiability(("p", "q", "r", "s"), cov, max_rel_std_error=0.5, max_correlation=0.99)
    assert ok.tolist() == [False, False, True, False]
    assert any("combination" in m and "log(p)" in m and "log(q)" in m for m in msgs)
    assert any(m.startswith("s: no effect") for m in msgs)
    noisy = identify.Covariance(np.diag([1e-4, 0.81]), np.ones(3), np.zeros((2, 0)), np.zeros(2, bool))
    ok, msgs = identify.identifiability(("a", "b"), noisy, max_rel_std_error=0.5, max_correlation=0.99)
    assert ok.tolist() == [True, False] and "b: relative standard error 90 %" in msgs[0]


def test_distribution_sampling(fitted):
    dist = fitted.distribution
    assert dist.names == NAMES and dist.nominal == fitted.params and np.all(dist.mean_log == 0)
    batch = dist.sample(jax.random.PRNGKey(0), 2000)
    assert isinstance(batch, model.Params) and batch.E_beam.shape == (2000,) and batch.Lb.shape == (2000,)
    assert np.all(batch.Lb == fitted.params.Lb)
    z = np.log(np.stack([np.asarray(getattr(batch, n)) / getattr(fitted.params, n) for n in NAMES]))
    np.testing.assert_allclose(np.sqrt(np.diag(np.cov(z))), np.sqrt(np.diag(dist.cov_log)), rtol=0.08)
    # usable under vmap: the static input of every sampled robot at one pose
    u = jax.jit(jax.vmap(model.static_input, in_axes=(0, None)))(batch, jnp.asarray(fitted.q0))
    assert u.shape == (2000, 2) and np.isfinite(np.asarray(u)).all()
    with pytest.raises(identify.IdentificationError, match="n = 0"):
        dist.sample(jax.random.PRNGKey(0), 0)


def test_negative_parameters_keep_their_sign():
    p = model.Params()
    q = identify.with_log_params(p, ("C20",), jnp.array([0.1]))
    assert float(q.C20) == pytest.approx(p.C20 * math.exp(0.1)) and float(q.C20) < 0


# --- files and the command line ---------------------------------------------------------------

def _sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_cli_end_to_end_and_distribution_round_trip(tmp_path, record, fitted, capsys):
    data = tmp_path / "exp.csv"
    write_experiment(data, record)
    back = read_experiment(data)
    assert all(np.array_equal(a, b) for a, b in zip(back, record))
    h5 = tmp_path / "exp.h5"
    write_experiment(h5, record)
    assert all(np.array_equal(a, b) for a, b in zip(read_experiment(h5), record))
    before = _sha(data)
    out, rep = tmp_path / "fit.json", tmp_path / "r.h5"
    rc = cli.main(["identify", str(data), "--fit", *NAMES, "--out", str(out), "--report", str(rep)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "iteration" in cap.err and "FIT [%]" in cap.out
    assert _sha(data) == before
    p = model.load_params(out)                           # FIT.json is a --params file
    np.testing.assert_allclose([getattr(p, n) for n in NAMES], fitted.values, rtol=1e-12)
    r = read_report(rep)
    np.testing.assert_allclose(r["fit_percent"], fitted.fit_percent, rtol=1e-12)
    assert r["fit_percent"].shape == (3,) and not r["interrupted"] and r["names"] == list(NAMES)
    assert (tmp_path / "r.png").stat().st_size > 10_000
    dist = read_parameter_distribution(rep)
    assert dist.names == NAMES and dist.nominal == fitted.params
    np.testing.assert_allclose(dist.cov_log, fitted.cov_log, rtol=1e-12)
    assert not list(tmp_path.glob("*.partial"))
    # the fit restarts from its own result: --params accepts FIT.json
    rc = cli.main(["identify", str(data), "--fit", *NAMES, "--params", str(out), "--out",
                   str(tmp_path / "fit2.json"), "--quiet", "--max-iter", "3"])
    assert rc == 0 and capsys.readouterr().err == ""
    assert model.load_params(tmp_path / "fit2.json").E_beam == pytest.approx(p.E_beam, rel=1e-6)


def test_cli_interrupt_writes_the_best_fit_marked(tmp_path, record, monkeypatch, capsys):
    import sys

    data = tmp_path / "exp.csv"
    write_experiment(data, record)

    class Stop:
        def write(self, s):
            if "iteration   1" in s:
                raise KeyboardInterrupt

        def flush(self):
            pass

    monkeypatch.setattr(sys, "stderr", Stop())
    rc = cli.main(["identify", str(data), "--fit", *NAMES, "--out", str(tmp_path / "f.json"),
                   "--report", str(tmp_path / "r.h5")])
    monkeypatch.undo()
    assert rc == 130
    r = read_report(tmp_path / "r.h5")
    assert r["interrupted"] and r["iterations"] == 1 and "interrupted" in r["message"]
    assert (tmp_path / "f.json").exists() and "interrupted" in capsys.readouterr().out


def _csv(path, rows, header="t,v1,v2,qx,qy,alpha"):
    path.write_text(header + "\n" + "\n".join(",".join(repr(float(x)) for x in r) for r in rows) + "\n")


def _bad_cases(tmp_path, record):
    rows = np.column_stack([record.t, record.voltage, record.q])
    cases = {}
    p = tmp_path / "missing.csv"
    _csv(p, rows[:, [0, 1, 2, 3, 5]], header="t,v1,v2,qx,alpha")
    cases["missing"] = (p, NAMES, "lacks column(s) qy")
    bad = rows.copy()
    bad[7, 4] = np.nan
    p = tmp_path / "nan.csv"
    _csv(p, bad)
    cases["nan"] = (p, NAMES, "q is not finite (NaN or inf) at sample 7")
    bad = rows.copy()
    bad[10, 0] = bad[9, 0]
    p = tmp_path / "t.csv"
    _csv(p, bad)
    cases["t"] = (p, NAMES, "t is not strictly increasing at sample 10")
    bad = rows.copy()
    bad[20, 2] = 3100.0
    p = tmp_path / "v.csv"
    _csv(p, bad)
    cases["voltage"] = (p, NAMES, "voltage v2 = 3100.0 V at sample 20 is outside [0, 3000] V")
    p = tmp_path / "ok.csv"
    _csv(p, rows)
    cases["name"] = (p, ("E_beam", "stiffness"), "unknown parameter 'stiffness' to fit")
    p = tmp_path / "short.csv"
    _csv(p, rows[:60])
    cases["few"] = (p, NAMES, "60 samples for 4 parameter(s); at least 20 per parameter (80) are required")
    bad = rows.copy()
    bad[:, 5] += math.radians(12)            # the first pose is 12° away from any rest pose
    p = tmp_path / "far.csv"
    _csv(p, bad)
    cases["far"] = (p, NAMES, "from the starting model's nearest equilibrium")
    return cases


@pytest.mark.parametrize("case", ["missing", "nan", "t", "voltage", "name", "few", "far"])
def test_cli_bad_input(tmp_path, record, case, capsys):
    data, names, message = _bad_cases(tmp_path, record)[case]
    before = _sha(data)
    out, rep = tmp_path / "fit.json", tmp_path / "r.h5"
    rc = cli.main(["identify", str(data), "--fit", *names, "--out", str(out), "--report", str(rep), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert message in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out.exists() and not rep.exists() and not (tmp_path / "r.png").exists()
    assert not list(tmp_path.glob("*.partial"))
    assert _sha(data) == before


def test_library_errors_are_value_errors(record):
    with pytest.raises(ValueError, match="named more than once"):
        identify.identify(record, fit=("C10", "C10"), quiet=True)
    with pytest.raises(identify.IdentificationError, match="initial_state"):
        identify.identify(record, fit=("C10",), initial_state="moving", quiet=True)
    with pytest.raises(identify.IdentificationError, match="shape"):
        identify.make_experiment(record.t, record.voltage[:, :1], record.q)
