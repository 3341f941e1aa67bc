"""The ``dejax`` command line."""

from __future__ import annotations

import argparse
import contextlib
import pathlib
import sys

from .. import __version__
from ._common import UserError, load_params_arg, _Parser


@contextlib.contextmanager
def _user_errors():
    """Turn the library's validation errors into one-line user errors."""
    from .. import io, model, planning, workspace

    try:
        yield
    except (io.FileError, model.ParamsError, workspace.WorkspaceError, planning.PlanningError) as exc:
        raise UserError(str(exc)) from None


def _grid(args):
    from .. import workspace

    n1, n2, na = args.grid
    try:
        return workspace.Grid(n1=n1, n2=n2, na=na, lam_lo=args.stretch[0], lam_hi=args.stretch[1],
                              alpha_lo_deg=args.alpha[0], alpha_hi_deg=args.alpha[1])
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _shard(text):
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid shard {text!r}; expected I/N, e.g. 0/4") from None
    return i, n


def cmd_workspace(args) -> int:
    from .. import workspace

    p = load_params_arg(args.params)
    grid = _grid(args)
    with _user_errors():
        counts = workspace.build_workspace(p, grid, args.out, refine=args.refine, shard=args.shard,
                                           resume=args.resume, chunk_points=args.chunk_points,
                                           quiet=args.quiet)
    if not args.quiet:
        print(_counts_line(counts))
        print(f"wrote {args.out}")
    return 0


def _counts_line(c: dict) -> str:
    return (f"evaluated {c['evaluated']:,} points on {c['lines']:,} lines: {c['outside_q']:,} outside Q, "
            f"{c['sign_changes']:,} roots of Gzu, {c['feasible']:,} feasible (u in U), "
            f"{c['infeasible']:,} infeasible, {c['unconverged']} unconverged, "
            f"{c['roots_outside_q']} roots outside Q")


def cmd_merge(args) -> int:
    from .. import workspace

    with _user_errors():
        counts = workspace.merge_workspaces(args.shards, args.out)
    if not args.quiet:
        print(_counts_line(counts))
        print(f"wrote {args.out}")
    return 0


def cmd_plot_workspace(args) -> int:
    from .. import io, plots

    with _user_errors():
        io.check_writable(args.out)
        ws = io.read_workspace(args.path)
    plots.plot_workspace(ws, args.out, title=f"{pathlib.Path(args.path).name}: {len(ws['q'])} feasible equilibria")
    if not args.quiet:
        print(f"wrote {args.out}")
    return 0


def _task_rad(profile, a, b, duration, center) -> tuple:
    """A task from the command line (angles in degrees, frequency in Hz) as the planners take it:
    ``(profile, a, b, duration, center)`` with the angles in radians."""
    import numpy as np

    b = np.radians(b) if profile == "quintic" else b
    return profile, np.radians(a), b, duration, np.radians(center)


def _plan_task(p, ws, profile, a, b, duration, center, max_iter, seed, parametrization="band", method="random",
               quiet=True):
    """Run one planning task; angles in degrees, frequency in Hz."""
    import numpy as np

    from .. import planning, refine

    task = _task_rad(profile, a, b, duration, center)
    _, a, b, _, center = task
    if profile == "quintic":
        ends = {"alpha start": a, "alpha end": b}
    else:
        ends = {"center - amp": center - abs(a), "center + amp": center + abs(a)}
    lo, hi = ws["q"][:, 2].min(), ws["q"][:, 2].max()
    tol = np.radians(planning.ALPHA_TOL_DEG)
    for name, val in ends.items():
        if not (lo - tol <= val <= hi + tol):
            raise UserError(f"{name} = {np.degrees(val):.3f} deg is outside the workspace's range "
                            f"{np.degrees(lo):.2f} .. {np.degrees(hi):.2f} deg")
    if parametrization == "auto" and method == "random":
        parametrization = "band"  # the retry has no input-space variant
    if parametrization == "input" and method != "gradient":
        raise UserError("--parametrization input tunes the inputs by gradient descent; use it with --method gradient")
    if method == "gradient" and parametrization == "paper":
        raise UserError("--method gradient refines the band parametrization; "
                        "use --method random with --parametrization paper")
    with _user_errors():
        if method == "gradient":
            from .. import crossing

            iters = refine.max_iter_override(max_iter)
            band_cfg, input_cfg = refine.batch_config([task], **iters), refine.input_config(task, **iters)
            args = (p, ws["q"], ws["u"], ws["stable"], *task)
            if parametrization == "auto":
                return refine.auto_task(*args, band_cfg, input_cfg, quiet=quiet)
            if parametrization == "input":
                return crossing.input_task(*args, input_cfg, quiet=quiet)
            return refine.refine_task(*args, band_cfg, quiet=quiet)
        return planning.run_task(p, ws["q"], ws["u"], ws["stable"], *task,
                                 max_iter=50 if max_iter is None else max_iter, seed=seed,
                                 parametrization=parametrization)


