"""Optimum configuration by downhill simplex over the redundant parameters (lecture §4.3–4.5).

For each CP target ``x`` the redundant parameters ``p`` (the absolute angles of the
distal links, the lecture's φ, φ1, φ2, …) fix the configuration through closed-form
inverse kinematics ``q = IK(x, p)``, so the target is reached exactly and the
optimisation is unconstrained in ``p``:

    maximise  Φ(IK(x, p))  over p ∈ R^(n−2)   (SciPy Nelder–Mead on −Φ)

Parameters for which the wrist cannot be reached, or joint limits are violated, get a
penalty growing with the violation, so the simplex walks back into the feasible set.

Modes:

* ``continuation`` (default): warm-started from the last optima (quadratic extrapolation
  along the path, a simplex sized to the predictor's last error), which keeps the path of
  configurations smooth and needs ~7 (3R) to ~27 (5R) iterations per 1 ms point;
* ``global``: at every point a grid (k <= 3 parameters) or ``n_starts`` Sobol points,
  the best few feasible ones refined by Nelder–Mead until several independent starts
  agree (:meth:`OptimumConfigurationResolver._global`, its report :class:`GlobalSearch`)
  — the lecture's per-point optimum, whose jumps between optima are its "discontinuity
  of velocities";
* when the target specifies the posture φ (lecture §4.5) the last parameter is fixed to
  φ and only the others are optimised (a 3R arm is then solved in closed form).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..mechanisms.closed_chain import ClosureError
from ..mechanisms.serial_chain import SerialChain, unwrap_to, wrap_angle
from ..objectives.manipulability import Manipulability, PostureManipulability
from ..validation import choice, finite_float, positive_float
from .base import RESOLVERS, RedundancyResolver, ResolverStatus, ResolverStep
from . import serial_kernels as sk
from .small_chain import MAX_FREE, PENALTY, argsort_table, nelder_mead_small, small_serial_cost

MODES = ("continuation", "global")
#: Free parameters up to which the global search is a grid; beyond it, Sobol starts.
GRID_MAX_FREE = 3
#: Closed chains: configurations with a transmission index below this count as singular.
#: J carries a relative error ~ε/τ (it divides by det U), so det(J Jᵀ) ~ 1/τ² is computed
#: with one ~ε/τ²: at τ = 1e-6 w keeps ~4 digits, at 1e-8 none (maximising w alone walks
#: into the singularity, the lecture's point, and would stop wherever rounding says).
CLOSED_TAU_FLOOR = 1e-6
_EMPTY = np.zeros(0)   # the cost's empty tail (φ free) and empty prox (no proximity term)


@dataclass(frozen=True)
class GlobalSearch:
    """How sure the last global search is (:meth:`OptimumConfigurationResolver._global`).

    ``kind`` "grid" (up to GRID_MAX_FREE free parameters) or "sobol"; ``starts`` points
    evaluated, ``feasible`` of them reaching the target within the joint limits,
    ``refined`` refined by Nelder–Mead, ``hits`` of those ending within ``rtol`` of the
    best value ``best`` (Φ; None when no start reached the target); ``runner_up`` the best
    other local optimum found (None if none); ``optima`` the distinct optima found.
    """

    kind: str
    starts: int
    feasible: int
    refined: int
    hits: int
    best: float | None
    runner_up: float | None
    optima: int
    confirm: int
    rtol: float

    @property
    def confirmed(self) -> bool:
        """At least ``confirm`` independent refined starts reached the best value."""
        return self.best is not None and self.hits >= self.confirm

    @property
    def estimated_optima(self) -> float:
        """Boender–Rinnooy Kan (1987) estimate of the number of optima, W (N − 1) /
        (N − W − 2), from W distinct optima in N refined starts (inf while N <= W + 2)."""
        n, w = self.refined, self.optima
        return w * (n - 1) / (n - w - 2) if n > w + 2 else math.inf

    @property
    def complete(self) -> bool:
        """No optimum is expected to be missing: :attr:`estimated_optima` < W + 0.5."""
        return self.estimated_optima < self.optima + 0.5

    def text(self) -> str:
        if self.best is None:
            return f"global search: {self.starts} {self.kind} starts ({self.feasible} feasible), none reached the target"
        other = "" if self.runner_up is None else f", next optimum {self.runner_up:.6g}"
        verdict = ("confirmed" if self.confirmed else f"NOT confirmed (fewer than {self.confirm})") + \
            ("" if self.complete else f", {self.estimated_optima:.3g} optima estimated, {self.optima} found")
        return (f"global search: {self.starts} {self.kind} starts ({self.feasible} feasible), {self.refined} refined, "
                f"best {self.best:.6g} reached by {self.hits} within {self.rtol:g}{other}: {verdict}")


@RESOLVERS.register("optimum")
class OptimumConfigurationResolver(RedundancyResolver):
    """Downhill-simplex optimum configuration (see module docstring).

    Parameters
    ----------
    mechanism, objective : see :class:`RedundancyResolver`.
    mode : "continuation" or "global".
    elbow : 2R branch for the first two joints (+1 the lecture's, −1 the mirror).
    n_starts : Sobol starts in global mode for more than 3 free parameters (rounded up to
        a power of two, the sequence's balanced sizes).
    grid : grid points per parameter in global mode for up to 3 free parameters.
    n_refine : how many of the best starts Nelder–Mead refines in global mode (per round
        beyond 3 free parameters).
    max_refine, confirm, separation, rtol, min_feasible, max_starts, screen_xatol : the
        multi-start beyond 3 free parameters (:meth:`_sobol_search`; its report is
        :attr:`last_search`): Sobol starts doubled until ``min_feasible`` are feasible (at
        most ``max_starts``), refined to ``screen_xatol`` (rad) in rounds from starts at
        least ``separation`` rad apart until ``confirm`` reach the best Φ within ``rtol``
        (relative) and no optimum is expected missing, or ``max_refine`` were refined.
    xatol, fatol : Nelder–Mead tolerances on the parameters (rad) and on Φ (global mode and
        cold starts).
    continuation_xatol : the parameter tolerance of the warm-started solves (rad). Φ is
        computed with a rounding error of ~1e-16 |Φ|, so along a direction of curvature h
        the optimum is only resolved to ~sqrt(2e-16 |Φ| / h), ≈ 3e-8 rad for w_p of the
        4R arm on trajectory B (h ≈ 0.007); a simplex shrunk further only wanders in that
        noise (4–7 more iterations per point from 1e-8 to 1e-9 for 3R–5R). Measured on
        trajectory B for 3R–5R, 1e-8 gives the same Φ as 1e-9 to 2e-16 and parameters
        within 6e-7 rad of it, with the same smoothness of the path and of q̈.
    initial_step : simplex size for a cold start (rad).
    continuity_weight : λ of the proximity term λ |p − p_prev|² added in continuation mode
        (units of Φ per rad²); where several configurations are equally good it keeps the
        one nearest the previous point, and it makes a unique optimum lag by only
        ~λ Δp / ∂²Φ per step.
    max_iterations : Nelder–Mead iteration cap per start.
    seed : scrambling seed of the global mode's Sobol starts (runs are reproducible).
    """

    method = "optimum"
    #: The small-chain path's own simplex (small_chain.nelder_mead_small, compiled); False:
    #: SciPy's on the same cost (to compare).
    own_simplex = True
    #: The step after the solve (indices, rates, limits) in plain floats for a serial
    #: chain (serial_kernels.finish, as the gradient-projection step);
    #: False: the base class's numpy path (to compare; equal to ~1e-12 of each field's size).
    fused_finish = True
    #: Warm simplex size = this × the last prediction's error (rad); see :meth:`_continue`.
    SIMPLEX_PER_ERROR = 4.0
    #: Smallest warm simplex, in units of the tolerance; see :meth:`_continue`.
    SIMPLEX_FLOOR = 10.0
    #: After a run-time objective change, the predictor restarts from each new optimum
    #: alone until a warm start lands within this of its prediction (rad; :meth:`_continue`).
    PREDICTOR_SETTLED = 1e-2
    #: Nelder–Mead iteration cap of the multi-start's screening runs (:meth:`_sobol_search`):
    #: 4 free parameters converge in 150–450; an objective that diverges (w of a closed
    #: chain at its singularity) would run to max_iterations from every start.
    SCREEN_MAX_ITERATIONS = 1000

    def __init__(self, mechanism, objective, mode: str = "continuation", elbow: int = 1, n_starts: int = 256,
                 grid: int = 12, n_refine: int = 4, xatol: float = 1e-9, fatol: float = 1e-14,
                 initial_step: float = 0.1, max_iterations: int = 4000, seed: int = 0,
                 continuity_weight: float = 1e-4, continuation_xatol: float = 1e-8, max_refine: int = 16,
                 confirm: int = 2, separation: float = 0.5, rtol: float = 1e-6, min_feasible: int = 64,
                 max_starts: int = 16384, screen_xatol: float = 1e-6, **kwargs):
        self.mode = choice("resolver.mode", mode, MODES)
        self.elbow = 1 if elbow >= 0 else -1
        self.n_starts = int(n_starts)
        self.grid = int(grid)
        self.n_refine = int(n_refine)
        self.max_refine = max(int(max_refine), 1)
        self.confirm = max(int(confirm), 1)
        self.separation = finite_float("resolver.separation", separation, low=0.0)
        self.rtol = positive_float("resolver.rtol", rtol)
        self.min_feasible = max(int(min_feasible), 1)
        self.max_starts = max(int(max_starts), 2)
        self.screen_xatol = positive_float("resolver.screen_xatol", screen_xatol, unit="rad")
        #: The report of the last global search (:class:`GlobalSearch`); None before one.
        self.last_search = None
        self.xatol = positive_float("resolver.xatol", xatol, unit="rad")
        self.fatol = positive_float("resolver.fatol", fatol)
        self.continuation_xatol = positive_float("resolver.continuation_xatol", continuation_xatol, unit="rad")
        self.initial_step = positive_float("resolver.initial_step", initial_step, unit="rad")
        self.max_iterations = int(max_iterations)
        self.seed = int(seed)
        self.continuity_weight = finite_float("resolver.continuity_weight", continuity_weight, low=0.0)
        super().__init__(mechanism, objective, **kwargs)

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_plan"] = None   # a cache, rebuilt on use
        return state

    def _objective_changed(self):
        # At run time (optima to continue from): the predictor settles on the new track first.
        self._settling = getattr(self, "_params", None) is not None
        # The fused cost covers w and w_p of small serial arms (small_chain.small_serial_cost).
        mech = self.mechanism
        self._small = isinstance(mech, SerialChain) and mech.n <= 8 and \
            type(self.objective) in (Manipulability, PostureManipulability)
        # Closed chains of two legs with actuated links: the plain-float IK (ClosedChain.ik_small).
        self._closed_small = hasattr(mech, "ik_small") and not isinstance(mech, SerialChain) and \
            min(mech.k_a, mech.k_b) >= 1

    def reset(self, q0=None):
        mech = self.mechanism
        self._objective_changed()
        self._lengths = np.array(mech.lengths, dtype=float) if isinstance(mech, SerialChain) else None
        self._base = mech.base.tolist() if isinstance(mech, SerialChain) else None
        # Wrapped relative angles lie in [−π, π): limits of ±π (the default) never bind, so
        # the fused cost and the final check skip the test.
        self._limits_bind = not (bool(np.all(mech.q_min <= -math.pi)) and bool(np.all(mech.q_max >= math.pi)))
        self._limit_arrays = (self._limits_bind, np.array(mech.q_min, dtype=float), np.array(mech.q_max, dtype=float))
        super().reset(q0)
        self._params = None if q0 is None else self.redundant_parameters(self.q)
        self._history = [] if self._params is None else [self._params]
        self._settling = False
        self._prediction_error = None  # of the last successful warm start (rad); None: unknown
        self._plan = None

    # ------------------------------------------------------------ inner model
    def _ik(self, x, y, params):
        if isinstance(self.mechanism, SerialChain):
            return self.mechanism.ik_from_redundant(x, y, params, elbow=self.elbow)
        return self.mechanism.ik_from_redundant(x, y, params)

    def _ik_small(self, x, y, params):
        """The configuration of :meth:`_ik` for a small serial chain without its report
        (SerialChain.ik_small, which ik_from_redundant calls there); None where that report
        is needed (an unreachable or non-finite point)."""
        plist = params.tolist()
        for p in plist:
            if not math.isfinite(p):
                return None
        q, _ = self.mechanism.ik_small(x, y, plist, self.elbow)
        return None if q is None else np.array(q)

    def _cost(self, x, y, params):
        """−Φ(IK(x, p)), or a positive penalty growing with the violation."""
        if self._closed_small:
            q, excess = self.mechanism.ik_small(x, y, params.tolist())
            if q is None:
                return PENALTY * (1.0 + excess)
            q = np.array(q)
            mech = self.mechanism
            over = np.maximum(q - mech.q_max, 0.0) + np.maximum(mech.q_min - q, 0.0)
            if over.any():
                return PENALTY * (1.0 + float(over.sum()))
            try:
                if mech.transmission_index(q) < CLOSED_TAU_FLOOR:
                    return PENALTY
                return -float(self.objective.value(mech, q))
            except ClosureError:   # exactly singular (det U = 0): J, hence w, undefined
                return PENALTY
        r = self._ik(x, y, params)
        if not r.ok:
            excess = 1.0
            if math.isfinite(r.distance):
                excess += max(r.distance - r.reach_max, r.reach_min - r.distance, 0.0)
            return PENALTY * excess
        q = r.q
        mech = self.mechanism
        over = np.maximum(q - mech.q_max, 0.0) + np.maximum(mech.q_min - q, 0.0)
        if over.any():
            return PENALTY * (1.0 + float(over.sum()))
        return -float(self.objective.value(mech, q))

    # ---------------------------------------------------------------- finish
    def _finish(self, target, dt, start, q, qd, iterations, status, text, params):
        """The base class's finish for a healthy serial chain: the same
        indices (w, w_p, cond from J Jᵀ and u = J 1), rates (q̇_null = (q − q_prev)/dt)
        and limits as :meth:`RedundancyResolver._finish` in one compiled call
        (:func:`serial_kernels.finish`); anything else (another mechanism, failed joints, the first step, a singular
        Gram matrix, a non-finite rate) takes the base class's path."""
        if not (self.fused_finish and type(self.mechanism) is SerialChain and self._failed is None
                and self.q is not None and qd is None and status == ResolverStatus.OK):
            return super()._finish(target, dt, start, q, qd, iterations, status, text, params)
        plan = self._plan
        if plan is None or plan.mechanism is not self.mechanism:
            plan = self._plan = sk.SerialPlan(self.mechanism)
        n = plan.n
        tgt = np.array((*target.x.tolist(), *target.xd.tolist(), *target.xdd.tolist(),
                        target.phi, target.phid, target.phidd))
        rates = np.empty((3, n))
        ok, w, w_p, cond, at_limit = sk.finish(
            q, (q - self.q) / dt, self.qd, plan.lengths, plan.ones, n, self.uses_posture(target), 0.0, 0.0, tgt, dt,
            plan.qd_max, self._speed_limited, plan.q_min, plan.q_max, rates[0], rates[1], rates[2])
        if not ok:
            return super()._finish(target, dt, start, q, qd, iterations, status, text, params)
        status, text = self._final_status(status, text, at_limit, cond)
        value = self._reported_value(q, w, w_p)
        self.q, self.qd = q, rates[0]
        self._last_index = target.index
        return ResolverStep(q=q, qd=rates[0], qdd=rates[1], objective=self.objective.name, objective_value=value,
                            w=w, w_p=w_p, tau=math.nan, condition_number=cond, redundant_parameters=params,
                            iterations=int(iterations), solve_time=time.perf_counter() - start, status=status,
                            status_text=text, index=target.index, t=target.t)

    # ----------------------------------------------------------------- solve
    def _solve(self, target, dt):
        x, y = float(target.x[0]), float(target.x[1])
        k_total = self.mechanism.n_redundant
        fixed = None
        if self.uses_posture(target):
            fixed = float(target.phi)
        k_free = k_total - (1 if fixed is not None else 0)

        def full(free):
            return np.append(free, fixed) if fixed is not None else np.asarray(free, dtype=float)

        if self._small:
            # The problem as small_serial_cost's arguments after the free parameters.
            problem = (_EMPTY if fixed is None else np.array([fixed]), x - self._base[0], y - self._base[1],
                       self._lengths, self.elbow, *self._limit_arrays,
                       self.objective.name == "posture_manipulability")

            def make_cost(prox=None, lam=0.0):
                """The cost of the free parameters (+ lam |p − prox|² when prox is given)."""
                args = problem + (_EMPTY if prox is None else np.array(prox, dtype=float), float(lam))

                def cost(free):
                    return small_serial_cost(np.asarray(free, dtype=float), *args)
                cost.compiled_args = args   # what the compiled simplex takes after its own arguments
                return cost
        else:
            def make_cost(prox=None, lam=0.0):
                if prox is None:
                    return lambda free: self._cost(x, y, full(free))
                two_pi = 2.0 * math.pi

                def cost(free):
                    d2 = 0.0
                    for a, b in zip(free.tolist(), prox):
                        d = (a - b + math.pi) % two_pi - math.pi
                        d2 += d * d
                    return self._cost(x, y, full(free)) + lam * d2
                return cost

        iterations = 0
        prediction_error = None
        ok_text = "ok"
        if k_free == 0:
            best = np.zeros(0)
        elif self.mode == "global" or self._params is None:
            best, iterations = self._global(make_cost(), k_free, fixed)
            if self.last_search.kind == "sobol":
                ok_text = f"ok; {self.last_search.text()}"
        else:
            best, iterations, prediction_error = self._continue(make_cost, fixed)
        params = full(best)
        q_ik = self._ik_small(x, y, params) if self._small else None
        if self._closed_small:
            # The IK the search's cost used: at the edge of a leg's reach (where the optimum
            # often lies) the full method's other rounding could call the optimum unreachable.
            q_list, _ = self.mechanism.ik_small(x, y, params.tolist())
            q_ik = None if q_list is None else np.array(q_list)
        if q_ik is None:
            r = self._ik(x, y, params)
            if not r.ok:
                self._prediction_error = None
                return (None, None, iterations, ResolverStatus.UNREACHABLE, f"target ({x:.6g}, {y:.6g}) m: {r.reason}",
                        params)
            q_ik = r.q
        mech = self.mechanism
        # What _cost would penalise; wrapped angles cannot violate limits of ±π (the default).
        if (self._limits_bind or not self._small) and not np.all((q_ik <= mech.q_max) & (q_ik >= mech.q_min)):
            self._prediction_error = None
            return None, None, iterations, ResolverStatus.UNREACHABLE, (
                f"target ({x:.6g}, {y:.6g}) m cannot be reached within the joint limits"), params
        q = q_ik if self.q is None else unwrap_to(q_ik, self.q)
        self._params = params
        if self._settling and (prediction_error is None or prediction_error > self.PREDICTOR_SETTLED):
            self._history = [params]    # not on the new objective's track yet: no extrapolation
        else:
            self._settling = False
            self._history = (self._history + [params])[-3:]
        self._prediction_error = prediction_error
        return q, None, iterations, ResolverStatus.OK, ok_text, params

    def _free_part(self, params, fixed):
        return params[:-1] if fixed is not None else params

    def _continue(self, make_cost, fixed):
        """Warm start from the last optima: (free parameters, iterations, prediction error).

        Predictor: quadratic extrapolation of the last three optima along the path (linear
        from two, the last one from one). On a smooth path its error is ~1e-7 rad per 1 ms
        step, at the level of the optima's own rounding noise (a least-squares cubic over
        more points gained only ~1.5 iterations, a cubic extrapolation none).

        Initial simplex: SIMPLEX_PER_ERROR × the error the predictor made at the previous
        point, since the next error is about as large; a simplex much larger than the error
        costs ~2–3 iterations per halving to shrink (the former size of ~5 % of the last
        step was ~1000× the error), a smaller one expands by doubling. It is bounded below
        by SIMPLEX_FLOOR × the tolerance: a simplex within the tolerance passes SciPy's
        termination test at once wherever the gradient of Φ is below fatol / xatol, and
        returns the prediction unrefined (errors up to 4e-4 rad were seen with a floor of 1×).
        Without a previous error (after a reset or a failed point) it is ``initial_step``.

        The extrapolation assumes the optima lie on one smooth track. A new objective at run
        time (:meth:`set_objective`) puts the first optimum far from the last ones: until a
        warm start lands within PREDICTOR_SETTLED of its prediction (on the new track), the
        predictor starts from the newest optimum alone. Extrapolated across that jump, the
        next prediction lay a jump's length beyond it, the simplex found a third optimum
        there, and the warm starts cycled among optima (``manipulability`` set at 2.05 s of
        lecture_4r_B: a 3-period cycle of solutions 1.5 rad apart, passed on by the blend
        as 0.3-2.4 rad steps, diverged the arm). The path's own switches between optima
        (the lecture's discontinuities, coarse steps) keep the extrapolation, as they always
        have: not examined here.
        """
        tol = self.continuation_xatol
        hist = [self._free_part(p, fixed).tolist() for p in self._history]
        last = hist[-1]
        two_pi = 2.0 * math.pi

        def diff(a, b):
            return [(u - v + math.pi) % two_pi - math.pi for u, v in zip(a, b)]

        if len(hist) >= 3:
            d1, d2 = diff(hist[-1], hist[-2]), diff(hist[-2], hist[-3])
            p = [a + 2.0 * u - v for a, u, v in zip(last, d1, d2)]
        elif len(hist) == 2:
            p = [a + u for a, u in zip(last, diff(hist[-1], hist[-2]))]
        else:
            p = last
        err = self._prediction_error
        step = self.initial_step if err is None else \
            min(max(self.SIMPLEX_PER_ERROR * err, self.SIMPLEX_FLOOR * tol), self.initial_step)
        # Where the optimum is not unique (a ridge of equal Φ, as w_p of the 4R arm in the
        # middle of trajectory B) plain warm starts drift along the ridge at high speed;
        # a small proximity term to the previous optimum picks the nearest point of the ridge.
        cost = make_cost(last, self.continuity_weight) if self.continuity_weight > 0.0 else make_cost()
        x0 = np.array(p)
        best, iterations = self._nelder_mead(cost, x0, step, tol)
        error = max(abs(d) for d in diff(best.tolist(), p))
        return best, iterations, error

    def _nelder_mead(self, cost, x0, step, xatol=None, fatol=None, max_iterations=None):
        """SciPy's Nelder–Mead from x0 with an initial simplex of edge ``step``; for the
        fused small-chain cost the same algorithm compiled (:func:`small_chain.nelder_mead_small`),
        which hands back to SciPy only where it would reach ``maxfev``."""
        k = x0.shape[0]
        xatol = self.xatol if xatol is None else xatol
        fatol = self.fatol if fatol is None else fatol
        maxiter = self.max_iterations if max_iterations is None else max_iterations
        if self._small and k <= MAX_FREE and self.own_simplex:
            x, _, nit, _, ok = nelder_mead_small(x0, float(step), xatol, fatol, maxiter, 4 * maxiter,
                                                 *cost.compiled_args, _argsort_table())
            if ok:
                return x, nit   # wrapped by the kernel
        simplex = np.vstack([x0] + [x0 + step * e for e in np.eye(k)])
        from scipy.optimize import minimize   # here: scipy.optimize costs a node 0.4 s at start-up
        res = minimize(cost, x0, method="Nelder-Mead",
                       options={"initial_simplex": simplex, "xatol": xatol, "fatol": fatol,
                                "maxiter": maxiter, "maxfev": 4 * maxiter})
        if not k:
            return res.x, int(res.nit)
        x = wrap_angle(res.x)
        # An optimum at the edge of the feasible set (a leg at full stretch) can fall off it
        # by the wrap's rounding: keep the unwrapped point then.
        off = res.fun < 0.5 * PENALTY <= cost(x)
        return (res.x if off else x), int(res.nit)

    def _global(self, cost, k, fixed):
        """The per-point global search: (free parameters, iterations); its report in
        :attr:`last_search`.

        Up to GRID_MAX_FREE parameters: a grid of ``grid`` points per parameter, the best
        ``n_refine`` refined by Nelder–Mead (the lecture's arms up to 5R). Beyond
        (:meth:`_sobol_search`): a multi-start with a stated certificate.
        """
        if k > GRID_MAX_FREE:
            return self._sobol_search(cost, k, fixed)
        axes = [np.linspace(-math.pi, math.pi, self.grid, endpoint=False)] * k
        starts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, k)
        if self._params is not None:
            starts = np.vstack([self._free_part(self._params, fixed), starts])
        costs = np.array([cost(s) for s in starts])
        order = np.argsort(costs)[: max(1, self.n_refine)]
        best, best_cost, total_it, values = None, math.inf, 0, []
        for i in order:
            x, it = self._nelder_mead(cost, starts[i], self.initial_step)
            total_it += it
            c = cost(x)
            values.append(c)
            if c < best_cost:
                best, best_cost = x, c
        self.last_search = self._report("grid", starts.shape[0], int(np.sum(costs < 0.5 * PENALTY)), values,
                                        best_cost, 1)
        return best, total_it

    def _sobol_search(self, cost, k, fixed):
        """Multi-start over more than GRID_MAX_FREE free parameters (the 6-DOF closed
        chain, serial arms of 6 links and more).

        1. Coverage: a scrambled Sobol sequence over [−π, π)^k seeded by ``seed``
           (deterministic, and even where random starts clump and leave gaps), ``n_starts``
           points, doubled until ``min_feasible`` of them reach the target within the joint
           limits or ``max_starts`` were tried (on the 6-DOF chain 90–99 % of the box does
           not: the former 20 random starts left about two, and the best 4 of 20 refined
           included penalised ones).
        2. Refinement in rounds of ``n_refine`` feasible starts, best first but at least
           ``separation`` rad apart (starts in one basin would only confirm each other), by
           Nelder–Mead to ``screen_xatol``; the best is then polished to ``xatol``.
        3. Stopping rule and certificate: refined values within ``rtol`` of each other are
           one optimum. Rounds stop once ``confirm`` independent starts reached the best
           and the Boender–Rinnooy Kan estimate of the number of optima, W (N − 1) /
           (N − W − 2) for W distinct optima in N refined starts, is below W + 0.5 (no
           optimum is expected to be missing), or after ``max_refine`` starts. The report
           (:class:`GlobalSearch`) says which.
        """
        m = max(int(math.ceil(math.log2(max(self.n_starts, 2)))), 1)
        from scipy.stats import qmc   # here: scipy.stats costs every node 0.7 s at start-up
        sobol = qmc.Sobol(d=k, scramble=True, seed=self.seed)
        starts = (2.0 * sobol.random_base2(m) - 1.0) * math.pi
        if self._params is not None:
            starts = np.vstack([self._free_part(self._params, fixed), starts])
        costs = np.array([cost(s) for s in starts])
        while int(np.sum(costs < 0.5 * PENALTY)) < self.min_feasible and starts.shape[0] < self.max_starts:
            more = (2.0 * sobol.random(starts.shape[0] - (self._params is not None)) - 1.0) * math.pi
            starts = np.vstack([starts, more])
            costs = np.concatenate([costs, [cost(s) for s in more]])
        feasible = costs < 0.5 * PENALTY   # penalties are >= PENALTY; −Φ (+ a small proximity term) below
        chosen = []
        for i in np.argsort(costs, kind="stable"):
            if len(chosen) >= self.max_refine or not feasible[i]:
                break
            if all(float(np.max(np.abs(wrap_angle(starts[i] - starts[j])))) >= self.separation for j in chosen):
                chosen.append(i)
        if not chosen:   # nothing feasible: walk back from the least violation
            chosen = [int(np.argmin(costs))]
        screen_fatol = max(self.fatol, 1e-12)
        values, points, total_it = [], [], 0
        for r in range(0, len(chosen), max(1, self.n_refine)):
            for i in chosen[r:r + max(1, self.n_refine)]:
                x, it = self._nelder_mead(cost, starts[i], self.initial_step, self.screen_xatol, screen_fatol,
                                          min(self.max_iterations, self.SCREEN_MAX_ITERATIONS))
                total_it += it
                c = cost(x)
                if c > costs[i]:   # rounding at the edge of the feasible set: keep the start
                    x, c = starts[i], costs[i]
                values.append(c)
                points.append(x)
            report = self._report("sobol", starts.shape[0], int(feasible.sum()), values, min(values), self.confirm)
            if report.best is not None and report.confirmed and report.complete:
                break
        b = int(np.argmin(values))
        best, it = self._nelder_mead(cost, points[b], 10.0 * self.screen_xatol)
        total_it += it
        best_cost = cost(best)
        if best_cost > values[b]:
            best, best_cost = points[b], values[b]
        values[b] = best_cost
        self.last_search = self._report("sobol", starts.shape[0], int(feasible.sum()), values, best_cost,
                                        self.confirm)
        return best, total_it

    def _report(self, kind, starts, feasible, values, best_cost, confirm):
        """:class:`GlobalSearch` of refined costs ``values`` (−Φ, or penalties)."""
        tol = self.rtol * abs(best_cost) + self.fatol
        if best_cost >= 0.5 * PENALTY:   # no refined start reached the target
            return GlobalSearch(kind, starts, feasible, len(values), 0, None, None, 0, confirm, self.rtol)
        hits = sum(1 for c in values if abs(c - best_cost) <= tol)
        optima = []   # distinct values, one per optimum
        for c in sorted(c for c in values if c < 0.5 * PENALTY):
            if not optima or abs(c - optima[-1]) > self.rtol * abs(optima[-1]) + self.fatol:
                optima.append(c)
        others = [-c for c in optima if abs(c - best_cost) > tol]
        return GlobalSearch(kind, starts, feasible, len(values), hits, -float(best_cost),
                            max(others) if others else None, len(optima), confirm, self.rtol)

    def describe(self):
        return {**super().describe(), "mode": self.mode, "elbow": self.elbow, "xatol": self.xatol,
                "continuation_xatol": self.continuation_xatol}


def _argsort_table():
    """numpy's argsort of every tie pattern (small_chain.argsort_table), built once."""
    global _ARGSORT_TABLE
    if _ARGSORT_TABLE is None:
        _ARGSORT_TABLE = argsort_table()
    return _ARGSORT_TABLE


_ARGSORT_TABLE = None
