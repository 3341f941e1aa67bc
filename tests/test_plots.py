"""The figures' own pieces: plain-text log tick labels."""

import numpy as np
import pytest
from matplotlib.figure import Figure

from dejax.plots import PlainLogFormatter, log_axis


@pytest.mark.parametrize("x, label", [(1e-8, "10⁻⁸"), (1e3, "10³"), (1.0, "10⁰"), (3e-5, "3×10⁻⁵"),
                                      (2e12, "2×10¹²")])
def test_plain_log_labels(x, label):
    assert PlainLogFormatter(labelOnlyBase=False)(x) == label


def test_log_axis_draws_without_mathtext(tmp_path):
    fig = Figure(figsize=(4, 3))
    ax = fig.subplots()
    ax.plot(np.arange(50), np.logspace(0, -9, 50))
    log_axis(ax)
    fig.savefig(tmp_path / "f.png")
    labels = [t.get_text() for t in ax.yaxis.get_ticklabels(which="both") if t.get_text()]
    assert ax.get_yscale() == "log" and labels
    assert not any("$" in s for s in labels), labels
    assert "10⁻⁶" in labels
