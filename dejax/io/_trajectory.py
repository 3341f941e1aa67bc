"""Trajectory files: a planned and tracked task, or a batch of them (the layout in ``docs/files.md``)."""

from __future__ import annotations

import json
import os
import pathlib

import h5py
import numpy as np

from ..model import Params, voltage_from_input
from ._files import FileError, atomic_h5, json_finite, write_header


def _write_path(g, parametrization: str, path) -> dict:
    """Store the fitted path of a plan; return its summary numbers for the report."""
    if parametrization == "input":
        g["input_coefficients"] = np.asarray(path.theta)
        g["input_coefficients"].attrs["basis"] = (
            "u_i(t) = (1-e) ubar_i + e u_max (u_floor + (u_frac - u_floor) sigmoid(logit((ubar_i / u_max - "
            "u_floor) / (u_frac - u_floor)) + sum_k theta_ik phi_k(t))); u_floor = 0 when the config has none; "
            "dejax.planning.input_space")
        g["input_coefficients"].attrs["config"] = json.dumps(path.config._asdict())
        g["input_coefficients"].attrs["task"] = json.dumps(
            {k: np.asarray(v).tolist() for k, v in path.task._asdict().items()})
        info = {"end_error": [float(x) for x in path.end_error], "first_guess": str(path.guess)}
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


def read_input_plan(path: str | os.PathLike) -> tuple:
    """Read back the input-space plan of a trajectory file (``--parametrization input``).

    Returns:
        ``(task, θ, config)``: the task and the settings as dicts and the coefficients f64[2, K];
        ``dejax.planning.input_space.plan_record`` turns them into a plan's arguments.

    Raises:
        FileError: missing or unreadable, or not an input-space plan.
    """
    path = pathlib.Path(path)
    try:
        with h5py.File(path, "r") as f:
            d = f["planned/input_coefficients"]
            return json.loads(d.attrs["task"]), np.asarray(d[()], float), json.loads(d.attrs["config"])
    except (OSError, KeyError) as exc:
        raise FileError(f"{str(path)!r} holds no readable input-space plan ({exc})") from None


def _write_result(f, params: Params, result, method: str) -> None:
    """One planned and tracked trajectory into an HDF5 group (``docs/files.md``)."""
    pl, cl = result.plan, result.closed_loop
    f["t"] = np.asarray(pl.t)
    g = f.create_group("planned")
    g["q"], g["qd"], g["qdd"] = np.asarray(pl.q), np.asarray(pl.qd), np.asarray(pl.qdd)
    g["z"], g["u"] = np.asarray(pl.z), np.asarray(pl.u)
    g["voltage"] = voltage_from_input(params, np.asarray(pl.u))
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
    f.attrs["report"] = json_finite({
        "u_min": float(rep.u_min), "u_max": float(rep.u_max), "worst_time": float(rep.worst_time),
        "margin": float(rep.margin), "tracking_max": result.tracking_max,
        "tracking_rms": result.tracking_rms, "closed_loop_u_in_U": result.closed_loop_u_ok,
        "wall_time_s": result.wall_time_s, "diverged": bool(rep.diverged), **path_info})


def write_trajectory(path: str | os.PathLike, params: Params, result, method: str, gains: dict,
                     extra: dict | None = None, attrs: dict | None = None, inputs=(),
                     controller=None) -> None:
    """Write a planned and tracked trajectory (``docs/files.md``), atomically.

    Args:
        path: output file.
        params: model parameters.
        result: a ``planning.TaskResult``.
        method: planning method name.
        gains: controller gains (JSON-able).
        extra: further root attributes, stored as JSON.
        attrs: further root attributes, stored as they are (bool, int, float or str).
        inputs: files the caller read, which ``path`` must not be (``dejax.io.check_writable``).
        controller: a ``control.GainSchedule`` to export as ``/controller`` (``write_controller``).

    Raises:
        FileError: an output that cannot be written, is an input, or whose partial file is locked.
    """
    def write(f):
        write_header(f, params)
        _write_result(f, params, result, method)
        if controller is not None:
            from ._robustness import write_controller

            write_controller(f, controller)
        f.attrs["gains"] = json.dumps(gains)
        for k, v in (extra or {}).items():
            f.attrs[k] = json.dumps(v)
        for k, v in (attrs or {}).items():
            f.attrs[k] = v

    atomic_h5(path, write, inputs)


