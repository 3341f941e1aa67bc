"""dejax: workspace exploration and trajectory planning for a bistable DEA soft robot.

Importing dejax switches JAX to float64 (see ``dejax._config``).
"""

from . import _config  # noqa: F401
from . import control, model, simulate
from .model import collocated
from .control import Gains, Reference, pfl_input
from .model import Params, ParamsError, load_params, save_params

__version__ = "0.1.0"

__all__ = [
    "Gains", "Params", "ParamsError", "Reference", "collocated", "control",
    "load_params", "model", "pfl_input", "save_params", "simulate", "__version__",
]
