"""Files: atomic writes under a temporary name, the header every dejax file carries, parameters in files."""

from __future__ import annotations

import datetime as _dt
import json
import os
import pathlib
from typing import Any, Callable

import h5py
import numpy as np

from .. import __version__
from ..model import Params, ParamsError, params_from_dict


class FileError(Exception):
    """A file that cannot be read, written or used as requested."""


def partial_path(path: str | os.PathLike) -> pathlib.Path:
    """The temporary name a file is written under before it is complete."""
    path = pathlib.Path(path)
    return path.with_name(path.name + ".partial")


def check_writable(path: str | os.PathLike) -> pathlib.Path:
    """Fail early, with a clear message, if ``path`` cannot be created."""
    path = pathlib.Path(path)
    parent = path.parent if str(path.parent) else pathlib.Path(".")
    if path.is_dir():
        raise FileError(f"output path {str(path)!r} is a directory; give a file name")
    if not parent.is_dir():
        raise FileError(f"output directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK):
        raise FileError(f"output directory {str(parent)!r} is not writable")
    return path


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


def atomic_h5(path: str | os.PathLike, write: Callable[[h5py.File], None]) -> None:
    """Write an HDF5 file under NAME.partial with ``write(f)``, then rename it; nothing left on failure."""
    path = check_writable(path)
    tmp = partial_path(path)
    try:
        with h5py.File(tmp, "w") as f:
            write(f)
        finalize(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
