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


def _max_or_nan(values) -> float:
    # max() keeps the first of two values when a comparison is False, so a NaN would be kept
    # or dropped depending on where it stands; np.max keeps it wherever. The values are
    # ≥ 0, so their sum is NaN exactly when one of them is.
    total = sum(values)
    return max(values) if total == total else total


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
        """(max |q* − q|, max |q̇* − q̇|); NaN where any of them is NaN.

        On plain floats: both nodes ask it every period, and numpy's overhead on two
        3-vectors was 20 µs of fine motion's ~70 µs a period (the PUMA, 2026-12-25)."""
        n = self.n_joints
        s = state.tolist() if isinstance(state, np.ndarray) else state
        t = target.tolist() if isinstance(target, np.ndarray) else target
        if len(s) != 2 * n or len(t) != 2 * n:
            self._split(state), self._split(target)     # raises the DimensionError
        if not (isinstance(s[0], float) and isinstance(t[0], float)):
            s, t = [float(x) for x in s], [float(x) for x in t]
        position = [abs(t[i] - s[i]) for i in range(n)]
        velocity = [abs(t[i] - s[i]) for i in range(n, 2 * n)]
        return _max_or_nan(position), _max_or_nan(velocity)

    def settled(self, state, target) -> bool:
        position_error, velocity_error = self.errors(state, target)
        return (position_error <= self.gains.settle_position_tol_rad
                and velocity_error <= self.gains.settle_velocity_tol_rads)
