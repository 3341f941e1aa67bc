"""The input-space crossing planner (dejax.planning.input_space): inputs in U, rollout vs SciPy, plan consistency,
the Fig. 4 crossing and its optimiser.

The Fig. 4 solution θ in ``tests/fig4_crossing_theta.json`` (between the exact
0 V poses) was found by ``input_space.optimise`` from ``initial_theta`` with the
default config: stage 0 of ``python scripts/monotone_crossing.py --save-theta
tests/fig4_crossing_theta.json``. Storing it keeps CI short; one test recovers
it from a perturbed start with Levenberg–Marquardt alone.
"""

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dejax import planning, simulate, workspace
from dejax.planning import input_space
from dejax.planning.input_space import _library
from reference import input_error_by_finite_differences, zero_dynamics_relative_residual

pytestmark = pytest.mark.slow

DT = simulate.DEFAULT_DT
THETA_FILE = pathlib.Path(__file__).with_name("fig4_crossing_theta.json")


@pytest.fixture(scope="module")
def fig4(params):
    task = input_space.make_task(params, workspace.rest_pose(params, 1), workspace.rest_pose(params, -1), 2.0)
    return task, jnp.asarray(json.loads(THETA_FILE.read_text()))


def test_inputs_stay_in_U_for_any_theta(params, rng):
    # u ∈ [0, û] by construction, for wild coefficients and ends with nonzero static inputs;
    # u(0) = u_start and u(T) = u_end exactly (to round-off).
    task = input_space.Task(jnp.zeros(3), jnp.zeros(3), jnp.array([0.1, 0.3]), jnp.array([0.5, 0.0]), jnp.array(1.5))
    cfg = input_space.InputSpaceConfig()
    t = jnp.linspace(0.0, 1.5, 3001)
    for _ in range(5):
        theta = jnp.asarray(rng.normal(0.0, 20.0, (2, cfg.basis)))
        u = np.asarray(jax.vmap(lambda tk: input_space.inputs(params, task, theta, cfg, tk))(t))
        assert u.min() >= 0.0 and u.max() <= params.u_max
        assert np.abs(u[0] - [0.1, 0.3]).max() < 1e-15 and np.abs(u[-1] - [0.5, 0.0]).max() < 1e-15


def test_inputs_keep_the_headroom_on_both_sides(params, rng):
    # With u_floor = φ₀ and u_frac = ρ, a sine's input (envelope 1) stays in [φ₀ û, ρ û] for wild
    # coefficients; a rest-to-rest input still hands over to u_start and u_end exactly and lies
    # in [φ₀ û, ρ û] on the plateau (0.1 T ≤ t ≤ 0.9 T here). θ = 0 plans ū where it lies inside
    # the band. The formula is checked against NumPy written here: u = φ₀ û + (ρ − φ₀) û σ(w),
    # w = logit((ū − φ₀ û)/((ρ − φ₀) û)) + θ φ.
    cfg = input_space.InputSpaceConfig(u_floor=0.15, u_frac=0.85)
    lo, hi = cfg.u_floor * params.u_max, cfg.u_frac * params.u_max
    rest = input_space.Task(jnp.zeros(3), jnp.zeros(3), jnp.array([0.1, 0.3]), jnp.array([0.5, 0.0]),
                            jnp.array(1.5))
    sine = rest._replace(kind=jnp.asarray(input_space.TRACK_SINE), u_end=rest.u_start)
    t = jnp.linspace(0.0, 1.5, 3001)
    plateau = (np.asarray(t) >= 0.1 * 1.5) & (np.asarray(t) <= 0.9 * 1.5)
    for _ in range(5):
        theta = jnp.asarray(rng.normal(0.0, 20.0, (2, cfg.basis)))
        us = np.asarray(jax.vmap(lambda tk, th=theta: input_space.inputs(params, sine, th, cfg, tk))(t))
        assert us.min() >= lo * (1 - 1e-12) and us.max() <= hi * (1 + 1e-12)
        ur = np.asarray(jax.vmap(lambda tk, th=theta: input_space.inputs(params, rest, th, cfg, tk))(t))
        assert ur.min() >= 0.0 and ur.max() <= params.u_max
        assert ur[plateau].min() >= lo * (1 - 1e-12) and ur[plateau].max() <= hi * (1 + 1e-12)
        assert np.abs(ur[0] - [0.1, 0.3]).max() < 1e-15 and np.abs(ur[-1] - [0.5, 0.0]).max() < 1e-15
    theta = rng.normal(0.0, 1.0, (2, cfg.basis))
    tk = 0.37
    centres = np.linspace(0.0, 1.0, cfg.basis)
    phi = np.exp(-0.5 * ((tk / 1.5 - centres) * (cfg.basis - 1)) ** 2)
    x = (np.array([0.1, 0.3]) - lo) / (hi - lo)
    w = np.log(x / (1 - x)) + theta @ phi
    want = lo + (hi - lo) / (1 + np.exp(-w))
    got = np.asarray(input_space.inputs(params, sine, jnp.asarray(theta), cfg, tk))
    np.testing.assert_allclose(got, want, rtol=1e-12)
    zero = np.asarray(input_space.inputs(params, sine, jnp.zeros((2, cfg.basis)), cfg, tk))
    np.testing.assert_allclose(zero, [0.1, 0.3], rtol=1e-12)


