"""A disturbance observer for fine motion (no rclpy): the unmodelled joint torque, online.

The plant is M(q) q̈ + h(q, q̇) = τ + d per the model the controller holds (h = C(q, q̇)q̇ +
g(q) + τ_f(q̇), the model's own friction), where d (n,) N·m is whatever the model leaves out:
an unknown payload's gravity and inertia, unmodelled friction, a constant external torque.
From two consecutive measured states one controller period Δt apart and the effort held
over that period (zero-order hold), the mean acceleration over the period is
(q̇ₖ − q̇ₖ₋₁)/Δt, so

    d_raw = M̄ (q̇ₖ − q̇ₖ₋₁)/Δt + h̄ − τₖ₋₁,   M̄, h̄ the trapezoid means of M, h at both ends

(Ohnishi's disturbance observer in its discrete, velocity-difference form; Ohnishi, Shibata
and Murakami, *Motion control for advanced mechatronics*, IEEE/ASME Trans. Mechatronics 1(1),
1996), then low-passed: d̂ₖ = d̂ₖ₋₁ + β (d_raw − d̂ₖ₋₁), β = Δt / (T_f + Δt). It needs no
knowledge of the payload or the friction: only the controller's own model, its own command
and the measured states.

The estimate is what a law feeds back: a computed-torque law that commands M q̈_des + h − d̂
gets q̈_des on the plant to within the estimate's lag, and a law that plans with the usable
acceleration (τmax ∓ h)/M plans with (τmax ∓ (h − d̂))/M instead, which is the acceleration
the plant gives where d̂ is right. The effort stays saturated at ±τmax by the law.

The observer only knows effort it commanded itself: after a hand-over (another controller
held the previous period), or any other break in the chain of consecutive periods, it is
:meth:`~DisturbanceObserver.reset` and starts from d̂ = 0 after one period.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cell_tables.errors import ConfigError, DimensionError


@dataclasses.dataclass(frozen=True)
class DisturbanceObserverSettings:
    """``period_s`` (s): Δt between consecutive measurements (the controller period);
    ``time_constant_s`` (s, ≥ 0): T_f of the first-order low-pass (0: the raw estimate);
    ``limit_nm`` (N·m, per joint, > 0, or empty): |d̂| is clipped to it (empty: unclipped)."""

    period_s: float = 0.01
    time_constant_s: float = 0.02
    limit_nm: tuple = ()


class DisturbanceObserver:
    """The discrete disturbance observer of the module docstring, for ``n_joints`` joints.

    :meth:`update` once per controller period with the measured velocity and the model's
    M, h at the measured state, then :meth:`commanded` with the effort held over the next
    period; :attr:`estimate` (n,) N·m is d̂ (zero until two consecutive periods were seen).
    """

    def __init__(self, n_joints: int, settings: DisturbanceObserverSettings):
        if not (np.isfinite(settings.period_s) and settings.period_s > 0.0):
            raise ConfigError(f"disturbance observer: period_s must be > 0, got "
                              f"{settings.period_s!r}")
        if not (np.isfinite(settings.time_constant_s) and settings.time_constant_s >= 0.0):
            raise ConfigError(f"disturbance observer: time_constant_s must be ≥ 0, got "
                              f"{settings.time_constant_s!r}")
        self.n_joints, self.settings = int(n_joints), settings
        self._gain = settings.period_s / (settings.time_constant_s + settings.period_s)
        self._limit = None
        if len(settings.limit_nm):
            limit = np.broadcast_to(np.asarray(settings.limit_nm, float), (n_joints,)).copy()
            if not np.all(np.isfinite(limit) & (limit > 0.0)):
                raise ConfigError(f"disturbance observer: limit_nm must be finite and > 0, "
                                  f"got {tuple(limit)}")
            self._limit = limit
        self.reset()

    def reset(self) -> None:
        """Forget the history: d̂ = 0, and no previous period to estimate from."""
        self.estimate = np.zeros(self.n_joints)
        self._previous = None          # (q̇, M, h) at the last measured state
        self._effort = None            # the effort held since then (N·m)

    def update(self, velocity, mass, bias) -> np.ndarray:
        """d̂ (n,) N·m after the measurement ``velocity`` q̇ (n,) rad/s at a state whose model
        terms are ``mass`` M (n, n) kg·m² and ``bias`` h (n,) N·m, one period after the
        previous :meth:`update` (whose :meth:`commanded` effort was held in between)."""
        velocity = np.asarray(velocity, float)
        mass, bias = np.asarray(mass, float), np.asarray(bias, float)
        n = self.n_joints
        if velocity.shape != (n,) or mass.shape != (n, n) or bias.shape != (n,):
            raise DimensionError(f"disturbance observer: expected q̇ ({n},), M ({n}, {n}), "
                                 f"h ({n},) instead of {velocity.shape}, {mass.shape}, "
                                 f"{bias.shape}")
        if self._previous is not None and self._effort is not None:
            velocity_0, mass_0, bias_0 = self._previous
            acceleration = (velocity - velocity_0) / self.settings.period_s
            raw = (0.5 * (mass_0 + mass) @ acceleration + 0.5 * (bias_0 + bias)
                   - self._effort)
            estimate = self.estimate + self._gain * (raw - self.estimate)
            if self._limit is not None:
                estimate = np.clip(estimate, -self._limit, self._limit)
            self.estimate = estimate
        self._previous = (velocity.copy(), mass.copy(), bias.copy())
        self._effort = None
        return self.estimate

    def commanded(self, effort) -> None:
        """The effort (n,) N·m held from the last :meth:`update`'s state to the next one."""
        effort = np.asarray(effort, float)
        if effort.shape != (self.n_joints,):
            raise DimensionError(f"disturbance observer: effort: expected {self.n_joints} "
                                 f"values instead of {effort.shape}")
        self._effort = effort.copy()


__all__ = ["DisturbanceObserver", "DisturbanceObserverSettings"]
