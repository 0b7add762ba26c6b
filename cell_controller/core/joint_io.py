"""Message-free conversions between joint-named data and state vectors (no rclpy).

The nodes hand the fields of a ``sensor_msgs/JointState`` or a trajectory point to these
functions, so that validation (names, lengths, finiteness) is tested without ROS.
"""

from __future__ import annotations

import math

from cell_tables.errors import CellMappingError


class StateError(CellMappingError, ValueError):
    """A joint-named message cannot be turned into a state (bad names, lengths or values)."""


def state_from_named(names, positions, velocities, joints) -> tuple:
    """State ``(q_1 … q_n, q̇_1 … q̇_n)`` in the order of ``joints``.

    ``names`` may list the joints in any order but must name each of ``joints`` once and
    nothing else; ``velocities`` may be empty (taken as rest, e.g. a target point); every
    value must be finite.
    """
    names, joints = list(names), list(joints)
    unknown = sorted(set(names) - set(joints))
    if unknown:
        raise StateError(f"unknown joint name(s) {unknown}; expected {joints}")
    if len(names) != len(set(names)):
        raise StateError(f"joint names repeat: {names}")
    missing = [j for j in joints if j not in names]
    if missing:
        raise StateError(f"missing joint(s) {missing}; expected {joints}")
    if len(positions) != len(names):
        raise StateError(f"expected {len(names)} positions instead of {len(positions)}")
    if len(velocities) not in (0, len(names)):
        raise StateError(f"expected {len(names)} velocities (or none) instead of "
                         f"{len(velocities)}")
    index = [names.index(j) for j in joints]
    q = [float(positions[i]) for i in index]
    qd = [float(velocities[i]) for i in index] if len(velocities) else [0.0] * len(joints)
    state = tuple(q + qd)
    if not all(math.isfinite(x) for x in state):
        raise StateError(f"non-finite value in state {list(state)}")
    return state