@pytest.mark.parametrize(("need", "cap"), [(0.5, 0.85), (0.9703, 0.9903), (0.995, 1.0)])
def test_room_for_ends_raises_the_cap_above_the_end_poses_but_never_above_u_max(params, need, cap):
    # An end pose that needs u_i = need·û gets the cap need + END_ROOM (at most û); one that needs
    # less than the cap keeps the config unchanged. The middle row is the refinement suite's cross
    # quintic -17.86 -> 21.81 deg, whose end needs 0.970 û: below 0.99 û it does not arrive.
    task = input_space.Task(jnp.zeros(3), jnp.zeros(3), jnp.array([0.1, 0.2]) * params.u_max,
                            jnp.array([need, 0.3]) * params.u_max, jnp.array(2.0))
    cfg = input_space.default_config("quintic")
    out = input_space.room_for_ends(params, task, cfg)
    assert out.u_frac == pytest.approx(cap, abs=1e-12)
    assert out._replace(u_frac=cfg.u_frac) == cfg
    assert (out is cfg) == (need + input_space.END_ROOM <= cfg.u_frac)


def test_rollout_matches_solve_ivp(params, fig4):
    # RK4 with u(t) at every stage against SciPy's DOP853 (rtol 1e-10) on the same u(t):
    # the first 0.8 s of the Fig. 4 crossing (through the snap), < 1e-6 relative in q.
    from scipy.integrate import solve_ivp

    task, theta = fig4
    cfg = input_space.InputSpaceConfig()
    n = 8000
    ours = input_space.rollout(params, task, theta, cfg, 20000)
    rhs = jax.jit(lambda t, x: simulate.plant_rhs(params, x, input_space.inputs(params, task, theta, cfg, t)))
    sol = solve_ivp(lambda t, x: np.asarray(rhs(t, jnp.asarray(x))), (0.0, n * DT),
                    np.concatenate([np.asarray(task.q_start), np.zeros(3)]), method="DOP853", rtol=1e-10,
                    atol=1e-13, t_eval=np.arange(0, n + 1, 400) * DT)
    got = np.asarray(ours.q)[:n + 1:400]
    err = np.abs(got - sol.y[:3].T).max(axis=0) / np.abs(sol.y[:3]).max(axis=1)
    assert err.max() < 1e-6


def test_segments_from_the_rollouts_own_states_stitch_into_the_rollout(params, fig4):
    # Multiple shooting's building block: 8 segments of the Fig. 4 rollout, each started from the
    # rollout's own state at its start, stitch into that rollout (to 1e-9 relative: they are the same
    # RK4 steps, only the start time is k·n·dt instead of the sum of n·k steps of dt), and the
    # residuals of the stitched samples are those of the rollout.
    task, theta = fig4
    cfg = input_space.InputSpaceConfig()
    steps, segs = 4008, 8  # 0.6 T, the settle window's edge, falls between samples
    n, dt = steps // segs, float(task.duration) / steps
    whole = input_space.rollout(params, task, theta, cfg, steps)
    x = np.concatenate([np.asarray(whole.q), np.asarray(whole.qd)], axis=1)
    ends, xs = jax.vmap(lambda x0, t0: input_space.segment(params, task, theta, cfg, x0, t0, dt, n))(
        jnp.asarray(x[::n][:segs]), jnp.arange(segs) * n * dt)
    stitched = np.concatenate([np.asarray(xs).reshape(steps, 7), np.asarray(ends)[-1:]])
    scale = np.abs(x).max(axis=0)
    assert (np.abs(stitched[:, :6] - x) / scale).max() < 1e-9
    assert np.abs(stitched[:, 6] - np.asarray(whole.t)).max() < 1e-12
    r_whole, _ = input_space.residuals(params, task, theta, cfg, steps)
    r_stitched, _ = input_space.rollout_residuals(task, theta, cfg, input_space.samples(params, task, theta, cfg,
                                                                                        jnp.asarray(stitched)))
    assert np.abs(np.asarray(r_stitched) - np.asarray(r_whole)).max() < 1e-6 * np.abs(np.asarray(r_whole)).max()


def test_plan_is_dynamically_consistent(params, fig4):
    # The plan's u (inverse dynamics of the sampled q, q̇, q̈) equals the planned u(t) to 1e-9 û;
    # eq. (6) holds to 1e-8 relative; u from 6th-order differences of q alone agrees to 1e-6 û.
    task, theta = fig4
    cfg = input_space.InputSpaceConfig()
    pl = input_space.plan(params, task, theta, cfg, DT)
    u_t = jax.vmap(lambda tk: input_space.inputs(params, task, theta, cfg, tk))(pl.t)
    assert float(jnp.abs(pl.u - u_t).max()) < 1e-9 * params.u_max
    assert zero_dynamics_relative_residual(params, pl) < 1e-8
    assert input_error_by_finite_differences(params, pl, DT, 251) < 1e-6 * params.u_max


def test_fig4_crossing_is_feasible_arrives_and_is_tracked(params, fig4):
    # The stored solution, re-planned at 1e-4 s: u in U at every sample, α from −24.27° to +24.27°
    # through the straight pose, at q_end at rest within the config's tolerances, and the PFL closed
    # loop (saturation on) tracks it to < 1e-6 (m, rad).
    task, theta = fig4
    cfg = input_space.InputSpaceConfig()
    pl = input_space.plan(params, task, theta, cfg, DT)
    rep = planning.feasibility(params, pl)
    assert bool(rep.feasible)
    a = np.degrees(np.asarray(pl.q[:, 2]))
    assert a[0] < -24 and a[-1] > 24 and a.max() < 24.27 + 0.1
    assert input_space.arrived(input_space.end_error(task, pl.q[-1], pl.qd[-1]), cfg)
    _, emax, _, u_ok = planning.track(params, pl, DT)
    assert emax < 1e-6 and u_ok
    # the refinement step (5e-4 s) and the plan step agree on the final state to 1e-8 (m, rad, /s)
    coarse = input_space.rollout(params, task, theta, cfg, int(round(2.0 / cfg.dt)))
    assert np.abs(np.asarray(coarse.q[-1] - pl.q[-1])).max() < 1e-8
    assert np.abs(np.asarray(coarse.qd[-1] - pl.qd[-1])).max() < 1e-8


