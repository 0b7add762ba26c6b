"""A task file: named rest configurations of a robot's active joints and rest-to-rest moves
between them.

The format is documented in ``config/puma560_tasks.yaml``; a configuration has one position
per active joint, however many the robot has (one for the pendulum, three for the PUMA's
joints 1–3). The loader rejects unknown or missing keys, configurations of the wrong length
or outside the joint limits, moves between unknown or equal configurations, duplicate moves,
and moves whose per-joint travel leaves ``move_range_rad``; every message names the file and
the key.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from ..errors import ConfigError
from ..resources import check_keys, read_yaml_mapping

#: Top-level keys of a task file.
_KEYS = ("configurations", "move_range_rad", "moves")
#: Keys task_planner reads from the same file (it runs the moves as a tour); not checked here.
_PLANNER_KEYS = ("joints", "settle", "timeout_s")


@dataclasses.dataclass(frozen=True)
class ArmTask:
    """One rest-to-rest move. Positions are (n,) tuples of float, rad, one per active joint."""

    name: str
    start_name: str
    target_name: str
    start_rad: tuple
    target_rad: tuple

    @property
    def displacement_rad(self) -> tuple:
        """target − start per joint (rad)."""
        return tuple(t - s for s, t in zip(self.start_rad, self.target_rad))


@dataclasses.dataclass(frozen=True)
class ArmTaskSet:
    """Configurations as ``((name, (q1, q2, q3)), …)`` in file order, tasks in tour order."""

    configurations: tuple
    tasks: tuple
    move_range_rad: tuple
    source: str = ""

    def configuration(self, name) -> tuple:
        """The (n,) rest position (rad) of configuration ``name``; unknown names raise."""
        for candidate, position in self.configurations:
            if candidate == name:
                return position
        raise ConfigError(f"{self.source}: no configuration {name!r}; expected one of "
                          f"{[c for c, _ in self.configurations]}")

    def task(self, name) -> ArmTask:
        """The task called ``name``; unknown names raise."""
        for task in self.tasks:
            if task.name == name:
                return task
        raise ConfigError(f"{self.source}: no task {name!r}; expected one of "
                          f"{[t.name for t in self.tasks]}")

    @property
    def is_tour(self) -> bool:
        """Whether every task starts where the previous one ended (back-to-back runnable)."""
        return all(a.target_name == b.start_name for a, b in zip(self.tasks, self.tasks[1:]))


def default_tasks_file() -> Path:
    """``config/puma560_tasks.yaml`` of the checkout or the install space: the default of
    :func:`load_arm_tasks`, with the PUMA's joint limits."""
    from ..resources import config_dir
    return config_dir() / "puma560_tasks.yaml"


def load_arm_tasks(path=None, position_limits_rad=None) -> ArmTaskSet:
    """Read and check a task file (default: :func:`default_tasks_file`).

    ``position_limits_rad``: ``(lo, hi)``, each (n,) rad, the limits every configuration
    must lie within; their length is the number of positions a configuration has. Default:
    the joint limits of the PUMA's model (``config/puma560.yaml``).
    """
    path = Path(path) if path is not None else default_tasks_file()
    if position_limits_rad is None:
        from ..models import model_from_file
        position_limits_rad = model_from_file("puma560.yaml").position_limits_rad
    lo_limits, hi_limits = (tuple(float(x) for x in v) for v in position_limits_rad)
    n_joints = len(lo_limits)
    doc = read_yaml_mapping(path, "a task file")
    check_keys(doc, _KEYS, str(path), _PLANNER_KEYS)

    move_range = _numbers(doc["move_range_rad"], 2, f"{path}: move_range_rad")
    if not 0.0 <= move_range[0] <= move_range[1]:
        raise ConfigError(f"{path}: move_range_rad must be [min, max] with 0 ≤ min ≤ max, got "
                          f"{list(move_range)}")

    configurations = doc["configurations"]
    if not isinstance(configurations, dict) or not configurations:
        raise ConfigError(f"{path}: configurations must be a non-empty mapping name: "
                          f"[{n_joints} positions (rad)], got {configurations!r}")
    positions = {}
    for name, value in configurations.items():
        where = f"{path}: configurations.{name}"
        position = _numbers(value, n_joints, where)
        for j, (q, lo, hi) in enumerate(zip(position, lo_limits, hi_limits)):
            if not lo <= q <= hi:
                raise ConfigError(f"{where}: joint {j + 1} at {q:.6g} rad is outside its limits "
                                  f"[{lo:.6g}, {hi:.6g}] rad")
        positions[str(name)] = position

    moves = doc["moves"]
    if not isinstance(moves, list) or not moves:
        raise ConfigError(f"{path}: moves must be a non-empty list of [from, to]")
    tasks, seen = [], set()
    for i, move in enumerate(moves):
        where = f"{path}: moves[{i}]"
        if not (isinstance(move, list) and len(move) == 2
                and all(isinstance(m, str) for m in move)):
            raise ConfigError(f"{where}: expected [from, to] (two configuration names), got "
                              f"{move!r}")
        start, target = move
        for name in move:
            if name not in positions:
                raise ConfigError(f"{where}: unknown configuration {name!r}; expected one of "
                                  f"{sorted(positions)}")
        if start == target:
            raise ConfigError(f"{where}: from and to are both {start!r}")
        if (start, target) in seen:
            raise ConfigError(f"{where}: duplicate move {start!r} → {target!r}")
        seen.add((start, target))
        task = ArmTask(f"{start}_to_{target}", start, target, positions[start], positions[target])
        for j, travel in enumerate(task.displacement_rad):
            if not move_range[0] <= abs(travel) <= move_range[1]:
                raise ConfigError(f"{where}: joint {j + 1} travels {abs(travel):.6g} rad, "
                                  f"outside move_range_rad [{move_range[0]:g}, "
                                  f"{move_range[1]:g}]")
        tasks.append(task)
    return ArmTaskSet(configurations=tuple(positions.items()), tasks=tuple(tasks),
                       move_range_rad=move_range, source=str(path))


def _numbers(value, length, where) -> tuple:
    """``value`` as a tuple of ``length`` finite floats, or ConfigError naming ``where``."""
    if not isinstance(value, list) or len(value) != length:
        raise ConfigError(f"{where}: expected a list of {length} numbers, got {value!r}")
    out = []
    for item in value:
        if isinstance(item, bool) or not isinstance(item, (int, float)) \
                or not math.isfinite(item):
            raise ConfigError(f"{where}: expected finite numbers, got {item!r}")
        out.append(float(item))
    return tuple(out)
