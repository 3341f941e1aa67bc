"""Figures saved to files.

Drawn on ``matplotlib.figure.Figure`` objects without pyplot, so importing or
calling these never changes the caller's matplotlib backend or opens a window.
"""

from __future__ import annotations

import os
import pathlib
import re

import numpy as np
from matplotlib.backend_bases import FigureCanvasBase
from matplotlib.figure import Figure
from matplotlib.layout_engine import ConstrainedLayoutEngine, TightLayoutEngine
from matplotlib.ticker import LogFormatterSciNotation, MaxNLocator

STABLE, UNSTABLE = "tab:blue", "tab:red"


def supported_formats() -> list[str]:
    """The figure file extensions matplotlib can write (``FigureCanvasBase.get_supported_filetypes``)."""
    return sorted(FigureCanvasBase.get_supported_filetypes())


def figure_path(path) -> pathlib.Path:
    """The file a figure saved to ``path`` lands in: ``path`` itself, or ``path.png`` without an extension.

    Raises:
        dejax.io.FileError: an extension matplotlib cannot write (the message lists those it can).
    """
    from ..io import FileError

    path = pathlib.Path(path)
    if str(path) == "":
        raise FileError("figure path '' is empty; give a file name")
    ext = path.suffix[1:].lower()
    if not ext:
        return path.with_name(path.name.rstrip(".") + ".png")
    if ext not in FigureCanvasBase.get_supported_filetypes():
        raise FileError(f"figure format {ext!r} of {str(path)!r} is not supported; use one of "
                        f"{', '.join(supported_formats())}")
    return path