REPRODUCE_FILE = pathlib.Path(__file__).with_name("reproduce_input_plans.json")


@pytest.mark.parametrize("case", ["fig4", "fig5"])
def test_reproduce_crossings_are_feasible_reach_their_goal_and_are_tracked(params, case):
    # The two input-space rows of `dejax reproduce` (tasks, θ and configs as its fig4_input.h5 and
    # fig5_input.h5 store them; copied into tests/reproduce_input_plans.json), re-planned at 1e-4 s:
    # u in U at every sample, and inside the planner's band [u_floor û, u_frac û] on the plateau
    # (the headroom left for feedback); Fig. 4 arrives at q_end at rest (−24.27° → +24.27°) with the
    # headroom cap ROBUST_U_FRAC; Fig. 5 keeps α within 0.25° of 24° sin(πt), planned from its
    # library entry at that entry's cap, within a fifth of the tolerance; the PFL closed loop
    # (saturation on) tracks each to < 1e-7 (m, rad).

    d = json.loads(REPRODUCE_FILE.read_text())[case]
    task, theta, cfg = input_space.plan_record(d["task"], d["theta"], d["config"])
    pl = input_space.plan(params, task, jnp.asarray(theta), cfg, DT)
    assert bool(planning.feasibility(params, pl).feasible)
    u, t = np.asarray(pl.u), np.asarray(pl.t) / float(task.duration)
    plateau = (t >= cfg.ramp) & (t <= 1.0 - cfg.ramp) if case == "fig4" else np.ones(t.shape, bool)
    sine_cap = [e.config.u_frac for e in input_space.shipped() if e.sine is not None and e.duration == 2.0]
    assert cfg.u_frac == (input_space.ROBUST_U_FRAC if case == "fig4" else sine_cap[0])
    assert u[plateau].min() >= (cfg.u_floor - 1e-9) * params.u_max  # u by inverse dynamics: round-off
    assert u.max() <= (cfg.u_frac + 1e-9) * params.u_max
    a = np.degrees(np.asarray(pl.q[:, 2]))
    if case == "fig4":
        assert a[0] < -24 and a[-1] > 24
        assert input_space.arrived(input_space.end_error(task, pl.q[-1], pl.qd[-1]), cfg)
    else:
        ref = np.degrees(np.asarray(input_space.alpha_reference(task, pl.t)))
        assert cfg.track_tol_deg == 0.25 and a.max() > 23.5 and a.min() < -23.5
        assert np.abs(a - ref).max() <= 0.2 * cfg.track_tol_deg
    _, emax, _, u_ok = planning.track(params, pl, DT)
    assert emax < 1e-7 and u_ok


def test_loss_gradient_matches_central_differences(params, fig4):
    # jax.grad of the loss through the 2 s rollout against central differences (h = 1e-6) along two
    # random directions, to 1e-5 relative.
    task, theta = fig4
    cfg = input_space.InputSpaceConfig()
    steps = int(round(2.0 / cfg.dt))
    f = jax.jit(lambda th: input_space.loss(params, task, th, cfg, steps)[0])
    g = jax.grad(f)(theta + 0.05)
    assert bool(jnp.all(jnp.isfinite(g)))
    for seed in (0, 1):
        d = jax.random.normal(jax.random.PRNGKey(seed), theta.shape)
        h = 1e-6
        fd = (f(theta + 0.05 + h * d) - f(theta + 0.05 - h * d)) / (2 * h)
        assert abs(float(jnp.vdot(g, d)) - float(fd)) <= 1e-5 * abs(float(fd))


def test_residuals_jacobian_is_forward_modes_jacobian(params, fig4):
    # The Levenberg–Marquardt Jacobian through the state sensitivity (chain rule through each RK4
    # step) against jax.jacfwd of the residuals, on the perturbed Fig. 4 task and on a sine
    # (800 steps of 2.5 ms): J and the residuals to 1e-10 of their largest entries (the round-off of
    # two differently fused programs, grown through the unstable snap).
    task, theta = fig4
    cfg = input_space.InputSpaceConfig()
    sine = input_space.make_sine_task(params, task.q_start, jnp.array([0.0, 0.0, 0.3]), 0.1, 0.5, 2.0)
    th = theta.at[0].add(0.05)
    for t in (task, sine):
        jac, (r, aux) = jax.jit(lambda th: input_space.residuals_jacobian(params, t, th, cfg, 800))(th)
        ref = jax.jit(jax.jacfwd(lambda th: input_space.residuals(params, t, th, cfg, 800)[0]))(th)
        r_ref, aux_ref = input_space.residuals(params, t, th, cfg, 800)
        assert jac.shape == ref.shape == (r.size, *theta.shape)
        assert float(jnp.abs(jac - ref).max()) <= 1e-10 * float(jnp.abs(ref).max())
        assert float(jnp.abs(r - r_ref).max()) <= 1e-10 * float(jnp.abs(r_ref).max())
        assert float(aux.track_deg) == pytest.approx(float(aux_ref.track_deg), rel=1e-12, nan_ok=True)


