"""Build the input-space planner's library of solved crossings (``dejax/planning/input_space/crossings.json``).

    python scripts/build_crossing_library.py [--workspace W.h5] [--quiet]

Each rest-to-rest entry is a move from the left side to the right one, planned as ``dejax.plan``
plans it in input space (``input_space.default_config``, ``room_for_ends``, the restart chain,
and the library as built so far, so that entries continue from their neighbours), and kept only
if it meets its goal: u in U at every 1e-4 s sample, arrival at q_end at rest, and the PFL loop
within 1e-4 of the plan. The planner mirrors each entry for the moves from right to left.

Each sine entry is made closer to its sine than the planner makes it alone, since what the plan
leaves of the tolerance is all a sampled controller's feedback has (docs/execution.md): the
planner's own plan (from the first guess) is refitted to finer bases and continued by
Levenberg–Marquardt for ``SINE_ITER`` steps toward ``SINE_STOP`` of the tolerance, in the stages
``SINE_STAGES``: 37 bumps at its own cap, then ``SINE_BASIS`` bumps at the cap ``SINE_CAP``. The result is then planned as the planner plans a task near a library entry, and
kept if that run starts from it, ends closer to the sine than the first plan, meets its goal (u in
U, α within the tolerance of the sine) and the PFL loop is within 1e-4 of it.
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

SINES = ((24.0, 0.5, 0.0, 2.0), (22.0, 0.25, 0.0, 3.0), (20.0, 0.5, 0.0, 1.0))
"""amplitude [deg], frequency [Hz], centre [deg] and T [s] of the sine entries: Fig. 5, and the two
cross sines of the refinement suite that are not input-limited (its 24°, 1 Hz sine of 1 s has both
inputs on their bounds in its first 0.2 s: docs/benchmarks.md)."""

SINE_BASIS = 49
"""Bumps of a sine entry (the planner's default for 2 s is 25)."""

SINE_CAP = 0.92
"""A sine entry's cap as a fraction of û: headroom for the feedback (and its disturbance estimate)
between the planner's default (0.85, too far from the sine on Fig. 5) and its restart's (0.98)."""

SINE_STAGES = ((37, None), (SINE_BASIS, SINE_CAP))
"""The continuation's stages: (bumps, cap; None: the plan's own). Straight to 49 bumps and on to the
lower cap, the continuation stalled farther from the sine (docs/benchmarks.md, "Crossings from the library of solved crossings")."""

SINE_STOP = 0.05
"""The continuation stops within this fraction of the tolerance of the sine (or after SINE_ITER steps)."""

SINE_ITER = 400
"""Levenberg–Marquardt steps of a sine entry's continuation."""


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

    def keep(entry):
        entries.append(entry)
        _library.write_library(path, entries)
        _library.shipped.cache_clear()  # the next entry starts from this one where it is nearest

    have = {(round(np.degrees(e.alpha_start), 2), round(np.degrees(e.alpha_end), 2), e.duration)
            for e in entries if e.sine is None}
    for a, b, T in ENTRIES:
        if (a, b, T) in have:
            print(f"alpha {a:+.2f} -> {b:+.2f} deg, T = {T:g} s: in the library", flush=True)
            continue
        t0 = time.perf_counter()
        r = input_space.input_task(p, ws["q"], ws["u"], ws["stable"], "quintic", np.radians(a), np.radians(b),
                                   T, 0.0, input_space.default_config("quintic"), quiet=args.quiet)
        ok, note = _verified(r)
        print(f"alpha {a:+.2f} -> {b:+.2f} deg, T = {T:g} s: {'kept' if ok else 'not kept'} ({note}; "
              f"{r.iterations} steps from the {r.path.guess}, {time.perf_counter() - t0:.0f} s)", flush=True)
        if ok:
            task = r.path.task
            keep(_library.Crossing(np.asarray(task.q_start), np.asarray(task.q_end), T, r.path.config,
                                   np.asarray(r.path.theta)))
    have = {tuple(round(v, 6) for v in e.sine) + (e.duration,) for e in entries if e.sine is not None}
    for amp, f, c, T in SINES:
        sine = (float(np.radians(amp)), f, float(np.radians(c)))
        if tuple(round(v, 6) for v in sine) + (T,) in have:
            print(f"sine {amp:g} deg {f:g} Hz about {c:g} deg, T = {T:g} s: in the library", flush=True)
            continue
        t0 = time.perf_counter()
        entry = _sine_entry(p, ws, sine, T, args.quiet)
        print(f"sine {amp:g} deg {f:g} Hz about {c:g} deg, T = {T:g} s: "
              f"{'kept' if entry is not None else 'not kept'} ({time.perf_counter() - t0:.0f} s)", flush=True)
        if entry is not None:
            keep(entry)
    print(f"{len(entries)} entries in {path}")


def _verified(r) -> tuple[bool, str]:
    """Whether a plan may enter the library, and a note: its goal, u in U, and the PFL loop within TRACK_TOL."""
    goal, note = input_space.goal_met(r.path)
    ok = goal and bool(r.report.feasible) and r.tracking_max < TRACK_TOL
    return ok, f"{note}; feasible {bool(r.report.feasible)}, tracking {r.tracking_max:.1e}"


def _sine_entry(p, ws, sine, T, quiet):
    """A sine's entry (module docstring), or None if the plan does not meet the goal."""
    amp, f, c = sine
    cfg = input_space.default_config("sine", amp, T)

    def run(config, library):
        r = input_space.input_task(p, ws["q"], ws["u"], ws["stable"], "sine", amp, f, T, c, config, quiet=quiet,
                                   library=library)
        ok, note = _verified(r)
        print(f"  {r.iterations} steps from the {r.path.guess}: {note}", flush=True)
        return r if ok else None

    first = run(cfg, ())
    if first is None:
        return None
    task, was, theta = first.path.task, first.path.config, np.asarray(first.path.theta)
    for basis, cap in SINE_STAGES:
        cont = was._replace(basis=basis, u_frac=was.u_frac if cap is None else cap, adam_iter=0, max_iter=SINE_ITER,
                            track_stop=SINE_STOP, restarts=False)
        res = input_space.optimise(p, task, cont, input_space.refit(theta, was, cont), quiet=quiet)
        print(f"  continued with {cont.basis} bumps at {cont.u_frac:g} u_max: {res.iterations} steps, "
              f"{res.history['track_deg'].min():.4f} deg from the sine", flush=True)
        was, theta = cont, np.asarray(res.theta)
    guess = _library.Crossing(np.asarray(task.q_start), np.asarray(task.q_end), T, cont, theta, sine)
    r = run(cfg, (guess,))  # judged as the planner judges a try from the library
    if r is None or r.path.guess == input_space.FIRST_GUESS or r.path.track_deg >= first.path.track_deg:
        return None
    return _library.Crossing(np.asarray(task.q_start), np.asarray(task.q_end), T, r.path.config,
                             np.asarray(r.path.theta), sine)


if __name__ == "__main__":
    main()
