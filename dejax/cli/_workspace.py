"""``dejax workspace``, ``dejax workspace-merge`` and ``dejax plot-workspace``."""

from __future__ import annotations

import argparse
import pathlib

from ._common import UserError, load_params_arg, user_errors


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
    from .. import io
    from .._summary import counts_line

    p = load_params_arg(args.params)
    grid = _grid(args)
    with user_errors():
        counts = io.stream_workspace(args.out, p, grid, levels=args.levels, shard=args.shard, resume=args.resume,
                                     chunk_points=args.chunk_points, quiet=args.quiet, inputs=[args.params])
    if not args.quiet:
        print(counts_line(counts))
        print(f"wrote {args.out}")
    return 0


def cmd_merge(args) -> int:
    from .. import io
    from .._summary import counts_line

    with user_errors():
        counts = io.merge_workspaces(args.shards, args.out)
    if not args.quiet:
        print(counts_line(counts))
        print(f"wrote {args.out}")
    return 0


def cmd_plot_workspace(args) -> int:
    from .. import io, plots

    with user_errors():
        fig = plots.figure_path(args.out)  # an unsupported format is refused before any work
        io.check_writable(fig, [args.path])
        ws = io.load_workspace(args.path)
    what = "feasible equilibria" if ws.complete else f"feasible equilibria (shard {ws.shard[0]}/{ws.shard[1]} only)"
    with user_errors():
        written = plots.plot_workspace(ws, fig, title=f"{pathlib.Path(args.path).name}: {len(ws)} {what}")
    if not args.quiet:
        print(f"wrote {written}")
    return 0


def register(sub) -> None:
    """Add the workspace commands to the ``dejax`` subparsers."""
    w = sub.add_parser("workspace", help="Algorithm 1: every feasible equilibrium on an (l1, l2, alpha) grid",
                       description="Algorithm 1: find every feasible equilibrium on an (l1, l2, alpha) grid "
                                   "and stream it to HDF5 (layout in docs/files.md).")
    w.add_argument("--out", required=True, help="output HDF5 file")
    w.add_argument("--grid", nargs=3, type=int, default=(200, 200, 400), metavar=("N1", "N2", "NA"),
                   help="grid counts for l1, l2 and alpha (default 200 200 400)")
    w.add_argument("--stretch", nargs=2, type=float, default=(1.1, 1.7), metavar=("LO", "HI"),
                   help="range of l_i/L1 (default 1.1 1.7, the paper's)")
    w.add_argument("--alpha", nargs=2, type=float, default=(-25.0, 25.0), metavar=("LO", "HI"),
                   help="range of alpha in degrees (default -25 25)")
    w.add_argument("--params", help="JSON parameter file (default: the built-in model)")
    w.add_argument("--levels", "--refine", dest="levels", type=int, default=0, metavar="K",
                   help="adaptive refinement: subdivide the (l1, l2) cells next to a feasible root K times")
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
    pw.add_argument("--out", required=True, help="figure file (PNG, PDF, SVG ...; no extension: PNG, "
                                                 "FILE.png)")
    pw.add_argument("--quiet", action="store_true")
    pw.set_defaults(func=cmd_plot_workspace)
