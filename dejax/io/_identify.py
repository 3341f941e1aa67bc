"""Identification reports (HDF5) and fitted parameter files.

Report layout (every array float64 unless noted):

* root attributes: ``fit_percent`` f64[3] (qx, qy, α) [%], ``residual_rms`` f64[3] [m, m, rad],
  ``noise_estimate`` f64[3], ``names`` (JSON list), ``unidentifiable`` (JSON list of messages),
  ``iterations``, ``evaluations``, ``converged``, ``interrupted``, ``message``, ``params`` (the
  fitted model, JSON), ``start_params`` (JSON), ``dejax_version``, ``created``, and whatever
  the writer adds (e.g. ``data``, ``initial_state``, ``figure``).
* ``/parameters/``: ``values``, ``start_values``, ``std_errors``, ``rel_std_errors`` f64[k],
  ``identified`` bool[k]; ``/correlation`` f64[k, k]; ``/cost_history``.
* ``/distribution/``: ``mean_log`` f64[k], ``cov_log`` f64[k, k], attributes ``names`` and
  ``nominal`` (JSON) — the ``ParameterDistribution``.
* ``/data/``: ``t`` f64[N], ``voltage`` f64[N, 2], ``q_measured``, ``q_simulated`` and
  ``residual`` (measured − simulated) f64[N, 3].

Files are written as ``NAME.partial`` and renamed when complete.
"""

from __future__ import annotations

import json
import os
import pathlib
from typing import Any

import h5py
import numpy as np

from ..identify import Experiment, IdentificationResult, ParameterDistribution
from ..model import Params, ParamsError, params_from_dict, save_params
from ._files import finalize, partial_path, write_header


class ReportFileError(ValueError):
    """An identification report that cannot be read or written."""


def _write_partial(path: pathlib.Path, write, final: bool, what: str) -> pathlib.Path:
    """``write(NAME.partial)``, then rename it to ``NAME`` if ``final``; nothing is left on failure.

    Returns:
        The path written (``NAME``, or ``NAME.partial`` with ``final=False``).

    Raises:
        ReportFileError: the file cannot be written.
    """
    tmp = partial_path(path)
    try:
        write(tmp)
        if final:
            finalize(path)
            return path
        return tmp
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ReportFileError(f"cannot write {what} {str(path)!r}: {exc.strerror or exc}") from None


def write_report(path: str | os.PathLike, result: IdentificationResult, experiment: Experiment, *,
                 final: bool = True, **attrs: Any) -> pathlib.Path:
    """Write an identification report (the layout of this module's docstring).

    Args:
        path: the report file (HDF5).
        result: the identification.
        experiment: the record it was identified from.
        final: rename ``NAME.partial`` to ``NAME`` at the end; False leaves the partial file for
            the caller to rename with others.
        **attrs: extra root attributes (strings, numbers, or JSON-serialisable values).

    Returns:
        The path written (``NAME`` or ``NAME.partial``).

    Raises:
        ReportFileError: the file cannot be written.
    """
    def write(tmp):
        with h5py.File(tmp, "w") as f:
            a = f.attrs
            a["fit_percent"] = np.asarray(result.fit_percent, dtype=np.float64)
            a["residual_rms"] = np.asarray(result.residual_rms, dtype=np.float64)
            a["noise_estimate"] = np.asarray(result.noise_estimate, dtype=np.float64)
            a["names"] = json.dumps(list(result.names))
            a["unidentifiable"] = json.dumps(list(result.unidentifiable))
            a["iterations"], a["evaluations"] = int(result.iterations), int(result.evaluations)
            a["converged"], a["interrupted"] = bool(result.converged), bool(result.interrupted)
            a["message"] = result.message
            write_header(f, result.params)
            a["start_params"] = result.start_params.to_json()
            for key, value in attrs.items():
                a[key] = value if isinstance(value, (str, bool, int, float)) else json.dumps(value)
            g = f.create_group("parameters")
            for name in ("values", "start_values", "std_errors", "rel_std_errors"):
                g[name] = np.asarray(getattr(result, name), dtype=np.float64)
            g["identified"] = np.asarray(result.identified, dtype=bool)
            g.attrs["names"] = json.dumps(list(result.names))
            f["correlation"] = np.asarray(result.correlation, dtype=np.float64)
            f["cost_history"] = np.asarray(result.cost_history, dtype=np.float64)
            d = f.create_group("distribution")
            dist = result.distribution
            d["mean_log"] = np.asarray(dist.mean_log, dtype=np.float64)
            d["cov_log"] = np.asarray(dist.cov_log, dtype=np.float64)
            d.attrs["names"] = json.dumps(list(dist.names))
            d.attrs["nominal"] = dist.nominal.to_json()
            x = f.create_group("data")
            x["t"], x["voltage"] = np.asarray(experiment.t), np.asarray(experiment.voltage)
            x["q_measured"], x["q_simulated"] = np.asarray(experiment.q), np.asarray(result.q)
            x["residual"] = np.asarray(experiment.q) - np.asarray(result.q)

    return _write_partial(pathlib.Path(path), write, final, "report")