def _summary_row(case, r, p) -> str:
    """One row of the summary table; an input-space plan counts as feasible only if it also reaches its
    goal (at q_end at rest, or α near the sine)."""
    if bool(r.report.diverged):
        return f"{case:44s} {'False':>8s} {r.iterations:>5d}   zero dynamics diverged (qx blew up); no finite plan"
    ok, note = bool(r.report.feasible), ""
    if r.parametrization == "input":
        from .. import crossing

        met, note = crossing.goal_met(r.path)
        ok, note = ok and met, "  " + note
    v = (r.report.u_max / p.gamma) ** 0.5 if r.report.u_max > 0 else 0.0
    return (f"{case:44s} {str(ok):>8s} {r.iterations:>5d} {r.tracking_max:>12.3e} "
            f"{float(r.report.u_min):>9.4f} {float(r.report.u_max):>9.4f} {float(v):>9.0f}{note}")


SUMMARY_HEADER = (f"{'case':44s} {'feasible':>8s} {'iter':>5s} {'max |dq| cl':>12s} {'u min [N]':>9s} "
                  f"{'u max [N]':>9s} {'v max [V]':>9s}")


def _auto_reason(r, profile, a, b, center) -> str:
    """Why ``--parametrization auto`` kept the planner it did (angles in degrees)."""
    from .. import refine

    if r.parametrization == "input":
        profile, a, b, _, center = _task_rad(profile, a, b, 0.0, center)
        crossed = refine.crosses_straight_pose(profile, a, b, center)
        return (" (the alpha range holds the straight pose)" if crossed
                else " (the band refinement did not succeed)")
    return "" if refine.succeeded(r) else " (the input-space planner did not succeed either)"


def cmd_plan(args) -> int:
    from .. import io, plots

    p = load_params_arg(args.params)
    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration {args.duration!r} must be > 0 s")
    if args.max_iter is not None and args.max_iter < 0:
        raise UserError(f"--max-iter {args.max_iter} must be >= 0")
    if args.batch is not None:
        return _plan_batch(args, p)
    if args.quintic is None and args.sine is None:
        raise UserError("one of --quintic, --sine or --batch is required")
    if args.duration is None:
        raise UserError("--duration is required with --quintic or --sine")
    with _user_errors():
        io.check_writable(args.out)
        ws = io.read_workspace(args.workspace, expect_params=p)
    if args.quintic is not None:
        profile, (a, b), center = "quintic", args.quintic, 0.0
    else:
        profile, (a, b), center = "sine", args.sine, args.center
        if not b > 0:
            raise UserError(f"sine frequency {b!r} must be > 0 Hz")
    r = _plan_task(p, ws, profile, a, b, args.duration, center, args.max_iter, args.seed, args.parametrization,
                   args.method, args.quiet)
    from ..control import Gains

    with _user_errors():
        io.write_trajectory(args.out, p, r, args.method, Gains().to_dict(),
                            extra={"task": {"profile": profile, "a": a, "b": b, "center_deg": center,
                                            "duration_s": args.duration, "seed": args.seed,
                                            "parametrization": args.parametrization}})
    fig = pathlib.Path(args.out).with_suffix(".png")
    plots.plot_trajectory(r, p, fig, title=f"{profile} {a} {b} over {args.duration} s "
                                           f"({r.parametrization}, {args.method})")
    if r.history is not None:
        plots.plot_refine_history(r.history, pathlib.Path(args.out).with_name(pathlib.Path(args.out).stem
                                                                              + "_loss.png"),
                                  title=f"gradient refinement: {profile} {a} {b} over {args.duration} s")
    if not args.quiet:
        if args.parametrization == "auto" and args.method == "gradient":
            print(f"planner (auto): {r.parametrization}{_auto_reason(r, profile, a, b, center)}")
        print(SUMMARY_HEADER)
        print(_summary_row(f"{profile} {a:g} {b:g} T={args.duration:g}", r, p))
        if not bool(r.report.feasible):
            print(f"infeasible: worst input margin {float(r.report.margin):.4f} N at t = "
                  f"{float(r.report.worst_time):.4f} s after {r.iterations} iterations")
        print(f"wrote {args.out} and {fig}")
    return 0


