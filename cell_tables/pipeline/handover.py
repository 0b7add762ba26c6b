"""The hand-over cost: how long fine motion takes to settle from each cell of a target set.

The schedules bring the arm into a target set and fine motion finishes from there. With a
value of 0 on every target cell (the paper's convention) the chain minimises the time to the
set alone, so it may enter where fine motion then needs long to finish; a ring wide in speed
lets it arrive fast and far, a narrow one makes it brake early. With the hand-over cost as the
target cells' value, the schedules minimise the whole move (time to the set plus fine motion
from where it enters), and a wider target set (e.g. along the braking curves) is safe: a cell
fine motion finishes slowly from costs what it costs.

The cost is measured, not bounded: the fine-motion law itself is run in closed loop on the
compile's model from each target cell's centre (:func:`settle_steps`). The law is whatever
the tables will be finished by online; it is passed in as an object (:class:`BatchedLaw`), so
this offline package does not import the online one.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ..errors import ConfigError, DimensionError
from ..models import Model, simulate
from ..timing import compute_n_steps


class BatchedLaw(Protocol):
    """A feedback law evaluated at many states at once (the online fine-motion law)."""

    def efforts_many(self, states: np.ndarray, target: np.ndarray) -> np.ndarray:
        """(P, n) efforts in N·m for states (P, 2n) and one target (2n,)."""


def settle_steps(model: Model, law: BatchedLaw, states, target, *, period_s: float,
                 integration_step_s: float, position_tol_rad: float,
                 velocity_tol_rads: float, max_steps: int, quiet_steps: int = 8) -> np.ndarray:
    """(P,) float64: the periods ``law`` takes on ``model`` from each of ``states`` (P, 2n)
    until the state is in the settle box around ``target`` (2n,) (|q − q*| ≤
    ``position_tol_rad`` and |q̇ − q̇*| ≤ ``velocity_tol_rads`` per joint) and stays there
    for ``quiet_steps`` periods; ``max_steps`` where it has not entered by period
    ``max_steps`` (the loop runs ``quiet_steps`` further to check the last entries).

    Each period holds the law's effort (a zero-order hold, as online) and integrates it with
    RK4 at ``integration_step_s``. A state leaves the batch once settled or past entering,
    so the cost is dominated by the slow ones.
    """
    states = np.array(states, dtype=float)
    target = np.asarray(target, dtype=float)
    n = model.n_joints
    if states.ndim != 2 or states.shape[1] != 2 * n or target.shape != (2 * n,):
        raise DimensionError(f"settle_steps: expected states (P, {2 * n}) and target "
                             f"({2 * n},) instead of {states.shape} and {target.shape}")
    if not all(isinstance(k, (int, np.integer)) and not isinstance(k, bool)
               for k in (max_steps, quiet_steps)) or max_steps < 1 or quiet_steps < 0:
        raise ConfigError(f"settle_steps: expected integers max_steps ≥ 1 and quiet_steps ≥ 0 "
                          f"instead of {max_steps!r} and {quiet_steps!r}")
    compute_n_steps(period_s, integration_step_s, what="settle_steps: period_s / "
                    "integration_step_s")
    tolerance = np.concatenate([np.full(n, position_tol_rad), np.full(n, velocity_tol_rads)])
    steps = np.full(len(states), float(max_steps))
    entered = np.full(len(states), -1)          # period of the latest entry into the box
    active = np.arange(len(states))
    for period in range(max_steps + quiet_steps + 1):
        inside = np.all(np.abs(states[active] - target) <= tolerance, axis=1)
        entry = np.where(inside, np.where(entered[active] < 0, period, entered[active]), -1)
        entered[active] = entry
        quiet = inside & (period - entry >= quiet_steps)
        steps[active[quiet]] = np.minimum(entry[quiet], max_steps)
        # Settled, or outside with no entry left by max_steps: max_steps (already set).
        done = quiet | (~inside & (period >= max_steps)) | (entry > max_steps)
        active = active[~done]
        if not active.size:
            break
        effort = law.efforts_many(states[active], target)
        states[active] = simulate(model, states[active], effort, period_s, integration_step_s)
    return steps


__all__ = ["BatchedLaw", "settle_steps"]
