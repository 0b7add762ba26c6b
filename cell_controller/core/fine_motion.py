"""Fine-motion terminal control (no rclpy): saturated PD with gravity compensation.

τ = sat(g(q) + Kp (q* − q) + Kd (q̇* − q̇)), saturated at the model's effort limits. It takes over
in the target set, where the state is already close, brings it to the target and holds it.

The default gains are overdamped on purpose (for m l² = 1: poles at about −1 /s and
−99 /s). The fast pole brakes the arrival velocity (up to half the rest cell's width, 0.125
rad/s) within one or two 10 ms periods; the slow pole then creeps the last few hundredths of a
radian at |q̇| ≈ |q* − q| · Kp/Kd < 0.05 rad/s, so a state that arrives within the settle box
stays in it. Kd Δt / (m l²) = 1 is the deadbeat limit of the velocity loop under a 10 ms hold;
a ±20 % inertia error keeps it stable, and Kp = 100 holds a 20 % gravity error within
m g l sin q · 0.2 / Kp ≤ 0.02 rad (the settle box is 0.03).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cell_tables.errors import DimensionError
from cell_tables.models import Model


@dataclasses.dataclass(frozen=True)
class FineMotionGains:
    """Per-joint gains (N·m/rad, N·m·s/rad) and the tolerances that count as settled."""

    kp: tuple = (100.0,)
    kd: tuple = (100.0,)
    settle_position_tol_rad: float = 0.02
    settle_velocity_tol_rads: float = 0.05


class FineMotionController:
    """Saturated PD + gravity compensation on ``model`` (the same model the tables use)."""

    def __init__(self, model: Model, gains: FineMotionGains):
        n = model.n_joints
        self._kp = np.broadcast_to(np.asarray(gains.kp, float), (n,)).copy()
        self._kd = np.broadcast_to(np.asarray(gains.kd, float), (n,)).copy()
        self.model, self.gains, self.n_joints = model, gains, n

    def _split(self, state):
        state = np.asarray(state, dtype=float)
        if state.shape != (2 * self.n_joints,):
            raise DimensionError(f"state: expected {2 * self.n_joints} values instead of "
                                 f"{state.shape}")
        return state[: self.n_joints], state[self.n_joints:]

    def effort(self, state, target) -> np.ndarray:
        """(n_joints,) effort in N·m, within the limits, for ``state`` and ``target``."""
        q, qd = self._split(state)
        q_ref, qd_ref = self._split(target)
        tau = (self.model.gravity_effort(q) + self._kp * (q_ref - q) + self._kd * (qd_ref - qd))
        return self.model.saturate(tau)

    def errors(self, state, target):
        """(max |q* − q|, max |q̇* − q̇|)."""
        q, qd = self._split(state)
        q_ref, qd_ref = self._split(target)
        return float(np.max(np.abs(q_ref - q))), float(np.max(np.abs(qd_ref - qd)))

    def settled(self, state, target) -> bool:
        position_error, velocity_error = self.errors(state, target)
        return (position_error <= self.gains.settle_position_tol_rad
                and velocity_error <= self.gains.settle_velocity_tol_rads)
