"""Tracking a compiled move: the step's feed-forward effort corrected towards its reference.

A compiled move (:mod:`cell_tables.pipeline.moves`) is the open-loop minimum-time law on the
Δt grid. Followed open loop under a plant that differs from the model (the PUMA with an
unmodelled 2 kg payload and friction) it leaves its anticipated cells within a few steps, and
fine motion finishes from there, later than the move would have. Tracked, step k applies

    τ = clip(τ_ff[k] + M(q) (Kp (q_ref[k] − q) + Kd (q̇_ref[k] − q̇)), ±τmax)

(computed torque on the model around the move's own feed-forward: the correction is an
acceleration, so one ω serves every joint), as long as the error to the reference stays in a
tube (:class:`MoveTracking`); outside it the move is left as on a deviation. Moves compiled
with a torque margin (``optimum.moves_effort_margin``) leave the correction some authority
where the feed-forward is at the limit.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cell_controller.core.move_replanning import MoveReplanning
from cell_tables.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class MoveTracking:
    """How a compiled move is tracked.

    omega_rads: the error dynamics' natural frequency ω (rad/s), Kp = ω², Kd = 2ω (critically
    damped); ω·Δt well under 1 (at Δt = 10 ms, ω = 25 rad/s is 0.25).
    tube_position_rad, tube_velocity_rads: the move goes on while every joint's |q_ref − q|
    and |q̇_ref − q̇| are within these; beyond, it is a deviation.
    """

    omega_rads: float = 25.0
    tube_position_rad: float = 0.3
    tube_velocity_rads: float = 4.0

    def __post_init__(self):
        for name in ("omega_rads", "tube_position_rad", "tube_velocity_rads"):
            value = getattr(self, name)
            if (isinstance(value, bool) or not isinstance(value, (int, float))
                    or not (math.isfinite(value) and value > 0)):
                raise ConfigError(f"move tracking: {name}: expected a finite number > 0 "
                                  f"instead of {value!r}")

    @classmethod
    def from_parameters(cls, omega_rads: float, tube_position_rad: float,
                        tube_velocity_rads: float) -> "MoveTracking | None":
        """From node parameters: None (no tracking) when ``omega_rads`` ≤ 0."""
        if not omega_rads > 0:
            return None
        return cls(float(omega_rads), float(tube_position_rad), float(tube_velocity_rads))

    def inside(self, reference, state) -> bool:
        """Whether ``state`` (2n,) is within the tube around ``reference`` (2n,) (False for a
        non-finite state)."""
        n = len(state) // 2
        for i, (r, x) in enumerate(zip(reference, state)):
            bound = self.tube_position_rad if i < n else self.tube_velocity_rads
            if not abs(r - x) <= bound:          # NaN compares False: outside
                return False
        return True

    def effort(self, model, feed_forward, reference, state) -> tuple:
        """The tracked effort (n,) N·m of a step with ``feed_forward`` (n,) N·m and
        ``reference`` (2n,) at the measured ``state`` (2n,), within ±τmax; the feed-forward
        alone (clipped) if the correction is not finite. Plain floats but for M(q): a
        decision's budget is tens of µs, and numpy's per-call overhead on 3-vectors is most
        of it (pass the model's ``small_batch_model()``)."""
        n = len(feed_forward)
        w2, w1 = self.omega_rads ** 2, 2.0 * self.omega_rads
        accel = [w2 * (reference[i] - state[i]) + w1 * (reference[n + i] - state[n + i])
                 for i in range(n)]
        mass = model.mass_matrix(np.array(state[:n], float)).tolist()
        effort = [feed_forward[i] + sum(m * a for m, a in zip(mass[i], accel))
                  for i in range(n)]
        if not all(map(math.isfinite, effort)):
            effort = list(feed_forward)
        return tuple(min(max(e, -limit), limit)
                     for e, limit in zip(effort, model.effort_limits.tolist()))


#: cell_controller's node parameters of the tracking (read-only): (name, default,
#: description); the first three in the order :meth:`MoveTracking.from_parameters` takes
#: them, the last two in :meth:`MoveReplanning.from_parameters`'s.
MOVE_TRACKING_PARAMETERS = (
    ("move_tracking_omega_rads", 0.0,
     "track the compiled moves: ω (rad/s) of the computed-torque correction towards each "
     "step's reference state (Kp = ω², Kd = 2ω); 0: open loop, as compiled"),
    ("move_tracking_tube_position_rad", MoveTracking.tube_position_rad,
     "a tracked move goes on while every joint is within this of its reference (rad)"),
    ("move_tracking_tube_velocity_rads", MoveTracking.tube_velocity_rads,
     "… and within this of its reference velocity (rad/s); beyond either, a deviation"),
    ("move_replanning", False,
     "re-plan each compiled move every period on the payload and friction identified "
     "during it (cell_controller.core.move_replanning; a worker thread, one period ahead), "
     "instead of the tracking above"),
    ("move_replanning_wait_s", -1.0,
     "how long (s) a decision waits for the plan made for it; negative: as long as it "
     "takes (deterministic, lockstep); past it the plan held goes on a step"),
)


def move_tracking_from_parameters(parameters: dict):
    """How a node-parameters mapping (``ros__parameters``) asks for the compiled moves to
    be followed: a :class:`~cell_controller.core.move_replanning.MoveReplanning` (re-planned,
    ``move_replanning`` true), a :class:`MoveTracking`, or None (open loop)."""
    values = [parameters.get(name, default) for name, default, _ in MOVE_TRACKING_PARAMETERS]
    return (MoveReplanning.from_parameters(*values[3:])
            or MoveTracking.from_parameters(*values[:3]))


__all__ = ["MOVE_TRACKING_PARAMETERS", "MoveTracking", "move_tracking_from_parameters"]