def _read_tasks(path) -> list[dict]:
    """Tasks of ``--batch``: a JSON list of {"profile": "quintic", "alpha_start_deg", "alpha_end_deg",
    "duration_s"} or {"profile": "sine", "amp_deg", "freq_hz", "center_deg", "duration_s"}."""
    import json

    try:
        tasks = json.loads(pathlib.Path(path).read_text())
    except OSError as exc:
        raise UserError(f"cannot read task file {str(path)!r}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"task file {str(path)!r} is not valid JSON: {exc}") from None
    keys = {"quintic": ("alpha_start_deg", "alpha_end_deg", "duration_s"),
            "sine": ("amp_deg", "freq_hz", "center_deg", "duration_s")}
    if not isinstance(tasks, list) or not tasks:
        raise UserError(f"task file {str(path)!r} must hold a non-empty JSON list of tasks")
    for i, t in enumerate(tasks):
        if not isinstance(t, dict) or t.get("profile") not in keys:
            raise UserError(f"task {i}: 'profile' must be 'quintic' or 'sine'")
        need = keys[t["profile"]]
        extra = set(t) - set(need) - {"profile"}
        if extra:
            raise UserError(f"task {i}: unknown key(s) {sorted(extra)}; allowed: {list(need)}")
        for k in need:
            v = t.get(k)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise UserError(f"task {i}: {k!r} must be a number, got {v!r}")
        if not t["duration_s"] > 0:
            raise UserError(f"task {i}: duration_s = {t['duration_s']!r} must be > 0")
        if t["profile"] == "sine" and not t["freq_hz"] > 0:
            raise UserError(f"task {i}: freq_hz = {t['freq_hz']!r} must be > 0")
    return tasks


def _plan_batch(args, p) -> int:
    """``dejax plan --batch``: the band tasks refined in one vmapped call (``--parametrization auto``: with
    the input-space planner across the straight pose and where the band fails); one HDF5 for all."""
    import time

    from .. import io, refine

    if args.method != "gradient" or args.parametrization not in ("band", "auto"):
        raise UserError("--batch plans by gradient (--method gradient) with --parametrization auto (the "
                        "default: band refinement, input space across the middle or where it fails) or band")
    tasks = _read_tasks(args.batch)
    with _user_errors():
        io.check_writable(args.out)
        ws = io.read_workspace(args.workspace, expect_params=p)
    rows = [_task_rad("quintic", t["alpha_start_deg"], t["alpha_end_deg"], t["duration_s"], 0.0)
            if t["profile"] == "quintic" else
            _task_rad("sine", t["amp_deg"], t["freq_hz"], t["duration_s"], t["center_deg"])
            for t in tasks]
    wsa = (ws["q"], ws["u"], ws["stable"])
    t0 = time.perf_counter()
    with _user_errors():
        if args.parametrization == "auto":
            results = refine.auto_batch(p, *wsa, rows, max_iter=args.max_iter, quiet=args.quiet)
        else:
            specs = refine.task_specs(p, *wsa, rows)
            cfg = refine.batch_config(rows, **refine.max_iter_override(args.max_iter))
            results = refine.band_batch(p, specs, cfg, args.quiet)
    wall = time.perf_counter() - t0
    with _user_errors():
        io.write_batch(args.out, p, results, tasks)
    if not args.quiet:
        print(SUMMARY_HEADER)
        for t, res in zip(tasks, results):
            label = (f"quintic {t['alpha_start_deg']:g} {t['alpha_end_deg']:g}" if t["profile"] == "quintic"
                     else f"sine {t['amp_deg']:g} {t['freq_hz']:g} c={t['center_deg']:g}")
            print(_summary_row(f"{label} T={t['duration_s']:g} ({res.parametrization})", res, p))
        ok = sum(refine.succeeded(x) for x in results)
        n_in = sum(x.parametrization == "input" for x in results)
        print(f"{ok}/{len(results)} feasible and tracked ({n_in} planned in input space); planned in {wall:.1f} s; "
              f"wrote {args.out}")
    return 0


def cmd_reproduce(args) -> int:
    """The paper's results on the built-in defaults, as far as they are implemented."""
    import time

    import numpy as np

    from .. import io, model, plots, workspace

    out = pathlib.Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output directory {str(out)!r}: {exc.strerror}") from None
    p = model.Params()
    grid = workspace.Grid(*REPRODUCE_GRID)
    ws_path = out / "workspace.h5"
    t0 = time.perf_counter()
    with _user_errors():
        counts = workspace.build_workspace(p, grid, ws_path, quiet=args.quiet)
    elapsed = time.perf_counter() - t0
    ws = io.read_workspace(ws_path)
    fig = out / "fig3_workspace.png"
    plots.plot_workspace(ws, fig, title=f"Fig. 3: {len(ws['q'])} feasible equilibria "
                                        f"({grid.n1}x{grid.n2}x{grid.na} grid)")
    deg = np.degrees(ws["q"][:, 2])
    st = ws["stable"]
    if not args.quiet:
        print(f"Algorithm 1 on the default {grid.n1} x {grid.n2} x {grid.na} grid ({elapsed:.1f} s):")
        print("  " + _counts_line(counts))
        print(f"  alpha spans {deg.min():.2f} .. {deg.max():.2f} deg; {int(st.sum())} stable, "
              f"{int((~st).sum())} unstable; all stable where |alpha| >= 5 deg: {bool(st[abs(deg) >= 5].all())}")
        print(f"  wrote {ws_path} and {fig}")
    # Algorithm 2 in both parametrizations, on the same cases.
    from ..control import Gains

    cases = [
        ("Fig. 4: quintic -24.27 -> +24.27 deg", "quintic", (-24.27, 24.27), 2.0, 0.0, "fig4"),
        ("Fig. 5: sine 24 deg 0.5 Hz", "sine", (24.0, 0.5), 2.0, 0.0, "fig5"),
        ("one side: quintic -24.27 -> -15 deg", "quintic", (-24.27, -15.0), 1.0, 0.0, "side_quintic"),
        ("one side: sine 5 deg 1 Hz about -15", "sine", (5.0, 1.0), 2.0, -15.0, "side_sine"),
    ]
    rows, input_results = [], {}
    for label, profile, (a, b), T, center, stem in cases:
        # The crossings (Figs. 4-5) also in input space (dejax.crossing), the one form that crosses.
        for par in ("band", "paper") + (("input",) if stem in ("fig4", "fig5") else ()):
            method = "gradient" if par == "input" else "random"
            r = _plan_task(p, ws, profile, a, b, T, center, max_iter=None if par == "input" else REPRODUCE_MAX_ITER,
                           seed=0, parametrization=par, method=method, quiet=args.quiet)
            io.write_trajectory(out / f"{stem}_{par}.h5", p, r, method, Gains().to_dict(),
                                extra={"task": {"profile": profile, "a": a, "b": b, "center_deg": center,
                                                "duration_s": T}})
            plots.plot_trajectory(r, p, out / f"{stem}_{par}.png", title=f"{label} ({par} parametrization)")
            if r.history is not None:
                plots.plot_refine_history(r.history, out / f"{stem}_{par}_loss.png",
                                          title=f"{label}: input space, Adam then Levenberg-Marquardt")
            rows.append(_summary_row(f"{label} [{par}]", r, p))
            if par == "input":
                input_results[label] = r
    if not args.quiet:
        print(f"Algorithm 2 (qx from the zero dynamics, random hump retry with max_iter={REPRODUCE_MAX_ITER}), "
              "tracked by PFL (KP=100, KD=10). 'band' plans qy and alpha along the band's exact centreline "
              "and is the one to use; 'paper' fits qy = P10(alpha) and is shown for comparison:")
        print(SUMMARY_HEADER)
        for row in rows:
            print(row)
        print("Within one side the band parametrization keeps u well inside U where the paper's qy fit "
              "does not. Planned in task space, the crossings (Figs. 4-5) leave U in both: every zero "
              "dynamics is unstable near the straight pose for all u in U (README, 'Crossing the middle'). "
              "'input' plans the DEA inputs inside U and takes q from the forward dynamics:")
        from .. import crossing

        for label, r in input_results.items():
            met, note = crossing.goal_met(r.path)
            extra = ""
            if int(r.path.task.kind) == crossing.REST_TO_REST and met:
                up = float(np.sign(float(r.path.task.q_end[2] - r.path.task.q_start[2])))
                back = float(crossing.backwards_deg(r.plan.q[:, 2], up))
                extra = f"; alpha is not monotone (it moves back {back:.2f} deg in total)"
            elif int(r.path.task.kind) == crossing.REST_TO_REST:
                extra = (f"; final error dq = {np.asarray(r.path.end_error[:3]).round(7).tolist()} (m, m, rad), "
                         f"dq/dt = {np.asarray(r.path.end_error[3:]).round(6).tolist()} against "
                         f"{list(r.path.config.end_tol_q)} and {list(r.path.config.end_tol_v)}")
            print(f"  {label}: u in U by construction, tracked to {r.tracking_max:.1e}; {note}{extra}.")
        print(f"wrote the trajectories and figures to {out}")
    return 0


REPRODUCE_MAX_ITER = 20
"""Random-retry iterations per case in ``dejax reproduce``."""

REPRODUCE_GRID = (200, 200, 400)
"""The paper's grid (design.md §3), ≈ 10 s on a 2-core laptop CPU."""


def build_parser() -> argparse.ArgumentParser:
    from ..planning import PARAMETRIZATIONS

    ap = _Parser(
        prog="dejax",
        description="Workspace and input-feasible trajectory planning for a bistable DEA soft robot.",
    )
    ap.add_argument("--version", action="version", version=f"dejax {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    w = sub.add_parser("workspace", help="Algorithm 1: every feasible equilibrium on an (l1, l2, alpha) grid",
                       description="Algorithm 1: find every feasible equilibrium on an (l1, l2, alpha) grid "
                                   "and stream it to HDF5 (design.md section 4 layout).")
    w.add_argument("--out", required=True, help="output HDF5 file")
    w.add_argument("--grid", nargs=3, type=int, default=(200, 200, 400), metavar=("N1", "N2", "NA"),
                   help="grid counts for l1, l2 and alpha (default 200 200 400)")
    w.add_argument("--stretch", nargs=2, type=float, default=(1.1, 1.7), metavar=("LO", "HI"),
                   help="range of l_i/L1 (default 1.1 1.7, the paper's)")
    w.add_argument("--alpha", nargs=2, type=float, default=(-25.0, 25.0), metavar=("LO", "HI"),
                   help="range of alpha in degrees (default -25 25)")
    w.add_argument("--params", help="JSON parameter file (default: the built-in model)")
    w.add_argument("--refine", type=int, default=0, metavar="K",
                   help="subdivide the (l1, l2) cells next to a feasible root K times")
    w.add_argument("--resume", action="store_true", help="continue OUT.partial from its last finished chunk")
    w.add_argument("--shard", type=_shard, default=(0, 1), metavar="I/N",
                   help="compute only shard I of N (cluster use; merge with workspace-merge)")
    w.add_argument("--chunk-points", type=int, default=1 << 21, help=argparse.SUPPRESS)
    w.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    w.set_defaults(func=cmd_workspace)

    m = sub.add_parser("workspace-merge", help="merge the shard files of one workspace job",
                       description="Merge shard files written by 'dejax workspace --shard I/N'.")
    m.add_argument("shards", nargs="+", help="shard files")
    m.add_argument("--out", required=True, help="merged HDF5 file")
    m.add_argument("--quiet", action="store_true")
    m.set_defaults(func=cmd_merge)

    pw = sub.add_parser("plot-workspace", help="draw the paper's Fig. 3 from a workspace file",
                        description="Draw the equilibria of a workspace file (paper Fig. 3 style).")
    pw.add_argument("path", help="workspace HDF5 file")
    pw.add_argument("--out", required=True, help="figure file (PNG, PDF, SVG ...)")
    pw.add_argument("--quiet", action="store_true")
    pw.set_defaults(func=cmd_plot_workspace)

    pp = sub.add_parser("plan", help="Algorithm 2: plan and track a task-space trajectory",
                        description="Algorithm 2: plan qy and alpha (along the band's centreline, or the "
                                    "paper's alpha with a qy fit), add a correction hump, integrate the zero "
                                    "dynamics for qx, check u in U, track with PFL. Angles in degrees, FREQ in "
                                    "Hz, T in s.")
    pp.add_argument("--workspace", required=True, help="workspace HDF5 file (from 'dejax workspace')")
    pp.add_argument("--out", required=True, help="trajectory HDF5 file; the figure goes beside it (.png)")
    prof = pp.add_mutually_exclusive_group()
    prof.add_argument("--quintic", nargs=2, type=float, metavar=("A0", "A1"), help="quintic from A0 to A1 [deg]")
    prof.add_argument("--sine", nargs=2, type=float, metavar=("AMP", "FREQ"), help="C + AMP sin(2 pi FREQ t)")
    pp.add_argument("--center", type=float, default=0.0, help="sine centre C [deg] (default 0)")
    prof.add_argument("--batch", metavar="TASKS.json",
                      help="plan many tasks: the band tasks refined in one vmapped call (JSON list; see the "
                           "README)")
    pp.add_argument("--duration", type=float, help="duration T [s] (with --quintic or --sine)")
    pp.add_argument("--method", choices=["gradient", "random"], default="gradient",
                    help="gradient (default): optax refinement of the qy correction through differentiable "
                         "closed-loop rollouts; random: the paper's random hump retry")
    pp.add_argument("--parametrization", choices=["auto"] + list(PARAMETRIZATIONS) + ["input"], default="auto",
                    help="auto (default): with --method gradient, input for a task whose alpha range holds the "
                         "straight pose (0 deg), else band, then input if the band plan is not feasible and "
                         "tracked (with --method random: band); band: qy and alpha along "
                         "the band's exact centreline, walked in qx; paper: alpha planned, qy = P10(alpha) "
                         "fitted over the equilibria; input: the DEA inputs planned inside U and q from the "
                         "forward dynamics (crosses the unstable middle; --method gradient only)")
    pp.add_argument("--max-iter", type=int, default=None,
                    help="iterations: random humps (default 50), gradient refinement steps: "
                         "Levenberg-Marquardt (default 60) or, with "
                         "--parametrization input, input-space steps: Adam, then Levenberg-Marquardt (default 300; "
                         "400 for a sine; a rest-to-rest move that fails is restarted, the last time with twice the "
                         "steps); with auto, the same number for whichever planner runs")
    pp.add_argument("--seed", type=int, default=0)
    pp.add_argument("--params", help="JSON parameter file; must match the workspace's")
    pp.add_argument("--quiet", action="store_true")
    pp.set_defaults(func=cmd_plan)

    r = sub.add_parser("reproduce", help="the paper's results on the built-in defaults",
                       description="Reproduce the paper's results on the built-in model: the workspace "
                                   "(Algorithm 1) on the 200 x 200 x 400 grid, Fig. 3, and the Fig. 4 "
                                   "and Fig. 5 planning cases with two within-side moves.")
    r.add_argument("--out", default="out", help="output directory (default ./out)")
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=cmd_reproduce)
    for module in _command_modules():
        module.register(sub)
    return ap


