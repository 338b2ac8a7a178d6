"""Redundancy resolution: one base class, two resolvers (optimum configuration by
downhill simplex; gradient projection)."""

from .base import RESOLVERS, RedundancyResolver, ResolverStatus, ResolverStep, jdot_qd, pseudo_inverse
from .gradient_projection import GradientProjectionResolver
from .optimum import OptimumConfigurationResolver


def make_resolver(method: str, mechanism, objective, **params) -> RedundancyResolver:
    """Build a registered resolver ("optimum" or "gradient_projection")."""
    return RESOLVERS.create(method, mechanism=mechanism, objective=objective, **params)


__all__ = ["RESOLVERS", "RedundancyResolver", "ResolverStatus", "ResolverStep", "GradientProjectionResolver",
           "OptimumConfigurationResolver", "make_resolver", "pseudo_inverse", "jdot_qd"]
