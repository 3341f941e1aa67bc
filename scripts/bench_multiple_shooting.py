"""Multiple shooting in input space against the planner's single shooting, on one crossing.

The input-space planner (``dejax.planning.input_space``) shoots one RK4 arc through the whole
move. Here the same inputs ``u(θ, t) ∈ U`` drive S segments, each from its own start state
``x_s`` (``x_0`` the task's start), and the unknowns are ``(θ, x_1 … x_{S-1})``. The residuals
are the planner's own (``input_space.rollout_residuals`` on the stitched samples) plus the
continuity defects ``(x_s(end) − x_{s+1}) / scale``, weighted by ``--defect-weight``; the scales
are the planner's settle scales (0.1 mm, 1 mrad, 1 mm/s, 10 mrad/s). Levenberg–Marquardt
(``dejax._optimise.lm``, the planner's) runs on them with the Jacobian by forward mode.
Success is the planner's: the single-shooting rollout of θ alone arrives (``input_space.residuals``),
then checked at the fine step.

The segment starts are set on a quasi-static path, with velocities by differences: by default the
band's centre equilibria (static input nearest the middle of U) at stations qx of a minimum-jerk
blend between the end poses, on 41 stations with a guard against solves that fail
(``centre_path``); with ``--path starts``, the same centre solved at the segment starts alone
(``starts_path``); with ``--path workspace``, the workspace's feasible equilibria nearest the middle
of U at the blend's α (``workspace_path``). Every evaluation, the Jacobian's included, also runs the
single-shooting rollout of θ for the success test.

The baseline in the same run is the planner's first try from its first guess
(``input_space.optimise``: Adam, then LM), without restarts or library.

    python scripts/bench_multiple_shooting.py --workspace W.h5 [--quintic -24.27 24.27]
        [--duration 2] [--segments 8] [--path centre|starts|workspace] [--defect-weight 1] [--max-steps 300] [--dt 5e-4]
        [--out data/bench_multiple_shooting]

Writes ``OUT.txt`` and ``OUT.json``.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from _bench import write_outputs

import dejax
from dejax import io
from dejax._optimise import lm
from dejax.planning import input_space
from dejax.planning._band import _centre_point

STATE_SCALE = np.array([1e-4, 1e-4, 1e-3, 1e-3, 1e-3, 1e-2])
"""Scale of a segment start and of a continuity defect [m, m, rad, m/s, m/s, rad/s]."""


def _minimum_jerk(s):
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _states(task, s, q, times):
    """``[q, q̇]`` at the normalised times from q at the stations s: interpolated in time, the
    velocity by central differences on a fine grid."""
    fine = np.linspace(0.0, 1.0, 20 * len(s))
    qf = np.stack([np.interp(fine, s, col) for col in q.T], axis=1)
    qd = np.gradient(qf, fine * float(task.duration), axis=0)
    return np.stack([np.interp(times, fine, col) for col in np.concatenate([qf, qd], axis=1).T], axis=1)


def centre_path(p, task, times, stations=41):
    """Quasi-static states ``[q, q̇]`` at the normalised times, f64[n, 6]: the band's centre
    equilibrium (static input nearest the middle of U, ``planning._band``) at the station qx of a
    minimum-jerk blend between the end poses, each solved from the blend's (qy, α). A station whose
    solve does not converge, or lands more than 2° outside the move's range of α, is replaced by
    interpolation between its neighbours."""
    s = np.linspace(0.0, 1.0, stations)
    blend = np.asarray(task.q_start) + np.outer(_minimum_jerk(s), np.asarray(task.q_end - task.q_start))
    q, res = jax.vmap(lambda b: _centre_point(p, b[0], b[1:]))(jnp.asarray(blend))
    q, res = np.array(q), np.asarray(res)
    lo, hi = sorted((float(task.q_start[2]), float(task.q_end[2])))
    good = (res <= 1.0) & (q[:, 2] >= lo - np.radians(2)) & (q[:, 2] <= hi + np.radians(2))
    good[[0, -1]] = True
    q[0], q[-1] = np.asarray(task.q_start), np.asarray(task.q_end)
    q = np.stack([np.interp(s, s[good], col[good]) for col in q.T], axis=1)
    return _states(task, s, q, times)


def starts_path(p, task, times):
    """Quasi-static states ``[q, q̇]`` at the normalised times, f64[n, 6]: the band's centre equilibrium
    at the station qx of a minimum-jerk blend between the end poses, solved at each time from the
    blend's (qy, α), the velocity by differentiating that solve in time (no guard)."""
    def q_at(s):
        q = task.q_start + (task.q_end - task.q_start) * _minimum_jerk(s)
        return _centre_point(p, q[0], jnp.stack([q[1], q[2]]))[0]

    s = jnp.asarray(times)
    return np.asarray(jnp.concatenate([jax.vmap(q_at)(s), jax.vmap(jax.jacfwd(q_at))(s) / task.duration], axis=1))


