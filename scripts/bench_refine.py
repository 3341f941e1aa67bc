"""Benchmark: gradient refinement against the paper's random retry, and batched against sequential.

A seeded suite of tasks over the whole workspace (band parametrization for
both methods): quintic moves between random stable equilibria within each
side and across the unstable middle, durations 0.5–3 s, and sinusoids of
several amplitudes, centres and frequencies. Success: planned u in U at every
sample (dt = 1e-4 s) and closed-loop max task-space error < 1e-4 (m, rad).
Times are warm (each step count is compiled once before timing).

    python scripts/bench_refine.py [--workspace WS.h5] [--out data/bench_refine]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import numpy as np

import dejax
from dejax import io, planning, refine, workspace

TRACK_TOL = 1e-4
RETRY_MAX_ITER = 50  # the CLI default of --method random
DURATIONS = (0.5, 1.0, 2.0, 3.0)


def suite(ws, rng):
    q, st = ws["q"], ws["stable"]
    deg = np.degrees(q[:, 2])
    left = deg[st & (deg < -5)]
    right = deg[st & (deg > 5)]
    tasks = []
    for side in (left, right):
        for _ in range(6):
            a, b = rng.choice(side, 2, replace=False)
            tasks.append(("side quintic", "quintic", float(a), float(b), float(rng.choice(DURATIONS)), 0.0))
    for T in (1.0, 2.0, 3.0):
        tasks.append(("cross quintic", "quintic", float(rng.choice(left)), float(rng.choice(right)), T, 0.0))
    for side, sign in ((left, -1), (right, 1)):
        for _ in range(7):
            amp = float(rng.choice([2.0, 4.0, 6.0, 8.0]))
            center = sign * float(rng.uniform(10.0, 18.0))
            tasks.append(("side sine", "sine", amp, float(rng.choice([0.5, 1.0, 2.0])),
                          float(rng.choice(DURATIONS)), center))
    for amp, f, T in ((20.0, 0.5, 1.0), (24.0, 1.0, 1.0), (22.0, 0.25, 3.0)):
        tasks.append(("cross sine", "sine", amp, f, T, 0.0))
    return tasks


def spec_of(p, ws, t):
    _, prof, a, b, T, c = t
    return planning.band_task(p, ws["q"], ws["u"], ws["stable"], prof, np.radians(a),
                              np.radians(b) if prof == "quintic" else b, T, np.radians(c))


def run_random(p, spec, T):
    steps = int(round(T / dejax.simulate.DEFAULT_DT))
    res = planning.random_retry(p, lambda h: planning.band_attempt(p, spec, h, steps), max_iter=RETRY_MAX_ITER)
    cl, emax, _, u_ok = planning.track(p, res.plan, dejax.simulate.DEFAULT_DT)
    return bool(res.report.feasible) and emax < TRACK_TOL, res.iterations, res.wall_time_s, res.report


def run_gradient(p, spec, cfg):
    r = refine.refine_batch(p, refine.stack([spec]), cfg)
    pl, rep, cl, emax, _, u_ok = refine.verify(p, spec, r.theta[0])
    return bool(rep.feasible) and emax < TRACK_TOL, int(r.iterations[0]), r.wall_time_s, rep, r


def figure(rows, classes, path):
    """Success per class for both methods, and wall time per task (random against gradient)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    x = np.arange(len(classes))
    for k, (m, c) in enumerate((("random", "tab:orange"), ("gradient", "tab:blue"))):
        ok = [sum(r[f"{m}_ok"] for r in rows if r["class"] == cl) for cl in classes]
        a1.bar(x + (k - 0.5) * 0.38, ok, 0.38, color=c, label=m)
    a1.bar(x, [sum(r["class"] == cl for r in rows) for cl in classes], 0.9, fill=False, edgecolor="k",
           label="tasks")
    a1.set_xticks(x, classes, rotation=15)
    a1.set_ylabel("tasks solved")
    a1.legend()
    for cl, mk in zip(classes, "osD^v"):
        rs = [r for r in rows if r["class"] == cl]
        a2.scatter([r["random_s"] for r in rs], [r["gradient_s"] for r in rs], marker=mk, label=cl)
    lim = [min(min(r["random_s"], r["gradient_s"]) for r in rows) * 0.8,
           max(max(r["random_s"], r["gradient_s"]) for r in rows) * 1.25]
    a2.plot(lim, lim, "k:", lw=1)
    a2.set_xscale("log")
    a2.set_yscale("log")
    a2.set_xlabel("random retry wall time [s]")
    a2.set_ylabel("gradient refinement wall time [s]")
    a2.legend(fontsize=8)
    fig.suptitle("bench_refine: random hump retry against gradient refinement (band parametrization)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workspace", help="workspace file (default: build the 200 x 200 x 400 one)")
    ap.add_argument("--out", default="data/bench_refine", help="output stem for the table and figure")
    ap.add_argument("--batch", type=int, default=100, help="tasks in the batched-vs-sequential run")
    args = ap.parse_args()
    p = dejax.Params()
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    wpath = args.workspace or str(out.parent / "bench_workspace.h5")
    if not args.workspace:
        workspace.build_workspace(p, workspace.Grid(200, 200, 400), wpath, quiet=True)
    ws = io.read_workspace(wpath)
    rng = np.random.default_rng(20261215)
    tasks = suite(ws, rng)
    specs = [spec_of(p, ws, t) for t in tasks]
    cfg = refine.RefineConfig(max_iter=30)
    # Warm-up: compile each step count once for both methods.
    for T in sorted({t[4] for t in tasks}):
        k = next(i for i, t in enumerate(tasks) if t[4] == T)
        run_random(p, specs[k], T)
        run_gradient(p, specs[k], cfg)
    rows = []
    for t, spec in zip(tasks, specs):
        rr = run_random(p, spec, t[4])
        gg = run_gradient(p, spec, cfg)
        rows.append({"class": t[0], "task": f"{t[1]} {t[2]:.2f} {t[3]:.2f} T={t[4]} c={t[5]:.1f}",
                     "random_ok": rr[0], "random_iter": rr[1], "random_s": rr[2],
                     "random_margin_N": float(rr[3].margin), "random_worst_t": float(rr[3].worst_time),
                     "gradient_ok": gg[0], "gradient_iter": gg[1], "gradient_s": gg[2],
                     "gradient_margin_N": float(gg[3].margin), "gradient_worst_t": float(gg[3].worst_time),
                     "diverged": bool(rr[3].diverged) or bool(gg[3].diverged),
                     "gradient_loss": [x for x in gg[4].loss_history[0] if np.isfinite(x)]})
        r = rows[-1]
        print(f"{r['class']:14s} {r['task']:38s} random {r['random_ok']!s:5s} {r['random_iter']:3d} "
              f"{r['random_s']:7.2f}s | gradient {r['gradient_ok']!s:5s} {r['gradient_iter']:3d} "
              f"{r['gradient_s']:7.2f}s", flush=True)

    # Batched against sequential: side quintics of 0.5 s between random stable equilibria.
    q, st = ws["q"], ws["stable"]
    deg = np.degrees(q[:, 2])
    pool = [deg[st & (deg < -5)], deg[st & (deg > 5)]]
    bt = []
    for i in range(args.batch):
        a, b = rng.choice(pool[i % 2], 2, replace=False)
        bt.append(("batch", "quintic", float(a), float(b), 0.5, 0.0))
    bspecs = refine.stack([spec_of(p, ws, t) for t in bt])
    singles = [spec_of(p, ws, t) for t in bt]
    # Compile everything both runs use: the batch's check and step buckets, and the single-task ones.
    refine.refine_batch(p, bspecs, cfg)
    refine.refine_batch(p, refine.stack(singles[:1]), cfg)
    refine.refine_batch(p, refine.stack(singles[:1]), cfg._replace(max_iter=1), theta0=np.full((1, cfg.basis), 25.0))
    t0 = time.perf_counter()
    rb = refine.refine_batch(p, bspecs, cfg)
    t_batch = time.perf_counter() - t0
    t0 = time.perf_counter()
    rs = [refine.refine_batch(p, refine.stack([s]), cfg) for s in singles]
    t_seq = time.perf_counter() - t0
    same = max(float(np.abs(a.theta[0] - rb.theta[k]).max()) for k, a in enumerate(rs))
    b_ok = int(rb.success_refine.sum())
    b_it = float(np.median(rb.iterations))

    # Table.
    classes = sorted({r["class"] for r in rows})
    unsolvable = [r for r in rows if not r["random_ok"] and not r["gradient_ok"]]
    solvable = [r for r in rows if r["random_ok"] or r["gradient_ok"]]
    lines = [f"dejax bench_refine: {len(rows)} tasks, band parametrization; success = u in U and closed-loop "
             f"max error < {TRACK_TOL:g}; random retry max_iter={RETRY_MAX_ITER}, gradient max_iter={cfg.max_iter} "
             f"(Adam, lr {cfg.learning_rate})",
             f"{'class':14s} {'n':>3s} {'random ok':>9s} {'gradient ok':>11s} {'med s rnd':>9s} {'med s grad':>10s} "
             f"{'med it rnd':>10s} {'med it grad':>11s}"]
    for c in classes + ["all"]:
        rs_ = [r for r in rows if c in ("all", r["class"])]
        lines.append(f"{c:14s} {len(rs_):3d} {sum(r['random_ok'] for r in rs_):9d} "
                     f"{sum(r['gradient_ok'] for r in rs_):11d} "
                     f"{np.median([r['random_s'] for r in rs_]):9.3f} {np.median([r['gradient_s'] for r in rs_]):10.3f} "
                     f"{np.median([r['random_iter'] for r in rs_]):10.1f} {np.median([r['gradient_iter'] for r in rs_]):11.1f}")
    both = [r for r in rows if r["random_ok"] and r["gradient_ok"]]
    if both:
        lines.append(f"tasks both solve: {len(both)}; median time-to-feasible random "
                     f"{np.median([r['random_s'] for r in both]):.3f} s, gradient "
                     f"{np.median([r['gradient_s'] for r in both]):.3f} s, ratio "
                     f"{np.median([r['random_s'] for r in both]) / np.median([r['gradient_s'] for r in both]):.2f}")
    lines.append(f"solvable by some method: {len(solvable)}; gradient success on them "
                 f"{sum(r['gradient_ok'] for r in solvable)}/{len(solvable)}")
    lines.append(f"no method feasible ({len(unsolvable)}, counted apart):")
    for r in unsolvable:
        lines.append(f"  {r['class']:14s} {r['task']:38s} best margin random {r['random_margin_N']:.3g} N at "
                     f"t={r['random_worst_t']:.3f} s, gradient {r['gradient_margin_N']:.3g} N at "
                     f"t={r['gradient_worst_t']:.3f} s, zero dynamics diverged: {r['diverged']}")
    lines.append(f"batched {args.batch} tasks in one vmapped call: {t_batch:.2f} s; {args.batch} sequential calls: "
                 f"{t_seq:.2f} s; speed-up {t_seq / t_batch:.2f}x; max |theta_batch - theta_single| = {same:.1e}; "
                 f"{b_ok}/{args.batch} feasible at the refinement step, median iterations {b_it:.0f}")
    text = "\n".join(lines)
    print(text)
    pathlib.Path(str(out) + ".txt").write_text(text + "\n")
    pathlib.Path(str(out) + ".json").write_text(json.dumps(rows, indent=1))
    figure(rows, classes, str(out) + ".png")
    print(f"wrote {out}.txt, {out}.json and {out}.png")


if __name__ == "__main__":
    main()
