"""HDF5 for robust execution: a trajectory file's plan, its ``/controller`` gain schedule, and R.h5.

``/controller`` (beside a trajectory file's ``planned`` group), N control instants:

* ``t`` (N,) [s], ``x_ref`` (N, 6) = ``[q, q̇]``, ``u_ff`` (N, 2) [N], ``K`` (N, 2, 6),
  ``Ki`` (N, 2, 2) on the running integral ``s`` [m s] of ``l_DE(q_ref) − l_DE(q̂)``,
  ``l_ref`` (N, 2) [m];
* the Kalman filter of the state estimate: ``x_pred`` (N, 6), ``A`` (N, 6, 6), ``B`` (N, 6, 2),
  ``L`` (N, 6, 3);
* attributes ``rate_hz``, ``u_max`` [N], ``law``, ``estimator`` (the formulas, in words).

R.h5 (``dejax robustness``): root attributes ``success_rate``, ``samples``, ``controller``,
``rate_hz``, ``setting`` (JSON), ``source`` (the trajectory file), the usual header; datasets
``params/<field>`` (S,) of every sampled plant, ``errors/<name>`` (S,), ``success`` (S,),
``saturated_share`` (S,), ``t`` (N,), ``alpha`` (S, N) [rad], ``percentiles/<name>`` for the 5,
50, 95 and 99th percentile (with ``percentiles.attrs['levels']``), and an optional ``sweep``
group (success against mismatch scale). A run with ``--tune`` judges the re-tuned plan and adds
the root attribute ``untuned_success_rate`` (the file's own plan on the same draws) and a
``tuned`` group: ``t``, ``planned/{q,qd,qdd,u}`` (the re-tuned plan on the original grid),
``loss`` (per iterate), ``theta``, and ``controller`` (its TVLQR schedule, the layout above), with
the attributes ``task`` and ``parametrization`` (as a trajectory file's, so ``read_plan(R.h5,
"tuned")`` reads it as one), ``q_end`` (the original plan's end pose, the target a move is judged
on), ``screened_field``, ``screened_score`` (``robustness.screened_plants``), ``kept`` and
``screen_success_rates`` (``robustness.TuneResult``).

Every file is written as ``NAME.partial`` and renamed when complete; input files are only read.
"""

from __future__ import annotations

import json
import os
import pathlib
from typing import Any, NamedTuple

import h5py
import numpy as np

from ._files import FileError, atomic_h5, params_of, write_header

LAW = "u_k = clip(u_ff[k] + K[k] (x_ref[k] - xhat_k) + Ki[k] s_k - dhat_k, 0, u_max); s_0 = 0, " \
      "s_{k+1} = s_k + (1/rate_hz) (l_ref[k] - l_DE(qhat_k))"
ESTIMATOR = "y_k = q_k + noise; xhat_k = xpred_k + L[k] (y_k - xpred_k[:3]); " \
            "dhat_k = dpred_k + Ld[k] (y_k - xpred_k[:3]); " \
            "xpred_{k+1} = x_pred[k] + A[k] (xhat_k - x_ref[k]) + B[k] (u_k + dhat_k - u_ff[k]); " \
            "dpred_{k+1} = dhat_k; xpred_0 = x_ref[0], dpred_0 = 0"
SCHEDULE_FIELDS = ("t", "x_ref", "u_ff", "K", "Ki", "l_ref", "x_pred", "A", "B", "L", "Ld")
OPTIONAL_FIELDS = ("Ld",)
"""Fields a schedule written before they existed lacks (read as zeros: no disturbance estimate)."""


class TrajectoryPlan(NamedTuple):
    """A trajectory file's plan, read for execution.

    Attributes:
        params: the model the plan was made for.
        plan: ``control.PlanSamples`` (numpy arrays).
        task: the ``task`` attribute (dict; empty if absent).
        parametrization: ``band``, ``paper`` or ``input`` ('' if absent).
    """

    params: Any
    plan: Any
    task: dict
    parametrization: str


def _open(path, what="trajectory file"):
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileError(f"{what} {str(path)!r} does not exist")
    try:
        return h5py.File(path, "r")
    except OSError:
        raise FileError(f"{what} {str(path)!r} is not a readable HDF5 file") from None


def read_plan(path: str | os.PathLike, group: str = "") -> TrajectoryPlan:
    """Read the plan of a trajectory file (``dejax plan``) or of one task group of a batch file.

    Args:
        path: the HDF5 file.
        group: '' for a single trajectory, or a batch file's task group (``task_003``).

    Raises:
        FileError: missing, unreadable, or without ``t`` and ``planned/{q,qd,qdd,u}``.
    """
    from ..control._tvlqr import PlanSamples

    with _open(path) as f:
        g = f[group] if group else f
        try:
            arrays = [np.asarray(g[name][()], float) for name in
                      ("t", "planned/q", "planned/qd", "planned/qdd", "planned/u")]
        except KeyError as exc:
            raise FileError(f"{str(path)!r} holds no plan ({exc.args[0] if exc.args else exc})") from None
        params = params_of(f, f"trajectory file {str(path)!r}")
        raw = g.attrs.get("task", f.attrs.get("task", "{}"))
        task = json.loads(raw.decode() if isinstance(raw, bytes) else raw)
        par = g.attrs.get("parametrization", "")
    return TrajectoryPlan(params, PlanSamples(*arrays), task, str(par))


def _write_schedule(g: h5py.Group, schedule) -> None:
    for name in SCHEDULE_FIELDS:
        g[name] = np.asarray(getattr(schedule, name))
    g.attrs["rate_hz"] = float(schedule.rate_hz)
    g.attrs["u_max"] = float(np.asarray(schedule.u_max))
    g.attrs["law"] = LAW
    g.attrs["estimator"] = ESTIMATOR