def workspace_path(p, task, ws, times, stations=41, window_deg=1.0):
    """Quasi-static states ``[q, q̇]`` at the normalised times, f64[n, 6], from the workspace's
    feasible equilibria: at each of ``stations`` angles of a minimum-jerk blend between the end
    poses, the equilibrium within ``window_deg`` of it whose static input is nearest the middle of U
    (the ends: the task's own poses)."""
    s = np.linspace(0.0, 1.0, stations)
    alpha = float(task.q_start[2]) + float(task.q_end[2] - task.q_start[2]) * _minimum_jerk(s)
    wq, wu = np.asarray(ws["q"]), np.asarray(ws["u"])
    cost = np.abs(wu / p.u_max - 0.5).max(axis=1)
    q = []
    for a in alpha:
        near = np.abs(wq[:, 2] - a) <= np.radians(window_deg)
        if not near.any():
            raise SystemExit(f"the workspace has no equilibrium within {window_deg} deg of {np.degrees(a):.2f} deg")
        q.append(wq[near][np.argmin(cost[near])])
    q = np.array(q)
    q[0], q[-1] = np.asarray(task.q_start), np.asarray(task.q_end)
    q[:, 2] = alpha
    return _states(task, s, q, times)


def shooting_problem(p, task, cfg, segments, weight):
    """``z ↦ (residuals, aux)`` of the multiple-shooting problem, ``z = [θ.ravel(), x_1 … x_{S-1} / scale]``."""
    steps = round(float(task.duration) / cfg.dt)
    n = steps // segments
    if n * segments != steps:
        raise SystemExit(f"--segments {segments} must divide the {steps} loss steps")
    dt, k = float(task.duration) / steps, 2 * cfg.basis
    scale = jnp.asarray(STATE_SCALE)
    x_start = jnp.concatenate([task.q_start, task.qd_start])
    t0 = jnp.arange(segments) * n * dt

    def res(z):
        theta, starts = z[:k].reshape(2, cfg.basis), z[k:].reshape(segments - 1, 6) * scale
        ends, xs = jax.vmap(lambda x0, t: input_space.segment(p, task, theta, cfg, x0, t, dt, n))(
            jnp.concatenate([x_start[None], starts]), t0)
        defects = (ends[:-1, :6] - starts) / scale
        stitched = jnp.concatenate([xs.reshape(segments * n, 7), ends[-1:]])
        r, _ = input_space.rollout_residuals(task, theta, cfg, input_space.samples(p, task, theta, cfg, stitched))
        single, aux = input_space.residuals(p, task, jax.lax.stop_gradient(theta), cfg, steps)
        return jnp.concatenate([r, jnp.sqrt(weight) * defects.ravel()]), (aux.success, jnp.sum(single**2),
                                                                         jnp.max(jnp.abs(defects)))

    return res, steps, n


def multiple_shooting(p, task, ws, cfg, segments, weight, max_steps, path):
    """Levenberg–Marquardt on the multiple-shooting residuals; a dict of the outcome."""
    res, steps, n = shooting_problem(p, task, cfg, segments, weight)
    def with_res(z):
        r, aux = res(z)
        return r, (r, aux)

    jac = jax.jit(jax.vmap(jax.jacfwd(with_res, has_aux=True)))
    ev = jax.jit(jax.vmap(res))
    theta0 = np.asarray(input_space.initial_theta(p, task, cfg))
    times = np.arange(1, segments) * n / steps
    x0 = {"centre": lambda: centre_path(p, task, times), "starts": lambda: starts_path(p, task, times),
          "workspace": lambda: workspace_path(p, task, ws, times)}[path]()
    z0 = np.concatenate([theta0.ravel(), (x0 / STATE_SCALE).ravel()])[None]
    t0 = time.perf_counter()
    jax.block_until_ready((jac(jnp.asarray(z0)), ev(jnp.asarray(z0))))
    compile_s = time.perf_counter() - t0
    history = []

    class Aux(tuple):
        success = property(lambda self: self[0])

    def jacobian(ks, z):
        j, (r, _) = jac(jnp.asarray(z))
        return np.asarray(j), (np.asarray(r), None)

    def evaluate(ks, z):
        r, (ok, single, defect) = ev(jnp.asarray(z))
        r = np.asarray(r)
        return (r * r).sum(1), Aux((np.asarray(ok), np.asarray(single), np.asarray(defect)))

    def record(ks, it, acc, val, aux, z):
        history.append({"step": it, "accepted": bool(acc[0]), "loss": float(val[0]),
                        "single_shooting_loss": float(aux[1][0]), "max_defect": float(aux[2][0])})

    t0 = time.perf_counter()
    z, ok, stop = lm.run(z0, np.ones(1, bool), jacobian, evaluate, 0, max_steps, record)
    wall = time.perf_counter() - t0
    theta = z[0, : 2 * cfg.basis].reshape(2, cfg.basis)
    crossed = next((h["step"] for h in history if h["accepted"] and h["single_shooting_loss"] < CROSSED_LOSS), None)
    return {"method": f"multiple shooting, {segments} segments, w {weight:g}, {path} path", "success": bool(ok[0]),
            "steps": int(stop[0]), "wall_s": wall, "compile_s": compile_s, "first_crossing_step": crossed,
            "fine_step_arrives": fine_check(p, task, theta, cfg), "history": history}


