"""Model identification: fit robot parameters to a measured experiment, with their uncertainty.

The measured voltages drive the model of eq. (1) (zero-order hold between samples) and
Levenberg–Marquardt fits the simulated to the measured ``q(t)`` over the log of named
parameters, with the Jacobian from ``jax.jacfwd`` of the rollout. The Gauss–Newton covariance
gives standard errors, correlations and a ``ParameterDistribution`` for robustness analyses.
"""

from ._errors import IdentificationError
from ._experiment import (
    OUTPUTS,
    Experiment,
    make_experiment,
    multistep_voltage,
    synthesize_experiment,
)
from ._fit import (
    INITIAL_STATES,
    IdentificationResult,
    LMConfig,
    fittable_names,
    identify,
    residual_function,
    summary,
    with_log_params,
)
from ._simulate import MAX_PADDING, SubstepGrid, equilibrium, make_grid, simulate
from ._stats import (
    Covariance,
    ParameterDistribution,
    correlation,
    covariance,
    fit_percent,
    identifiability,
)

__all__ = [
    "INITIAL_STATES",
    "MAX_PADDING",
    "OUTPUTS",
    "Covariance",
    "Experiment",
    "IdentificationError",
    "IdentificationResult",
    "LMConfig",
    "ParameterDistribution",
    "SubstepGrid",
    "correlation",
    "covariance",
    "equilibrium",
    "fit_percent",
    "fittable_names",
    "identifiability",
    "identify",
    "make_experiment",
    "make_grid",
    "multistep_voltage",
    "residual_function",
    "simulate",
    "summary",
    "synthesize_experiment",
    "with_log_params",
]
