"""``dejax reproduce``: a thin caller of ``dejax.reproduce``."""

from __future__ import annotations

import pathlib

from ._common import UserError, user_errors


def cmd_reproduce(args) -> int:
    from .._reproduce import reproduce

    if str(args.out) == "":
        raise UserError("output directory '' is empty; give a folder name (default ./out)")
    if pathlib.Path(args.out).exists() and not pathlib.Path(args.out).is_dir():
        raise UserError(f"output directory {args.out!r} exists and is not a directory; give a folder name")
    if args.robustness < 0:
        raise UserError(f"--robustness {args.robustness} must be >= 0 (0 skips the robustness table)")
    with user_errors():
        report = reproduce(args.out, quiet=args.quiet, robustness_samples=args.robustness)
    if not args.quiet:
        print(report.text)
    return 0


def register(sub) -> None:
    """Add ``reproduce`` to the ``dejax`` subparsers."""
    r = sub.add_parser("reproduce", help="the paper's results on the built-in defaults",
                       description="Reproduce the paper's results on the built-in model: the workspace "
                                   "(Algorithm 1) on the 200 x 200 x 400 grid, Fig. 3, and the Fig. 4 "
                                   "and Fig. 5 planning cases with two within-side moves.")
    r.add_argument("--out", default="out", help="output directory (default ./out)")
    r.add_argument("--robustness", type=int, default=64, metavar="N",
                   help="Monte-Carlo samples per case of the robustness table, PFL against TVLQR at the "
                        "default setting (default 64; 256 for the documented targets; 0 skips it)")
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=cmd_reproduce)
