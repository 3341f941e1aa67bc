"""``dejax reproduce``: the paper's results on the built-in robot, as one function."""

from __future__ import annotations

import os
import pathlib
import time
from typing import NamedTuple

import numpy as np

from . import io, plots
from ._progress import Progress
from ._summary import SUMMARY_HEADER, counts_line, input_space_note, summary_row
from .model import Params
from .planning import PlanResult, Quintic, Sine
from .planning import plan_task as plan
from .workspace import Grid

REPRODUCE_MAX_ITER = 20
"""Random-retry iterations per task-space case."""

REPRODUCE_GRID = (200, 200, 400)
"""The paper's (l1, l2, α) grid counts."""

CASES = (
    ("Fig. 4: -24.27 -> +24.27 deg rest to rest", Quintic(-24.27, 24.27, 2.0), "fig4"),
    ("Fig. 5: sine 24 deg 0.5 Hz", Sine(24.0, 0.5, 2.0), "fig5"),
    ("one side: -24.27 -> -15 deg rest to rest", Quintic(-24.27, -15.0, 1.0), "side_quintic"),
    ("one side: sine 5 deg 1 Hz about -15", Sine(5.0, 1.0, 2.0, center=-15.0), "side_sine"),
)
"""The planning cases: label, task, file stem."""


class ReproduceReport(NamedTuple):
    """What ``reproduce`` computed.

    Attributes:
        out_dir: the folder the files were written to.
        counts: Algorithm 1's counts on the default grid.
        workspace_s: Algorithm 1's wall time [s].
        results: ``(label, parametrization, PlanResult)`` per planning case.
        text: the printed summary.
    """

    out_dir: pathlib.Path
    counts: dict
    workspace_s: float
    results: list[tuple[str, str, PlanResult]]
    text: str


ROBUSTNESS_SAMPLES = 64
"""Monte-Carlo samples per case and controller in ``reproduce``'s robustness table (0: none)."""


def _robustness_table(p: Params, results: list, samples: int, quiet: bool, out: pathlib.Path) -> list[str]:
    """Success rates at the default robustness setting, PFL against TVLQR, for the plan of each case a
    lab would run (input space across the middle, band on one side)."""
    from . import control, robustness

    lines = [f"Executed as a lab would (robustness.DEFAULT_SETTING: a 1 kHz digital controller, measurement "
             f"noise, +-2 % stiffness, +-5 % mass and inertia, damping x0.5..2; {samples} Monte-Carlo samples):",
             f"  {'case':44s} {'plan':>6s} {'PFL':>7s} {'TVLQR':>7s}"]
    cases = []
    for label, par, r in results:
        if par != ("input" if label.startswith("Fig.") else "band"):
            continue
        pl = r.plan
        plan = control.PlanSamples(pl.t, pl.q, pl.qd, pl.qdd, pl.u)
        sched = robustness.design_for_task(p, plan, r.task_record())  # one design for both controllers' loops
        cases.append((label, par, r, plan, sched))
    length = max((c[-1].t.shape[0] for c in cases), default=0)  # one program per controller for every case
    for label, par, r, plan, sched in cases:
        rates = [robustness.robustness(p, plan, r.task_record(), samples=samples, controller=c, schedule=sched,
                                       parametrization=r.planner, length=length).success_rate
                 for c in ("pfl", "tvlqr")]
        lines.append(f"  {label:44s} {par:>6s} {rates[0]:>7.1%} {rates[1]:>7.1%}")
    lines.append(f"  A plan re-tuned for the perturbed robots: dejax robustness {out / 'fig5_input.h5'} --tune "
                 "--out R.h5 (docs/execution.md)")
    return lines


def _planned(p: Params, ws, quiet: bool):
    """``(label, parametrization, stem, PlanResult)`` of every planning case, in ``CASES`` order.

    The cases are independent, so on the CPU ``lanes.workers()`` of them are planned at a time
    (each is mostly sequential scans: a retry attempt or a Levenberg–Marquardt step), while the
    caller writes and plots the finished ones in order. Each plan is the one it would be alone,
    but the wall times the results record include the time shared with the other cases.

    When the caller stops (an error, Ctrl-C), the queued cases are cancelled; the running ones
    cannot be interrupted and finish on their threads (``lanes.shutdown`` waits for them, as
    ``dejax.cli.run`` does, saying so on stderr).
    """
    from ._optimise import lanes

    jobs = [(label, par, stem, task) for label, task, stem in CASES
            for par in ("band", "paper") + (("input",) if stem in ("fig4", "fig5") else ())]

    def one(job):
        label, par, stem, task = job
        r = plan(p, ws, task, method="gradient" if par == "input" else "random", parametrization=par,
                 max_iter=None if par == "input" else REPRODUCE_MAX_ITER, quiet=True)
        return label, par, stem, r

    n = lanes.workers()
    futures = [lanes.pool(n, "cases").submit(one, job) for job in jobs] if n > 1 else None
    bar = Progress(len(jobs), "Algorithm 2", " plans", quiet=quiet)
    try:
        for k, job in enumerate(jobs):
            yield futures[k].result() if futures else one(job)
            bar.update(1.0)
    finally:
        for f in futures or ():
            f.cancel()
        bar.close()