CROSSED_LOSS = 1e4
"""A single-shooting loss below this counts as the rollout of θ alone having crossed: it lies below
the loss of a rollout that stays on the starting side (``docs/benchmarks.md``)."""


def fine_check(p, task, theta, cfg):
    """Whether θ's plan at the closed loop's step arrives at q_end at rest."""
    pl = input_space.plan(p, task, theta, cfg)
    return bool(input_space.arrived(input_space.end_error(task, pl.q[-1], pl.qd[-1]), cfg))


def single_shooting(p, task, cfg):
    """The planner's first try (Adam, then LM), timed; a dict of the outcome."""
    input_space.optimise(p, task, cfg._replace(adam_iter=1, max_iter=2))  # compile, untimed
    r = input_space.optimise(p, task, cfg)
    loss = np.asarray(r.history["loss"], float)
    crossed = next((i for i, v in enumerate(loss) if v < CROSSED_LOSS), None)
    return {"method": "single shooting (the planner's first try)", "success": bool(r.success),
            "steps": int(r.iterations), "wall_s": float(r.wall_time_s), "first_crossing_step": crossed,
            "fine_step_arrives": fine_check(p, task, r.theta, cfg), "loss_history": loss.tolist()}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workspace", required=True)
    ap.add_argument("--quintic", nargs=2, type=float, default=(-24.27, 24.27), metavar=("A", "B"),
                    help="start and end alpha [deg]")
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--segments", type=int, default=8)
    ap.add_argument("--defect-weight", type=float, default=1.0)
    ap.add_argument("--max-steps", type=int, default=300)
    ap.add_argument("--path", choices=("centre", "starts", "workspace"), default="centre",
                    help="the segment starts' quasi-static path (centre_path, starts_path or workspace_path)")
    ap.add_argument("--dt", type=float, default=5e-4, help="the loss's RK4 step [s]")
    ap.add_argument("--skip-single", action="store_true", help="no single-shooting baseline")
    ap.add_argument("--out", default="data/bench_multiple_shooting")
    args = ap.parse_args()
    p = dejax.Params()
    ws = io.read_workspace(args.workspace)
    task = input_space.task_of(p, ws["q"], ws["u"], ws["stable"], "quintic", np.radians(args.quintic[0]),
                               np.radians(args.quintic[1]), args.duration)
    cfg = input_space.room_for_ends(p, task, input_space.default_config("quintic")._replace(dt=args.dt))
    rows = [multiple_shooting(p, task, ws, cfg, args.segments, args.defect_weight, args.max_steps, args.path)]
    if not args.skip_single:
        rows.append(single_shooting(p, task, cfg))
    head = (f"alpha {args.quintic[0]:g} -> {args.quintic[1]:g} deg rest to rest, T = {args.duration:g} s, "
            f"loss step {args.dt:g} s, u <= {cfg.u_frac:.2f} u_max")
    lines = [head, f"{'method':52s} {'ok':5s} {'fine':5s} {'steps':>6s} {'crossed at':>10s} {'wall [s]':>9s}"]
    for r in rows:
        lines.append(f"{r['method']:52s} {r['success']!s:5s} {r['fine_step_arrives']!s:5s} {r['steps']:6d} "
                     f"{r['first_crossing_step']!s:>10s} {r['wall_s']:9.1f}")
    write_outputs(args.out, lines, {"task": head, "rows": rows})


if __name__ == "__main__":
    main()
