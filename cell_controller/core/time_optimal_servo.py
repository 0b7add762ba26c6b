"""Fine-motion terminal control for multi-joint arms (no rclpy): a proximate time-optimal servo.

Each joint follows a proximate time-optimal servo (PTOS; Workman 1987, Franklin, Powell and
Workman, *Digital Control of Dynamic Systems*, 3rd ed., §14.2) on top of computed torque: the
joint's desired acceleration comes from the double integrator's switching curve, derated, with
a linear zone near the target so that it does not chatter, and the effort is

    τ = sat(M(q) q̈_des + h(q, q̇)),  h = C(q, q̇)q̇ + g(q) + τ_f(q̇)

through the model's inverse dynamics. Per joint, with e = q* − q (rad), v = q̇ − q̇* (rad/s),
the usable accelerations a⁺ (upwards) and a⁻ (downwards, both ≥ 0, rad/s²) and a_b the one
that brakes a motion towards the target (a⁻ for e > 0, a⁺ for e < 0):

    f(e) = (k₁/k₂) e                                   for |e| ≤ y_l = a_b / k₁
    f(e) = sign(e) (sqrt(2 α a_b |e|) − a_b / k₂)       beyond
    q̈_des = clip(k₂ (f(e) − v), −a⁻, a⁺)

f is the target velocity as a function of the error: the time-optimal braking curve
v = sqrt(2 a |e|) with the acceleration derated by α, shifted so that it joins the linear
zone (C¹ at y_l because α = 2 k₁ / k₂²). Inside the linear zone the law is exactly computed
torque with Kp = k₁, Kd = k₂ (:mod:`cell_controller.core.computed_torque`), so near the
target the two laws coincide.

The usable accelerations a⁺, a⁻ (rad/s², per joint and direction) are estimated from the
model at every call, unless given (``usable_acceleration_rads2``): the torque left after h
(gravity, Coriolis, the model's friction), τmax ∓ h, over the diagonal of M is what each joint
gets alone, times ``acceleration_margin``. The coupling Σₖ≠ⱼ Mⱼₖ q̈ₖ is not reserved by
default (``coupling_bound = "none"``): the effort is saturated at the model's limits
(:meth:`Model.saturate`), and the feedback on the switching curve absorbs the acceleration the
coupling takes, so an optimistic estimate costs accuracy, never the limits.
``coupling_bound = "worst_case"`` scales every joint's acceleration by one common factor
s ≤ 1 until every torque stays within its limit whatever signs the others take at the same
time (worst case over the box): the commanded accelerations are then always achieved, but on
the PUMA it plans with about half the torque and was slower (h9's measurement, 2026-12-14:
settled/T* median 1.40 alone from the start, against 1.20 without it, plant = model).

Each joint settles on its own; arrivals are not coordinated (not needed for a rest target).

On a model with a fused kernel (a 3-joint arm's closed form under numba,
:mod:`cell_controller.core.servo_kernels`: the PUMA, the UR5, with or without velocity
limits) the single-state :meth:`~TimeOptimalServoController.effort` runs compiled, the same
arithmetic as the numpy path (equal to rounding, tested to 1e-9); batches
(:meth:`~TimeOptimalServoController.efforts`) stay on numpy.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cell_controller.core.disturbance_observer import (DisturbanceObserver,
                                                       DisturbanceObserverSettings)
from cell_controller.core.fine_motion import FineMotionController
from cell_controller.core.servo_kernels import fused_kernels, pack_parameters
from cell_tables.errors import ConfigError

#: Floor of the usable acceleration (rad/s²): keeps the linear zone finite where the model
#: leaves no torque (an extreme state); the effort is saturated anyway.
MIN_USABLE_ACCELERATION_RADS2 = 1e-3

#: What the usable accelerations reserve for the coupling between the joints.
COUPLING_BOUNDS = ("none", "worst_case")


@dataclasses.dataclass(frozen=True)
class TimeOptimalServoGains:
    """Gains of the proximate time-optimal servo, per joint where a tuple.

    ``kp`` (1/s²) and ``kd`` (1/s): the linear zone near the target (k₁, k₂ of PTOS; there it is
    computed torque with these gains). They also fix the braking curve's derating
    α = 2 kp / kd² (dimensionless), which must lie in (0, 1]. The defaults kp = 6400, kd = 120
    (α = 0.89, poles at −60 ± 52j /s) sit near the 10 ms hold's deadbeat gains (1/Δt² = 10⁴,
    1.5/Δt = 150, α = 0.89, at rest in two periods), so the linear zone y_l = a/kp is a few
    mrad and its tail short; braking is planned at 89 % of the usable acceleration, the rest
    absorbs the hold's delay. Measured on the PUMA (plant = model, alone from the start)
    they were the best of kp ∈ {2500, 4900, 6400, 10⁴}, α ∈ {0.6 … 0.89}.
    ``acceleration_margin`` (dimensionless, (0, 1]): the share of the model's usable
    acceleration the law plans with. ``usable_acceleration_rads2`` (rad/s², per joint, both
    directions): fixed usable accelerations instead of the per-state estimate (empty: estimate).
    ``coupling_bound``: ``"none"`` or ``"worst_case"`` (see the module docstring).
    ``settle_position_tol_rad`` (rad), ``settle_velocity_tol_rads`` (rad/s): settled.
    ``observer_time_constant_s`` (s): the low-pass of a disturbance observer
    (:mod:`cell_controller.core.disturbance_observer`) whose estimate d̂ of the unmodelled
    torque the law compensates (h − d̂ in place of h, in the effort and in the usable
    accelerations); negative (the default): no observer, the law as above.
    ``observer_zone_rad`` (rad): d̂ is compensated only on the joints within this error of
    the target (inf: everywhere; the estimate is updated everywhere). ``period_s`` (s):
    the controller period, the observer's Δt and the horizon of the velocity guard
    (:meth:`TimeOptimalServoController.limit_velocity`) (set from the tables' Δt by
    :func:`~cell_controller.core.fine_motion_laws.with_period`).
    """

    kp: tuple = (6400.0,)
    kd: tuple = (120.0,)
    acceleration_margin: float = 1.0
    usable_acceleration_rads2: tuple = ()
    coupling_bound: str = "none"
    settle_position_tol_rad: float = 0.02
    settle_velocity_tol_rads: float = 0.05
    observer_time_constant_s: float = -1.0
    observer_zone_rad: float = float("inf")
    period_s: float = 0.01


class TimeOptimalServoController(FineMotionController):
    """PTOS per joint through the inverse dynamics of ``model`` (``inverse_dynamics(q, qd,
    qdd)``, batched over leading axes).

    :class:`cell_controller.core.fine_motion.FineMotionController`'s interface (``effort``,
    ``errors``, ``settled``, attributes ``model``, ``gains``, ``n_joints``).

    ``fused``: run :meth:`effort` through the fused kernel of
    :mod:`cell_controller.core.servo_kernels` (compiled here, a few seconds once per
    process): None where the model has one (the default), False never (the numpy path),
    True always (a model without one raises :class:`ConfigError`). The kernel needs
    ``coupling_bound = "none"``.
    """

    def __init__(self, model, gains: TimeOptimalServoGains = TimeOptimalServoGains(), *,
                 fused: bool | None = None):
        if not callable(getattr(model, "inverse_dynamics", None)):
            raise ConfigError(f"the time-optimal servo needs a model with inverse_dynamics; "
                              f"{type(model).__name__} has none")
        super().__init__(model, gains)
        if not (np.all(self._kp > 0.0) and np.all(self._kd > 0.0)):
            raise ConfigError(f"time-optimal servo: kp and kd must be > 0, got "
                              f"{tuple(self._kp)} / {tuple(self._kd)}")
        self._alpha = 2.0 * self._kp / self._kd ** 2
        if not np.all(self._alpha <= 1.0 + 1e-12):
            raise ConfigError(f"time-optimal servo: the braking derating α = 2 kp / kd² must "
                              f"be ≤ 1 (kd ≥ sqrt(2 kp)); got α = {tuple(self._alpha)}")
        if not 0.0 < gains.acceleration_margin <= 1.0:
            raise ConfigError(f"time-optimal servo: acceleration_margin must be in (0, 1], "
                              f"got {gains.acceleration_margin!r}")
        if gains.coupling_bound not in COUPLING_BOUNDS:
            raise ConfigError(f"time-optimal servo: coupling_bound: expected one of "
                              f"{list(COUPLING_BOUNDS)} instead of {gains.coupling_bound!r}")
        n = self.n_joints
        self._fixed_acceleration = None
        if len(gains.usable_acceleration_rads2):
            fixed = np.broadcast_to(np.asarray(gains.usable_acceleration_rads2, float),
                                    (n,)).copy()
            if not np.all(np.isfinite(fixed) & (fixed > 0.0)):
                raise ConfigError(f"time-optimal servo: usable_acceleration_rads2 must be "
                                  f"finite and > 0, got {tuple(fixed)}")
            self._fixed_acceleration = fixed
        self._unit_accelerations = np.vstack([np.zeros(n), np.eye(n)])   # (n + 1, n)
        # ID(q, q̇, q̈) = M(q) q̈ + bias(q, q̇) + τ_f(q̇) where the model offers those terms.
        self._split_dynamics = all(callable(getattr(model, name, None)) for name in
                                   ("mass_matrix", "bias_effort", "friction_effort"))
        self._fused_request = fused
        # |q̇| ≤ the model's velocity limits (state constraints of the tables, the OCP and the
        # plant's URDF): None where every joint's is infinite (the PUMA as shipped).
        limits = np.broadcast_to(np.asarray(getattr(model, "velocity_limits", np.inf), float),
                                 (n,))
        self._velocity_limits = limits.copy() if np.isfinite(limits).any() else None
        self._observer = None
        if gains.observer_time_constant_s >= 0.0:
            self._observer = DisturbanceObserver(n, DisturbanceObserverSettings(
                period_s=gains.period_s, time_constant_s=gains.observer_time_constant_s,
                limit_nm=tuple(float(x) for x in model.effort_limits)))
            # The observed law runs on numpy (the fused kernel has no disturbance input),
            # its M and h from the model's fastest single-state evaluation where it has one.
            small = getattr(model, "small_batch_model", None)
            small = small() if callable(small) else model
            self._observed_terms = self if small is model else TimeOptimalServoController(
                small, dataclasses.replace(gains, observer_time_constant_s=-1.0), fused=False)
        self._attach_kernels()

    # ----------------------------------------------------------------- the fused kernel
    #: The kernels of :class:`~cell_controller.core.servo_kernels.FusedKernels` this law's
    #: decisions call (compiled at construction).
    _kernel_entries = ("servo",)
    #: Whether those kernels honour the model's velocity limits (the servo's do; a law
    #: whose kernels do not keeps its numpy path on a model with limits).
    _kernels_honour_velocity_limits = True

    def _kernel_model(self):
        """The model the fused kernel must reproduce: the one the numpy path evaluates."""
        return self.model

    def _attach_kernels(self):
        """Set ``_kernels`` (or None) and the packed parameters for them, per ``fused``."""
        self._kernels = None
        if self._fused_request is False:
            return
        if self._velocity_limits is not None and not self._kernels_honour_velocity_limits:
            if self._fused_request:
                raise ConfigError(f"{type(self).__name__}: fused: the fused kernel has no "
                                  f"velocity limits; the model has "
                                  f"{tuple(self._velocity_limits)} rad/s")
            return
        kernel_model = self._kernel_model()
        kernels = (fused_kernels(kernel_model) if self.gains.coupling_bound == "none"
                   else None)
        if kernels is None:
            if self._fused_request:
                raise ConfigError(f"{type(self).__name__}: fused: no fused kernel for "
                                  f"{type(kernel_model).__name__} with coupling_bound "
                                  f"{self.gains.coupling_bound!r} (needs a three-joint "
                                  f"closed form, numba and coupling_bound 'none')")
            return
        guard = (None if self._velocity_limits is None else
                 (1.0 - self.VELOCITY_GUARD_MARGIN) * self._velocity_limits)  # as limit_velocity
        self._kernel_floats, self._kernel_flags = pack_parameters(
            kernel_model, self.gains, self._kp, self._kd, self._alpha,
            self._fixed_acceleration, MIN_USABLE_ACCELERATION_RADS2, self._velocity_limits,
            guard)
        # Compiled here, not in the first decision.
        self._kernels = kernels.compile(*self._kernel_entries)

    @property
    def fused(self) -> bool:
        """Whether :meth:`effort` runs through the fused kernel."""
        return self._kernels is not None

    def _kernel_vector(self, state):
        """``state`` (2n,) as the kernels take it: float64, contiguous, writeable (another
        array type would compile another specialisation in the decision)."""
        vector = np.ascontiguousarray(state, dtype=float)
        if vector.shape != (2 * self.n_joints,):
            self._split(vector)                     # raises the DimensionError
        return vector if vector.flags.writeable else vector.copy()

    def __getstate__(self):
        # numba dispatchers of generated source do not pickle: rebuilt after unpickling.
        state = self.__dict__.copy()
        state["_kernels"] = None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._attach_kernels()

    # ----------------------------------------------------------------- the model's share
    def dynamics_at(self, q, qd):
        """(M (..., n, n) kg·m², h (..., n) N·m) at (q, q̇) (..., n): M q̈ + h = ID(q, q̇, q̈).

        From the model's own M(q), bias(q, q̇) + τ_f(q̇) where it has them, else from its
        inverse dynamics: h = ID(q, q̇, 0), M's columns ID(q, q̇, eₖ) − h (one batched call)."""
        n = self.n_joints
        q, qd = np.asarray(q, float), np.asarray(qd, float)
        if self._split_dynamics:
            # The same terms, from the model's own decomposition: one evaluation per state
            # instead of n + 1 (the rollout servo calls this thousands of times a second).
            model = self.model
            return (np.asarray(model.mass_matrix(q), float),
                    np.asarray(model.bias_effort(q, qd), float)
                    + np.asarray(model.friction_effort(qd), float))
        shape = q.shape[:-1] + (n + 1, n)
        tau = np.asarray(self.model.inverse_dynamics(
            np.broadcast_to(q[..., None, :], shape), np.broadcast_to(qd[..., None, :], shape),
            np.broadcast_to(self._unit_accelerations, shape)), float)
        bias = tau[..., 0, :]
        return np.swapaxes(tau[..., 1:, :] - bias[..., None, :], -1, -2), bias

    def usable_accelerations(self, mass, bias):
        """(a⁺, a⁻) (..., n) rad/s² each, ≥ :data:`MIN_USABLE_ACCELERATION_RADS2`: the
        accelerations each joint may plan with, upwards and downwards.

        Alone, joint j gets (τmaxⱼ ∓ hⱼ) / Mⱼⱼ, times the margin. With ``coupling_bound =
        "worst_case"`` also one common factor s ≤ 1 that keeps hⱼ + Σₖ Mⱼₖ q̈ₖ within ±τmaxⱼ
        for every q̈ₖ in [−a⁻ₖ, a⁺ₖ].
        """
        if self._fixed_acceleration is not None:
            return self._fixed_acceleration, self._fixed_acceleration
        limits = np.asarray(self.model.effort_limits, float)
        diagonal = np.maximum(np.diagonal(mass, axis1=-2, axis2=-1), 1e-12)
        up = np.maximum(limits - bias, 0.0) / diagonal
        down = np.maximum(limits + bias, 0.0) / diagonal
        factor = self.gains.acceleration_margin
        if self.gains.coupling_bound == "worst_case":
            if mass.ndim > 2:
                raise ConfigError("time-optimal servo: coupling_bound 'worst_case' takes one "
                                  "state at a time")
            factor *= self._worst_case_scale(mass, bias, limits, up, down)
        return (np.maximum(factor * up, MIN_USABLE_ACCELERATION_RADS2),
                np.maximum(factor * down, MIN_USABLE_ACCELERATION_RADS2))

    @staticmethod
    def _worst_case_scale(mass, bias, limits, up, down) -> float:
        """The largest s ≤ 1 with |h + M q̈| ≤ τmax for every q̈ in the box [−s a⁻, s a⁺]."""
        # Worst torque over the box, per joint and direction (the diagonal term is exact).
        worst_up = np.maximum(mass * up, -mass * down).sum(axis=1)
        worst_down = np.maximum(-mass * up, mass * down).sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = np.concatenate([np.maximum(limits - bias, 0.0) / worst_up,
                                     np.maximum(limits + bias, 0.0) / worst_down])
        ratios = ratios[np.isfinite(ratios)]
        return min(1.0, float(ratios.min())) if ratios.size else 0.0

    def desired_acceleration(self, error, velocity, accel_up, accel_down):
        """(n,) rad/s²: PTOS per joint for position error ``error`` = q* − q (rad), relative
        velocity ``velocity`` = q̇ − q̇* (rad/s), usable accelerations ``accel_up``/``down``."""
        k1, k2 = self._kp, self._kd
        # The braking acceleration opposes the error: downwards for e > 0 (moving up).
        braking = np.where(error >= 0.0, accel_down, accel_up)
        magnitude = np.abs(error)
        linear_zone = braking / k1
        curve = np.where(magnitude <= linear_zone, (k1 / k2) * magnitude,
                         np.sqrt(2.0 * self._alpha * braking * magnitude) - braking / k2)
        target_velocity = np.sign(error) * curve
        if self._velocity_limits is not None:
            # The reference speed saturated at the limit: a far target is approached at it.
            target_velocity = np.clip(target_velocity, -self._velocity_limits,
                                      self._velocity_limits)
        return np.clip(k2 * (target_velocity - velocity), -accel_down, accel_up)

    #: The share of a velocity limit :meth:`limit_velocity` keeps free: the effort is held for
    #: a period while M(q) and h(q, q̇) change, so the acceleration is not the planned one
    #: (on the UR5 a period planned to end at the limit ended 0.35 % past it).
    VELOCITY_GUARD_MARGIN = 0.01

    def limit_velocity(self, qdd, qd):
        """(..., n) rad/s²: ``qdd`` clipped so that one period at it keeps |q̇ + q̈·period|
        ≤ (1 − :data:`VELOCITY_GUARD_MARGIN`) × the velocity limits (a joint beyond its
        limit is brought back within a period);
        ``qdd`` itself without velocity limits. The fine motion's share of honouring the
        limits as state constraints: the loop gain k2·period > 1 would otherwise overshoot a
        saturated reference speed."""
        if self._velocity_limits is None:
            return qdd
        limits = (1.0 - self.VELOCITY_GUARD_MARGIN) * self._velocity_limits
        period = self.gains.period_s
        return np.clip(qdd, (-limits - qd) / period, (limits - qd) / period)

    # ----------------------------------------------------------------- the law
    @property
    def observer(self):
        """The :class:`DisturbanceObserver` (None without one)."""
        return self._observer

    def reset(self) -> None:
        """A break in the chain of periods this law commanded (a hand-over to it, a period
        commanded by someone else): the observer forgets its history. No-op without one."""
        if self._observer is not None:
            self._observer.reset()

    def effort(self, state, target) -> np.ndarray:
        """(n_joints,) effort in N·m, within the limits, for ``state`` and ``target``.

        With an observer, each call is one controller period after the previous one (since
        the last :meth:`reset`), its effort held in between."""
        if self._observer is not None:
            return self._observed_effort(state, target)
        if self._kernels is None:
            return self.efforts(self._split(state), self._split(target))
        out = np.empty(self.n_joints)
        self._kernels.servo(self._kernel_vector(state), self._kernel_vector(target),
                            self._kernel_floats, self._kernel_flags, out)
        return out

    def _observed_effort(self, state, target) -> np.ndarray:
        """The law with h − d̂ in place of h, d̂ the observer's estimate after ``state``."""
        (q, qd), (q_ref, qd_ref) = self._split(state), self._split(target)
        mass, bias = self._observed_terms.dynamics_at(q, qd)
        disturbance = self._observer.update(qd, mass, bias)
        error = q_ref - q
        bias = bias - np.where(np.abs(error) <= self.gains.observer_zone_rad, disturbance, 0.0)
        accel_up, accel_down = self.usable_accelerations(mass, bias)
        qdd = self.limit_velocity(
            self.desired_acceleration(q_ref - q, qd - qd_ref, accel_up, accel_down), qd)
        effort = np.asarray(self._saturated(mass @ qdd, bias), float)
        self._observer.commanded(effort)
        return effort

    def efforts(self, state, target) -> np.ndarray:
        """(..., n_joints) efforts in N·m, within the limits, for (q, q̇) = ``state`` and
        (q*, q̇*) = ``target``, each (..., n_joints) (batched, unchecked: for rollouts)."""
        (q, qd), (q_ref, qd_ref) = state, target
        mass, bias = self.dynamics_at(q, qd)
        accel_up, accel_down = self.usable_accelerations(mass, bias)
        qdd = self.limit_velocity(
            self.desired_acceleration(q_ref - q, qd - qd_ref, accel_up, accel_down), qd)
        return self._saturated(np.einsum("...ij,...j->...i", mass, qdd), bias)

    def _saturated(self, push, bias):
        """(..., n) N·m: the effort M q̈ + h (``push`` = M q̈, ``bias`` = h) within the limits.

        Without velocity limits each joint is clipped on its own (the law as it always was).
        With them the acceleration is scaled as a whole, τ = h + s·M q̈ with the largest
        s ∈ [0, 1] inside the limits: a joint clipped alone changes, through M, the other
        joints' accelerations, and one period of that carried the UR5's elbow 15 % past its
        limit; scaled, every joint's acceleration stays within :meth:`limit_velocity`'s
        bounds (they hold 0 while |q̇| ≤ the limit)."""
        if self._velocity_limits is None:
            return self.model.saturate(push + bias)
        limits = np.asarray(self.model.effort_limits, float)
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(push > 0, (limits - bias) / push,
                            np.where(push < 0, (-limits - bias) / push, np.inf))
        scale = np.clip(np.min(room, axis=-1), 0.0, 1.0)
        return self.model.saturate(bias + scale[..., None] * push)


__all__ = ["COUPLING_BOUNDS", "MIN_USABLE_ACCELERATION_RADS2", "TimeOptimalServoController",
           "TimeOptimalServoGains"]