_SUPERSCRIPT = str.maketrans("-0123456789.", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹·")


class PlainLogFormatter(LogFormatterSciNotation):
    """Log-axis tick labels as plain text (``10⁻⁸``, ``3×10⁻⁸``) rather than mathtext.

    The same labels as matplotlib's default, without parsing a mathtext expression per tick
    (the slowest part of drawing a small figure).
    """

    def __call__(self, x, pos=None):
        label = super().__call__(x, pos)
        m = re.fullmatch(r"\$\\mathdefault\{(.*)\}\$", label)
        if m is None:
            return label
        body = m.group(1).replace("\\times", "×")
        return re.sub(r"\^\{([^}]*)\}", lambda e: e.group(1).translate(_SUPERSCRIPT), body)


def log_axis(ax, axis: str = "y") -> None:
    """Put ``ax``'s ``axis`` ("x" or "y") on a log scale with ``PlainLogFormatter`` labels."""
    getattr(ax, f"set_{axis}scale")("log")
    target = ax.yaxis if axis == "y" else ax.xaxis
    target.set_major_formatter(PlainLogFormatter())
    target.set_minor_formatter(PlainLogFormatter(labelOnlyBase=False))


def _save(fig, path, crop: bool = True) -> pathlib.Path:
    """Save under ``NAME.partial`` and rename, so no half-written figure is left; returns the file written.

    A figure laid out at draw time (``Figure(layout="tight")`` or ``"constrained"``), or saved with
    ``crop=False`` (one with fixed margins), is drawn once as it is; any other is cropped to its
    contents (``bbox_inches="tight"``, which draws it twice).
    """
    path = figure_path(path)
    tmp = path.with_name(path.name + ".partial")
    laid_out = isinstance(fig.get_layout_engine(), (TightLayoutEngine, ConstrainedLayoutEngine))
    bbox = None if laid_out or not crop else "tight"
    try:
        fig.savefig(tmp, format=path.suffix[1:].lower(), dpi=130, bbox_inches=bbox)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def plot_workspace(ws, path, title: str | None = None) -> pathlib.Path:
    """The paper's Fig. 3: equilibria in (qx, qy, α), stable and unstable; returns the file written.

    Panels: the 3-D set A; its (α, qy) projection, which Algorithm 2 fits; the
    (qx, α) plane, where the feasible set is one band; and the inputs.
    """
    q, u, st = ws["q"], ws["u"], ws["stable"].astype(bool)
    deg = np.degrees(q[:, 2])
    mm = 1e3 * q[:, :2]
    fig = Figure(figsize=(13, 9))
    ax = fig.add_subplot(2, 2, 1, projection="3d")
    for mask, col, lab in ((st, STABLE, "stable"), (~st, UNSTABLE, "unstable")):
        ax.scatter(mm[mask, 0], mm[mask, 1], deg[mask], s=4, c=col, label=f"{lab} ({mask.sum()})")
    ax.set_xlabel("qx [mm]")
    ax.set_ylabel("qy [mm]")
    ax.set_zlabel("α [deg]")
    ax.legend(loc="upper left")
    ax.set_title("feasible equilibria A (Fig. 3)")
    panels = [((deg, mm[:, 1]), "α [deg]", "qy [mm]", "(α, qy) projection (fitted by Algorithm 2)"),
              ((mm[:, 0], deg), "qx [mm]", "α [deg]", "(qx, α) plane: one S-shaped band"),
              ((deg, u[:, 0]), "α [deg]", "u [N]", "equilibrium inputs (u1 dots, u2 crosses)")]
    for k, ((x, y), xl, yl, ti) in enumerate(panels):
        ax = fig.add_subplot(2, 2, k + 2)
        for mask, col in ((st, STABLE), (~st, UNSTABLE)):
            ax.scatter(x[mask], y[mask], s=3, c=col)
            if k == 2:
                ax.scatter(deg[mask], u[mask, 1], s=6, c=col, marker="x")
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_title(ti)
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


TRAJECTORY_MARGINS = dict(left=0.075, right=0.985, bottom=0.06, top=0.93, wspace=0.3, hspace=0.12)
"""Fixed margins of the trajectory figure (fractions of the figure), wide enough for its labels, so
that it is drawn once (a tight layout or crop measures every label in a first draw)."""


def plot_trajectory(result, params, path, title: str | None = None) -> pathlib.Path:
    """Planned against closed-loop q, the inputs with their bounds, and the voltages."""
    pl, cl = result.plan, result.closed_loop
    t = np.asarray(pl.t)
    q, qc = np.asarray(pl.q), np.asarray(cl.q)
    fig = Figure(figsize=(12, 9))
    fig.subplots_adjust(**TRAJECTORY_MARGINS)
    axs = fig.subplots(3, 2, sharex=True)
    scale = [(1e3, "qx [mm]"), (1e3, "qy [mm]"), (180 / np.pi, "α [deg]")]
    for k, (s, lab) in enumerate(scale):
        ax = axs[k, 0]
        ax.plot(t, s * q[:, k], label="planned")
        ax.plot(t, s * qc[:, k], "--", label="closed loop")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axs[0, 0].legend()
    u, uc = np.asarray(pl.u), np.asarray(cl.u)
    ax = axs[0, 1]
    for i in range(2):
        ax.plot(t, u[:, i], label=f"u{i + 1} planned")
        ax.plot(t, uc[:, i], "--", label=f"u{i + 1} closed loop")
    ax.axhline(0, color="k", lw=0.8)
    ax.axhline(float(params.u_max), color="k", lw=0.8, ls=":", label="û")
    ax.set_ylabel("u [N]")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    ax = axs[1, 1]
    v = np.sign(u) * np.sqrt(np.abs(u) / float(params.gamma))
    for i in range(2):
        ax.plot(t, 1e-3 * v[:, i], label=f"v{i + 1} planned (negative = infeasible)")
    ax.axhline(1e-3 * float(params.v_max), color="k", lw=0.8, ls=":")
    ax.axhline(0, color="k", lw=0.8)
    ax.set_ylabel("voltage [kV]")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    ax = axs[2, 1]
    ax.plot(t, np.maximum(np.linalg.norm((qc - q) * np.array([1, 1, params.a]), axis=1), 1e-16))
    log_axis(ax)
    ax.set_ylabel("|q − q_planned| [m]")
    ax.grid(alpha=0.3)
    for ax in axs[2]:
        ax.set_xlabel("t [s]")
    rep = result.report
    fig.suptitle(title or "", fontsize=10)
    axs[2, 1].set_title(f"feasible={bool(rep.feasible)}  u in [{float(rep.u_min):.3f}, {float(rep.u_max):.3f}] N  "
                        f"iterations={result.iterations}", fontsize=8)
    return _save(fig, path, crop=False)


def plot_refine_history(history: dict, path, title: str | None = None) -> pathlib.Path:
    """Loss and the second recorded term (planned-input violation, or the settle error of an input-space
    plan) against gradient iteration (log scale)."""
    labels = {"violation": "planned-input violation [û²]", "settle": "settle error (scaled)"}
    second = "violation" if "violation" in history else "settle"
    fig = Figure(figsize=(9, 3.2), layout="tight")  # its log-axis labels vary too much for fixed margins
    ax = fig.subplots(1, 2)
    for a, key, label in ((ax[0], "loss", "loss"), (ax[1], second, labels[second])):
        v = np.asarray(history[key], float)
        a.plot(np.arange(len(v)), np.where(v > 0, v, np.nan), marker=".")
        log_axis(a)
        a.set_xlabel("iteration")
        a.xaxis.set_major_locator(MaxNLocator(integer=True))
        a.set_ylabel(label)
        a.grid(True, which="both", alpha=0.3)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_plan_loss(result, path, title: str | None = None) -> pathlib.Path | None:
    """``plot_refine_history`` of a ``dejax.PlanResult`` that took gradient steps (``result.stepped``),
    saved to ``path``; None for one that took none (it has no history to show), and then a figure an
    earlier run left at ``path`` is removed, so that none is taken for this plan's."""
    if result.stepped:
        return plot_refine_history(result.history, path, title=title)
    stale = figure_path(path)
    if stale.is_file():
        stale.unlink()
    return None


def plot_plan(result, path, title: str | None = None) -> pathlib.Path:
    """``plot_trajectory`` of a ``dejax.PlanResult`` (planned and closed-loop q(t), u(t)), saved to ``path``."""
    return plot_trajectory(result.details, result.params, path,
                    title=title or f"{result.task.label} ({result.planner}, success {result.success})")


from ._identify import plot_identification  # noqa: E402,F401  (the identification figure)
from ._robustness import plot_robustness  # noqa: E402,F401  (the Monte-Carlo figure)
