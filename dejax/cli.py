"""The ``dejax`` command line."""

from __future__ import annotations

import argparse
import sys

from . import __version__


class UserError(Exception):
    """Bad input from the user: reported in one line, exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="dejax",
        description="Workspace and input-feasible trajectory planning for a bistable DEA soft robot.",
    )
    ap.add_argument("--version", action="version", version=f"dejax {__version__}")
    ap.add_subparsers(dest="command", metavar="COMMAND")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.command is None:
        ap.print_help()
        return 0
    try:
        return args.func(args)
    except UserError as exc:
        print(f"dejax: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dejax: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
