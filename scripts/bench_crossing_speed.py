"""Benchmark: time to a verified crossing, from the first guess against from the library of solved crossings.

Each run is a fresh process, as ``dejax plan`` is (imports, workspace, exported programs and the
XLA cache loaded from disk; both caches warm from an untimed library run of the same task, whose
first try compiles the programs the cold first try uses; a cold run's restarts, where it needs
them, may still compile theirs in its first timed run). The
process plans one rest-to-rest task in input space with ``dejax.plan``'s settings
(``input_space.input_task``, ``default_config``) and checks it: u in U at every 1e-4 s sample,
arrival at q_end at rest, and the PFL loop within 1e-4 of the plan. Modes:

* ``cold``: no library (``library=()``): the first guess and the restart chain;
* ``library``: the shipped library (the default);
* ``leave-out``: the shipped library without the entries at the task's own ends and duration
  (for a task that is itself an entry, e.g. Fig. 4).

Tasks: Fig. 4 (-24.27 -> 24.27 deg, 2 s) and the three cross quintics of
``scripts/bench_refine.py``'s suite (none of them an entry).

    python scripts/bench_crossing_speed.py --workspace W.h5 [--rounds 1] [--out data/bench_crossing_speed]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

from _bench import write_outputs

TASKS = ((-24.27, 24.27, 2.0), (-24.66, 14.18, 1.0), (-17.86, 21.81, 2.0), (-14.16, 11.58, 3.0))
TRACK_TOL = 1e-4


def one(workspace: str, a: float, b: float, T: float, mode: str) -> dict:
    """Plan and check one task in this process; the result as a dict (printed as JSON by ``--one``)."""
    import numpy as np

    import dejax
    from dejax import io
    from dejax.planning import input_space

    p = dejax.Params()
    ws = io.read_workspace(workspace)
    lib = {"cold": (), "library": None}.get(mode)
    if mode == "leave-out":
        lib = tuple(e for e in input_space._library.shipped()
                    if not (abs(np.degrees(e.alpha_start) - a) < 0.01 and abs(np.degrees(e.alpha_end) - b) < 0.01
                            and e.duration == T))
    r = input_space.input_task(p, ws["q"], ws["u"], ws["stable"], "quintic", np.radians(a), np.radians(b), T,
                               0.0, input_space.default_config("quintic"), library=lib)
    goal, _ = input_space.goal_met(r.path)
    ok = bool(goal and r.report.feasible and r.tracking_max < TRACK_TOL)
    return {"ok": ok, "steps": int(r.iterations), "optimise_s": float(r.wall_time_s)}


def timed(workspace: str, a: float, b: float, T: float, mode: str) -> dict:
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, __file__, "--one", workspace, str(a), str(b), str(T), mode],
                         capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    return {**json.loads(out.stdout.strip().splitlines()[-1]), "wall_s": wall}


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "--one":
        ws, a, b, T, mode = sys.argv[2:7]
        print(json.dumps(one(ws, float(a), float(b), float(T), mode)))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workspace", required=True, help="workspace file (the default 200 x 200 x 400 one)")
    ap.add_argument("--rounds", type=int, default=1, help="timed runs per task and mode")
    ap.add_argument("--out", default="data/bench_crossing_speed", help="output stem (.txt, .json)")
    args = ap.parse_args()
    rows = []
    for a, b, T in TASKS:
        timed(args.workspace, a, b, T, "library")  # warm both caches (the first try's programs are the cold one's)
        for mode in ("library", "leave-out", "cold"):
            if mode == "leave-out" and (a, b, T) != TASKS[0]:
                continue  # the suite's tasks are not entries: leave-out is the library mode
            runs = [timed(args.workspace, a, b, T, mode) for _ in range(args.rounds)]
            walls = sorted(r["wall_s"] for r in runs)
            row = {"task": f"alpha {a:+.2f} -> {b:+.2f} deg T={T:g}", "mode": mode, "ok": all(r["ok"] for r in runs),
                   "steps": runs[-1]["steps"], "wall_s": walls[len(walls) // 2], "optimise_s": runs[-1]["optimise_s"]}
            rows.append(row)
            print(f"{row['task']:32s} {mode:9s} ok {row['ok']!s:5s} steps {row['steps']:5d} "
                  f"wall {row['wall_s']:7.1f} s (optimise {row['optimise_s']:.1f} s)", flush=True)
    lines = [f"dejax bench_crossing_speed: a verified crossing (u in U at 1e-4 s, arrival at rest, PFL within "
             f"{TRACK_TOL:g}) in a fresh process with warm caches; median of {args.rounds} runs",
             f"{'task':32s} {'mode':9s} {'ok':>5s} {'steps':>5s} {'wall s':>7s}  cold / this"]
    for r in rows:
        cold = next(c for c in rows if c["task"] == r["task"] and c["mode"] == "cold")
        lines.append(f"{r['task']:32s} {r['mode']:9s} {r['ok']!s:>5s} {r['steps']:5d} {r['wall_s']:7.1f}  "
                     f"{cold['wall_s'] / r['wall_s']:.1f}x")
    write_outputs(args.out, lines, rows)


if __name__ == "__main__":
    main()
