"""HDF5 files: the workspace and trajectory layouts of design.md §4.

Every file is written under a temporary name (``PATH.partial``) and renamed
to its requested name only once complete, so an interrupted job never leaves
a corrupt file under the requested name. Workspace runs keep the partial file
so that ``--resume`` can continue it.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import pathlib
from typing import Any

import h5py
import numpy as np

from .. import __version__
from ..model import Params, ParamsError, params_from_dict

EQUILIBRIA_FIELDS = {
    # name: (trailing shape, dtype)
    "q": ((3,), "f8"),
    "z": ((3,), "f8"),
    "u": ((2,), "f8"),
    "voltage": ((2,), "f8"),
    "stable": ((), "bool"),
    "stiffness_eigenvalues": ((3,), "f8"),
    "residual": ((), "f8"),
    "grid_index": ((3,), "i8"),
    "level": ((), "i1"),
}
"""Datasets of ``/equilibria`` (design.md §4, plus provenance: the grid
lattice index ``(I1, I2, ia)``, the refinement level and the relative
equilibrium residual of each point)."""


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


def create_equilibria(f: h5py.File) -> h5py.Group:
    """Empty, extendable ``/equilibria`` datasets."""
    g = f.require_group("equilibria")
    for name, (tail, dtype) in EQUILIBRIA_FIELDS.items():
        if name not in g:
            g.create_dataset(name, shape=(0, *tail), maxshape=(None, *tail), dtype=dtype,
                             chunks=(4096, *tail))
    return g


def append_rows(g: h5py.Group, rows: dict[str, np.ndarray]) -> None:
    """Append rows to every ``/equilibria`` dataset (all of equal length)."""
    n = len(next(iter(rows.values())))
    if n == 0:
        return
    for name in EQUILIBRIA_FIELDS:
        ds = g[name]
        start = ds.shape[0]
        ds.resize(start + n, axis=0)
        ds[start:] = rows[name]


def truncate_rows(g: h5py.Group, n: int) -> None:
    """Drop rows past ``n`` (after an interruption mid-chunk)."""
    for name in EQUILIBRIA_FIELDS:
        g[name].resize(n, axis=0)


def params_of_json(text: str, what: str = "file") -> Params:
    """``Params`` from the JSON stored in a file's ``params`` attribute."""
    try:
        return params_from_dict(json.loads(text), source=f"{what} attribute 'params'")
    except (TypeError, json.JSONDecodeError, ParamsError) as exc:
        raise FileError(f"{what} has no valid 'params' attribute ({exc})") from None


def params_of(f: h5py.File, what: str) -> Params:
    return params_of_json(f.attrs.get("params"), what)


class Workspace(dict):
    """A workspace file read into memory: ``/equilibria`` arrays plus attributes.

    Keys are the dataset names; ``.params``, ``.grid``, ``.counts`` and
    ``.attrs`` hold the metadata.
    """

    params: Params
    grid: dict
    counts: dict
    attrs: dict


