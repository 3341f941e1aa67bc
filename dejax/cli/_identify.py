"""``dejax identify``: fit model parameters to a measured experiment (the paper's Fig. 2)."""

from __future__ import annotations

import math
import os
import pathlib

from ._common import UserError, load_params_arg

DESCRIPTION = (
    "Identify model parameters from an experiment: the measured voltages drive the model (held between "
    "samples) from the measured initial state, and Levenberg-Marquardt fits the simulated to the measured "
    "q(t) over the log of the named parameters. DATA is CSV with the header t,v1,v2,qx,qy,alpha "
    "(s, V, V, m, m, rad) or HDF5 with /t (N,), /voltage (N, 2), /q (N, 3); samples may be unevenly spaced "
    "(each interval is integrated with RK4 substeps <= --dt-max). Writes the fitted parameter file (OUT, "
    "readable by --params) and, with --report, an HDF5 report (FIT per output, standard errors, "
    "correlations, residuals, the parameter distribution) with a figure beside it (REPORT.png). "
    "Ctrl-C stops with the best fit so far, writes it marked as interrupted, and exits 130."
)


def register(subparsers) -> None:
    """Add the ``identify`` command to the ``dejax`` parser."""
    from ..identify import INITIAL_STATES, fittable_names
    from ..simulate import DEFAULT_DT

    s = subparsers.add_parser("identify", help="fit model parameters to a measured experiment (Fig. 2)",
                              description=DESCRIPTION)
    s.add_argument("data", metavar="DATA", help="experiment file (CSV or HDF5)")
    s.add_argument("--fit", nargs="+", required=True, metavar="NAME",
                   help="parameters to fit, e.g. E_beam C10 c_DE d_x d_y d_alpha (any of: "
                        + ", ".join(fittable_names()) + ")")
    s.add_argument("--params", metavar="START.json", help="starting model (default: the built-in model)")
    s.add_argument("--out", required=True, metavar="FIT.json", help="fitted parameter file")
    s.add_argument("--report", metavar="R.h5", help="identification report (HDF5); the figure goes beside it (.png)")
    s.add_argument("--noise", nargs=3, type=float, metavar=("SX", "SY", "SALPHA"),
                   help="sensor noise [m, m, rad] to scale the residuals (default: each output's std)")
    s.add_argument("--initial-state", choices=INITIAL_STATES, default="equilibrium",
                   help="equilibrium (default): at rest at the model's equilibrium nearest the first sample; "
                        "rest: at rest at the first sample; difference: first sample, velocity by difference")
    s.add_argument("--max-iter", type=int, default=50, help="most Levenberg-Marquardt steps (default 50)")
    s.add_argument("--dt-max", type=float, default=DEFAULT_DT,
                   help=f"largest RK4 substep [s] (default {DEFAULT_DT:g})")
    s.add_argument("--quiet", action="store_true", help="no progress or summary")
    s.set_defaults(func=cmd_identify)


def _writable(path: str, what: str) -> pathlib.Path:
    p = pathlib.Path(path)
    parent = p.parent if str(p.parent) else pathlib.Path(".")
    if p.is_dir():
        raise UserError(f"{what} {path!r} is a directory; give a file name")
    if not parent.is_dir():
        raise UserError(f"{what} directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK):
        raise UserError(f"{what} directory {str(parent)!r} is not writable")
    return p


def cmd_identify(args) -> int:
    from .. import identify
    from ..io._experiment import read_experiment
    from ..io._identify import ReportFileError, write_fit_params, write_report
    from ..plots._identify import plot_identification

    if args.max_iter < 0:
        raise UserError(f"--max-iter {args.max_iter} must be >= 0")
    if not (math.isfinite(args.dt_max) and args.dt_max > 0):
        raise UserError(f"--dt-max {args.dt_max!r} must be > 0 s")
    out = _writable(args.out, "output")
    report = _writable(args.report, "report") if args.report else None
    figure = report.with_suffix(".png") if report else None
    data = pathlib.Path(args.data).resolve()
    targets = [x for x in (out, report, figure) if x is not None]
    if data in [x.resolve() for x in targets]:
        raise UserError(f"output {args.data!r} is the data file; give another name")
    if report is not None and out.resolve() in (report.resolve(), figure.resolve()):
        raise UserError(f"--out {args.out!r} and --report {args.report!r} must differ")
    p = load_params_arg(args.params)
    try:
        exp = read_experiment(args.data, v_max=float(p.v_max))
        result = identify.identify(exp, fit=args.fit, params=p, noise_q=args.noise,
                                   initial_state=args.initial_state, dt_max=args.dt_max,
                                   config=identify.LMConfig(max_iter=args.max_iter), quiet=args.quiet)
    except ValueError as exc:  # IdentificationError, DataFileError, ParamsError
        raise UserError(str(exc)) from None
    written = []
    try:
        written.append((write_fit_params(out, result.params, final=False), out))
        if report is not None:
            written.append((plot_identification(exp.t, exp.q, result.q, figure, voltage=exp.voltage,
                                                fit_percent=result.fit_percent,
                                                title=f"{pathlib.Path(args.data).name}: measured and simulated q(t)"
                                                      + (" (interrupted)" if result.interrupted else ""),
                                                final=False), figure))
            written.append((write_report(report, result, exp, final=False, data=str(args.data),
                                         initial_state=args.initial_state, figure=figure.name,
                                         fit=list(result.names)), report))
    except (ReportFileError, OSError, ValueError) as exc:
        for tmp, _ in written:
            tmp.unlink(missing_ok=True)
        raise UserError(str(exc)) from None
    for tmp, final in written:
        os.replace(tmp, final)
    if not args.quiet:
        print(identify.summary(result))
        print("wrote " + ", ".join(str(final) for _, final in written)
              + (" (interrupted: best fit so far)" if result.interrupted else ""))
    return 130 if result.interrupted else 0
