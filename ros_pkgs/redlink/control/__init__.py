"""Controllers and demand generators (pure core, no ROS).

* :class:`ComputedTorqueController`: ``tau = M_hat v + h_hat`` with a PD outer loop.
* :class:`FirstOrderDemandFilter`: the report's ``theta_d0 (1 - exp(-t/tau))`` demand.
"""

from .computed_torque import DEFAULT_OMEGA_N, ComputedTorqueController, ControlOutput
from .demand_filter import FirstOrderDemandFilter

__all__ = ["ComputedTorqueController", "ControlOutput", "DEFAULT_OMEGA_N", "FirstOrderDemandFilter"]
