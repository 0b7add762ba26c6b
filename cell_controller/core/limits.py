"""State limits shared by the online controllers (no rclpy).

Two nested boxes per joint, both from the tables (the one source of truth online):

- the **swath box**: the position and velocity range the cells cover. A hold target is always
  clamped into its position range, so holding never drives the arm further out, and holding
  at a clamped position brings an arm that left the swath back to where targets are accepted;
- the **plausible box**: the model's joint limits where it has them, widened by
  :data:`JOINT_LIMIT_TOLERANCE_RAD`, otherwise the swath box widened by its own width on each
  side. A state beyond it (1e20 rad, say) is a sensor fault, not a place to go: it is
  refused, never held or commanded towards.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cell_tables.errors import DimensionError

#: How far past a joint limit a measured position is still plausible (rad). A minimum-time
#: move rides a joint limit where that is fastest (the PUMA's elbow on its long moves), and
#: the plant, integrated finer than the OCP, passes it by a few µrad; an encoder at a soft
#: limit reads past it too. A sensor fault is orders of magnitude beyond.
JOINT_LIMIT_TOLERANCE_RAD = 0.01


@dataclasses.dataclass(frozen=True)
class StateLimits:
    """Per-joint ranges, each (n_joints,) float64 (rad, rad/s).

    ``position_lo/hi`` and ``velocity_abs``: the swath box. ``plausible_lo/hi`` and
    ``plausible_velocity_abs``: beyond these a state is refused as implausible.
    ``hold_lo/hi``: the centres of the outermost position cells, where
    :meth:`safe_hold_position` clamps (strictly inside the swath: a hold on its upper edge is
    in no cell); None: the swath box itself.
    """

    position_lo: tuple
    position_hi: tuple
    velocity_abs: tuple
    plausible_lo: tuple
    plausible_hi: tuple
    plausible_velocity_abs: tuple
    hold_lo: tuple | None = None
    hold_hi: tuple | None = None

    @classmethod
    def from_tables(cls, tables) -> "StateLimits":
        """The swath box of ``tables.grid`` (positions first, then velocities)."""
        n = tables.model.n_joints
        edges = tables.grid.edges
        if len(edges) != 2 * n:
            raise DimensionError(f"grid: expected {2 * n} axes for {n} joints instead of "
                                 f"{len(edges)}")
        lo = np.array([float(edges[j][0]) for j in range(n)])
        hi = np.array([float(edges[j][-1]) for j in range(n)])
        v_abs = np.array([max(abs(float(edges[n + j][0])), abs(float(edges[n + j][-1])))
                          for j in range(n)])
        joint_limits = getattr(tables.model, "position_limits_rad", None)
        if joint_limits is not None:
            p_lo, p_hi = (np.asarray(x, dtype=float) for x in joint_limits)
            p_lo, p_hi = p_lo - JOINT_LIMIT_TOLERANCE_RAD, p_hi + JOINT_LIMIT_TOLERANCE_RAD
        else:
            width = hi - lo
            p_lo, p_hi = lo - width, hi + width
        def floats(values):
            return tuple(float(x) for x in values)

        hold_lo = [0.5 * (float(edges[j][0]) + float(edges[j][1])) for j in range(n)]
        hold_hi = [0.5 * (float(edges[j][-2]) + float(edges[j][-1])) for j in range(n)]
        return cls(floats(lo), floats(hi), floats(v_abs), floats(p_lo), floats(p_hi),
                   floats(4.0 * v_abs), floats(hold_lo), floats(hold_hi))

    @property
    def n_joints(self) -> int:
        return len(self.position_lo)

    def implausible(self, state) -> str | None:
        """Why ``state`` (q then q̇) cannot be a real measurement, or None if it can be."""
        n = self.n_joints
        if len(state) != 2 * n:
            return f"expected {2 * n} values instead of {len(state)}"
        for j in range(n):
            q, qd = state[j], state[n + j]
            if not (math.isfinite(q) and math.isfinite(qd)):
                return f"joint {j}: non-finite value"
            if not self.plausible_lo[j] <= q <= self.plausible_hi[j]:
                return (f"joint {j}: position {q:.6g} rad outside the plausible range "
                        f"[{self.plausible_lo[j]:.3g}, {self.plausible_hi[j]:.3g}]")
            if abs(qd) > self.plausible_velocity_abs[j]:
                return (f"joint {j}: velocity {qd:.6g} rad/s beyond the plausible "
                        f"{self.plausible_velocity_abs[j]:.3g}")
        return None

    def hold_position(self, positions) -> tuple:
        """``positions`` clamped into the swath's position range (a safe place to hold).

        Raises DimensionError on a wrong length; a non-finite position is replaced by the
        middle of the range (there is nothing better to hold). The upper edges themselves
        belong to no cell: :meth:`safe_hold_position` stays strictly inside.
        """
        return self._clamp(positions, self.position_lo, self.position_hi)

    def safe_hold_position(self, positions) -> tuple:
        """As :meth:`hold_position`, but clamped between the centres of the outermost cells
        (``hold_lo/hi``): strictly inside the swath, with half a cell to spare, so that a
        target is accepted from the held state. The supervisor hands these holds over."""
        lo = self.hold_lo if self.hold_lo is not None else self.position_lo
        hi = self.hold_hi if self.hold_hi is not None else self.position_hi
        return self._clamp(positions, lo, hi)

    def _clamp(self, positions, lo_all, hi_all) -> tuple:
        if len(positions) != self.n_joints:
            raise DimensionError(f"positions: expected {self.n_joints} values instead of "
                                 f"{len(positions)}")
        out = []
        for j, q in enumerate(positions):
            lo, hi = lo_all[j], hi_all[j]
            out.append(0.5 * (lo + hi) if not math.isfinite(q) else min(max(float(q), lo), hi))
        return tuple(out)
