"""Dynamics of planar serial chains: models, integrators and the simulated plant.

* :class:`DynamicsModel` (numpy reference), :class:`PinocchioDynamics`,
  :class:`TwoLinkDynamics` (the report's closed form), chosen by
  ``make_dynamics(chain, backend="auto")``; free functions ``mass_matrix(chain, q)``,
  ``bias_forces``, ``forward_dynamics``, ... use the numpy reference.
* ``rk4_step``, ``semi_implicit_euler_step`` (registry :data:`INTEGRATORS`) and the
  adaptive ``integrate_reference``.
* :class:`Plant`: the true arm, stepped by ``step(tau, dt)``.
"""

from .serial_dynamics import (DYNAMICS_BACKENDS, DynamicsModel, PinocchioDynamics, bias_forces,
                              build_pinocchio_model, checked_vector, coriolis_forces, forward_dynamics,
                              gravity_forces, inverse_dynamics, kinetic_energy, make_dynamics, mass_matrix,
                              pinocchio_available, potential_energy, resolve_backend, total_energy)
from .two_link import (TwoLinkDynamics, report_absolute_matrix, report_adjugate, report_bias_forces,
                       report_chain, report_delta_inverse, report_determinant, report_mass_matrix)
from .integrators import (INTEGRATORS, integrate_fixed, integrate_reference, mechanical_ode, rk4_step,
                          semi_implicit_euler_step)
from .plant import DIVERGENCE_SPEED_FACTOR, Plant, PlantState

__all__ = [
    "DYNAMICS_BACKENDS", "DynamicsModel", "PinocchioDynamics", "TwoLinkDynamics", "make_dynamics",
    "resolve_backend", "pinocchio_available", "build_pinocchio_model", "checked_vector",
    "mass_matrix", "bias_forces", "coriolis_forces", "gravity_forces", "forward_dynamics",
    "inverse_dynamics", "kinetic_energy", "potential_energy", "total_energy",
    "report_chain", "report_mass_matrix", "report_bias_forces", "report_determinant",
    "report_absolute_matrix", "report_adjugate", "report_delta_inverse",
    "INTEGRATORS", "rk4_step", "semi_implicit_euler_step", "integrate_fixed", "mechanical_ode",
    "integrate_reference", "Plant", "PlantState", "DIVERGENCE_SPEED_FACTOR",
]
