"""``dejax plan``: one task, or a batch file of tasks."""

from __future__ import annotations

import json
import pathlib
import time

from ._common import UserError, load_params_arg, user_errors


def _read_tasks(path) -> list:
    """The tasks of a ``--batch`` file (a JSON list of batch entries, ``docs/files.md``)."""
    from .. import planning
    from ..io._files import check_readable

    with user_errors():
        check_readable(path, "task file")
    try:
        raw = json.loads(pathlib.Path(path).read_text())
    except OSError as exc:
        raise UserError(f"cannot read task file {str(path)!r}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"task file {str(path)!r} is not valid JSON: {exc}") from None
    except UnicodeDecodeError:
        raise UserError(f"task file {str(path)!r} is not a text (JSON) file") from None
    except (ValueError, RecursionError) as exc:  # an integer beyond Python's digit limit, deep nesting
        raise UserError(f"task file {str(path)!r} cannot be read as tasks ({type(exc).__name__})") from None
    if not isinstance(raw, list) or not raw:
        raise UserError(f"task file {str(path)!r} must hold a non-empty JSON list of tasks")
    tasks = []
    for i, t in enumerate(raw):
        try:
            tasks.append(planning.task_from_dict(t))
        except planning.PlanningError as exc:
            raise UserError(f"task {i}: {exc}") from None
    return tasks


def _auto_reason(r) -> str:
    """Why ``--parametrization auto`` kept the planner it did."""
    from .. import planning

    if r.planner == "input":
        crossed = planning.crosses_straight_pose(*(r.task.arguments()[i] for i in (0, 1, 2, 4)))
        return " (the alpha range holds the straight pose)" if crossed else " (the band refinement did not succeed)"
    return "" if r.success else " (the input-space planner did not succeed either)"


def _outputs(args) -> list:
    """The files ``dejax plan`` writes: the trajectory, and for one task its figures (checked up front)."""
    from ..io._files import check_writable, same_file

    inputs = [args.workspace, args.params, args.batch]
    with user_errors():
        out = check_writable(args.out, inputs)
        outs = [out]
        if args.batch is None:
            outs += [out.with_suffix(".png"), out.with_name(out.stem + "_loss.png")]
            for extra in outs[1:]:
                if same_file(extra, out):
                    raise UserError(f"--out {str(out)!r} is also the name of its figure; give the trajectory "
                                    "file another extension (e.g. .h5)")
                check_writable(extra, inputs)
    return outs


def _load_whole_workspace(path, p):
    """The ``--workspace`` file as a whole workspace: a shard or an unfinished run is refused."""
    from .. import io

    with user_errors():
        ws = io.load_workspace(path, params=p)
    if not ws.complete:
        i, n = ws.shard
        raise UserError(f"workspace file {str(path)!r} is shard {i}/{n} of a cluster job, not a whole workspace; "
                        f"merge all {n} shards first: dejax workspace-merge SHARD_0.h5 ... SHARD_{n - 1}.h5 --out W.h5")
    return ws


def cmd_plan(args) -> int:
    from .. import planning, plots
    from .._limits import check_max_iter, check_seed
    from .._summary import SUMMARY_HEADER, summary_row

    p = load_params_arg(args.params)
    with user_errors():
        check_max_iter(args.max_iter, planning.PlanningError)
        check_seed(args.seed, planning.PlanningError)
    if args.batch is not None:
        return _plan_batch(args, p)
    if args.quintic is None and args.sine is None:
        raise UserError("one of --quintic, --sine or --batch is required")
    if args.duration is None:
        raise UserError("--duration is required with --quintic or --sine")
    with user_errors():
        task = (planning.Quintic(*args.quintic, args.duration) if args.quintic is not None
                else planning.Sine(*args.sine, args.duration, center=args.center))
    out, fig, loss_fig = _outputs(args)
    ws = _load_whole_workspace(args.workspace, p)
    with user_errors():
        r = planning.plan_task(p, ws, task, method=args.method, parametrization=args.parametrization,
                          max_iter=args.max_iter, seed=args.seed, quiet=args.quiet)
    schedule = _gain_schedule(args, p, r)
    with user_errors():
        r.save(out, controller=schedule)
    title = f"{task.label} ({r.planner}, {args.method}): success {r.success}"
    plots.plot_trajectory(r.details, p, fig, title=title)
    if plots.plot_plan_loss(r, loss_fig, title=f"gradient refinement: {task.label}") is not None:
        wrote = f"{args.out}, {fig} and {loss_fig}"
    else:
        wrote = f"{args.out} and {fig}"
    if not args.quiet:
        if args.parametrization == "auto" and args.method == "gradient":
            print(f"planner (auto): {r.planner}{_auto_reason(r)}")
        print(SUMMARY_HEADER)
        print(summary_row(task.label, r))
        print(f"goal: {r.goal}")
        if schedule is not None:
            print(f"controller: TVLQR gain schedule at {schedule.rate_hz:g} Hz, {len(schedule.t)} steps, in /controller")
        print(f"wrote {wrote}" + ("" if r.history is None or r.stepped else
                                  " (no gradient steps were needed: no loss figure)"))
    return 0


def _gain_schedule(args, p, r):
    """``--controller tvlqr``: the TVLQR gain schedule about the plan at ``--rate`` (None for pfl)."""
    if args.controller != "tvlqr":
        if args.rate is not None:
            raise UserError("--rate sets the TVLQR controller's rate; use it with --controller tvlqr")
        return None
    from .. import control, robustness

    pl = r.plan
    try:
        return robustness.design_for_task(p, control.PlanSamples(pl.t, pl.q, pl.qd, pl.qdd, pl.u), r.task_record(),
                                          rate_hz=1000.0 if args.rate is None else args.rate)
    except ValueError as exc:  # control.RateError and the setting's checks: one line, exit 2
        raise UserError(str(exc)) from None


def _plan_batch(args, p) -> int:
    """``dejax plan --batch``: the band tasks refined in one vmapped call, crossings in input space."""
    from .. import io, planning
    from .._summary import SUMMARY_HEADER, summary_row

    if args.method != "gradient" or args.parametrization not in ("band", "auto"):
        raise UserError("--batch plans by gradient (--method gradient) with --parametrization auto (the "
                        "default: band refinement, input space across the middle or where it fails) or band")
    tasks = _read_tasks(args.batch)
    _outputs(args)
    ws = _load_whole_workspace(args.workspace, p)
    t0 = time.perf_counter()
    with user_errors():
        results = planning.plan_batch(p, ws, tasks, parametrization=args.parametrization, max_iter=args.max_iter,
                                      quiet=args.quiet)
    wall = time.perf_counter() - t0
    with user_errors():
        io.write_batch(args.out, p, [r.details for r in results], [t.to_dict() for t in tasks],
                       [r.success for r in results], goals=[r.goal for r in results], inputs=[args.workspace, args.params, args.batch])
    if not args.quiet:
        print(SUMMARY_HEADER)
        for r in results:
            print(summary_row(f"{r.task.label} ({r.planner})", r))
            if not r.success:
                print(f"    goal: {r.goal}")
        ok = sum(r.success for r in results)
        n_in = sum(r.planner == "input" for r in results)
        print(f"{ok}/{len(results)} succeeded ({n_in} of the results kept are input-space plans); planned in "
              f"{wall:.1f} s; "
              f"wrote {args.out}")
    return 0


def register(sub) -> None:
    """Add ``plan`` to the ``dejax`` subparsers."""
    from ..planning import PLANNERS

    pp = sub.add_parser("plan", help="Algorithm 2: plan and track a trajectory",
                        description="Algorithm 2: plan a task inside U and track it with PFL. Angles in "
                                    "degrees, FREQ in Hz, T in s. See docs/algorithms.md for the planners.")
    pp.add_argument("--workspace", required=True, help="workspace HDF5 file (from 'dejax workspace')")
    pp.add_argument("--out", required=True, help="trajectory HDF5 file; the figure goes beside it (.png)")
    prof = pp.add_mutually_exclusive_group()
    prof.add_argument("--quintic", nargs=2, type=float, metavar=("A0", "A1"),
                      help="rest-to-rest move from alpha A0 to A1 [deg]")
    prof.add_argument("--sine", nargs=2, type=float, metavar=("AMP", "FREQ"), help="C + AMP sin(2 pi FREQ t)")
    pp.add_argument("--center", type=float, default=0.0, help="sine centre C [deg] (default 0)")
    prof.add_argument("--batch", metavar="TASKS.json",
                      help="plan many tasks: the band tasks refined in one vmapped call (docs/files.md)")
    pp.add_argument("--duration", type=float, help="duration T [s] (with --quintic or --sine)")
    pp.add_argument("--method", choices=["gradient", "random"], default="gradient",
                    help="gradient (default): refinement through differentiable closed-loop rollouts; "
                         "random: the paper's random hump retry")
    pp.add_argument("--parametrization", choices=list(PLANNERS), default="auto",
                    help="auto (default): input space for a task whose alpha range holds the straight pose, "
                         "else band, then input if the band plan does not succeed (with --method random: band); "
                         "band: qy and alpha along the band's centreline; paper: alpha planned, qy = P10(alpha); "
                         "input: the DEA inputs planned inside U (--method gradient only)")
    pp.add_argument("--max-iter", type=int, default=None,
                    help="iterations of the planner that runs (default: random retry 50, band refinement 60, "
                         "input space 300, 400 for a sine); an input-space move that fails is restarted twice, "
                         "with N/2 and 2N more steps")
    pp.add_argument("--seed", type=int, default=0, help="the random retry's seed")
    pp.add_argument("--controller", choices=["pfl", "tvlqr"], default="pfl",
                    help="pfl (default): the paper's controller tracks the plan; tvlqr: also export a "
                         "time-varying LQR gain schedule about the plan in /controller (docs/execution.md)")
    pp.add_argument("--rate", type=float, default=None, metavar="HZ",
                    help="the TVLQR controller's rate (default 1000 Hz; must divide the plan's 10 kHz samples)")
    pp.add_argument("--params", help="JSON parameter file; must match the workspace's")
    pp.add_argument("--quiet", action="store_true")
    pp.set_defaults(func=cmd_plan)
