"""Dynamics of planar serial chains: models, integrators and the simulated plant.

* :class:`DynamicsModel` (numpy reference), :class:`CompiledDynamics` (numba ABA and
  fused RK4, the default), :class:`PinocchioDynamics`, :class:`TwoLinkDynamics` (the
  report's closed form), chosen by
  ``make_dynamics(chain, backend="auto")``; free functions ``mass_matrix(chain, q)``,
  ``bias_forces``, ``forward_dynamics``, ... use the numpy reference.
* ``rk4_step``, ``semi_implicit_euler_step`` (registry :data:`INTEGRATORS`) and the
  adaptive ``integrate_reference``.
* :class:`ClosedChainDynamics`: a two-leg closed chain (four-bar, five-bar, 6-DOF) in
  its actuated coordinates; ``make_dynamics`` (:mod:`.backends`, the one registry the
  backends register into) accepts either kind.
* :class:`Plant`: the true arm, stepped by ``step(tau, dt)``; joint failures
  (:mod:`redlink.dynamics.failures`: locked / limp joints, :class:`FaultTolerantController`).
"""

from .backends import DYNAMICS_BACKENDS, make_dynamics, resolve_backend
from .serial_dynamics import (DynamicsModel, PinocchioDynamics, bias_forces, build_pinocchio_model, checked_vector,
                              coriolis_forces, forward_dynamics, gravity_forces, inverse_dynamics, kinetic_energy,
                              mass_matrix, pinocchio_available, potential_energy, total_energy)
from .compiled import CompiledDynamics, compiled_available
from .two_link import (TwoLinkDynamics, report_absolute_matrix, report_adjugate, report_bias_forces,
                       report_chain, report_delta_inverse, report_determinant, report_mass_matrix)
from .integrators import (INTEGRATORS, integrate_fixed, integrate_reference, mechanical_ode, rk4_step,
                          semi_implicit_euler_step)
from .closed_chain_dynamics import DEFAULT_SINGULAR_TAU, ClosedChainDynamics
from .failures import (JOINT_MODES, FaultTolerantController, JointModes, failure_masks, lock_impact,
                       locked_forward_dynamics)
from .plant import DIVERGENCE_SPEED_FACTOR, Plant, PlantState

__all__ = [
    "DYNAMICS_BACKENDS", "DynamicsModel", "PinocchioDynamics", "TwoLinkDynamics", "CompiledDynamics",
    "make_dynamics", "resolve_backend", "pinocchio_available", "compiled_available", "build_pinocchio_model",
    "checked_vector",
    "mass_matrix", "bias_forces", "coriolis_forces", "gravity_forces", "forward_dynamics",
    "inverse_dynamics", "kinetic_energy", "potential_energy", "total_energy",
    "report_chain", "report_mass_matrix", "report_bias_forces", "report_determinant",
    "report_absolute_matrix", "report_adjugate", "report_delta_inverse",
    "INTEGRATORS", "rk4_step", "semi_implicit_euler_step", "integrate_fixed", "mechanical_ode",
    "integrate_reference", "Plant", "PlantState", "DIVERGENCE_SPEED_FACTOR",
    "ClosedChainDynamics", "DEFAULT_SINGULAR_TAU",
    "JOINT_MODES", "JointModes", "FaultTolerantController", "failure_masks", "lock_impact",
    "locked_forward_dynamics",
]
