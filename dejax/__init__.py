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

from . import _config  # noqa: F401,E402
from . import control, identify, model, planning, robustness, simulate, workspace  # noqa: E402
from ._cache import enable_cache  # noqa: E402
from .identify import Experiment, IdentificationError, IdentificationResult, ParameterDistribution  # noqa: E402
from .control import Gains, Reference, pfl_input  # noqa: E402
from .model import Params, ParamsError, collocated, load_params, save_params  # noqa: E402
from .planning import PlanningError, PlanResult, Quintic, Sine, plan_batch  # noqa: E402
from .planning import plan_task as plan  # noqa: E402
from .workspace import Grid, Workspace, WorkspaceError, compute_workspace  # noqa: E402


def load_workspace(path, *, params=None) -> Workspace:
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
