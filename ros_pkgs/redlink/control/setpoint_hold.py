"""What a real-time controller tracks when the setpoints stop arriving in time (issue 12).

In real time the controller answers state k with the newest setpoint stamped at or before
t_k. When the resolver falls behind, that setpoint gets old, and tracking it as it is
(position and velocity of a moment long past) drives the arm with a velocity that no
longer belongs to its position; when the setpoints resume, the newest one can be far
from where the arm was held. :class:`SetpointHold` defines what is consistent:

* a setpoint at most ``hold_after`` periods old is tracked ("live"): as it is for its own
  step, without its acceleration feed-forward for a later one (an acceleration belongs to
  its own period: applied over several, it drove the arm to speeds that RK4 at 1 ms could
  not integrate, and a real-time run under load diverged);
* an older one is **held**: its position (or the last reference, if an approach was under
  way) with zero velocity and acceleration;
* when fresh setpoints come back after a hold, or the reference would land more than
  ``JUMP`` from where the last one was heading (q + q̇ dt: targets skipped in between,
  during an approach too), the reference **approaches** them over
  T = max(``blend``, 1.875 |e0|∞ / ``approach_speed``) seconds instead of jumping:
  q_ref = q_sp + (1 − s(u)) e0, with e0 the offset between the held position and the first
  fresh setpoint, u the elapsed fraction of T (the approach adds at most
  ``approach_speed`` to the setpoints' own speed) and s the quintic 10u³ − 15u⁴ + 6u⁵ (s, s', s'' = 0 at u = 0; s = 1, s' = s'' = 0
  at u = 1), and the velocity and acceleration references differentiated alike, so the
  reference is continuous in position and reaches the live setpoint with its velocity.

Lockstep never needs it: every state is answered with the setpoint of its own step.

A managed controller that is deactivated (lifecycle, redlink_nodes.lifecycle) holds on
purpose, and both ends of that hold are continuous in the reference's position, velocity
and acceleration (but for the path's own acceleration feed-forward, which stops), so
the torque does not jump:

* :meth:`SetpointHold.hold` (q0, q̇0: the last reference) first **stops**: the velocity
  falls as q̇0 (1 − s(u)) over T_s = max(``RESUME_BLEND``, 1.875 |q̇0|∞ / ``ACCELERATION``)
  (peak deceleration ``ACCELERATION``), i.e. q_ref = q0 + q̇0 T_s (u − S(u)),
  S(u) = 2.5u⁴ − 3u⁵ + u⁶ (∫s), and then holds q_h = q0 + q̇0 T_s / 2 at rest whatever the
  setpoints do;
* :meth:`SetpointHold.release` resumes the setpoints **from rest**: the approach blends the
  hold into them, q_ref = q_h + s(u) (q_sp − q_h), which starts at (q_h, 0, 0) and ends on
  the setpoint with its velocity and acceleration, over
  T = max(``RESUME_BLEND``, 1.875 |e0|∞ / ``approach_speed``, √(5.77 |e0|∞ / ``ACCELERATION``)),
  e0 = q_sp − q_h at re-activation (the last term keeps the approach's own acceleration,
  5.77 |e0| / T² at most, under ``ACCELERATION``; the gap still grows by the path's speed
  while the approach lasts).

The approach after a fall-behind keeps the setpoints' velocity from its first step, as it
always has.
"""

from __future__ import annotations

import numpy as np

#: Periods after which a setpoint is held at rest: 50, the generator's default lead
#: (trajectory.lookahead), i.e. 50 ms at 1 kHz. With 5, a loaded machine (the resolver's
#: process starved for tens of ms) held the arm at rest for most of a fast 0.5 s path.
HOLD_AFTER = 50
BLEND = 0.05        # s: the shortest approach from a held position to the live setpoints
APPROACH_SPEED = 2.0  # rad/s: the approach's own peak joint speed (it lasts longer for a larger offset)
#: rad: a live setpoint farther than this from where the last reference was heading
#: (q + q̇ dt) is a jump (setpoints skipped by a resolver that fell behind) and is approached
JUMP = 0.05
#: s: the shortest approach after a deliberate hold (a deactivated controller): longer than
#: BLEND, so that the quintic's jerk (60 |e| / T³) changes the torque by little per period.
RESUME_BLEND = 0.25
#: rad/s²: the peak acceleration a deliberate stop or resume adds to the reference.
ACCELERATION = 2.0


