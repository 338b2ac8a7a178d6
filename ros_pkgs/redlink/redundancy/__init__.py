"""Redundancy resolution: one base class, three resolvers (optimum configuration by
downhill simplex; gradient projection; segmented gradient projection)."""

from .base import RESOLVERS, RedundancyResolver, ResolverStatus, ResolverStep, jdot_qd, pseudo_inverse
from .fault_tolerant import FaultTolerantResolver
from .gradient_projection import GradientProjectionResolver
from .segmented import SegmentedResolver
from .optimum import OptimumConfigurationResolver


def make_resolver(method: str, mechanism, objective, **params) -> RedundancyResolver:
    """Build a registered resolver ("optimum", "gradient_projection" or "segmented")."""
    return RESOLVERS.create(method, mechanism=mechanism, objective=objective, **params)


def warm_up() -> bool:
    """Compile (or load from numba's cache) the resolvers' kernels with the argument types
    they use: one optimum and one gradient-projection step on the 4R arm, with and without
    the posture, healthy and with a locked joint. ``scripts/setup.sh`` calls it once so no
    node compiles at start-up. True when numba compiled them."""
    import numpy as np  # noqa: PLC0415

    from ..mechanisms import make_mechanism  # noqa: PLC0415
    from ..objectives import make_objective  # noqa: PLC0415
    from ..trajectory import CartesianSample  # noqa: PLC0415
    from .serial_kernels import gradient_projection_step  # noqa: PLC0415

    mech = make_mechanism("4R")
    q0 = np.array([0.4, 0.5, 0.6, 0.7])
    x0 = mech.forward_kinematics(q0)
    for posture in (False, True):
        sample = CartesianSample(t=0.0, x=x0[:2], xd=np.zeros(2), xdd=np.zeros(2), phi=x0[2],
                                 phi_specified=posture)
        for objective in ("manipulability", "posture_manipulability", "joint_limit_margin"):
            for method in ("optimum", "gradient_projection"):
                res = make_resolver(method, mech, make_objective(objective))
                res = res if res.native_failed_joints else FaultTolerantResolver(res)
                res.reset(q0)
                res.step(sample, 1e-3)
                res.step(sample, 1e-3)
                res.set_failed_joints(locked=[1])
                res.step(sample, 1e-3)
    return hasattr(gradient_projection_step, "signatures")


__all__ = ["RESOLVERS", "RedundancyResolver", "FaultTolerantResolver", "ResolverStatus", "ResolverStep", "GradientProjectionResolver", "SegmentedResolver",
           "OptimumConfigurationResolver", "make_resolver", "pseudo_inverse", "jdot_qd", "warm_up"]
