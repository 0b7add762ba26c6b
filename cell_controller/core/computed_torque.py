"""Fine-motion terminal control for multi-joint arms (no rclpy): saturated computed torque.

τ = sat(M(q)(Kp (q* − q) + Kd (q̇* − q̇)) + C(q, q̇)q̇ + g(q)), through the model's inverse
dynamics (``inverse_dynamics(q, q̇, q̈_ref)``, which adds the model's friction, zero in the
compiler's model). Unlike PD plus gravity, the coupling between the joints is cancelled, so
every joint behaves as a double integrator with the same poles whatever the configuration.

Gains are accelerations per error (1/s², 1/s), not torques. The defaults, ω = 25 rad/s and
ζ = 1 (Kp = ω², Kd = 2ζω), keep ωΔt = 0.25 under the 10 ms hold (well inside the stable range
of a sampled double integrator) and settle an arrival error of a target cell (≤ 0.1 rad,
≤ 1 rad/s) to 0.02 rad within about 0.15 s; unmodelled Coulomb friction of 25 N·m on joint 1
(M₁₁ ≈ 3 kg·m²) leaves a static error of about 25 / (3 · 625) ≈ 0.013 rad.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cell_controller.core.fine_motion import FineMotionController
from cell_tables.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class ComputedTorqueGains:
    """Per-joint gains (1/s², 1/s) and the tolerances that count as settled (rad, rad/s)."""

    kp: tuple = (625.0,)
    kd: tuple = (50.0,)
    settle_position_tol_rad: float = 0.02
    settle_velocity_tol_rads: float = 0.05


class ComputedTorqueController(FineMotionController):
    """Saturated computed torque on ``model`` (needs ``inverse_dynamics(q, qd, qdd)``).

    :class:`cell_controller.core.fine_motion.FineMotionController` with another law: the same
    interface (``effort``, ``errors``, ``settled``, attributes ``model``, ``gains``,
    ``n_joints``); gains are accelerations per error here.
    """

    def __init__(self, model, gains: ComputedTorqueGains = ComputedTorqueGains()):
        if not callable(getattr(model, "inverse_dynamics", None)):
            raise ConfigError(f"computed torque needs a model with inverse_dynamics; "
                              f"{type(model).__name__} has none")
        super().__init__(model, gains)

    def effort(self, state, target) -> np.ndarray:
        """(n_joints,) effort in N·m, within the limits, for ``state`` and ``target``."""
        q, qd = self._split(state)
        q_ref, qd_ref = self._split(target)
        qdd_ref = self._kp * (q_ref - q) + self._kd * (qd_ref - qd)
        return self.model.saturate(self.model.inverse_dynamics(q, qd, qdd_ref))
