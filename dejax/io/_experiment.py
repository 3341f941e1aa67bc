"""Experiment files: the measured record ``(t, voltage, q)`` as CSV or HDF5.

CSV: a header line naming the columns ``t,v1,v2,qx,qy,alpha`` (s, V, V, m, m, rad; any order;
other columns are ignored), then one sample per line. Blank lines and lines starting with ``#``
are skipped. HDF5: datasets ``/t`` (N,), ``/voltage`` (N, 2) and ``/q`` (N, 3) in the same units.
The samples may be unevenly spaced; ``dejax.identify.make_experiment`` validates the values.
"""

from __future__ import annotations

import csv
import os
import pathlib

import h5py
import numpy as np

from ..identify import Experiment, IdentificationError, make_experiment
from ._files import finalize, partial_path

CSV_COLUMNS = ("t", "v1", "v2", "qx", "qy", "alpha")
"""The columns an experiment CSV must have."""

HDF5_SUFFIXES = (".h5", ".hdf5", ".hdf")


class DataFileError(IdentificationError):
    """An experiment file that cannot be read or lacks what a record needs."""


def read_experiment(path: str | os.PathLike, *, v_max: float | None = None) -> Experiment:
    """Read and validate an experiment file (CSV or HDF5, told apart by content).

    Args:
        path: the file.
        v_max: the largest allowed voltage [V] (None: no upper bound checked here).

    Returns:
        The validated ``Experiment``.

    Raises:
        DataFileError: an unreadable file, a missing column or dataset, a non-numeric entry.
        IdentificationError: values ``make_experiment`` rejects (NaN, non-increasing t, voltages
            outside ``[0, v_max]``, wrong shapes).
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise DataFileError(f"data file {str(path)!r} does not exist or is not a file")
    try:
        is_h5 = h5py.is_hdf5(path)
    except OSError as exc:
        raise DataFileError(f"cannot read data file {str(path)!r}: {exc}") from None
    t, v, q = _read_hdf5(path) if is_h5 else _read_csv(path)
    return make_experiment(t, v, q, v_max=v_max, source=f"data file {str(path)!r}")


def _read_hdf5(path):
    try:
        with h5py.File(path, "r") as f:
            out = []
            for name in ("t", "voltage", "q"):
                if name not in f or not isinstance(f[name], h5py.Dataset):
                    raise DataFileError(f"data file {str(path)!r} has no dataset /{name}; "
                                        "/t (N,), /voltage (N, 2) and /q (N, 3) are required")
                out.append(np.asarray(f[name][()], dtype=np.float64))
            return out
    except (OSError, TypeError, ValueError) as exc:
        if isinstance(exc, DataFileError):
            raise
        raise DataFileError(f"cannot read data file {str(path)!r}: {exc}") from None


def _read_csv(path):
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise DataFileError(f"cannot read data file {str(path)!r}: {exc}") from None
    rows = [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows:
        raise DataFileError(f"data file {str(path)!r} is empty; a header {','.join(CSV_COLUMNS)} is required")
    header = [h.strip() for h in next(csv.reader([rows[0][1]]))]
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        raise DataFileError(f"data file {str(path)!r} lacks column(s) {', '.join(missing)}; "
                            f"the header must name {','.join(CSV_COLUMNS)}")
    cols = [header.index(c) for c in CSV_COLUMNS]
    data = np.empty((len(rows) - 1, len(CSV_COLUMNS)))
    for k, (lineno, fields) in enumerate(zip((r[0] for r in rows[1:]), csv.reader(r[1] for r in rows[1:]))):
        if len(fields) != len(header):
            raise DataFileError(f"data file {str(path)!r} line {lineno}: {len(fields)} fields; "
                                f"the header has {len(header)}")
        for j, c in enumerate(cols):
            try:
                data[k, j] = float(fields[c])
            except ValueError:
                raise DataFileError(f"data file {str(path)!r} line {lineno}: {CSV_COLUMNS[j]} = {fields[c]!r} "
                                    "is not a number") from None
    return data[:, 0], data[:, 1:3], data[:, 3:6]


def write_experiment(path: str | os.PathLike, experiment: Experiment) -> None:
    """Write a record as CSV (``.csv``) or HDF5 (``.h5``, ``.hdf5``, ``.hdf``), atomically.

    Raises:
        DataFileError: another suffix, or the file cannot be written.
    """
    path = pathlib.Path(path)
    tmp = partial_path(path)
    t, v, q = (np.asarray(a, dtype=np.float64) for a in experiment)
    suffix = path.suffix.lower()
    try:
        if suffix == ".csv":
            rows = np.column_stack([t, v, q])
            with open(tmp, "w", newline="") as f:
                f.write(",".join(CSV_COLUMNS) + "\n")
                f.writelines(",".join(repr(float(x)) for x in row) + "\n" for row in rows)
        elif suffix in HDF5_SUFFIXES:
            with h5py.File(tmp, "w") as f:
                f["t"], f["voltage"], f["q"] = t, v, q
                f["t"].attrs["units"], f["voltage"].attrs["units"] = "s", "V"
                f["q"].attrs["units"] = "m, m, rad"
        else:
            raise DataFileError(f"experiment file {str(path)!r}: suffix {path.suffix!r}; "
                                f".csv or one of {', '.join(HDF5_SUFFIXES)} is required")
        finalize(path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise DataFileError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from None
