"""Redundancy resolution with failed joints (lecture §1.1 (3): "no problem if a few
actuators will be broken down").

A failed joint no longer takes part in the task. :meth:`RedundancyResolver.set_failed_joints`
(``locked``, ``limp`` masks or index lists) removes its column from the task Jacobian —
``J_h = J W`` with ``W = diag(healthy)``, which gives the same pseudo-inverse as deleting
the column, its row of ``J_h⁺`` being zero — so every resolved rate of a failed joint is
zero and the task is redistributed over the remaining joints:

    q̇ = J_h⁺ ẋ + (I − J_h⁺ J_h) W k∇Φ,    q̇_failed = 0

(gradient projection on the remaining columns; the Newton corrections of the position
use J_h too, so the failed joints keep their angles in the setpoint).

* **locked** joints are held at their angle (the one the plant locked them at: pass the
  measured ``q`` to ``set_failed_joints`` so the setpoint matches the real arm);
* **limp** joints are *planned as if locked at their current value*: the resolver has no
  way to move them. A limp joint does drift (it is passive), so feed the measured angles
  each step with :meth:`RedundancyResolver.update_failed_positions`; the Newton
  correction then makes the healthy joints absorb the drift.

Resolvers that cannot work on a subset of joints natively (the optimum-configuration
resolver: its closed-form inverse kinematics needs the first two joints, and its
redundant parameters are link angles) are wrapped in
:class:`~redlink.redundancy.fault_tolerant.FaultTolerantResolver`, which switches, while
a joint is failed, to gradient projection on the remaining joints, and resumes their own
method from the current setpoint when every joint is healthy again.

When fewer healthy joints remain than the task has coordinates — 2 for a position task,
3 with the posture φ — the resolver holds the last setpoint with zero velocity and
status ``TOO_FEW_JOINTS``, and says so (never NaN).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..dynamics.failures import failure_masks

__all__ = ["FailedJoints", "required_joints"]


def required_joints(posture: bool) -> int:
    """Healthy joints a task needs: 2 for a planar position, 3 with the posture φ."""
    return 3 if posture else 2


@dataclass(frozen=True, eq=False)
class FailedJoints:
    """Which joints failed, as boolean masks (n,) (read-only)."""

    locked: np.ndarray
    limp: np.ndarray

    @classmethod
    def from_masks(cls, n: int, locked=None, limp=None) -> "FailedJoints | None":
        """Validated masks (see :func:`~redlink.dynamics.failures.failure_masks`); None if none failed."""
        lk, lp = failure_masks(n, locked, limp)
        if not (lk.any() or lp.any()):
            return None
        lk.setflags(write=False)
        lp.setflags(write=False)
        return cls(lk, lp)

    @property
    def failed(self) -> np.ndarray:
        return self.locked | self.limp

    @property
    def healthy(self) -> np.ndarray:
        return ~(self.locked | self.limp)

    @property
    def weights(self) -> np.ndarray:
        """``diag(W)``: 1.0 for a healthy joint, 0.0 for a failed one."""
        return self.healthy.astype(float)

    @property
    def healthy_count(self) -> int:
        return int(self.healthy.sum())

    def text(self) -> str:
        """E.g. ``"joint 1 locked, joints 3, 4 limp"``."""
        parts = []
        for name, mask in (("locked", self.locked), ("limp", self.limp)):
            idx = np.flatnonzero(mask).tolist()
            if idx:
                word = "joint" if len(idx) == 1 else "joints"
                parts.append(f"{word} {', '.join(map(str, idx))} {name}")
        return ", ".join(parts)

    def too_few_text(self, posture: bool) -> str:
        need = required_joints(posture)
        task = "position and posture (x, y, φ)" if posture else "position (x, y)"
        return (f"too few joints: {self.text()}; {self.healthy_count} healthy joint(s) remain but the "
                f"{task} task needs {need}; holding the last setpoint with zero velocity")

    def describe(self) -> dict:
        return {"locked": np.flatnonzero(self.locked).tolist(), "limp": np.flatnonzero(self.limp).tolist()}