def test_levenberg_marquardt_recovers_a_perturbed_solution(params, fig4):
    # From the stored θ with DEA 1's coefficients shifted by +0.2 (the plan then misses q_end by
    # 6.8e-4 rad, loss 950), the Levenberg–Marquardt phase alone (no Adam steps) gets back to a
    # successful plan (11 steps when this test was written).
    task, theta = fig4
    cfg = input_space.InputSpaceConfig(adam_iter=0, max_iter=40)
    start = theta.at[0].add(0.2)
    steps = int(round(2.0 / cfg.dt))
    assert not bool(input_space.loss(params, task, start, cfg, steps)[1].success)
    res = input_space.optimise(params, task, cfg, theta0=start)
    assert res.success and res.adam_iterations == 0 and 0 < res.iterations <= 40
    assert res.history["loss"][-1] < res.history["loss"][0]
    # from the stored solution itself, iteration 0 (a forward check) succeeds: no step is taken
    at = input_space.optimise(params, task, cfg, theta0=theta)
    assert at.success and at.iterations == 0 and len(at.history["loss"]) == 1
    np.testing.assert_array_equal(at.theta, np.asarray(theta))


def test_batch_equals_per_task(params, fig4):
    # optimise_batch of two tasks (vmapped, their own Adam states and LM dampings; they stop at
    # different steps) against optimise of each alone: θ to 1e-9, the same steps, histories and
    # success. Short runs (3 Adam steps, then LM, 12 steps in all) from two perturbed solutions.
    task, theta = fig4
    cfg = input_space.InputSpaceConfig(adam_iter=3, max_iter=12)
    starts = np.stack([np.asarray(theta.at[0].add(0.05)), np.asarray(theta.at[1].add(-0.03))])
    batch = input_space.optimise_batch(params, [task, task], cfg, theta0=starts)
    for start, b in zip(starts, batch):
        one = input_space.optimise(params, task, cfg, theta0=start)
        assert np.abs(b.theta - one.theta).max() <= 1e-9 * np.abs(one.theta).max()
        assert (b.success, b.iterations, b.adam_iterations) == (one.success, one.iterations, one.adam_iterations)
        assert np.allclose(b.history["loss"], one.history["loss"], rtol=1e-9, atol=0)
    # what the comparison covers: one task stops at its success in LM (step 4 when this was
    # written), the other runs on to max_iter without success
    assert batch[0].success and not batch[1].success and 3 < batch[0].iterations < batch[1].iterations == 12
    assert batch[0].history["loss"][-1] < batch[0].history["loss"][0]
    with pytest.raises(ValueError, match="one step count"):
        input_space.optimise_batch(params, [task, task._replace(duration=jnp.asarray(1.0))], cfg)


def test_residuals_are_the_loss_and_the_sine_term(params, fig4):
    # loss = |residuals|² exactly; on a TRACK_SINE task the only state term is (α − α_ref)/0.1°,
    # checked against a rollout and the sine evaluated here.
    task, theta = fig4
    cfg = input_space.InputSpaceConfig()
    steps = 800
    r, aux = input_space.residuals(params, task, theta, cfg, steps)
    assert abs(float(jnp.sum(r**2)) - float(input_space.loss(params, task, theta, cfg, steps)[0])) < 1e-12 * float(jnp.sum(r**2))
    sine = input_space.make_sine_task(params, task.q_start, jnp.array([0.0, 0.0, 0.3]), 0.1, 0.5, 2.0)
    rs, aux_s = input_space.residuals(params, sine, theta, cfg, steps)
    ro = input_space.rollout(params, sine, theta, cfg, steps)
    t = np.asarray(ro.t)
    ref = float(sine.q_start[2]) + 0.1 * np.sin(np.pi * t)
    want = (np.asarray(ro.q[:, 2]) - ref) / np.radians(0.1) / np.sqrt(len(t))
    reg = np.sqrt(cfg.w_reg) * np.asarray(theta).ravel()
    end = np.zeros(6)  # the terminal term (w_end = 0, and none on a sine)
    assert np.allclose(np.asarray(rs), np.concatenate([np.zeros(len(rs) - len(want) - 6 - reg.size), want, end,
                                                       reg]), rtol=1e-12, atol=1e-12)
    assert abs(float(aux_s.track_deg) - np.degrees(np.abs(np.asarray(ro.q[:, 2]) - ref).max())) < 1e-9


def test_sine_success_waits_for_track_stop(params, fig4):
    # A sine's optimiser success (where it stops) needs max |α − α_ref| ≤ track_stop · track_tol_deg;
    # the loss itself does not change. With the tolerance set 1 % above the measured error, the
    # success holds at track_stop = 1 and fails at track_stop = 0.98.
    task, theta = fig4
    sine = input_space.make_sine_task(params, task.q_start, jnp.array([0.0, 0.0, 0.3]), 0.1, 0.5, 2.0)
    cfg = input_space.InputSpaceConfig()
    err = float(input_space.residuals(params, sine, theta, cfg, 800)[1].track_deg)
    loose = cfg._replace(track_tol_deg=1.01 * err)
    tight = loose._replace(track_stop=0.98)
    (l1, a1), (l2, a2) = (input_space.loss(params, sine, theta, c, 800) for c in (loose, tight))
    assert bool(a1.success) and not bool(a2.success) and float(l1) == float(l2)


