"""The robot model of eq. (1), ``M q̈ + D(q) q̇ + G(q) = J(q)ᵀ u``, and its collocated form.

``dejax.model`` re-exports the parameter set (``_params``), the dynamics
(``_dynamics``) and, as the subpackage ``dejax.model.collocated``, the change
of coordinates to ``z = [l_DE1, l_DE2, α]`` of eq. (2). Every function is pure
in ``(params, q, ...)``, jittable, vmappable and differentiable.
"""

from ._params import (
    EPS0, SIDES, Array, Params, ParamsError, load_params, params_from_dict, save_params,
    validate_params,
)
from ._dynamics import (
    actuation_jacobian, actuator_lengths, attachment_points, beam_energy, bias_force, bias_force_at,
    damping_matrix, dea_energy, dea_tensions, force_scale, forward_dynamics, generalized_force,
    input_from_voltage, inverse_dynamics, inverse_dynamics_at, inverse_mass, kinetic_energy,
    mass_matrix, mm, passive_force, potential, rotation, solve_2x2, static_input, stiffness,
    static_residual, total_energy, voltage_from_input, yeoh_energy_density,
)
from ._statics import rest_pose, solve_equilibrium
from . import collocated

__all__ = [
    "EPS0", "SIDES", "Array", "Params", "ParamsError", "load_params", "params_from_dict", "save_params",
    "validate_params", "actuation_jacobian", "actuator_lengths", "attachment_points", "beam_energy",
    "bias_force", "bias_force_at", "damping_matrix", "dea_energy", "dea_tensions", "force_scale",
    "forward_dynamics", "generalized_force", "input_from_voltage", "inverse_dynamics",
    "inverse_dynamics_at", "inverse_mass", "kinetic_energy", "mass_matrix", "mm", "passive_force",
    "potential", "rotation", "solve_2x2", "static_input", "stiffness", "total_energy",
    "voltage_from_input", "yeoh_energy_density", "rest_pose", "solve_equilibrium", "static_residual", "collocated",
]
