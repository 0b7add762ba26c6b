"""Closed-loop growth of a swath: roll the compiled policy out and add the cells it visits.

A swath designed around the time-optimal trajectories is a thin tube in 6-D; the compiled cell
policy does not follow those trajectories exactly (its switches are quantised to cells), so
the closed loop leaves the tube within a few steps and is lost. Growth closes that gap
without any task-specific tuning: from every rollout start (the tasks' starts, and seeded
starts perturbed within their start cells) the policy is simulated on the compiler's model
at the controller's period; every state it visits is added to the swath's samples (the
design then dilates them by the same margins as the trajectories), and the tables are
recompiled. Outside the swath the rollout goes on with the input of the nearest swath cell
(in units of the base cell sides), the extension the next compile will build.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from ..errors import ConfigError, DimensionError
from ..models import simulate
from .cells import SINK, SparseCellGrid

_log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, eq=False)
class RolloutResult:
    """Closed-loop rollouts of a compiled policy.

    visited: (K, d) float64, every state at a decision instant before arrival (rad, rad/s).
    outside: (K,) bool, whether that state was outside the swath.
    arrived_step: (S,) int64, the step at which each rollout entered its target set, −1 if it
    did not within the horizon (or met a cell without a route).
    steps_outside: (S,) int64, per rollout the number of decision instants outside the swath.
    """

    visited: np.ndarray
    outside: np.ndarray
    arrived_step: np.ndarray
    steps_outside: np.ndarray

    def summary(self) -> dict:
        arrived = self.arrived_step >= 0
        return {"rollouts": int(self.arrived_step.size),
                "arrived_share": float(arrived.mean()) if arrived.size else 0.0,
                "median_steps": (float(np.median(self.arrived_step[arrived]))
                                 if arrived.any() else None),
                "visited_states": int(self.visited.shape[0]),
                "outside_share": float(self.outside.mean()) if self.outside.size else 0.0,
                "rollouts_leaving": int(np.count_nonzero(self.steps_outside))}


def perturbed_starts(starts, slots, grid: SparseCellGrid, n_per_start: int, fraction: float,
                     seed: int):
    """(starts (S·(1 + n), d), slots (S·(1 + n),)): each start, then ``n_per_start`` seeded
    draws uniform within ± ``fraction`` of its cell's half-sides (the state anywhere near the
    start, as a measured start is)."""
    starts = np.asarray(starts, float)
    slots = np.asarray(slots, np.int64)
    if starts.ndim != 2 or starts.shape[1] != grid.n_dims or slots.shape != starts.shape[:1]:
        raise DimensionError(f"starts: expected (S, {grid.n_dims}) with (S,) slots instead of "
                             f"{starts.shape} and {slots.shape}")
    if n_per_start < 1:
        return starts, slots
    cells = grid.cells_of(starts)
    if np.any(cells == SINK):
        raise ConfigError(f"rollout starts outside the swath: {starts[cells == SINK].tolist()}")
    half = 0.5 * grid.widths()[cells]                                  # (S, d)
    rng = np.random.default_rng(seed)
    noise = rng.uniform(-1.0, 1.0, (n_per_start,) + starts.shape) * fraction * half
    out = np.concatenate([starts[None], starts[None] + noise]).reshape(-1, grid.n_dims)
    return out, np.tile(slots, n_per_start + 1)


def rollout_policy(model, grid: SparseCellGrid, schedules, starts, slots, *, dt_cell_s: float,
                   integration_step_s: float, max_steps: int,
                   max_outside_steps: int | None = None) -> RolloutResult:
    """Simulate the stationary policy ``schedules.best_input[slot]`` from every start at the
    period ``dt_cell_s`` on ``model`` until each rollout is in its target set (or
    ``max_steps``). Outside the swath the nearest cell's input is applied, for at most
    ``max_outside_steps`` decision instants per rollout (None: no limit): beyond a few steps
    that stand-in is no longer what the next compile's policy would do, so each growth
    round extends the swath by that frontier only."""
    starts = np.asarray(starts, float)
    slots = np.asarray(slots, np.int64)
    best, at_target = schedules.best_input, schedules.at_target
    inputs = model.bang_bang_inputs()
    state = starts.copy()
    active = np.ones(starts.shape[0], bool)
    arrived = np.full(starts.shape[0], -1, np.int64)
    steps_outside = np.zeros(starts.shape[0], np.int64)
    visited, outside = [], []
    for step in range(max_steps):
        rows = np.flatnonzero(active)
        if rows.size == 0:
            break
        cells = grid.cells_of(state[rows])
        out = cells == SINK
        done = at_target[slots[rows], cells] & ~out
        arrived[rows[done]] = step
        active[rows[done]] = False
        keep = ~done
        rows, cells, out = rows[keep], cells[keep], out[keep]
        if rows.size == 0:
            break
        visited.append(state[rows])
        outside.append(out)
        steps_outside[rows[out]] += 1
        if max_outside_steps is not None:
            over = steps_outside[rows] > max_outside_steps
            if over.any():
                active[rows[over]] = False
                steps_outside[rows[over]] -= 1         # that state is not taken
                visited[-1], outside[-1] = state[rows[~over]], out[~over]
                rows, cells, out = rows[~over], cells[~over], out[~over]
        lookup = cells.copy()
        if out.any():
            lookup[out] = grid.nearest_cells(state[rows[out]])
        u = best[slots[rows], lookup].astype(np.int64)
        stuck = u < 0                                      # no route (or a target cell nearby)
        active[rows[stuck]] = False
        rows, u = rows[~stuck], u[~stuck]
        if rows.size:
            state[rows] = simulate(model, state[rows], inputs[u], dt_cell_s, integration_step_s)
    visited = np.concatenate(visited) if visited else np.zeros((0, grid.n_dims))
    outside = np.concatenate(outside) if outside else np.zeros(0, bool)
    return RolloutResult(visited=visited, outside=outside, arrived_step=arrived,
                         steps_outside=steps_outside)