def _command_modules() -> list:
    """Modules that add further commands: each has ``register(subparsers)``."""
    return []


def _compilation_cache() -> str | None:
    """Keep compiled XLA programs between runs, so that a second ``dejax plan`` does not compile again.

    The folder is ``$DEJAX_CACHE_DIR`` (empty: off), else ``$XDG_CACHE_HOME/dejax/xla`` or
    ``~/.cache/dejax/xla``, with one subfolder per machine type and CPU feature set (a shared home
    on a cluster with mixed nodes must not load code built for another CPU). A cache set through
    JAX's own ``JAX_COMPILATION_CACHE_DIR`` is left as it is. Returns the folder, or None if off or
    not writable (then every run compiles, as without a cache).

    Every program is kept, however fast it compiled (``jax_persistent_cache_min_compile_time_secs``
    0, unless ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS`` is set). JAX's default of 1 s left out
    192 small programs of a band plan (operations run eagerly, small jitted helpers), which
    compiled again on every run: a second ``dejax plan --quintic -24.27 -15 --duration 0.5`` took
    29–31 s, and 20–23 s with them kept (2-core CPU; most of the rest is tracing, which no cache
    saves).
    """
    import hashlib
    import os
    import platform

    import jax

    if jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    root = os.environ.get("DEJAX_CACHE_DIR")
    if root is None:
        root = os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "dejax", "xla")
    if not root:
        return None
    try:
        flags = next((ln for ln in open("/proc/cpuinfo") if ln.startswith("flags")), "")
    except OSError:
        flags = ""
    tag = hashlib.sha1(f"{platform.machine()} {platform.processor()} {flags}".encode()).hexdigest()[:12]
    folder = os.path.join(root, f"{platform.machine()}-{tag}")
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return None
    if not os.access(folder, os.W_OK):
        return None
    jax.config.update("jax_compilation_cache_dir", folder)
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return folder


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.command is None:
        ap.print_help()
        return 0
    _compilation_cache()
    try:
        from .. import _lanes

        try:
            _lanes.env_workers()  # DEJAX_WORKERS is checked before any work starts
        except ValueError as exc:
            raise UserError(str(exc)) from None
        return args.func(args)
    except UserError as exc:
        print(f"dejax: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dejax: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
