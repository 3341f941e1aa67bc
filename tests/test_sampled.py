"""Sampled-data execution (``dejax.simulate._sampled``): limits, identities, noise, lag, errors."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dejax import control, model, simulate
from dejax.control._tvlqr import PlanSamples, RateError, design_tvlqr
from dejax.simulate import _sampled as sm

P = model.Params()
Q_GUESS = jnp.array([0.01499151, 0.03614013, -0.43077213])  # a left-side equilibrium of the default robot
U0 = jnp.array([0.47778093, 0.31238811])


@jax.jit
def equilibrium(p, q, u):
    def res(qq):
        return model.generalized_force(p, qq) - model.actuation_jacobian(p, qq).T @ u

    def step(qq, _):
        return qq - jnp.linalg.solve(jax.jacfwd(res)(qq), res(qq)), None

    return jax.lax.scan(step, q, None, length=15)[0]


@functools.cache
def make_plan(move: float = 0.1, hold: float = 0.05, du: float = 0.03) -> PlanSamples:
    """A dynamically consistent test plan: the open-loop response to a smooth input step, at 1e-4 s.

    The inputs go from ``U0`` to ``U0 + [-du, du]`` by a smoothstep over ``move`` seconds, then stay;
    the plant starts at rest at its equilibrium under ``U0``.
    """
    dt = simulate.DEFAULT_DT
    n = round((move + hold) / dt)
    t = np.arange(n + 1) * dt
    s = np.clip(t / move, 0.0, 1.0)
    ramp = s**3 * (10 - 15 * s + 6 * s**2)
    u = np.asarray(U0)[None] + ramp[:, None] * np.array([-du, du])[None]
    q0 = equilibrium(P, Q_GUESS, U0)
    r = jax.jit(simulate.open_loop)(P, q0, jnp.zeros(3), jnp.asarray(u[:-1]), dt)
    qdd = jax.jit(jax.vmap(model.forward_dynamics, in_axes=(None, 0, 0, 0)))(P, r.q, r.qd, jnp.asarray(u))
    return PlanSamples(jnp.asarray(t), r.q, r.qd, qdd, jnp.asarray(u))


def _run(controller, x0, config, **kw):
    return jax.jit(lambda c, x: sm.sampled_closed_loop(P, c, x, config=config, **kw))(controller, x0)


def test_sampled_pfl_tends_to_the_continuous_loop():
    plan = make_plan()
    q0 = plan.q[0] + jnp.array([2e-4, -1e-4, 2e-3])  # an initial error, so the feedback acts
    ref = sm.pfl_reference(P, plan, 10000.0)
    cont = simulate.closed_loop(P, control.Gains(), q0, jnp.zeros(3), ref, simulate.DEFAULT_DT)
    errs = []
    for rate in (1000.0, 2000.0, 10000.0):
        c = sm.sampled_pfl(P, plan, rate_hz=rate)
        r = _run(c, jnp.concatenate([q0, jnp.zeros(3)]), sm.SampledConfig(rate_hz=rate, estimator="exact"))
        stride = round(10000.0 / rate)
        errs.append(float(jnp.max(jnp.abs(r.q - cont.q[::stride]))))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.2 * errs[0]


def test_plant_step_resolves_the_axial_mode():
    # ω_axial·dt ≈ 0.09 at 1e-4 s: halving the step changes the sampled loop by far less than the tolerances.
    plan = make_plan()
    c = sm.sampled_pfl(P, plan, rate_hz=1000.0)
    x0 = jnp.concatenate([plan.q[0] + jnp.array([2e-4, 0.0, 0.0]), jnp.zeros(3)])  # excites the axial mode
    a = _run(c, x0, sm.SampledConfig(estimator="exact"))
    b = _run(c, x0, sm.SampledConfig(estimator="exact", plant_dt=5e-5))
    assert float(jnp.max(jnp.abs(a.q - b.q))) < 1e-8
    assert sm.substeps(1000.0, 1e-4) == 10 and sm.substeps(3000.0, 1e-4) == 4


@pytest.fixture(scope="module")
def schedule():
    return design_tvlqr(P, make_plan(), rate_hz=1000.0, hold_s=0.05)


def test_no_mismatch_no_noise_equals_the_nominal_rollout(schedule):
    ctrl = sm.SampledTVLQR(P, schedule)
    x0 = schedule.x_ref[0]
    ref = _run(ctrl, x0, sm.SampledConfig())
    same = P.replace(E_beam=float(P.E_beam))  # an equal, separately built plant
    cfg = sm.SampledConfig(noise_std=(0.0, 0.0, 0.0))
    r = jax.jit(lambda p, k: sm.sampled_closed_loop(p, ctrl, x0, config=cfg, key=k))(same, jax.random.PRNGKey(3))
    assert float(jnp.max(jnp.abs(r.q - ref.q))) < 1e-12
    # and the nominal loop tracks its own plan (up to its end; the hold then holds a moving final state)
    assert float(jnp.max(jnp.abs(ref.q[:151] - schedule.x_ref[:151, :3]))) < 1e-5


def test_vmaps_over_plants_and_seeds(schedule):
    ctrl = sm.SampledTVLQR(P, schedule)
    cfg = sm.SampledConfig(noise_std=(1e-5, 1e-5, 1e-3))
    plants = jax.tree.map(lambda v: jnp.array([v, v, 1.02 * v]), P)
    keys = jax.random.split(jax.random.PRNGKey(0), 3).at[1].set(jax.random.split(jax.random.PRNGKey(0), 3)[0])
    f = jax.jit(jax.vmap(lambda p, k: sm.sampled_closed_loop(p, ctrl, schedule.x_ref[0], config=cfg, key=k).q))
    q = np.asarray(f(plants, keys))
    assert np.array_equal(q[0], q[1])  # same plant, same seed
    assert not np.allclose(q[0], q[2])
    assert np.isfinite(q).all()


def test_amplifier_lag_delays_the_input(schedule):
    ctrl = sm.SampledTVLQR(P, schedule)
    x0 = schedule.x_ref[0]
    base = _run(ctrl, x0, sm.SampledConfig(estimator="exact"))
    fast = _run(ctrl, x0, sm.SampledConfig(estimator="exact", amplifier_tau=1e-7))
    slow = _run(ctrl, x0, sm.SampledConfig(estimator="exact", amplifier_tau=5e-3))
    assert float(jnp.max(jnp.abs(fast.q - base.q))) < 1e-8
    assert float(jnp.max(jnp.abs(slow.q - base.q))) > 1e-7
    assert bool(jnp.all(jnp.isfinite(slow.q)))


def test_difference_estimator_sees_noise(schedule):
    ctrl = sm.SampledTVLQR(P, schedule)
    cfg = sm.SampledConfig(estimator="difference", noise_std=(1e-5, 1e-5, 1e-4))
    r = _run(ctrl, schedule.x_ref[0], cfg, key=jax.random.PRNGKey(1))
    v_err = np.abs(np.asarray(r.xhat[:, 3:] - jnp.concatenate([r.qd[:-1]], axis=0)))
    assert np.isfinite(v_err).all() and v_err.max() > 0


def test_bad_settings_are_one_line_value_errors(schedule):
    with pytest.raises(ValueError, match="estimator 'magic' is unknown"):
        sm.SampledConfig(estimator="magic")
    with pytest.raises(ValueError, match="rate_hz"):
        sm.SampledConfig(rate_hz=0.0)
    c = sm.sampled_pfl(P, make_plan(), rate_hz=1000.0)
    with pytest.raises(sm.ConfigError, match="needs a GainSchedule"):
        sm.sampled_closed_loop(P, c, schedule.x_ref[0])
    with pytest.raises(sm.ConfigError, match="design it at the execution's rate"):
        sm.sampled_closed_loop(P, sm.SampledTVLQR(P, schedule), schedule.x_ref[0],
                               config=sm.SampledConfig(rate_hz=500.0))
    for bad in (0.0, -5.0, 3000.0, float("nan")):
        with pytest.raises(RateError) as exc:
            sm.sampled_pfl(P, make_plan(), rate_hz=bad)
        assert "\n" not in str(exc.value)
