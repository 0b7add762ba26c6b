"""Task sets as data: the rest-to-rest moves a benchmark or a compile is measured on.

- :func:`default_trips`: the compile configuration's task, every start to every target and
  back (the 32 trips of the default pendulum configuration).
- :func:`random_tasks`: seeded random rest-to-rest moves with start and target uniform in a
  position range (by default :func:`default_position_range`, the span of the configuration's
  starts and targets, which the designed swath covers), at least ``min_move_rad`` apart.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .errors import ConfigError

#: The seed of the benchmark's random task set (a second seed is kept for checking).
DEFAULT_SEED = 20261214
#: Smallest |target − start| of a random task (rad).
DEFAULT_MIN_MOVE_RAD = 0.1


@dataclasses.dataclass(frozen=True)
class RestToRestTask:
    """A move from rest at ``start_rad`` to rest at ``target_rad`` (one joint, rad)."""

    start_rad: float
    target_rad: float
    name: str = ""

    @property
    def start_state(self) -> tuple:
        return (self.start_rad, 0.0)

    @property
    def target_state(self) -> tuple:
        return (self.target_rad, 0.0)


@dataclasses.dataclass(frozen=True)
class TaskSet:
    """An ordered set of rest-to-rest tasks.

    ``seed`` is the generator seed of a random set (None for a configured one);
    ``position_range_rad`` the (low, high) range the positions were drawn from or span.
    """

    name: str
    tasks: tuple
    seed: int | None = None
    position_range_rad: tuple = ()

    def __len__(self) -> int:
        return len(self.tasks)

    def __iter__(self):
        return iter(self.tasks)

    @property
    def starts_rad(self) -> np.ndarray:
        """(n_tasks,) float64, rad."""
        return np.array([t.start_rad for t in self.tasks], dtype=float)

    @property
    def targets_rad(self) -> np.ndarray:
        """(n_tasks,) float64, rad."""
        return np.array([t.target_rad for t in self.tasks], dtype=float)

    def positions_rad(self) -> np.ndarray:
        """Sorted distinct start and target positions (rad)."""
        return np.unique(np.concatenate([self.starts_rad, self.targets_rad]))


def default_trips(config) -> TaskSet:
    """Every start → target of ``config`` (a CompileConfig), then every target → start if
    ``config.return_trips``; the order of ``closed_loop_trips`` in the benchmarks."""
    starts, targets = tuple(config.starts_rad), tuple(config.targets_rad)
    tasks = [RestToRestTask(a, b, f"{a:+.2f}->{b:+.2f}") for a in starts for b in targets
             if a != b]
    if getattr(config, "return_trips", True):
        tasks += [RestToRestTask(b, a, f"{b:+.2f}->{a:+.2f}") for a in starts for b in targets
                  if a != b]
    positions = starts + targets
    return TaskSet(name="default_trips", tasks=tuple(tasks),
                   position_range_rad=(float(min(positions)), float(max(positions))))


def default_position_range(config) -> tuple:
    """(low, high) rad: the rest positions ``config``'s swath is designed for — its
    ``resolved_position_range()`` where the configuration has one, else the span of its
    starts and targets."""
    resolved = getattr(config, "resolved_position_range", None)
    if callable(resolved):
        low, high = resolved()
        return (float(low), float(high))
    positions = tuple(config.starts_rad) + tuple(config.targets_rad)
    return (float(min(positions)), float(max(positions)))


def random_tasks(n_tasks: int, seed: int = DEFAULT_SEED, *, position_range_rad=(-1.2, 1.2),
                 min_move_rad: float = DEFAULT_MIN_MOVE_RAD) -> TaskSet:
    """``n_tasks`` rest-to-rest tasks from ``np.random.default_rng(seed)``.

    Start and target are drawn uniform in ``position_range_rad``; a pair closer than
    ``min_move_rad`` is drawn again (rejection keeps both uniform on the allowed set).
    """
    low, high = (float(x) for x in position_range_rad)
    if not (math.isfinite(low) and math.isfinite(high) and high > low):
        raise ConfigError(f"random_tasks: expected a finite range low < high instead of "
                          f"{position_range_rad!r}")
    if not 0.0 <= min_move_rad < high - low:
        raise ConfigError(f"random_tasks: min_move_rad must be in [0, {high - low}), got "
                          f"{min_move_rad!r}")
    if n_tasks < 0:
        raise ConfigError(f"random_tasks: expected n_tasks ≥ 0 instead of {n_tasks}")
    rng = np.random.default_rng(seed)
    tasks = []
    while len(tasks) < n_tasks:
        start, target = rng.uniform(low, high, size=2)
        if abs(target - start) < min_move_rad:
            continue
        start, target = float(start), float(target)
        tasks.append(RestToRestTask(start, target, f"r{len(tasks):03d} {start:+.3f}->"
                                                   f"{target:+.3f}"))
    return TaskSet(name=f"random_{seed}", tasks=tuple(tasks), seed=int(seed),
                   position_range_rad=(low, high))
