"""Objective functions for optimum motion control (a registry).

``make_objective("posture_manipulability")`` or, from plain data,
``objective_from_config({"name": "weighted_sum", "terms": [...]})``. Every objective is
*maximised*; an unknown name raises with the list of known names.
"""

from .base import OBJECTIVES, Objective, finite_difference_gradient, make_objective, objective_from_config
from .indices import KinematicIndices, kinematic_indices, manipulability_from_jacobian
from . import manipulability as _manipulability  # noqa: F401  (registers the objectives)

__all__ = ["OBJECTIVES", "Objective", "make_objective", "objective_from_config", "finite_difference_gradient",
           "KinematicIndices", "kinematic_indices", "manipulability_from_jacobian"]
