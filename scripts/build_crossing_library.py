"""Build the input-space planner's library of solved crossings (``dejax/planning/input_space/crossings.json``).

    python scripts/build_crossing_library.py [--workspace W.h5] [--quiet]

Each entry is a rest-to-rest move from the left side to the right one, planned as ``dejax.plan``
plans it in input space (``input_space.default_config``, ``room_for_ends``, the restart chain,
and the library as built so far, so that entries continue from their neighbours), and kept only
if it meets its goal: u in U at every 1e-4 s sample, arrival at q_end at rest, and the PFL loop
within 1e-4 of the plan. The planner mirrors each entry for the moves from right to left.
Resumable: the entries already in the file are kept and not planned again; an interrupted run
leaves the file as it was after its last entry (written to a temporary name, then moved).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import dejax
from dejax import io, workspace
from dejax.planning import input_space
from dejax.planning.input_space import _library

TRACK_TOL = 1e-4
ENTRIES = ((-24.27, 24.27, 2.0), (-20.0, 20.0, 2.0), (-24.27, 14.0, 2.0), (-24.27, 24.27, 1.0), (-20.0, 20.0, 1.0),
           (-24.27, 24.27, 3.0), (-20.0, 20.0, 3.0), (-14.0, 14.0, 3.0))
"""alpha_start, alpha_end [deg] and T [s] of the entries, in the order they are planned (start on the left)."""


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workspace", help="workspace file (default: build the 200 x 200 x 400 one in memory)")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    args = ap.parse_args()
    p = dejax.Params()
    if args.workspace:
        ws = io.read_workspace(args.workspace)
    else:
        ws = workspace.compute_workspace(p, workspace.Grid(200, 200, 400)).rows
    path = _library.LIBRARY_FILE
    entries = list(_library.read_library(path))
    have = {(round(np.degrees(e.alpha_start), 2), round(np.degrees(e.alpha_end), 2), e.duration) for e in entries}
    for a, b, T in ENTRIES:
        if (a, b, T) in have:
            print(f"alpha {a:+.2f} -> {b:+.2f} deg, T = {T:g} s: in the library", flush=True)
            continue
        t0 = time.perf_counter()
        r = input_space.input_task(p, ws["q"], ws["u"], ws["stable"], "quintic", np.radians(a), np.radians(b),
                                   T, 0.0, input_space.default_config("quintic"), quiet=args.quiet)
        goal, note = input_space.goal_met(r.path)
        ok = goal and bool(r.report.feasible) and r.tracking_max < TRACK_TOL
        print(f"alpha {a:+.2f} -> {b:+.2f} deg, T = {T:g} s: {'kept' if ok else 'not kept'} ({note}; "
              f"feasible {bool(r.report.feasible)}, tracking {r.tracking_max:.1e}; {r.iterations} steps from the "
              f"{r.path.guess}, {time.perf_counter() - t0:.0f} s)", flush=True)
        if ok:
            task = r.path.task
            entries.append(_library.Crossing(np.asarray(task.q_start), np.asarray(task.q_end), T, r.path.config,
                                             np.asarray(r.path.theta)))
            _library.write_library(path, entries)
            _library.shipped.cache_clear()  # the next entry starts from this one where it is nearest
    print(f"{len(entries)} entries in {path}")


if __name__ == "__main__":
    main()
