"""Files: atomic writes under a temporary name, the header every dejax file carries, parameters in files."""

from __future__ import annotations

import datetime as _dt
import fcntl
import json
import os
import pathlib
import stat
from typing import Any, Callable

import h5py
import numpy as np

from .. import __version__
from ..model import Params, ParamsError, params_from_dict


class FileError(ValueError):
    """A file that cannot be read, written or used as requested (one line naming the file)."""


def partial_path(path: str | os.PathLike) -> pathlib.Path:
    """The temporary name a file is written under before it is complete."""
    path = pathlib.Path(path)
    return path.with_name(path.name + ".partial")


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Whether two paths name one file: the same inode when both exist, else the same resolved path."""
    try:
        sa, sb = os.stat(a), os.stat(b)
        return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)
    except OSError:
        pass
    try:
        return pathlib.Path(a).resolve() == pathlib.Path(b).resolve()
    except (OSError, RuntimeError):
        return False


def _not_regular(path: pathlib.Path) -> bool:
    """An existing path that is not a regular file (a directory, device, pipe or socket)."""
    try:
        return not stat.S_ISREG(os.stat(path).st_mode)
    except OSError:
        return False  # missing (or a dangling link, which a rename replaces)


def check_writable(path: str | os.PathLike, inputs=()) -> pathlib.Path:
    """Fail early, with a one-line ``FileError``, if ``path`` cannot be written as a new output.

    Refused: an empty name; a directory, device, pipe or socket (at ``path`` or at its partial
    name); a path that is, or whose partial name is, one of ``inputs`` (compared by inode and by
    resolved path), so that no command overwrites what it reads; a missing or read-only folder.

    Args:
        path: the output file.
        inputs: the files the command reads (None entries are skipped).

    Returns:
        ``path`` as a ``pathlib.Path``.
    """
    if str(path) == "":
        raise FileError("output path '' is empty; give a file name")
    path = pathlib.Path(path)
    parent = path.parent if str(path.parent) else pathlib.Path(".")
    tmp = partial_path(path)
    if path.is_dir():
        raise FileError(f"output path {str(path)!r} is a directory; give a file name")
    for p in (path, tmp):
        if _not_regular(p):
            raise FileError(f"output path {str(p)!r} exists and is not a regular file (a device, pipe or "
                            "socket?); give another file name")
    for source in inputs:
        if source is None or str(source) == "":
            continue
        for p, what in ((path, "output path"), (tmp, "the output's partial file")):
            if same_file(p, source):
                raise FileError(f"{what} {str(p)!r} is the input file {str(source)!r} of this command; write "
                                "to another file (no command overwrites its input)")
    if not parent.is_dir():
        raise FileError(f"output directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK):
        raise FileError(f"output directory {str(parent)!r} is not writable")
    return path


def check_readable(path: str | os.PathLike, what: str = "input file") -> pathlib.Path:
    """Raise ``FileError`` unless ``path`` is an existing regular file (never blocks on a pipe)."""
    if str(path) == "":
        raise FileError(f"{what} name '' is empty; give a file name")
    path = pathlib.Path(path)
    if path.is_dir():
        raise FileError(f"{what} {str(path)!r} is a directory, not a file")
    if not path.exists():
        raise FileError(f"{what} {str(path)!r} does not exist")
    if _not_regular(path):
        raise FileError(f"{what} {str(path)!r} is not a regular file (a device, pipe or socket?)")
    return path


def check_unlocked(tmp: str | os.PathLike, out: str | os.PathLike) -> None:
    """Raise ``FileError`` if the partial file ``tmp`` is locked, i.e. being written by a running job.

    HDF5 truncates a file opened for writing before it finds the lock, so this is checked first.
    """
    try:
        fd = os.open(tmp, os.O_RDONLY)
    except OSError:
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        raise FileError(f"partial file {str(tmp)!r} is locked: another job is writing {str(out)!r} now; wait "
                        "for it to finish or choose another output") from None
    finally:
        os.close(fd)


def open_partial(path: str | os.PathLike, mode: str = "w") -> h5py.File:
    """Open ``path``'s partial file for writing (``mode`` ``w``, or ``a`` to resume) after ``check_unlocked``.

    Raises:
        FileError: the partial file is locked by a running job, or cannot be created.
    """
    tmp = partial_path(path)
    check_unlocked(tmp, path)
    try:
        return h5py.File(tmp, mode)
    except BlockingIOError:
        raise FileError(f"partial file {str(tmp)!r} is locked: another job is writing {str(path)!r} now; wait "
                        "for it to finish or choose another output") from None
    except OSError as exc:
        raise FileError(f"cannot create {str(tmp)!r} ({exc})") from None


def finalize(path: str | os.PathLike) -> None:
    """Atomically move the completed partial file to its requested name."""
    os.replace(partial_path(path), path)


def now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def write_header(f: h5py.File, params: Params, **attrs: Any) -> None:
    """Root attributes shared by every dejax file."""
    f.attrs["params"] = params.to_json()
    f.attrs["dejax_version"] = __version__
    f.attrs["created"] = now_iso()
    for key, value in attrs.items():
        f.attrs[key] = value if isinstance(value, (str, bool, int, float, np.bool_)) else json.dumps(value)


def params_of_json(text: str, what: str = "file") -> Params:
    """``Params`` from the JSON stored in a file's ``params`` attribute."""
    try:
        return params_from_dict(json.loads(text), source=f"{what} attribute 'params'")
    except (TypeError, json.JSONDecodeError, ParamsError) as exc:
        raise FileError(f"{what} has no valid 'params' attribute ({exc})") from None


def params_of(f: h5py.File, what: str) -> Params:
    return params_of_json(f.attrs.get("params"), what)


def json_finite(d: dict) -> str:
    """JSON with non-finite numbers written as null (strict JSON has no inf/NaN)."""
    return json.dumps({k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()})


def atomic_h5(path: str | os.PathLike, write: Callable[[h5py.File], None], inputs=()) -> None:
    """Write an HDF5 file under NAME.partial with ``write(f)``, then rename it; nothing left on failure.

    ``inputs``: the files the caller read, which ``path`` must not be (``check_writable``).
    """
    path = check_writable(path, inputs)
    tmp = partial_path(path)
    f = open_partial(path)
    try:
        with f:
            write(f)
        finalize(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
