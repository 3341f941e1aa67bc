"""Monte-Carlo robustness of every one-side task of the refinement suite (docs/execution.md).

Each one-side task of ``scripts/bench_refine.py``'s seeded suite (quintic moves and sines within
one side of the straight pose) is planned with ``dejax.plan`` (the default, ``auto``) on the
workspace, and the plan is executed as a lab would: ``robustness.robustness`` at the documented
default setting (``robustness.DEFAULT_SETTING``: 1 kHz, measurement noise, parameter mismatch), S
samples, with the TVLQR controller, and on the nominal plant without noise. A task counts as a
success when its plan succeeds and the share of the samples that meet the task's goal is reported.

    python scripts/robust_suite.py --workspace W.h5 [--samples 256] [--out data/robust_suite]

Writes ``OUT.txt`` (the table) and ``OUT.json`` (a row per task).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
from _bench import write_outputs
from bench_refine import suite

import dejax
from dejax import control, robustness

SUITE_SEED = 20261215
"""The seed of ``bench_refine``'s stored suite."""


def task_of(row) -> dejax.Quintic | dejax.Sine:
    _, prof, a, b, T, c = row
    return dejax.Quintic(a, b, T) if prof == "quintic" else dejax.Sine(a, b, T, center=c)


def nominal_setting(setting: robustness.RobustnessSetting) -> robustness.RobustnessSetting:
    """``setting`` with no mismatch, nominal damping and no measurement noise (the nominal plant at the same rate)."""
    return dataclasses.replace(setting, mismatch=(), damping=(1.0, 1.0), noise_std=(0.0,) * len(setting.noise_std))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workspace", required=True, help="the workspace file (200 x 200 x 400 for the stored suite)")
    ap.add_argument("--samples", type=int, default=256, help="Monte-Carlo samples per task")
    ap.add_argument("--out", default="data/robust_suite", help="output stem")
    args = ap.parse_args()
    p = dejax.Params()
    ws = dejax.load_workspace(args.workspace)
    tasks = [t for t in suite({"q": ws.q, "stable": ws.stable}, np.random.default_rng(SUITE_SEED))
             if t[0].startswith("side")]
    setting = robustness.DEFAULT_SETTING
    rows = []
    for row in tasks:
        task = task_of(row)
        t0 = time.perf_counter()
        r = dejax.plan(p, ws, task)
        t_plan = time.perf_counter() - t0
        entry = {"class": row[0], "task": task.label, "planner": r.planner, "plan_success": bool(r.success),
                 "plan_s": t_plan}
        if r.success:
            pl = r.plan
            plan = control.PlanSamples(pl.t, pl.q, pl.qd, pl.qdd, pl.u)
            t0 = time.perf_counter()
            mc = robustness.robustness(p, plan, r.task_record(), samples=args.samples, controller="tvlqr",
                                       setting=setting, parametrization=r.planner)
            nom = robustness.robustness(p, plan, r.task_record(), samples=4, controller="tvlqr",
                                        setting=nominal_setting(setting), parametrization=r.planner)
            entry.update(tvlqr_default=float(mc.success_rate), tvlqr_nominal=float(nom.success_rate),
                         mc_s=time.perf_counter() - t0)
        rows.append(entry)
        print(f"{row[0]:13s} {task.label:46s} {r.planner:6s} plan {r.success!s:5s} "
              + (f"TVLQR default {entry['tvlqr_default']:6.1%} nominal {entry['tvlqr_nominal']:6.1%}"
                 if r.success else r.goal), flush=True)
    lines = [(f"dejax robust_suite: the {len(rows)} one-side tasks of bench_refine's suite, planned by dejax.plan "
              f"(auto), TVLQR at robustness.DEFAULT_SETTING with {args.samples} samples, and on the nominal "
              f"plant without noise (4 samples)"),
             f"{'class':13s} {'task':46s} {'planner':7s} {'plan ok':7s} {'TVLQR default':>13s} {'nominal':>8s}"]
    for e in rows:
        rates = (f"{e['tvlqr_default']:>13.1%} {e['tvlqr_nominal']:>8.1%}" if e["plan_success"] else f"{'-':>13s} {'-':>8s}")
        lines.append(f"{e['class']:13s} {e['task']:46s} {e['planner']:7s} {e['plan_success']!s:7s} {rates}")
    for c in sorted({e["class"] for e in rows}):
        sel = [e for e in rows if e["class"] == c]
        ok = [e for e in sel if e["plan_success"]]
        at99 = sum(e["tvlqr_default"] >= 0.99 for e in ok)
        lines.append(f"{c}: {len(ok)}/{len(sel)} planned; {at99}/{len(sel)} at >= 99 % under the default setting; "
                     f"lowest {min((e['tvlqr_default'] for e in ok), default=float('nan')):.1%}; nominal 100 %: "
                     f"{sum(e['tvlqr_nominal'] == 1.0 for e in ok)}/{len(sel)}")
    write_outputs(args.out, lines, rows)


if __name__ == "__main__":
    main()