class SetpointHold:
    """``reference(k, j, q, qd, qdd)`` -> (q_ref, qd_ref, qdd_ref, mode) for state k and the
    newest setpoint j ≤ k; mode is "live", "held" or "approach"."""

    def __init__(self, dt: float, hold_after: int = HOLD_AFTER, blend: float = BLEND,
                 approach_speed: float = APPROACH_SPEED):
        self.dt = dt
        self.hold_after = hold_after
        self.min_blend = max(blend, dt)
        self.blend = self.min_blend
        self.approach_speed = approach_speed
        self.held: np.ndarray | None = None     # the held position while holding
        self.offset: np.ndarray | None = None   # e0 of the approach under way
        self.approach_start = 0
        self.last_q: np.ndarray | None = None
        self.last_qd: np.ndarray | None = None
        self.forced = False                      # held on purpose (hold()) until release()
        self.from_rest = False                   # the approach under way starts at rest (after release())
        self._held_start: np.ndarray | None = None   # q_h of the approach from rest
        self.stop: tuple | None = None           # (k0, q0, qd0, T_s) of the stop under way

    @property
    def engaged(self) -> bool:
        """True while holding or approaching: the reference is not the setpoint as it is."""
        return self.forced or self.held is not None or self.offset is not None

    def hold(self, q, qd=None, k: int = 0) -> None:
        """Hold on purpose from the next :meth:`reference` on, whatever the setpoints, until
        :meth:`release`: ``q`` (rad) at rest, or, given the velocity ``qd`` (rad/s) the
        reference had at step ``k``, after stopping from (q, qd) (module docstring)."""
        self.forced = True
        self.offset = None
        q = np.array(q, dtype=float)
        if qd is None or not np.any(qd):
            self.held, self.stop = q, None
            return
        qd = np.array(qd, dtype=float)
        duration = max(RESUME_BLEND, self.dt, 1.875 * float(np.abs(qd).max()) / ACCELERATION)
        self.stop = (k, q, qd, duration)
        self.held = q + 0.5 * duration * qd

    def release(self) -> None:
        """End a :meth:`hold`: the next fresh setpoint is approached from the held
        configuration at rest (continuous in position, velocity and acceleration)."""
        if self.forced:
            self.forced = False
            self.from_rest = True
            if self.stop is not None:   # still stopping: approach from where the stop had come
                where = self.stop[1] if self.last_q is None else self.last_q
                self.held, self.stop = np.array(where, dtype=float), None

    def reference(self, k: int, j: int, q, qd, qdd):
        if self.forced and self.stop is not None:
            k0, q0, qd0, duration = self.stop
            u = (k - k0) * self.dt / duration
            if u < 1.0:
                s = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
                s1 = 30.0 * u * u * (1.0 - u) ** 2 / duration
                big_s = u ** 4 * (2.5 + u * (-3.0 + u))
                ref = (q0 + qd0 * duration * (u - big_s), qd0 * (1.0 - s), -qd0 * s1)
                self.last_q, self.last_qd = ref[0], ref[1]
                return (*ref, "held")
            self.stop = None                    # at rest in q_h = self.held
        if self.forced or k - j > self.hold_after:
            if self.held is None:
                self.held = np.array(q if self.last_q is None else self.last_q, dtype=float)
                self.offset = None
            zero = np.zeros_like(self.held)
            self.last_qd = zero
            return self.held, zero, zero, "held"
        if k > j:
            qdd = np.zeros_like(qdd)              # no acceleration feed-forward beyond its own step
        if self.held is not None:                  # fresh again: approach from the held position
            self._held_start = self.held
            self._approach(k, self.held - q)
            self.held = None
        if self.from_rest and self.offset is not None:
            return self._resume(k, q, qd, qdd)     # after a deliberate hold: from rest
        ref = self._blended(k, q, qd, qdd)
        if self.last_q is not None and np.abs(ref[0] - (self.last_q + self.last_qd * self.dt)).max() > JUMP:
            # A jump (targets skipped by a resolver catching up), during an approach too:
            # approach the new setpoints from the last reference instead.
            self._approach(k, self.last_q - q)
            ref = self._blended(k, q, qd, qdd)
        self.last_q, self.last_qd = ref[0], ref[1]
        return ref

    def _approach(self, k: int, offset: np.ndarray) -> None:
        """Start an approach at state k: e0 = ``offset``, over T (module docstring; after a
        deliberate hold, ``from_rest``, at least the resume's T)."""
        self.offset = offset
        self.approach_start = k
        gap = float(np.abs(offset).max())
        shortest = max(RESUME_BLEND, self.dt, np.sqrt(5.77 * gap / ACCELERATION)) if self.from_rest \
            else self.min_blend
        self.blend = max(shortest, 1.875 * gap / self.approach_speed)

    def _blended(self, k: int, q, qd, qdd):
        """The reference for state k: the setpoint plus what is left of the approach's offset."""
        if self.offset is not None:
            u = (k - self.approach_start) * self.dt / self.blend
            if u >= 1.0:
                self.offset = None
            else:
                s = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
                s1 = 30.0 * u * u * (1.0 - u) ** 2 / self.blend
                s2 = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / self.blend ** 2
                e0 = self.offset
                return q + (1.0 - s) * e0, qd - s1 * e0, qdd - s2 * e0, "approach"
        return q, qd, qdd, "live"

    def _resume(self, k: int, q, qd, qdd):
        """The approach after :meth:`release`: q_ref = q_h + s(u) (q_sp − q_h), with q_h the
        held configuration (``approach_start``'s q_sp + offset), differentiated with the
        setpoint's own motion: q̇_ref = s q̇_sp + s' (q_sp − q_h),
        q̈_ref = s q̈_sp + 2 s' q̇_sp + s'' (q_sp − q_h). At u = 0 that is (q_h, 0, 0), the hold."""
        u = (k - self.approach_start) * self.dt / self.blend
        if u >= 1.0:
            self.offset = None
            self.from_rest = False
            self.last_q, self.last_qd = q, qd
            return q, qd, qdd, "live"
        held = self._held_start
        s = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
        s1 = 30.0 * u * u * (1.0 - u) ** 2 / self.blend
        s2 = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / self.blend ** 2
        e = q - held
        ref = (held + s * e, s * qd + s1 * e, s * qdd + 2.0 * s1 * qd + s2 * e)
        self.last_q, self.last_qd = ref[0], ref[1]
        return (*ref, "approach")
