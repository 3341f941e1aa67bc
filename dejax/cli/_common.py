"""What every ``dejax`` command shares: one-line user errors, the parser class, the parameter file."""

from __future__ import annotations

import argparse
import contextlib
import re


class UserError(Exception):
    """Bad input from the user: reported in one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``dejax CMD: error: ...``, exit 2); ``--help`` shows usage.

    A value that starts with ``-`` and a digit, a point, ``inf`` or ``nan`` (``-1/4``, ``-inf``,
    ``-1e5``) is read as a value, not an option, so that its own check can name it.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def load_params_arg(path):
    """The ``--params`` file as ``Params`` (the defaults when None); a bad file is a ``UserError``."""
    from .. import model

    if path is None:
        return model.Params()
    try:
        return model.load_params(path)
    except model.ParamsError as exc:
        raise UserError(str(exc)) from None


@contextlib.contextmanager
def user_errors():
    """Turn the library's validation errors into one-line user errors."""
    from .. import io, model, planning, workspace

    try:
        yield
    except (io.FileError, model.ParamsError, workspace.WorkspaceError, planning.PlanningError) as exc:
        raise UserError(str(exc)) from None