def read_workspace(path: str | os.PathLike, expect_params: Params | None = None) -> Workspace:
    """Read and check a workspace file.

    Args:
        path: the HDF5 file written by ``dejax workspace``.
        expect_params: when given, the file's parameters must equal these.

    Raises:
        FileError: missing, unreadable, not a workspace, or other parameters.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileError(f"workspace file {str(path)!r} does not exist")
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise FileError(f"workspace file {str(path)!r} is not a readable HDF5 file (corrupt or truncated?)") from None
    with f:
        if "equilibria" not in f:
            raise FileError(f"{str(path)!r} is not a dejax workspace file (no /equilibria group)")
        ws = Workspace()
        try:
            for name in EQUILIBRIA_FIELDS:
                ws[name] = f["equilibria"][name][()]
        except (KeyError, OSError) as exc:
            raise FileError(f"workspace file {str(path)!r} is incomplete or corrupt ({exc})") from None
        ws.params = params_of(f, f"workspace file {str(path)!r}")
        ws.attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
    ws.grid = json.loads(ws.attrs.get("grid", "{}"))
    ws.counts = json.loads(ws.attrs.get("counts", "{}"))
    if expect_params is not None and ws.params != expect_params:
        diff = sorted(k for k, v in expect_params.to_dict().items() if ws.params.to_dict()[k] != v)
        raise FileError(
            f"workspace file {str(path)!r} was made with other parameters than those requested "
            f"(differs in: {', '.join(diff)}); rebuild it with 'dejax workspace --params ...'")
    return ws


def _json_finite(d: dict) -> str:
    """JSON with non-finite numbers written as null (strict JSON has no inf/NaN)."""
    return json.dumps({k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()})


def _write_path(g, parametrization: str, path) -> dict:
    """Store the fitted path of a plan; return its summary numbers for the report."""
    if parametrization == "input":
        g["input_coefficients"] = np.asarray(path.theta)
        g["input_coefficients"].attrs["basis"] = (
            "u_i(t) = (1-e) ubar_i + e u_frac u_max sigmoid(logit(ubar_i / (u_frac u_max)) + "
            "sum_k theta_ik phi_k(t)); dejax.crossing")
        g["input_coefficients"].attrs["config"] = json.dumps(path.config._asdict())
        g["input_coefficients"].attrs["task"] = json.dumps(
            {k: np.asarray(v).tolist() for k, v in path.task._asdict().items()})
        info = {"end_error": [float(x) for x in path.end_error]}
        if np.isfinite(path.track_deg):
            info["alpha_track_error_deg"] = float(path.track_deg)
        return info
    if parametrization == "paper":
        g["qy_fit_chebyshev"] = np.asarray(path.coeffs)
        g["qy_fit_chebyshev"].attrs["alpha_range_rad"] = [float(path.lo), float(path.hi)]
        return {"qy_fit_rms_m": float(path.rms)}
    g["band_centre_chebyshev"] = np.asarray(path.centre)
    g["band_centre_chebyshev"].attrs["rows"] = "qx [m], qy [m], alpha [rad]"
    g["band_centre_chebyshev"].attrs["station_range_m"] = [float(path.lo), float(path.hi)]
    return {"band_interp_error_m": float(path.interp_error), "band_static_margin_N": float(path.margin)}


def input_plan_of_dicts(task: dict, theta, config: dict) -> tuple:
    """An input-space plan from its JSON-able parts (as ``write_trajectory`` stores them).

    Returns:
        ``(crossing.Task, θ f64[2, K], crossing.CrossingConfig)``, ready for ``crossing.plan``.
    """
    import jax.numpy as jnp

    from .. import crossing

    t = crossing.Task(**{k: jnp.asarray(v, float) for k, v in task.items()})
    cfg = {k: (tuple(v) if isinstance(v, list) else v) for k, v in config.items()}
    return t._replace(kind=jnp.asarray(int(task["kind"]))), np.asarray(theta, float), crossing.CrossingConfig(**cfg)


def read_input_plan(path: str | os.PathLike) -> tuple:
    """Read back the input-space plan of a trajectory file (``--parametrization input``).

    Returns:
        ``(crossing.Task, θ f64[2, K], crossing.CrossingConfig)``; ``crossing.plan`` of them
        re-creates the stored trajectory.

    Raises:
        FileError: missing or unreadable, or not an input-space plan.
    """
    path = pathlib.Path(path)
    try:
        with h5py.File(path, "r") as f:
            d = f["planned/input_coefficients"]
            return input_plan_of_dicts(json.loads(d.attrs["task"]), d[()], json.loads(d.attrs["config"]))
    except (OSError, KeyError) as exc:
        raise FileError(f"{str(path)!r} holds no readable input-space plan ({exc})") from None


def _write_result(f, params: Params, result, method: str) -> None:
    """One planned and tracked trajectory into an HDF5 group (design.md §4 layout)."""
    from ..model import voltage_from_input

    pl, cl = result.plan, result.closed_loop
    f["t"] = np.asarray(pl.t)
    g = f.create_group("planned")
    g["q"], g["qd"], g["qdd"] = np.asarray(pl.q), np.asarray(pl.qd), np.asarray(pl.qdd)
    g["z"], g["u"] = np.asarray(pl.z), np.asarray(pl.u)
    g["voltage"] = np.asarray(voltage_from_input(params, pl.u))
    path_info = _write_path(g, result.parametrization, result.path)
    c = f.create_group("closed_loop")
    c["q"], c["u"] = np.asarray(cl.q), np.asarray(cl.u)
    rep = result.report
    f.attrs["feasible"] = bool(rep.feasible)
    f.attrs["method"] = method
    f.attrs["parametrization"] = result.parametrization
    f.attrs["iterations"] = int(result.iterations)
    f.attrs["hump"] = json.dumps({k: np.asarray(v).tolist() for k, v in result.hump._asdict().items()})
    if result.history is not None:
        h = f.create_group("refine_history")
        for k, v in result.history.items():
            h[k] = np.asarray(v)
    f.attrs["report"] = _json_finite({
        "u_min": float(rep.u_min), "u_max": float(rep.u_max), "worst_time": float(rep.worst_time),
        "margin": float(rep.margin), "tracking_max": result.tracking_max,
        "tracking_rms": result.tracking_rms, "closed_loop_u_in_U": result.closed_loop_u_ok,
        "wall_time_s": result.wall_time_s, "diverged": bool(rep.diverged), **path_info})


def _atomic(path, write) -> None:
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


def write_trajectory(path: str | os.PathLike, params: Params, result, method: str, gains: dict,
                     extra: dict | None = None) -> None:
    """Write a planned and tracked trajectory (design.md §4 layout), atomically.

    Args:
        path: output file.
        params: model parameters.
        result: a ``planning.TaskResult``.
        method: planning method name.
        gains: controller gains (JSON-able).
        extra: further root attributes (JSON-able).
    """
    def write(f):
        write_header(f, params)
        _write_result(f, params, result, method)
        f.attrs["gains"] = json.dumps(gains)
        for k, v in (extra or {}).items():
            f.attrs[k] = json.dumps(v)

    _atomic(path, write)


def write_batch(path: str | os.PathLike, params: Params, results: list, tasks: list[dict],
                method: str = "gradient") -> None:
    """Write many tasks' results into one HDF5 file, atomically.

    Layout: the usual header; one group ``task_NNN`` per task (the trajectory
    layout, plus its task description as the ``task`` attribute); and a
    ``summary`` group with one entry per task: ``feasible`` (u in U), ``succeeded``
    (``refine.succeeded``: also tracked, and an input-space plan's goal met),
    ``parametrization`` (``band`` or ``input``), ``iterations``, ``tracking_max``,
    ``u_min``, ``u_max``, ``margin``.
    """
    from ..refine import succeeded

    def write(f):
        write_header(f, params)
        for k, (res, task) in enumerate(zip(results, tasks)):
            g = f.create_group(f"task_{k:03d}")
            _write_result(g, params, res, method)
            g.attrs["task"] = json.dumps(task)
        s = f.create_group("summary")
        s["feasible"] = np.array([bool(r.report.feasible) for r in results])
        s["succeeded"] = np.array([succeeded(r) for r in results])
        s["parametrization"] = np.array([r.parametrization for r in results], dtype=h5py.string_dtype())
        s["iterations"] = np.array([int(r.iterations) for r in results])
        s["tracking_max"] = np.array([r.tracking_max for r in results])
        s["u_min"] = np.array([float(r.report.u_min) for r in results])
        s["u_max"] = np.array([float(r.report.u_max) for r in results])
        s["margin"] = np.array([float(r.report.margin) for r in results])
        f.attrs["tasks"] = json.dumps(tasks)

    _atomic(path, write)
