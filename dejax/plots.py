"""Figures, drawn headless with matplotlib (Agg) and saved to files."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

STABLE, UNSTABLE = "tab:blue", "tab:red"


def _save(fig, path) -> None:
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)


def plot_workspace(ws, path, title: str | None = None) -> None:
    """The paper's Fig. 3: equilibria in (qx, qy, α), stable and unstable.

    Panels: the 3-D set A; its (α, qy) projection, which Algorithm 2 fits; the
    (qx, α) plane, where the feasible set is one band; and the inputs.
    """
    q, u, st = ws["q"], ws["u"], ws["stable"].astype(bool)
    deg = np.degrees(q[:, 2])
    mm = 1e3 * q[:, :2]
    fig = plt.figure(figsize=(13, 9))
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
    _save(fig, path)