def write_controller(target, schedule, *, overwrite: bool = False) -> None:
    """Write a gain schedule as ``/controller`` into an open HDF5 file/group, or into a new file.

    Args:
        target: an open, writable ``h5py.File`` / ``h5py.Group`` (the group ``controller`` is made in
            it; the caller owns the atomic write), or a path: then a new file holding the header of
            nothing but ``/controller`` is written atomically (NAME.partial, renamed).
        schedule: a ``control.GainSchedule``.
        overwrite: replace an existing ``controller`` group in an open file.

    Raises:
        FileError: ``target`` already has a ``controller`` group (and not ``overwrite``), or a path
            cannot be written.
    """
    if isinstance(target, (h5py.File, h5py.Group)):
        if "controller" in target:
            if not overwrite:
                raise FileError("the file already holds a /controller group")
            del target["controller"]
        _write_schedule(target.create_group("controller"), schedule)
        return
    atomic_h5(target, lambda f: _write_schedule(f.create_group("controller"), schedule))


def read_controller(path_or_group) -> Any:
    """Read ``/controller`` back as a ``control.GainSchedule``.

    Raises:
        FileError: no (complete) ``/controller`` group.
    """
    import jax.numpy as jnp

    from ..control._tvlqr import GainSchedule

    def read(f, name):
        if "controller" not in f:
            raise FileError(f"{name} holds no gain schedule (no /controller group); "
                            "make one with 'dejax plan --controller tvlqr'")
        g = f["controller"]
        missing = [k for k in SCHEDULE_FIELDS if k not in g and k not in OPTIONAL_FIELDS]
        if missing or "rate_hz" not in g.attrs:
            raise FileError(f"{name}'s /controller group is incomplete (missing {missing or ['rate_hz']})")
        arrays = {k: jnp.asarray(g[k][()]) for k in SCHEDULE_FIELDS if k in g}
        return GainSchedule(**arrays, u_max=jnp.asarray(float(g.attrs["u_max"])), rate_hz=float(g.attrs["rate_hz"]))

    if isinstance(path_or_group, (h5py.File, h5py.Group)):
        return read(path_or_group, "the file")
    with _open(path_or_group) as f:
        return read(f, repr(str(path_or_group)))


def write_robustness(path: str | os.PathLike, result, *, source: str = "", tuned=None) -> None:
    """Write a ``robustness.RobustnessResult`` as R.h5 (module docstring), atomically.

    Args:
        tuned: for a re-tuned plan, ``(TuneResult, GainSchedule, untuned RobustnessResult, task dict,
            parametrization)``.

    Raises:
        FileError: the path cannot be written.
    """
    def write(f):
        write_header(f, result.nominal)
        f.attrs["success_rate"] = float(result.success_rate)
        f.attrs["samples"] = int(result.success.shape[0])
        f.attrs["controller"] = result.controller
        f.attrs["rate_hz"] = float(result.setting.rate_hz)
        f.attrs["setting"] = json.dumps(result.setting.to_dict())
        f.attrs["goal"] = json.dumps(result.goal)
        f.attrs["source"] = str(source)
        f["success"] = np.asarray(result.success)
        f["saturated_share"] = np.asarray(result.saturated_share)
        f["u_in_U"] = np.asarray(result.u_in_U)
        f["t"] = np.asarray(result.t)
        f["alpha"] = np.asarray(result.alpha)
        g = f.create_group("params")
        for name, v in result.sample_params.items():
            g[name] = np.asarray(v)
        e = f.create_group("errors")
        for name, v in result.errors.items():
            e[name] = np.asarray(v)
        pc = f.create_group("percentiles")
        levels = (5.0, 50.0, 95.0, 99.0)
        pc.attrs["levels"] = list(levels)
        for name, v in result.errors.items():
            pc[name] = np.percentile(np.asarray(v), levels)
        if result.sweep is not None:
            s = f.create_group("sweep")
            for name, v in result.sweep.items():
                s[name] = np.asarray(v)
        if tuned is not None:
            tr, schedule, untuned, task, parametrization = tuned
            f.attrs["untuned_success_rate"] = float(untuned.success_rate)
            g = f.create_group("tuned")
            g.attrs["task"] = json.dumps(task)
            g.attrs["parametrization"] = str(parametrization)
            g.attrs["q_end"] = np.asarray(untuned.goal["q_end"], float)
            g.attrs["screened_field"], g.attrs["screened_score"] = tr.field, float(tr.score)
            g.attrs["kept"] = bool(tr.kept)  # False: the re-tuning did worse on the screening, the plan is the original
            if tr.screen_rates is not None:
                g.attrs["screen_success_rates"] = np.asarray(tr.screen_rates, float)
            g["t"] = np.asarray(tr.plan.t)
            for name in ("q", "qd", "qdd", "u"):
                g[f"planned/{name}"] = np.asarray(getattr(tr.plan, name))
            g["loss"], g["theta"] = np.asarray(tr.loss), np.asarray(tr.theta)
            write_controller(g, schedule)

    atomic_h5(path, write)


def read_robustness(path: str | os.PathLike) -> dict:
    """Read R.h5 into a dict: its attributes, and every dataset under its path name.

    Raises:
        FileError: missing, unreadable, or without ``success_rate``.
    """
    out: dict = {}
    with _open(path, "robustness file") as f:
        if "success_rate" not in f.attrs:
            raise FileError(f"{str(path)!r} is not a dejax robustness file (no 'success_rate' attribute)")
        out.update({k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()})
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    return out
