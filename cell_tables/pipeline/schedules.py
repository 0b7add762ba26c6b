"""Minimum expected-time schedules on a sparse swath whose boundary has a known exit cost.

:func:`cell_tables.schedules.compile_expected_time_schedules` treats every sample that leaves
the swath as lost (a large penalty). That suits a 2-D swath that covers the region of motion;
a 6-D swath is a thin tube around trajectories, most of its cells lie at its surface, and the
penalty would make almost every cell "unreachable". Here a sample leaving the swath costs
what it is: the exit state's time to go by a simple bound (:func:`.transitions.exit_cost_steps`,
per-joint double integrators, plus a penalty), and the chain is otherwise the same stochastic
shortest path: E_i = min_u (1 + Σ_{j≠i} p_ij E_j + c_iu) / (1 − p_ii), one scipy.sparse product
per input and sweep, vectorised over the targets, the arrival convention of the dense one (a
step whose nominal image is in the target set arrives). The result is the dense compile's
:class:`cell_tables.schedules.ExpectedTimeScheduleTable`, so controllers and files take it.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sparse

from ..errors import DimensionError
from ..schedules import (UNREACHABLE, ExpectedTimeScheduleTable, _target_sets,
                         probability_matrices)
from ..transitions import TransitionTable

_log = logging.getLogger(__name__)

#: Expected steps at or above this are unreachable (a cell that can never leave).
_NEVER = np.float32(1e6)


def _terminal_values(target_sets, handover_steps, shape) -> np.ndarray:
    """(rows, T) float32: each target set's hand-over steps on its cells, 0 elsewhere."""
    terminal = np.zeros(shape, np.float32)
    if handover_steps is None:
        return terminal
    if len(handover_steps) != len(target_sets):
        raise DimensionError(f"handover_steps: expected one array per target set "
                             f"({len(target_sets)}) instead of {len(handover_steps)}")
    for slot, (members, steps) in enumerate(zip(target_sets, handover_steps)):
        members = np.asarray(members, np.int64)
        steps = np.asarray(steps, np.float32)
        if steps.shape != members.shape:
            raise DimensionError(f"handover_steps[{slot}]: expected shape {members.shape} "
                                 f"instead of {steps.shape}")
        if not np.all(np.isfinite(steps) & (steps >= 0)):
            raise DimensionError(f"handover_steps[{slot}]: expected finite steps ≥ 0")
        terminal[members, slot] = steps
    return terminal


def compile_exit_cost_schedules(transitions: TransitionTable, exit_cost, target_sets, *,
                                dwell_steps=None, handover_steps=None,
                                tolerance_steps: float = 1e-3,
                                max_sweeps: int = 5000) -> ExpectedTimeScheduleTable:
    """Value iteration for the minimum expected number of Δt steps to each target set.

    ``exit_cost``: (n_cells + 1, U, T) float32, per cell, input and target the expected exit
    cost of the samples that leave the swath (their probability is in the sink column, whose
    value is 0). ``dwell_steps``: (n_cells + 1, U), each transition's mean duration in Δt
    steps (the cell-exit mapping, :func:`.transitions.map_chunk`); None: one step each.
    ``handover_steps``: per target set, (len(set),) Δt steps fine motion takes from each of
    its cells, in the set's order (:mod:`.handover`): the target cells' value, so the
    schedules minimise arrival plus hand-over; None: 0 (the time to the set alone).
    Ties go to the lower input index.
    """
    n_rows, n_inputs = transitions.image.shape
    members, is_target = _target_sets(target_sets, n_rows)
    exit_cost = np.asarray(exit_cost, np.float32)
    if exit_cost.shape != (n_rows, n_inputs, members.shape[0]):
        raise DimensionError(f"exit_cost: expected shape {(n_rows, n_inputs, members.shape[0])} "
                             f"instead of {exit_cost.shape}")
    goal = np.ascontiguousarray(is_target.T)                          # (rows, T)
    terminal = _terminal_values(target_sets, handover_steps, goal.shape)
    dwell = (np.ones((n_rows, n_inputs), np.float32) if dwell_steps is None
             else np.asarray(dwell_steps, np.float32))
    if dwell.shape != (n_rows, n_inputs):
        raise DimensionError(f"dwell_steps: expected shape {(n_rows, n_inputs)} instead of "
                             f"{dwell.shape}")
    off_diagonal, inv_leave, arrive, constant = [], [], [], []
    for u, matrix in enumerate(probability_matrices(transitions)):
        stay = matrix.diagonal()
        # The diagonal out by a mask on the (canonical, row-major) entries: the same matrix
        # as setdiag(0) + eliminate_zeros, without a LIL round trip (seconds at 10⁵ cells).
        coo = matrix.tocoo()
        off = coo.row != coo.col
        off_diagonal.append(sparse.csr_matrix(
            (coo.data[off].astype(np.float32), (coo.row[off], coo.col[off])),
            shape=matrix.shape))
        with np.errstate(divide="ignore"):
            inv = np.where(stay < 1.0 - 1e-6, 1.0 / np.maximum(1.0 - stay, 1e-30), np.inf)
        inv_leave.append(inv.astype(np.float32)[:, None])
        constant.append(dwell[:, u, None] + exit_cost[:, u, :])
        # The arrival convention decides on the centre's image; the step costs the samples'
        # mean dwell, as every other step: the state entering the cell is anywhere in it.
        image = transitions.image[:, u]
        hit = np.nonzero(goal[image])
        arrive.append((hit, dwell[hit[0], u] + terminal[image[hit[0]], hit[1]]))
    goal_at = np.nonzero(goal)
    value = terminal.copy()
    for sweep in range(max_sweeps):
        candidates = []
        for matrix, inv, const, (hit, hit_steps) in zip(off_diagonal, inv_leave, constant,
                                                         arrive):
            q = matrix @ value
            q += const
            with np.errstate(invalid="ignore", over="ignore"):
                q *= inv                      # never leaves: inf, capped below
            np.minimum(q, _NEVER, out=q)
            q[hit] = hit_steps
            candidates.append(q)
        new = np.minimum.reduce(candidates)
        new[goal_at] = terminal[goal_at]
        new[0] = 0                            # the sink: its exit cost is in `const`
        change = float(np.max(np.abs(new - value)))
        value = new
        if change < tolerance_steps:
            break
    else:
        _log.warning("exit-cost schedules: no convergence after %d sweeps (change %.3g)",
                     max_sweeps, change)
    best = np.argmin(np.stack(candidates), axis=0).astype(np.int8)   # (rows, T)
    best = np.where(goal | (value >= 0.5 * _NEVER), UNREACHABLE, best)
    best[0] = UNREACHABLE
    value[0] = _NEVER
    _log.info("exit-cost schedules: %d target sets, %d sweeps", members.shape[0], sweep + 1)
    return ExpectedTimeScheduleTable(best_input=best.T, image=transitions.image,
                                     target_members=members, expected_steps=value.T)
