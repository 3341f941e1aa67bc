"""dejax: workspace exploration and input-feasible trajectory planning for a bistable DEA soft robot.

The public API (``docs/api.md``)::

    import dejax
    p = dejax.Params()                                   # the default robot (SI units)
    ws = dejax.compute_workspace(p, dejax.Grid(60, 60, 120))   # Algorithm 1, in memory
    r = dejax.plan(p, ws, dejax.Quintic(-24.27, -15.0, 1.0))   # Algorithm 2 + PFL tracking
    r.success, r.goal, r.plan.q, r.closed_loop.q
    r.save("move.h5"); ws.save("ws.h5"); dejax.load_workspace("ws.h5")

Subpackages hold the parts, layered one way: ``model`` → ``workspace`` /
``planning`` → ``control`` and ``simulate`` → results; ``io``, ``plots`` and
``cli`` sit at the edge. Importing dejax switches JAX to float64
(``dejax._config``).
"""

__version__ = "0.2.0"

import importlib
from typing import TYPE_CHECKING

from . import _config  # noqa: F401  (64-bit JAX)
from ._cache import enable_cache

_SUBPACKAGES = ("control", "identify", "model", "planning", "robustness", "simulate", "workspace")
"""Imported on first use (``__getattr__``), so a command loads only the parts it needs."""

_NAMES = {
    "Experiment": ("identify", "Experiment"), "IdentificationError": ("identify", "IdentificationError"),
    "IdentificationResult": ("identify", "IdentificationResult"),
    "ParameterDistribution": ("identify", "ParameterDistribution"),
    "Gains": ("control", "Gains"), "Reference": ("control", "Reference"), "pfl_input": ("control", "pfl_input"),
    "Params": ("model", "Params"), "ParamsError": ("model", "ParamsError"), "collocated": ("model", "collocated"),
    "load_params": ("model", "load_params"), "save_params": ("model", "save_params"),
    "PlanningError": ("planning", "PlanningError"), "PlanResult": ("planning", "PlanResult"),
    "Quintic": ("planning", "Quintic"), "Sine": ("planning", "Sine"), "plan_batch": ("planning", "plan_batch"),
    "plan": ("planning", "plan_task"),
    "Grid": ("workspace", "Grid"), "Workspace": ("workspace", "Workspace"),
    "WorkspaceError": ("workspace", "WorkspaceError"), "compute_workspace": ("workspace", "compute_workspace"),
}
"""The public names defined in the subpackages: ``name -> (subpackage, attribute)``."""


def __getattr__(name: str):
    if name in _SUBPACKAGES:
        return importlib.import_module(f".{name}", __name__)
    if name in _NAMES:
        package, attr = _NAMES[name]
        value = getattr(importlib.import_module(f".{package}", __name__), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # the names as static analysis sees them
    from . import control, identify, model, planning, robustness, simulate, workspace
    from .control import Gains, Reference, pfl_input
    from .identify import Experiment, IdentificationError, IdentificationResult, ParameterDistribution
    from .model import Params, ParamsError, collocated, load_params, save_params
    from .planning import PlanningError, PlanResult, Quintic, Sine, plan_batch
    from .planning import plan_task as plan
    from .workspace import Grid, Workspace, WorkspaceError, compute_workspace

def load_workspace(path, *, params=None) -> "Workspace":
    """Read a workspace file (``Workspace.save``, ``dejax workspace``); see ``dejax.io.load_workspace``."""
    from .io import load_workspace as _load

    return _load(path, params=params)


def load_plan(path):
    """Read a trajectory file's datasets and attributes; see ``dejax.io.read_trajectory``."""
    from .io import read_trajectory

    return read_trajectory(path)


def reproduce(out_dir="out", *, quiet=True, robustness_samples=64):
    """The paper's results on the built-in robot; see ``dejax._reproduce.reproduce``."""
    from ._reproduce import reproduce as _reproduce

    return _reproduce(out_dir, quiet=quiet, robustness_samples=robustness_samples)


__all__ = [
    "robustness", "Experiment", "IdentificationError", "IdentificationResult", "ParameterDistribution", "identify",
    "Gains", "Grid", "Params", "ParamsError", "PlanResult", "PlanningError", "Quintic", "Reference", "Sine",
    "Workspace", "WorkspaceError", "collocated", "compute_workspace", "control", "enable_cache", "load_params",
    "load_plan", "load_workspace", "model", "pfl_input", "plan", "plan_batch", "planning", "reproduce",
    "save_params", "simulate", "workspace", "__version__",
]