def test_a_sine_short_of_track_stop_returns_its_iterate_closest_to_the_sine(params, monkeypatch):
    # Where a sine's optimisation runs out before track_stop, the result is the evaluated iterate of
    # smallest max |α − α_ref| (the goal's own measure), not the one of lowest loss. A stand-in
    # problem makes the two differ: the loss |θ − 1|² falls all the way to θ = 1, while the
    # "tracking error" |mean θ − 0.5| is smallest half way there.
    import optax

    from dejax.planning.input_space import _optimise

    def aux_of(th):
        track = jnp.abs(jnp.mean(th, axis=(1, 2)) - 0.5) + 1.0  # never within any tolerance
        z = jnp.zeros(th.shape[0])
        return input_space.LossAux(z, z, z, jnp.zeros((th.shape[0], 6)), z, track, jnp.zeros(th.shape[0], bool))

    opt = optax.adam(0.05)

    def step(th, st, tasks):
        g = 2.0 * (th - 1.0)
        upd, st = jax.vmap(opt.update)(g, st, th)
        return th + upd, st, jnp.sum((th - 1.0) ** 2, axis=(1, 2)), aux_of(th)

    def res(th, tasks):
        return (th - 1.0).reshape(th.shape[0], -1), aux_of(th)

    def jac(th, tasks):
        n = th[0].size
        return jnp.broadcast_to(jnp.eye(n).reshape(n, *th.shape[1:]), (th.shape[0], n, *th.shape[1:])), res(th, tasks)

    monkeypatch.setattr(_optimise, "_compiled", lambda p, cfg, steps: (opt, step, res, jac))
    sine = input_space.Task(jnp.zeros(3), jnp.zeros(3), jnp.zeros(2), jnp.zeros(2), jnp.asarray(0.5),
                            kind=jnp.asarray(input_space.TRACK_SINE))
    cfg = input_space.InputSpaceConfig(basis=4, adam_iter=40, max_iter=45)
    r = input_space.optimise(params, sine, cfg, np.zeros((2, 4)))
    h = r.history
    assert not r.success and np.argmin(h["track_deg"]) < np.argmin(h["loss"])  # the two measures part
    assert float(aux_of(jnp.asarray(r.theta)[None]).track_deg[0]) == pytest.approx(np.min(h["track_deg"]), rel=1e-12)
    assert abs(float(np.mean(r.theta)) - 0.5) < 0.05  # half way, not at the loss minimum θ = 1


def test_terminal_term_is_the_scaled_final_state_error(params, fig4):
    # With w_end > 0 the loss gains exactly w_end·|end_error / end_tolerance|², the final state taken
    # from a rollout here (to 1e-10 relative); a sine gets no terminal term.
    task, theta = fig4
    theta = theta.at[0].add(0.2)  # misses q_end (as in the Levenberg–Marquardt test)
    cfg = input_space.InputSpaceConfig()
    steps = 800
    base = float(input_space.loss(params, task, theta, cfg, steps)[0])
    ro = input_space.rollout(params, task, theta, cfg, steps)
    end = np.concatenate([np.asarray(ro.q[-1] - task.q_end), np.asarray(ro.qd[-1])])
    want = 0.5 * np.sum((end / np.asarray(input_space.end_tolerance(cfg))) ** 2)
    assert want > 1.0
    got = float(input_space.loss(params, task, theta, cfg._replace(w_end=0.5), steps)[0]) - base
    assert abs(got - want) <= 1e-10 * want
    sine = input_space.make_sine_task(params, task.q_start, jnp.array([0.0, 0.0, 0.3]), 0.1, 0.5, 2.0)
    assert float(input_space.loss(params, sine, theta, cfg._replace(w_end=0.5), steps)[0]) == float(
        input_space.loss(params, sine, theta, cfg, steps)[0])


def test_input_task_restarts_a_failed_move_with_the_terminal_term(params, fig4, monkeypatch):
    # input_space.restarts: rest to rest, the config, then with w_end = 0.1, then a continuation of that
    # (twice the bumps, LM only, from its final iterate), then twice the bumps and steps; a sine, the
    # config alone. input_task, with optimise_batch replaced by a stand-in that succeeds only on the
    # continuation (and returns its start): the tries run in order, the continuation starts from the
    # terminal-term try's final θ refitted to 32 bumps, its plan and config are kept, the last try
    # never runs, and iterations and wall times add up.
    task, theta = fig4
    cfg = input_space.InputSpaceConfig()
    tried = input_space.restarts(task, cfg)
    assert [(c.w_end, c.basis, c.adam_iter, c.max_iter, c.restarts, warm) for c, warm in tried] == [
        (0.0, 16, 150, 300, True, None), (0.1, 16, 150, 300, False, None), (0.1, 32, 0, 150, False, 1),
        (0.0, 32, 150, 600, False, None)]
    assert input_space.restarts(task, cfg._replace(restarts=False)) == [(cfg._replace(restarts=False), None)]
    assert [input_space.restarts(task, cfg._replace(max_iter=m))[2].config.max_iter for m in (1, 100)] == [1, 50]
    sine = input_space.make_sine_task(params, task.q_start, jnp.array([0.0, 0.0, 0.3]), 0.1, 0.5, 2.0)
    assert input_space.restarts(sine, cfg) == [(cfg, None)]  # a cap of 0.98 already
    robust = cfg._replace(u_frac=0.85, max_iter=800)  # a sine with headroom: then the first guess at 0.98
    assert input_space.restarts(sine, robust) == [(robust, None), (robust._replace(u_frac=0.98, restarts=False), None)]
    seen, starts = [], []

    def fake_optimise_batch(p, ts, c, theta0=None, quiet=True):
        seen.append((c.w_end, c.basis))
        starts.append(theta0)
        ok = theta0 is not None
        th = theta0[0] if ok else np.asarray(theta) * (1.0 + len(seen))  # each try its own final θ
        return [input_space.InputSpaceResult(th, ok, 7, 5, {"loss": np.array([len(seen)])}, 2.0) for _ in ts]

    monkeypatch.setattr(input_space._tasks, "optimise_batch", fake_optimise_batch)
    ws_q = np.stack([np.asarray(task.q_start), np.asarray(task.q_end)])
    r = input_space.input_task(params, ws_q, None, np.ones(2, bool), "quintic", float(task.q_start[2]),
                            float(task.q_end[2]), 2.0, cfg=cfg, library=())
    assert seen == [(0.0, 16), (0.1, 16), (0.1, 32)] and r.iterations == 21 and r.wall_time_s == 6.0
    assert starts[0] is None and starts[1] is None and starts[2].shape == (1, 2, 32)
    np.testing.assert_array_equal(starts[2][0], input_space.refit(3.0 * np.asarray(theta), tried[1].config,
                                                               tried[2].config))
    assert r.path.config == tried[2].config and r.history["loss"][0] == 3
    assert r.path.guess == input_space.FIRST_GUESS
    # With a library entry at the task's ends, its θ is tried first, in its own basis, LM only; a
    # success there ends the chain, and the path names the entry.
    entry = input_space.Crossing(np.asarray(task.q_start), np.asarray(task.q_end), 2.0,
                                 cfg._replace(basis=24, w_end=0.1), np.full((2, 24), 0.5))
    seen.clear(), starts.clear()
    r = input_space.input_task(params, ws_q, None, np.ones(2, bool), "quintic", float(task.q_start[2]),
                            float(task.q_end[2]), 2.0, cfg=cfg, library=(entry,))
    assert seen == [(0.1, 24)] and r.iterations == 7
    np.testing.assert_array_equal(starts[0][0], entry.theta)
    assert r.path.config == input_space.library_config(cfg, entry) and r.path.config.adam_iter == 0
    assert r.path.guess.startswith("library: alpha")


