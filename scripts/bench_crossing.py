"""Benchmark: the input-space planner on the tasks no task-space method made feasible.

``scripts/bench_refine.py`` runs the paper's random retry and gradient
refinement (band parametrization) on a seeded suite of 32 tasks and lists the
ones neither makes feasible (its ``data/bench_refine.json``). This script
plans exactly those tasks with ``dejax.crossing`` (``--parametrization
input``; Adam, then Levenberg–Marquardt) and tracks each with the PFL closed
loop. Success is the same as in bench_refine (u in U at every sample, and the
saturated closed loop within 1e-4 of the plan) *and* the input-space plan's
own goal: a quintic arrives at q_end at rest (``input_space.arrived``); a sine
keeps α within the config's tolerance of the requested sinusoid
(``input_space.default_config``: min(0.25°, 5 % of the amplitude); bumps at most 1/12 s apart).

    python scripts/bench_crossing.py --workspace W.h5 [--suite data/bench_refine.json] [--out data/bench_crossing]

W.h5 must be the workspace bench_refine used (``dejax reproduce``'s).

``--phase batch`` instead times batched input-space planning against sequential
(``input_space.optimise_batch``, ``input_space.input_batch``) on seeded 2 s cross
quintics between random stable equilibria of the two sides: one Adam step and
one Levenberg–Marquardt Jacobian per lane count (medians of 3), and whole
``input_batch`` runs against ``input_task`` one task after the other
(``--whole`` tasks; written to ``OUT_batch.txt``).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

import dejax
from _bench import median_time
from dejax import io
from dejax.planning import input_space

THRESHOLD = 1e-4
"""Closed-loop max task-space error for success [m, rad], as in bench_refine."""


def parse(task: str) -> tuple[str, float, float, float, float]:
    """``"quintic -24.66 14.18 T=1.0 c=0.0"`` → (profile, a, b, T, center)."""
    kind, a, b, T, c = task.split()
    return kind, float(a), float(b), float(T.split("=")[1]), float(c.split("=")[1])


def batch_phase(p, ws, lanes: list[int], whole: int, out: pathlib.Path) -> None:
    """Batched input-space planning against one task at a time (module docstring)."""
    rng = np.random.default_rng(20261216)
    q, st = ws["q"], ws["stable"]
    deg = np.degrees(q[:, 2])
    left, right = deg[st & (deg < -10)], deg[st & (deg > 10)]
    n = max(max(lanes), whole)
    moves = [("quintic", np.radians(float(rng.choice(left))), np.radians(float(rng.choice(right))), 2.0, 0.0)
             for _ in range(n)]
    cfg = input_space.default_config("quintic", 0.0, 2.0)
    tasks = [input_space.task_of(p, ws["q"], ws["u"], ws["stable"], *m) for m in moves]
    steps = input_space._steps(2.0, cfg.dt)
    opt, step, _, jac = input_space._compiled(p, cfg, steps)
    lines = [f"dejax bench_crossing, batched against sequential: 2 s cross quintics ({steps} RK4 steps of "
             f"{cfg.dt:g} s, K = {cfg.basis} bumps per input); medians of 3",
             f"{'lanes':>5s} {'Adam step s':>12s} {'per task ms':>12s} {'speed-up':>9s} {'LM Jacobian s':>14s} "
             f"{'per task ms':>12s} {'speed-up':>9s}"]
    base = None
    for k in lanes:
        batch = input_space.stack(tasks[:k])
        th = jnp.stack([input_space.initial_theta(p, t, cfg) for t in tasks[:k]])
        state = jax.vmap(opt.init)(th)
        ts = []
        for fn in (lambda: step(th, state, batch)[2], lambda: jac(th, batch)[0]):
            jax.block_until_ready(fn())  # compile
            ts.append(median_time(fn, 3))
        base = base or ts
        lines.append(f"{k:5d} {ts[0]:12.3f} {1e3 * ts[0] / k:12.1f} {base[0] * k / ts[0]:8.1f}x {ts[1]:14.3f} "
                     f"{1e3 * ts[1] / k:12.1f} {base[1] * k / ts[1]:8.1f}x")
        print(lines[-1], flush=True)
    if whole:
        wsa = (ws["q"], ws["u"], ws["stable"])
        t0 = time.perf_counter()
        rb = input_space.input_batch(p, *wsa, moves[:whole], [cfg] * whole)
        t_batch = time.perf_counter() - t0
        t0 = time.perf_counter()
        rs = [input_space.input_task(p, *wsa, *m, cfg) for m in moves[:whole]]
        t_seq = time.perf_counter() - t0
        def ok(r):
            return input_space.goal_met(r.path)[0] and bool(r.report.feasible)

        lines.append(f"whole input_batch of {whole} tasks {t_batch:.1f} s, input_task one after the other "
                     f"{t_seq:.1f} s: {t_seq / t_batch:.1f}x (one run each, compiling included in both; "
                     f"batched {sum(map(ok, rb))}/{whole}, one by one {sum(map(ok, rs))}/{whole} feasible at "
                     f"their goal)")
        for m, a, b in zip(moves, rb, rs):
            d = float(np.abs(a.path.theta - b.path.theta).max()) if a.path.theta.shape == b.path.theta.shape \
                else float("nan")
            lines.append(f"  {np.degrees(m[1]):7.2f} -> {np.degrees(m[2]):6.2f} deg: batched {ok(a)!s:5s} "
                         f"{a.iterations:5d} steps (config w_end={a.path.config.w_end:g}, K={a.path.config.basis}); "
                         f"alone {ok(b)!s:5s} {b.iterations:5d} steps (w_end={b.path.config.w_end:g}, "
                         f"K={b.path.config.basis}); max |theta_batch - theta_alone| = {d:.1e}")
        print("\n".join(lines[-whole - 1:]), flush=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    pathlib.Path(str(out) + "_batch.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workspace", required=True)
    ap.add_argument("--suite", default="data/bench_refine.json")
    ap.add_argument("--out", default="data/bench_crossing")
    ap.add_argument("--phase", choices=("suite", "batch"), default="suite")
    ap.add_argument("--lanes", default="1,2,4,8", help="lane counts of --phase batch")
    ap.add_argument("--whole", type=int, default=4, help="tasks of --phase batch's whole runs (0: none)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args()
    p = dejax.Params()
    ws = io.read_workspace(args.workspace, expect_params=p)
    if args.phase == "batch":
        batch_phase(p, ws, [int(x) for x in args.lanes.split(",")], args.whole, pathlib.Path(args.out))
        return
    rows = [r for r in json.loads(pathlib.Path(args.suite).read_text())
            if not r["random_ok"] and not r["gradient_ok"]]
    lines = [f"dejax bench_crossing: the {len(rows)} tasks of {args.suite} that neither the random retry nor "
             f"gradient refinement made feasible, planned in input space; success = u in U, closed-loop max "
             f"error < {THRESHOLD:g}, and the plan's goal met",
             f"{'class':14s} {'task':34s} {'ok':>5s} {'goal':>5s} {'iter':>5s} {'wall s':>7s} {'u min':>8s} "
             f"{'u max':>8s} {'cl err':>8s}  goal detail"]
    results, curves = [], []
    for r in rows:
        profile, a, b, T, c = parse(r["task"])
        cfg = input_space.default_config(profile, np.radians(a) if profile == "sine" else 0.0, T)
        res = input_space.input_task(p, ws["q"], ws["u"], ws["stable"], profile, np.radians(a),
                                  b if profile == "sine" else np.radians(b), T, np.radians(c), cfg,
                                  quiet=args.quiet)
        met, note = input_space.goal_met(res.path)
        ok = bool(res.report.feasible) and res.closed_loop_u_ok and res.tracking_max < THRESHOLD and met
        results.append(dict(cls=r["class"], task=r["task"], ok=ok, goal=met, iterations=res.iterations,
                            wall_s=res.wall_time_s, u_min=float(res.report.u_min), u_max=float(res.report.u_max),
                            tracking_max=res.tracking_max, note=note))
        t = np.asarray(res.plan.t)
        curves.append((t, np.degrees(np.asarray(res.plan.q[:, 2])),
                       np.degrees(np.asarray(input_space.alpha_reference(res.path.task, res.plan.t)))
                       if profile == "sine" else None, np.asarray(res.plan.u) / p.u_max))
        lines.append(f"{r['class']:14s} {r['task']:34s} {str(ok):>5s} {str(met):>5s} {res.iterations:5d} "
                     f"{res.wall_time_s:7.1f} {float(res.report.u_min):8.4f} {float(res.report.u_max):8.4f} "
                     f"{res.tracking_max:8.1e}  {note}")
        print(lines[-1], flush=True)
    n_ok = sum(x["ok"] for x in results)
    lines.append(f"solved in input space: {n_ok}/{len(results)}; median wall time "
                 f"{np.median([x['wall_s'] for x in results]):.1f} s")
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".txt").write_text("\n".join(lines) + "\n")
    out.with_suffix(".json").write_text(json.dumps(results, indent=1) + "\n")
    figure(results, curves, out.with_suffix(".png"))
    print("\n".join(lines[:2] + lines[-1:]))
    print(f"wrote {out.with_suffix('.txt')}, {out.with_suffix('.json')} and {out.with_suffix('.png')}")


def figure(results: list, curves: list, path: pathlib.Path) -> None:
    """α(t) of every task (with the requested sine dashed) and u/û beneath it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(results)
    cols = 2
    rows = (n + cols - 1) // cols
    fig, axs = plt.subplots(2 * rows, cols, figsize=(11, 2.6 * rows), squeeze=False,
                            gridspec_kw={"height_ratios": [2, 1] * rows})
    for k, (res, (t, a, ref, u)) in enumerate(zip(results, curves)):
        ax, au = axs[2 * (k // cols), k % cols], axs[2 * (k // cols) + 1, k % cols]
        ax.plot(t, a, label="alpha planned")
        if ref is not None:
            ax.plot(t, ref, "k--", lw=0.8, label="requested sine")
        ax.set_title(f"{res['task']}: {'solved' if res['ok'] else 'not solved'}", fontsize=8)
        ax.set_ylabel("alpha [deg]", fontsize=7)
        au.plot(t, u[:, 0], lw=0.8, label="u1/u_max")
        au.plot(t, u[:, 1], lw=0.8, label="u2/u_max")
        au.set_ylim(-0.05, 1.05)
        au.set_xlabel("t [s]", fontsize=7)
        for a_ in (ax, au):
            a_.tick_params(labelsize=7)
            a_.grid(True, alpha=0.3)
    for k in range(n, rows * cols):
        axs[2 * (k // cols), k % cols].axis("off")
        axs[2 * (k // cols) + 1, k % cols].axis("off")
    axs[0, 0].legend(fontsize=6)
    axs[1, 0].legend(fontsize=6)
    fig.suptitle("input-space plans of the tasks no task-space method made feasible", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    main()
