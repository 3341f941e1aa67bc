"""Figures of a Monte-Carlo robustness run: a fan of α(t) over the samples, and success against mismatch."""

from __future__ import annotations

import os

import numpy as np


def plot_robustness(result, path: str | os.PathLike, *, title: str = "", max_lines: int = 128,
                    sweeps: dict | None = None) -> None:
    """Draw a ``robustness.RobustnessResult`` to a PNG file.

    Left: α(t) of up to ``max_lines`` samples (successes grey, failures red) with the plan's goal.
    Right: success rate against the stiffness mismatch level, from ``result.sweep`` and any further
    curves in ``sweeps`` (``{label: {"scale": f64[M], "success_rate": f64[M]}}``); without either, the
    distribution of the main error.

    Args:
        result: the run.
        path: output file (written directly: a figure is not an input to anything).
        title: figure title.
        max_lines: most α(t) lines drawn.
        sweeps: further labelled success curves (e.g. nominal- against robust-planned).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    t = np.asarray(result.t)
    alpha = np.degrees(np.asarray(result.alpha))
    ok = np.asarray(result.success)
    n = min(len(ok), max_lines)
    for i in range(n):
        a1.plot(t, alpha[i], color="0.6" if ok[i] else "tab:red", lw=0.6, alpha=0.6)
    goal = result.goal
    if goal["kind"] == "rest":
        a1.axhline(np.degrees(goal["q_end"][2]), color="k", ls=":", lw=1, label="goal alpha")
    else:
        tt = t[t <= goal["duration"] + 1e-9]
        if goal.get("alpha_ref") != "planned alpha":
            a1.plot(tt, np.degrees(goal["center"] + goal["amp"] * np.sin(2 * np.pi * goal["freq"] * tt)), "k:",
                    lw=1, label="requested sine")
    a1.set_xlabel("t [s]")
    a1.set_ylabel("alpha [deg]")
    a1.set_title(f"{100 * result.success_rate:.1f} % success ({len(ok)} samples; red: failed)", fontsize=9)
    if a1.get_legend_handles_labels()[0]:
        a1.legend(fontsize=8)
    curves = dict(sweeps or {})
    if result.sweep is not None:
        curves.setdefault(result.controller, result.sweep)
    if curves:
        for label, c in curves.items():
            a2.plot(100 * np.asarray(c["scale"]), 100 * np.asarray(c["success_rate"]), "o-", label=label)
        a2.set_xlabel("stiffness mismatch (E_beam, C10..C30) [+- %]")
        a2.set_ylabel("success [%]")
        a2.set_ylim(-2, 102)
        a2.legend(fontsize=8)
    else:
        key = "alpha_track" if goal["kind"] == "sine" else "alpha_end"
        v = np.degrees(np.asarray(result.errors[key]))
        a2.hist(v[np.isfinite(v)], bins=30, color="tab:blue")
        a2.set_xlabel(f"{key} [deg]")
        a2.set_ylabel("samples")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