@pytest.mark.parametrize("library_iter", [150, 120])
def test_a_library_try_that_found_the_basin_is_continued(params, fig4, monkeypatch, library_iter):
    # A try from a library entry runs in chunks of BASIN_CHECK steps (the last one shorter where
    # LIBRARY_ITER is not a multiple), each from the last one's θ; one that has not arrived but whose
    # loss (over its chunks so far) fell by BASIN_DROP is continued at once by LM from its last θ for
    # CONTINUE_ITER steps, with the terminal term, before the chain (in the entry's basis; a success
    # there ends the chain, and the path names the entry and the continuation's config). A chunk that
    # arrives ends the try (its history is the whole try's, each later chunk's re-evaluated start
    # left out); one whose LM stalled ends it too. One
    # whose loss never fell so far runs its LIBRARY_ITER steps and goes on to the chain, as does a
    # continuation that fails.
    monkeypatch.setattr(_library, "LIBRARY_ITER", library_iter)
    task, theta = fig4
    cfg = input_space.InputSpaceConfig()
    entry = input_space.Crossing(np.asarray(task.q_start), np.asarray(task.q_end), 2.0,
                                 cfg._replace(basis=24, w_end=0.0), np.full((2, 24), 0.5))
    ws_q = np.stack([np.asarray(task.q_start), np.asarray(task.q_end)])
    more = input_space.continuation_config(input_space.library_config(cfg, entry))
    assert (more.max_iter, more.w_end, more.basis, more.adam_iter) == (_library.CONTINUE_ITER, input_space.RESTART_W_END,
                                                                      24, 0)
    assert input_space.continuation_config(cfg._replace(w_end=0.5)).w_end == 0.5  # a heavier one is kept
    check = _library.BASIN_CHECK
    sizes = [check] * (library_iter // check) + ([library_iter % check] if library_iter % check else [])
    lib = [(n, 24, 0.0) for n in sizes]
    cont, chain = (_library.CONTINUE_ITER, 24, 0.1), (cfg.max_iter, cfg.basis, 0.0)
    drop = _library.BASIN_DROP
    slow = [1000.0, 1000.0 / (0.5 * drop)]
    # (chunk histories, chunk that arrives, chunk that stalls, continuation arrives, the calls)
    cases = (([[1000.0, 1000.0 / (2 * drop)]], None, None, True, lib[:1] + [cont]),  # in the basin after one chunk
             ([slow] * len(sizes), None, None, True, lib + [chain]),  # never: the chain's first try
             ([slow, [20.0, 1000.0 / (2 * drop)]], None, None, True, lib[:2] + [cont]),  # in the second
             ([[1000.0, 1000.0 / (2 * drop)]], None, None, False, lib[:1] + [cont, chain]),  # the continuation fails
             ([slow, [20.0, 15.0]], 2, None, True, lib[:2]),  # the second chunk arrives
             ([slow], None, 1, True, lib[:1] + [chain]))  # the first chunk stalls
    for histories, arrives, stalls, continuation_ok, want in cases:
        seen, starts = [], []

        def fake_optimise_batch(p, ts, c, theta0=None, quiet=True):
            seen.append((c.max_iter, c.basis, c.w_end))
            starts.append(None if theta0 is None else np.array(theta0))
            chunk = c.basis == 24 and c.w_end == 0.0
            th = np.asarray(theta) if theta0 is None else theta0[0] + (1.0 if chunk else 0.0)
            hist = {"loss": np.array(histories[len(seen) - 1] if chunk else [1.0])}
            ok = len(seen) == arrives if chunk else (continuation_ok or c.basis != 24)
            steps = (3 if len(seen) in (arrives, stalls) else c.max_iter) if chunk else 7
            return [input_space.InputSpaceResult(th, ok, steps, 0, hist, 2.0) for _ in ts]

        monkeypatch.setattr(input_space._tasks, "optimise_batch", fake_optimise_batch)
        r = input_space.input_task(params, ws_q, None, np.ones(2, bool), "quintic", float(task.q_start[2]),
                                   float(task.q_end[2]), 2.0, cfg=cfg, library=(entry,))
        assert seen == want
        chunks = sum(1 for s in want if s[1] == 24 and s[2] == 0.0)
        steps = sum(sizes[:chunks]) - (47 if arrives or stalls else 0) + 7 * (len(want) - chunks)
        assert r.iterations == steps
        for k in range(1, chunks):  # each chunk from the last one's θ
            np.testing.assert_array_equal(starts[k][0], entry.theta + k)
        if want[-1] == cont:  # solved by the continuation, from the last chunk's θ
            np.testing.assert_array_equal(starts[-1][0], entry.theta + chunks)
            assert r.path.config == more and r.path.guess.startswith("library:")
        elif arrives:  # solved by a chunk: the try's config, its whole history
            assert r.path.config == input_space.library_config(cfg, entry) and r.path.guess.startswith("library:")
            np.testing.assert_array_equal(r.history["loss"], np.concatenate(  # later chunks' starts left out
                [histories[0]] + [h[1:] for h in histories[1:arrives]]))
        else:
            assert starts[-1] is None and r.path.guess == input_space.FIRST_GUESS


def test_a_sine_try_from_the_library_runs_in_chunks_until_it_gains_too_little(params, paper_workspace, monkeypatch):
    # A sine's try from a library entry runs in chunks of SINE_CHECK steps, each from the last one's
    # θ. It ends after a chunk that brought its closest max |α − α_ref| no nearer the sine, or less
    # than SINE_GAIN nearer while within SINE_PLAN_SHARE of the tolerance (then it is the result and
    # the chain never runs), or at LIBRARY_ITER steps; a try that ends farther than that share goes on
    # to the chain. Stand-ins for the optimiser (each chunk's history is [start, closest]) and for
    # the final check.
    ws = paper_workspace
    entry = next(e for e in _library.shipped() if e.sine is not None and e.duration == 2.0)
    amp, f, c = entry.sine
    cfg = input_space.default_config("sine", amp, 2.0)
    share = input_space.SINE_PLAN_SHARE * cfg.track_tol_deg
    check, chunks_max = _library.SINE_CHECK, _library.LIBRARY_ITER // _library.SINE_CHECK
    cases = (([[0.5 * share, 0.49 * share]], False),  # close, and 2 % nearer: ends, no chain
             ([[2 * share, 2 * share]], True),  # far, and no nearer: ends, then the chain
             ([[4 * share, 2 * share], [2 * share, 0.8 * share], [0.8 * share, 0.78 * share]], False),
             ([[100 * share * 0.8**k, 100 * share * 0.8 ** (k + 1)] for k in range(chunks_max)], True))  # to the end
    for histories, chain in cases:
        seen, starts = [], []

        def fake_optimise_batch(p, ts, cc, theta0=None, quiet=True):
            chunk = cc.max_iter <= check
            seen.append("chunk" if chunk else "chain")
            starts.append(None if theta0 is None else np.array(theta0[0]))
            th = (np.asarray(theta0[0]) + 1.0) if chunk else np.zeros((2, cc.basis))
            track = histories[seen.count("chunk") - 1] if chunk else [0.0, 0.0]
            hist = {"loss": np.ones(2), "settle": np.zeros(2), "overshoot": np.zeros(2), "track_deg": np.array(track)}
            return [input_space.InputSpaceResult(th, not chunk, cc.max_iter if chunk else 5, 0, hist, 1.0) for _ in ts]

        monkeypatch.setattr(input_space._tasks, "optimise_batch", fake_optimise_batch)
        monkeypatch.setattr(input_space._tasks, "_input_result", lambda p, t, res, cc, n, *a: (res, cc, n))
        res, used, n = input_space.input_task(params, ws["q"], ws["u"], ws["stable"], "sine", amp, f, 2.0, c, cfg,
                                              library=(entry,))
        k = len(histories)
        assert seen == ["chunk"] * k + (["chain"] if chain else [])
        assert n == k * check + (5 if chain else 0)
        np.testing.assert_allclose(starts[0], entry.theta, rtol=1e-12, atol=0)  # the first from the entry
        for j in range(1, k):  # each later chunk from the last one's θ
            np.testing.assert_array_equal(starts[j], starts[j - 1] + 1.0)
        if not chain:  # the try is the result, with its chunks' histories (later starts left out)
            assert used.basis == entry.config.basis
            np.testing.assert_array_equal(res.history["track_deg"],
                                          np.concatenate([histories[0]] + [h[1:] for h in histories[1:]]))


def test_library_tries_are_batched_by_their_own_step_count(params, fig4, monkeypatch):
    # Tasks of 1.0004 s and 1.0006 s share one step count at their own 5e-4 s loss step (2001) but
    # not at their library tries' 1e-3 s (1000 and 1001, input_space.library_step): the tries run as
    # two calls of one step count each, as optimise_batch requires. Stand-ins for the optimiser (every
    # try arrives at once) and for the final check.
    task, theta = fig4
    cfg = input_space.InputSpaceConfig()
    entry = input_space.Crossing(np.asarray(task.q_start), np.asarray(task.q_end), 1.0, cfg, np.asarray(theta))
    ws_q = np.stack([np.asarray(task.q_start), np.asarray(task.q_end)])
    calls = []

    def fake_optimise_batch(p, ts, c, theta0=None, quiet=True):
        counts = {int(round(float(t.duration) / c.dt)) for t in ts}
        assert len(counts) == 1, counts
        calls.append((len(ts), counts.pop(), c.dt))
        return [input_space.InputSpaceResult(np.asarray(th), True, 1, 0, {"loss": np.array([1.0])}, 0.1)
                for th in theta0]

    monkeypatch.setattr(input_space._tasks, "optimise_batch", fake_optimise_batch)
    monkeypatch.setattr(input_space._tasks, "_input_result", lambda p, t, res, c, *rest: (float(t.duration), c.dt))
    a, b = float(task.q_start[2]), float(task.q_end[2])
    out = input_space.input_batch(params, ws_q, None, np.ones(2, bool), [("quintic", a, b, T, 0.0) for T in (1.0004, 1.0006)],
                                  [cfg, cfg], library=(entry,))
    assert sorted(calls) == [(1, 1000, 1e-3), (1, 1001, 1e-3)]
    assert out == [(1.0004, 1e-3), (1.0006, 1e-3)]


def test_refit_keeps_the_bump_sum(params):
    # input_space.refit: into the same basis it is the identity (1e-12); into twice the bumps, the sum
    # Σ θ_k φ_k of a smooth θ changes by less than 2 % of its range at 1000 times.
    cfg, fine = input_space.InputSpaceConfig(), input_space.InputSpaceConfig(basis=32)
    theta = np.stack([np.sin(np.linspace(0, 3, 16)), np.cos(np.linspace(0, 2, 16))])
    np.testing.assert_allclose(input_space.refit(theta, cfg, cfg), theta, atol=1e-12)
    s = jnp.linspace(0.0, 1.0, 1000)
    want = theta @ np.asarray(input_space._parametrization._basis(cfg, s)).T
    got = input_space.refit(theta, cfg, fine) @ np.asarray(input_space._parametrization._basis(fine, s)).T
    assert np.abs(got - want).max() <= 0.02 * np.ptp(want)


def test_backwards_deg():
    # α = 0, 1, 0.5, 2, 1.8 rad moving up goes back 0.5 + 0.2 rad; moving down, 1 + 1.5 rad.
    a = jnp.array([0.0, 1.0, 0.5, 2.0, 1.8])
    assert abs(float(input_space.backwards_deg(a, 1.0)) - np.degrees(0.7)) < 1e-12
    assert abs(float(input_space.backwards_deg(a, -1.0)) - np.degrees(2.5)) < 1e-12


def test_make_task_rejects_bad_input(params):
    q = workspace.rest_pose(params, 1)
    with pytest.raises(planning.PlanningError, match="duration"):
        input_space.make_task(params, q, q, 0.0)
    straight_far = jnp.array([0.0, params.Lb * 0.97, 0.0])  # static input far outside U
    with pytest.raises(planning.PlanningError, match="outside"):
        input_space.make_task(params, straight_far, q, 1.0)
    with pytest.raises(planning.PlanningError, match="frequency"):
        input_space.make_sine_task(params, q, jnp.zeros(3), 0.1, 0.0, 1.0)


def test_a_sine_restart_at_the_full_cap_keeps_the_result_closer_to_the_sine(params, fig4, monkeypatch):
    # A sine planned with headroom (cap 0.85) is restarted at 0.98 when its result (its iterate
    # closest to the sine) uses more than SINE_PLAN_SHARE of its tolerance, even inside the goal, and
    # of the two results the one closer to the sine is kept, whatever the order; a result within
    # that share is not restarted. A move is never judged by track_deg. optimise_batch and the final
    # re-plan are stand-ins, so that only the chain's choice is tested.
    from dejax.planning.input_space import _tasks

    task, theta = fig4
    sine = input_space.make_sine_task(params, task.q_start, jnp.array([0.0, 0.0, 0.3]), 0.1, 0.5, 2.0)
    cfg = input_space.InputSpaceConfig(u_frac=0.85, track_tol_deg=0.25, track_stop=0.2)
    share = input_space.SINE_PLAN_SHARE * cfg.track_tol_deg

    def res(track):
        return input_space.InputSpaceResult(theta, False, 3, 0, {"loss": np.ones(3), "track_deg": np.array(track)}, 1.0)

    assert _tasks._sine_close_enough(sine, res([0.4, share, 0.3]), cfg)
    assert not _tasks._sine_close_enough(sine, res([0.4, share + 1e-3, 0.3]), cfg)
    assert not _tasks._sine_close_enough(task, res([0.0, 0.0, 0.0]), cfg)
    monkeypatch.setattr(_tasks, "_input_result", lambda p, t, r, c, *rest: (r, c))
    for first, second, kept in ((0.2, 0.13, 0.98), (0.2, 0.22, 0.85), (0.1, None, 0.85)):
        tries = []

        def fake_optimise_batch(p, ts, c, theta0=None, quiet=True):
            tries.append(c.u_frac)
            track = first if c.u_frac == 0.85 else second
            return [res([0.5, track]) for _ in ts]

        monkeypatch.setattr(_tasks, "optimise_batch", fake_optimise_batch)
        (r, c), = _tasks._solve(params, [sine], [cfg], 1e-4, True, ())
        assert tries == ([0.85] if second is None else [0.85, input_space.SINE_RESTART_U_FRAC])
        assert c.u_frac == kept and _tasks._sine_track_deg(r) == min(t for t in (first, second) if t is not None)
