"""Mechanism models and the preset registry.

``make_mechanism("4R")`` builds the lecture's 4R arm; ``MECHANISMS.names()`` lists the
presets. A new mechanism family is one module here plus ``@MECHANISMS.register(name)``.
"""

from .serial_chain import IKResult, SerialChain, solve_2r, unwrap_to, wrap_angle
from .presets import MECHANISMS, make_mechanism
from . import closed_chain  # registers the closed-chain presets
from .closed_chain import ClosedChain

__all__ = ["IKResult", "SerialChain", "solve_2r", "wrap_angle", "unwrap_to", "MECHANISMS", "make_mechanism", "ClosedChain"]