def write_fit_params(path: str | os.PathLike, params: Params, *, final: bool = True) -> pathlib.Path:
    """Write a fitted model as a parameter file that ``model.load_params`` (``--params``) reads.

    Returns:
        The path written (``NAME``, or ``NAME.partial`` with ``final=False``).

    Raises:
        ReportFileError: the file cannot be written.
    """
    return _write_partial(pathlib.Path(path), lambda tmp: save_params(params, tmp), final, "parameter file")


def read_report(path: str | os.PathLike) -> dict:
    """Read a report into a dict: the root attributes (JSON decoded) and every dataset, by path.

    Raises:
        ReportFileError: not a readable report.
    """
    path = pathlib.Path(path)
    try:
        with h5py.File(path, "r") as f:
            if "distribution" not in f or "fit_percent" not in f.attrs:
                raise ReportFileError(f"{str(path)!r} is not an identification report (no /distribution)")
            out: dict = {}
            for key, value in f.attrs.items():
                if key in ("names", "unidentifiable", "params", "start_params"):
                    value = json.loads(value)
                out[key] = value
            f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
            return out
    except (OSError, KeyError, ValueError) as exc:
        if isinstance(exc, ReportFileError):
            raise
        raise ReportFileError(f"cannot read report {str(path)!r}: {exc}") from None


def read_parameter_distribution(path: str | os.PathLike) -> ParameterDistribution:
    """The identified parameter distribution of a report, for robustness analyses.

    Args:
        path: an identification report (``dejax identify --report``).

    Returns:
        The ``ParameterDistribution`` (nominal: the fitted model; ``cov_log`` f64[k, k]).

    Raises:
        ReportFileError: not a readable report, or an inconsistent ``/distribution``.
    """
    path = pathlib.Path(path)
    try:
        with h5py.File(path, "r") as f:
            if "distribution" not in f:
                raise ReportFileError(f"{str(path)!r} is not an identification report (no /distribution)")
            d = f["distribution"]
            names = tuple(json.loads(d.attrs["names"]))
            nominal = params_from_dict(json.loads(d.attrs["nominal"]), source=f"report {str(path)!r}")
            mean, cov = np.asarray(d["mean_log"][()], np.float64), np.asarray(d["cov_log"][()], np.float64)
    except ParamsError as exc:
        raise ReportFileError(str(exc)) from None
    except (OSError, KeyError, ValueError, TypeError) as exc:
        if isinstance(exc, ReportFileError):
            raise
        raise ReportFileError(f"cannot read report {str(path)!r}: {exc}") from None
    k = len(names)
    if mean.shape != (k,) or cov.shape != (k, k) or not (np.isfinite(mean).all() and np.isfinite(cov).all()):
        raise ReportFileError(f"report {str(path)!r}: /distribution has mean {mean.shape} and covariance "
                              f"{cov.shape} for {k} names; finite ({k},) and ({k}, {k}) are required")
    return ParameterDistribution(names, nominal, mean, cov)
