"""Benchmark and evidence for sampled execution (docs/execution.md).

    python scripts/bench_robustness.py bench T.h5 [--samples 256] [--loop 32]
    python scripts/bench_robustness.py pfl T.h5 [--workspace W.h5]

``bench``: the Monte Carlo of ``dejax robustness`` (S perturbed, noisy, sampled TVLQR closed loops of
the plan at 1 kHz, default setting) as one vmapped call, warm (compiled first), median of 3; against
a Python loop of single jitted rollouts over the first ``--loop`` draws (warm), scaled to S.

``pfl``: why the sampled PFL law cannot hold the plant. The one-period map of the loop (the law
evaluated from the exact state and held, the plant integrated at 1e-4 s) is linearised by
``jax.jacfwd`` at the plan's first equilibrium (stable) and at the workspace's unstable equilibria
in U nearest the straight pose and α = 2° (the middle the crossing passes); its largest eigenvalue modulus, against that of the TVLQR loop at the same point,
at several rates; and the eigenvalues of the continuous PFL loop (law at every RK4 stage).
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from dejax import control, model
from dejax import robustness as rb
from dejax.control import _tvlqr as tv
from dejax.io import _robustness as rio
from dejax.simulate import _sampled as sm


def bench(path, samples, loop):
    tp = rio.read_plan(path)
    s = rb.DEFAULT_SETTING
    goal = rb.goal_of_task(tp.task, tp.plan)
    hold = s.hold_s if goal.kind == "rest" else 0.0
    ctrl, sched = rb.make_controller("tvlqr", tp.params, tp.plan, s, hold)
    plants = rb.sample_plants(tp.params, s, jax.random.PRNGKey(0), samples)
    keys = jax.random.split(jax.random.PRNGKey(1), samples)
    cfg = sm.SampledConfig(rate_hz=s.rate_hz, noise_std=s.noise_std)
    rest = goal.kind == "rest"
    run = lambda: jax.block_until_ready(rb.batch_rollouts(plants, keys, ctrl, cfg, sched, rest))
    t0 = time.perf_counter()
    run()
    compile_s = time.perf_counter() - t0
    times, cpu = [], []
    for _ in range(3):
        t0, c0 = time.perf_counter(), time.process_time()
        run()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    one = jax.jit(lambda p, k: rb.batch_rollouts(jax.tree.map(lambda v: v[None], p), k[None], ctrl, cfg, sched, rest))
    pick = lambda i: jax.tree.map(lambda v: v[i], plants)
    jax.block_until_ready(one(pick(0), keys[0]))
    t0 = time.perf_counter()
    for i in range(loop):
        jax.block_until_ready(one(pick(i), keys[i]))
    per = (time.perf_counter() - t0) / loop
    n = sched.t.shape[0] - 1
    print(f"{samples} rollouts x {n} periods at {s.rate_hz:g} Hz ({tv.substeps(s.rate_hz)} plant steps each): "
          f"vmapped {statistics.median(times):.2f} s wall, {statistics.median(cpu):.2f} s CPU (medians of 3; "
          f"compile {compile_s:.1f} s); "
          f"Python loop {per:.3f} s per rollout over {loop}, {per * samples:.1f} s for {samples} "
          f"(x{per * samples / statistics.median(times):.1f})")


def _pfl_map(p, ref, rate, n_sub):
    def f(x):
        u = control.pfl_input(p, control.Gains(), x[:3], x[3:], ref)
        return tv.period_map(p, x, u, 1.0 / rate, n_sub)
    return f


def pfl(path, workspace=None):
    tp = rio.read_plan(path)
    p = tp.params
    q_side = jnp.asarray(tp.plan.q[0])
    points = {"start (stable side)": (q_side, jnp.asarray(tp.plan.u[0]))}
    if workspace is not None:
        import h5py

        with h5py.File(workspace, "r") as f:
            eq = {k: f["equilibria"][k][()] for k in ("q", "u", "stable")}
        for target in (0.0, 2.0):  # the unstable equilibria in U nearest the straight pose and alpha = 2 deg
            cand = np.flatnonzero(~eq["stable"])
            i = cand[np.argmin(np.abs(np.degrees(eq["q"][cand, 2]) - target))]
            points[f"unstable equilibrium at {np.degrees(eq['q'][i, 2]):.2f} deg"] = (jnp.asarray(eq["q"][i]),
                                                                                  jnp.asarray(eq["u"][i]))
    for name, (q, u) in points.items():
        x = jnp.concatenate([q, jnp.zeros(3)])
        J = model.actuation_jacobian(p, q)
        ref = control.Reference(model.actuator_lengths(p, q), jnp.zeros(2), jnp.zeros(2))
        def cont(xx, ref=ref):
            qdd, _ = control.closed_loop_acceleration(p, control.Gains(), xx[:3], xx[3:], ref, saturation=False)
            return jnp.concatenate([xx[3:], qdd])
        ev_c = np.linalg.eigvals(np.asarray(jax.jacfwd(cont)(x)))
        print(f"{name}: q = {np.asarray(q).round(5).tolist()}, u = {np.asarray(u).round(4).tolist()}; continuous PFL "
              f"eigenvalues, largest real part {ev_c.real.max():+.3f} 1/s")
        for rate in (10000.0, 2000.0, 1000.0):
            n_sub = tv.substeps(rate)
            A = np.asarray(jax.jacfwd(_pfl_map(p, ref, rate, n_sub))(x))
            rho_pfl = np.abs(np.linalg.eigvals(A)).max()
            _, Ad, Bd = tv.zoh_linearization(p, x, u, 1.0 / rate, n_sub)
            Aa = np.zeros((8, 8))
            Aa[:6, :6], Aa[6:, :3], Aa[6:, 6:] = Ad, -np.asarray(J) / rate, np.eye(2)
            Ba = np.zeros((8, 2))
            Ba[:6] = Bd
            Q, R = (np.asarray(m) for m in tv.weights(p, tv.Tolerances()))
            K = np.asarray(tv.riccati(jnp.broadcast_to(Aa, (4000, 8, 8)), jnp.broadcast_to(Ba, (4000, 8, 2)),
                                      jnp.asarray(Q), jnp.asarray(R), jnp.asarray(Q))[0])
            rho_lqr = np.abs(np.linalg.eigvals(Aa - Ba @ K)).max()
            rho_open = np.abs(np.linalg.eigvals(np.asarray(Ad))).max()
            print(f"  {rate:>7g} Hz: spectral radius per period: sampled PFL {rho_pfl:.6f}, TVLQR {rho_lqr:.6f}, "
                  f"open loop (u held) {rho_open:.6f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("phase", choices=("bench", "pfl"))
    ap.add_argument("trajectory")
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--loop", type=int, default=32)
    ap.add_argument("--workspace", default=None, help="pfl: a workspace file, for its unstable equilibria")
    a = ap.parse_args()
    if a.phase == "bench":
        bench(a.trajectory, a.samples, a.loop)
    else:
        pfl(a.trajectory, a.workspace)


if __name__ == "__main__":
    main()
