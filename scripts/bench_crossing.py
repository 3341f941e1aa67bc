"""Benchmark: the input-space planner on the tasks no task-space method made feasible.

``scripts/bench_refine.py`` runs the paper's random retry and gradient
refinement (band parametrization) on a seeded suite of 32 tasks and lists the
ones neither makes feasible (its ``data/bench_refine.json``). This script
plans exactly those tasks with ``dejax.crossing`` (``--parametrization
input``; Adam, then Levenberg–Marquardt) and tracks each with the PFL closed
loop. Success is the same as in bench_refine (u in U at every sample, and the
saturated closed loop within 1e-4 of the plan) *and* the input-space plan's
own goal: a quintic arrives at q_end at rest (``crossing.arrived``); a sine
keeps α within the config's tolerance of the requested sinusoid
(``crossing.default_config``: min(0.25°, 5 % of the amplitude); bumps at most 1/12 s apart).

    python scripts/bench_crossing.py --workspace W.h5 [--suite data/bench_refine.json] [--out data/bench_crossing]

W.h5 must be the workspace bench_refine used (``dejax reproduce``'s).
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

import dejax
from dejax import crossing, io

THRESHOLD = 1e-4
"""Closed-loop max task-space error for success [m, rad], as in bench_refine."""


def parse(task: str) -> tuple[str, float, float, float, float]:
    """``"quintic -24.66 14.18 T=1.0 c=0.0"`` → (profile, a, b, T, center)."""
    kind, a, b, T, c = task.split()
    return kind, float(a), float(b), float(T.split("=")[1]), float(c.split("=")[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workspace", required=True)
    ap.add_argument("--suite", default="data/bench_refine.json")
    ap.add_argument("--out", default="data/bench_crossing")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args()
    p = dejax.Params()
    ws = io.read_workspace(args.workspace, expect_params=p)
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
        cfg = crossing.default_config(profile, np.radians(a) if profile == "sine" else 0.0, T)
        res = crossing.input_task(p, ws["q"], ws["u"], ws["stable"], profile, np.radians(a),
                                  b if profile == "sine" else np.radians(b), T, np.radians(c), cfg,
                                  quiet=args.quiet)
        met, note = crossing.goal_met(res.path)
        ok = bool(res.report.feasible) and res.closed_loop_u_ok and res.tracking_max < THRESHOLD and met
        results.append(dict(cls=r["class"], task=r["task"], ok=ok, goal=met, iterations=res.iterations,
                            wall_s=res.wall_time_s, u_min=float(res.report.u_min), u_max=float(res.report.u_max),
                            tracking_max=res.tracking_max, note=note))
        t = np.asarray(res.plan.t)
        curves.append((t, np.degrees(np.asarray(res.plan.q[:, 2])),
                       np.degrees(np.asarray(crossing.alpha_reference(res.path.task, res.plan.t)))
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
