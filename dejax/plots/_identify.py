"""The identification figure (the paper's Fig. 2 style): measured against simulated q(t)."""

from __future__ import annotations

import os
import pathlib

import numpy as np
from matplotlib.figure import Figure


def plot_identification(t, q_measured, q_simulated, path: str | os.PathLike, *, voltage=None, fit_percent=None,
                        title: str | None = None, final: bool = True) -> pathlib.Path:
    """Draw measured and simulated ``qx``, ``qy`` [mm] and ``α`` [deg] against time, and the voltages.

    Args:
        t: sample times [s], f64[N].
        q_measured, q_simulated: configurations [m, m, rad], f64[N, 3].
        path: the figure file; its suffix sets the format (PNG, PDF, SVG ...).
        voltage: the applied voltages [V], f64[N, 2], drawn in a fourth panel if given.
        fit_percent: the FIT per output [%], f64[3], shown in the panel titles if given.
        title: the figure title.
        final: save as ``NAME.partial`` and rename to ``NAME``; False leaves the partial file.

    Returns:
        The path written (``NAME`` or ``NAME.partial``).

    Raises:
        ValueError: a suffix matplotlib cannot write.
    """
    path = pathlib.Path(path)
    t = np.asarray(t)
    ym, ys = np.asarray(q_measured).copy(), np.asarray(q_simulated).copy()
    ym[:, :2] *= 1e3
    ys[:, :2] *= 1e3
    ym[:, 2], ys[:, 2] = np.degrees(ym[:, 2]), np.degrees(ys[:, 2])
    rows = 4 if voltage is not None else 3
    fig = Figure(figsize=(10, 2.3 * rows))
    axes = fig.subplots(rows, 1, sharex=True)
    for j, (ax, label) in enumerate(zip(axes, ("qx [mm]", "qy [mm]", "α [deg]"))):
        ax.plot(t, ym[:, j], ".", ms=1.5, color="0.55", label="measured")
        ax.plot(t, ys[:, j], "-", lw=1.0, color="tab:blue", label="simulated (identified model)")
        ax.set_ylabel(label)
        if fit_percent is not None:
            ax.set_title(f"FIT {float(fit_percent[j]):.1f} %", fontsize=9, loc="right")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper left", fontsize=8, markerscale=6)
    if voltage is not None:
        v = np.asarray(voltage)
        axes[3].step(t, v[:, 0] / 1e3, where="post", lw=0.8, label="v1")
        axes[3].step(t, v[:, 1] / 1e3, where="post", lw=0.8, label="v2")
        axes[3].set_ylabel("voltage [kV]")
        axes[3].legend(loc="upper left", fontsize=8)
        axes[3].grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    fmt = path.suffix.lstrip(".").lower() or "png"
    tmp = path.with_name(path.name + ".partial")
    try:
        fig.savefig(tmp, format=fmt, dpi=130, bbox_inches="tight")
    except Exception:
        tmp.unlink(missing_ok=True)
        raise
    if final:
        os.replace(tmp, path)
        return path
    return tmp