def write_batch(path: str | os.PathLike, params: Params, results: list, tasks: list[dict],
                successes: list[bool], method: str = "gradient", inputs=(), goals: list[str] | None = None) -> None:
    """Write many tasks' results into one HDF5 file, atomically.

    Layout: the usual header; one group ``task_NNN`` per task (the trajectory
    layout, plus its task description as the ``task`` attribute); and a
    ``summary`` group with one entry per task: ``feasible`` (u in U), ``succeeded``
    (the caller's verdict per task, ``successes``),
    ``parametrization`` (``band`` or ``input``), ``iterations``, ``tracking_max``,
    ``u_min``, ``u_max``, ``margin``. ``inputs``: files the caller read, which ``path`` must not be.
    """
    def write(f):
        write_header(f, params)
        for k, (res, task) in enumerate(zip(results, tasks)):
            g = f.create_group(f"task_{k:03d}")
            _write_result(g, params, res, method)
            g.attrs["task"] = json.dumps(task)
            g.attrs["success"] = bool(successes[k])
            if goals is not None:
                g.attrs["goal"] = goals[k]
        s = f.create_group("summary")
        s["feasible"] = np.array([bool(r.report.feasible) for r in results])
        s["succeeded"] = np.array([bool(x) for x in successes])
        s["parametrization"] = np.array([r.parametrization for r in results], dtype=h5py.string_dtype())
        s["iterations"] = np.array([int(r.iterations) for r in results])
        s["tracking_max"] = np.array([r.tracking_max for r in results])
        s["u_min"] = np.array([float(r.report.u_min) for r in results])
        s["u_max"] = np.array([float(r.report.u_max) for r in results])
        s["margin"] = np.array([float(r.report.margin) for r in results])
        f.attrs["tasks"] = json.dumps(tasks)

    atomic_h5(path, write, inputs)


def read_trajectory(path: str | os.PathLike) -> dict:
    """Read a trajectory file written by ``PlanResult.save`` or ``dejax plan``.

    Returns:
        A dict: ``t`` (f64[N+1]), ``planned`` and ``closed_loop`` (dicts of their datasets), the
        optional ``controller`` group, ``params`` (``Params``) and ``attrs`` (the root attributes,
        JSON ones decoded).

    Raises:
        FileError: missing, unreadable or not a trajectory file.
    """
    from ._files import params_of

    path = pathlib.Path(path)
    if not path.is_file():
        raise FileError(f"trajectory file {str(path)!r} does not exist or is not a regular file")
    try:
        with h5py.File(path, "r") as f:
            if "planned" not in f or "t" not in f:
                raise FileError(f"{str(path)!r} is not a dejax trajectory file (no /t and /planned)")
            out = {"t": f["t"][()], "params": params_of(f, f"trajectory file {str(path)!r}")}
            for group in ("planned", "closed_loop", "controller"):
                if group in f:
                    out[group] = {k: v[()] for k, v in f[group].items() if isinstance(v, h5py.Dataset)}
            attrs = {}
            for k, v in f.attrs.items():
                v = v.decode() if isinstance(v, bytes) else v
                if isinstance(v, str) and v[:1] in "{[":
                    try:
                        v = json.loads(v)
                    except json.JSONDecodeError:
                        pass
                attrs[k] = v
            out["attrs"] = attrs
    except OSError:
        raise FileError(f"trajectory file {str(path)!r} is not a readable HDF5 file") from None
    return out