def reproduce(out_dir: str | os.PathLike = "out", *, quiet: bool = True,
              robustness_samples: int = ROBUSTNESS_SAMPLES) -> ReproduceReport:
    """The paper's results on the built-in robot: workspace, Fig. 3, and the Fig. 4, Fig. 5 and one-side cases.

    Algorithm 1 runs on the 200 × 200 × 400 grid; each case is planned by the paper's random
    retry in both task-space parametrizations (``band`` and ``paper``), and the crossings (Figs. 4
    and 5) also in input space; each plan is tracked by PFL. Every trajectory is written to
    ``out_dir`` as HDF5 with a figure.

    Args:
        out_dir: output folder (created if missing).
        quiet: no progress bars on stderr.
        robustness_samples: Monte-Carlo samples of the default robustness setting
            (``robustness.DEFAULT_SETTING``: 1 kHz, noise, mismatch) per case, for PFL and for the
            TVLQR controller, on the plan each case would run (input space for Figs. 4 and 5, band
            for the one-side cases); 0 skips the table.

    Returns:
        A ``ReproduceReport``; its ``text`` is the summary ``dejax reproduce`` prints.

    Raises:
        FileError: an output folder that cannot be created or written.
    """
    from ._cache import enable_cache

    enable_cache()
    out = pathlib.Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise io.FileError(f"cannot create output directory {str(out)!r}: {exc.strerror}") from None
    p = Params()
    grid = Grid(*REPRODUCE_GRID)
    ws_path = out / "workspace.h5"
    t0 = time.perf_counter()
    counts = io.stream_workspace(ws_path, p, grid, quiet=quiet)
    elapsed = time.perf_counter() - t0
    ws = io.load_workspace(ws_path)
    fig = out / "fig3_workspace.png"
    plots.plot_workspace(ws, fig, title=f"Fig. 3: {len(ws)} feasible equilibria ({grid.n1}x{grid.n2}x{grid.na} grid)")
    deg = np.degrees(ws.q[:, 2])
    st = ws.stable
    lines = [f"Algorithm 1 on the default {grid.n1} x {grid.n2} x {grid.na} grid ({elapsed:.1f} s):",
             "  " + counts_line(counts),
             f"  alpha spans {deg.min():.2f} .. {deg.max():.2f} deg; {int(st.sum())} stable, {int((~st).sum())} "
             f"unstable; all stable where |alpha| >= 5 deg: {bool(st[abs(deg) >= 5].all())}",
             f"  wrote {ws_path} and {fig}"]
    results, rows = [], []
    for label, par, stem, r in _planned(p, ws, quiet):
        r.save(out / f"{stem}_{par}.h5")
        plots.plot_trajectory(r.details, p, out / f"{stem}_{par}.png", title=f"{label} ({par} parametrization)")
        plots.plot_plan_loss(r, out / f"{stem}_{par}_loss.png",
                             title=f"{label}: input space, Adam then Levenberg-Marquardt")
        rows.append(summary_row(f"{label} [{par}]", r))
        results.append((label, par, r))
    lines += [f"Algorithm 2 (qx from the zero dynamics, random hump retry with max_iter={REPRODUCE_MAX_ITER}), "
              "tracked by PFL (KP=100, KD=10). 'band' plans qy and alpha along the band's exact centreline; "
              "'paper' fits qy = P10(alpha) and is shown for comparison:", SUMMARY_HEADER, *rows,
              "Within one side the band parametrization keeps u well inside U where the paper's qy fit does not. "
              "Planned in task space, the crossings (Figs. 4-5) leave U in both: every zero dynamics is unstable "
              "near the straight pose for all u in U (docs/algorithms.md). 'input' plans the DEA inputs inside U "
              "and takes q from the forward dynamics:"]
    for label, par, r in results:
        if par == "input":
            lines.append(f"  {label}: {input_space_note(r)}.")
    if robustness_samples:
        lines += _robustness_table(p, results, robustness_samples, quiet, out)
    lines.append(f"wrote the trajectories and figures to {out}")
    return ReproduceReport(out, counts, elapsed, results, "\n".join(lines))
