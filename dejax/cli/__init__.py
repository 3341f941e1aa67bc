"""The ``dejax`` command line: thin callers of the Python API.

Each command module has ``register(subparsers)``; bad input raises ``UserError``,
which ``main`` prints as one line with exit code 2.
"""

from __future__ import annotations

import argparse
import atexit
import os
import sys

from .. import __version__
from ._common import UserError, _Parser


def _command_modules() -> list:
    """Modules that add commands: each has ``register(subparsers)``."""
    from . import _identify, _plan, _reproduce, _robustness, _workspace

    return [_workspace, _plan, _reproduce, _identify, _robustness]


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="dejax",
        description="Workspace and input-feasible trajectory planning for a bistable DEA soft robot.",
    )
    ap.add_argument("--version", action="version", version=f"dejax {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for module in _command_modules():
        module.register(sub)
    return ap


def _library_errors() -> tuple:
    """The library's validation errors (each a ``ValueError``), reported like ``UserError``."""
    from .. import io, model, planning, workspace

    return (io.FileError, model.ParamsError, workspace.WorkspaceError, planning.PlanningError)


def main(argv: list[str] | None = None) -> int:
    """Run one ``dejax`` command; returns its exit code (0, 2 for bad input, 130 when interrupted, 141
    when its standard output was closed by the reader).

    Bad input (``UserError`` and the library's validation errors) is printed as one line on stderr,
    with no traceback; no command leaves a file under the requested output name when it fails.
    """
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.command is None:
        ap.print_help()
        return 0
    from .._cache import enable_cache

    enable_cache()
    try:
        from .._optimise import lanes

        try:
            lanes.env_workers()  # DEJAX_WORKERS is checked before any work starts
        except ValueError as exc:
            raise UserError(str(exc)) from None
        return args.func(args)
    except UserError as exc:
        print(f"dejax: error: {exc}", file=sys.stderr)
        return 2
    except _library_errors() as exc:  # a validation error that a command did not wrap: still one line
        print(f"dejax: error: {exc}", file=sys.stderr)
        return 2
    except MemoryError:
        print("dejax: error: out of memory; make the grid, the task or the batch smaller", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dejax: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # stdout closed by its reader (``dejax ... | head -0``): the files are written
        return 141


def run() -> None:
    """The ``dejax`` console script (and ``python -m dejax``): ``main`` on ``sys.argv``, then exit with its code.

    Once the command has returned, its files are written and closed. The process then waits for
    the worker pool's running calls (``dejax._optimise.lanes.shutdown``: after Ctrl-C or an error
    some may still run), runs the exit handlers (``atexit``: JAX's clean-up, logging, h5py),
    flushes the standard streams and ends with ``os._exit``, skipping the interpreter's teardown
    of every loaded module and compiled program, which writes nothing. A standard output closed
    by its reader ends with exit code 141 (the summary is lost, the files are written). An
    exception that ``main`` does not handle ends the process the normal way, with its traceback.
    """
    rc = main()
    from .._optimise import lanes

    busy = lanes.running()
    if busy:  # after Ctrl-C or an error: calls on worker threads cannot be interrupted
        try:
            print(f"dejax: waiting for {busy} running calculation{'s' if busy > 1 else ''} to finish",
                  file=sys.stderr, flush=True)
        except (OSError, ValueError):
            pass
    lanes.shutdown()
    atexit._run_exitfuncs()
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        rc = rc or 141
    except (OSError, ValueError):  # a stream closed otherwise: nothing more can be written to it
        pass
    try:
        sys.stderr.flush()
    except (OSError, ValueError):
        pass
    os._exit(int(rc))


__all__ = ["UserError", "build_parser", "main", "run"]

if __name__ == "__main__":
    run()
