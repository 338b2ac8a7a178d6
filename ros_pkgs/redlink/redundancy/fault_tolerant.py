"""Fault tolerance of a resolver by composition: gradient projection on the remaining joints.

A resolver whose method cannot work on a subset of joints (``native_failed_joints``
False: the optimum-configuration resolver, whose closed-form inverse kinematics needs the
first two joints and whose redundant parameters are link angles) is wrapped, as
:class:`~redlink.dynamics.failures.FaultTolerantController` wraps the controller: while a
joint is failed, :class:`FaultTolerantResolver` steps a
:class:`~redlink.redundancy.gradient_projection.GradientProjectionResolver` on the remaining
joints (same objective, gain :data:`FALLBACK_GAIN`) from the wrapped resolver's setpoint
and hands the result back; when every joint is healthy again the wrapped resolver resumes
its own method from the current setpoint (:meth:`RedundancyResolver.set_failed_joints`).
:func:`redlink.scenario.build_resolver` builds it; everything else is the wrapped
resolver's own (attributes are read and written through).
"""

from __future__ import annotations

from .gradient_projection import GradientProjectionResolver

__all__ = ["FaultTolerantResolver", "FALLBACK_GAIN"]

#: Null-space gain of the gradient-projection fallback (1/s for Φ in m²; the lecture
#: scenarios use 1–20).
FALLBACK_GAIN = 1.0

_OWN = ("resolver", "fallback")


class FaultTolerantResolver:
    """``resolver`` (a :class:`~redlink.redundancy.base.RedundancyResolver`), with gradient
    projection on the remaining joints while a joint is failed (module docstring)."""

    def __init__(self, resolver):
        object.__setattr__(self, "resolver", resolver)
        object.__setattr__(self, "fallback", GradientProjectionResolver(
            resolver.mechanism, resolver.objective, gain=FALLBACK_GAIN, condition_limit=resolver.condition_limit,
            tau_threshold=resolver.tau_threshold))

    # Everything but the two steps is the wrapped resolver's.
    def __getattr__(self, name):
        if name in _OWN or name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.resolver, name)

    def __setattr__(self, name, value):
        if name in _OWN:
            object.__setattr__(self, name, value)
        else:
            setattr(self.resolver, name, value)

    def _falls_back(self, target) -> bool:
        """True while a joint is failed and enough healthy ones remain for the task (with
        too few, the wrapped resolver holds and says so)."""
        r = self.resolver
        failed = r.failed_joints
        if failed is None or r.native_failed_joints:
            return False
        return failed.healthy_count >= (3 if r.uses_posture(target) else 2) and target.is_finite()

    def step(self, target, dt: float):
        if not self._falls_back(target):
            return self.resolver.step(target, dt)
        return self._fallback_step(target, dt, keep_limits=False)

    def _fallback_step(self, target, dt: float, keep_limits: bool):
        """The fallback's step from the wrapped resolver's state, stored back into it;
        ``keep_limits``: with gradient projection's clamping loop (``resolve``)."""
        r, fb = self.resolver, self.fallback
        fb.objective = r.objective
        fb._failed = r.failed_joints
        fb.q, fb.qd, fb._last_index = r.q, r.qd, r._last_index
        out = fb._step_within_limits(target, dt) if keep_limits else fb.step(target, dt)
        r.q, r.qd, r._last_index = fb.q, fb.qd, fb._last_index
        out.status_text = (f"{out.status_text} ({r.method} resolver with {r.failed_joints.text()}: "
                           f"gradient projection on the remaining joints)")
        return out

    def resolve(self, target, dt: float):
        """:meth:`RedundancyResolver.resolve` of the wrapped resolver, or while a joint is
        failed the fallback's step with the joint-limit guarantee (a run-time change being
        blended in ends: the method changed anyway)."""
        if not self._falls_back(target):
            return self.resolver.resolve(target, dt)
        self.resolver._blend = None
        return self.resolver._within_limits(self._fallback_step(target, dt, keep_limits=True))
