"""Expected-time schedules on the generalized cell mapping: oracles and invariants."""

import numpy as np
import pytest

from cell_tables import (UNREACHABLE, DoubleIntegrator, SparseCellGrid, TransitionTable,
                         compute_transitions)
from cell_tables.models import double_integrator_min_time
from cell_tables.pipeline.schedules import (STEPS_NOT_STORED, compile_expected_time_schedules,
                                            probability_matrices)


def _gen_table(rows):
    """A generalized table from {(cell, input): [(image, p), ...]}; unlisted rows → sink."""
    n_rows = 1 + max(max(c for c, _ in rows), max(i for v in rows.values() for i, _ in v))
    k = max(len(v) for v in rows.values())
    gen_images = np.zeros((n_rows, 2, k), np.int32)
    gen_probs = np.zeros((n_rows, 2, k), np.float32)
    gen_probs[:, :, 0] = 1.0
    for (cell, u), images in rows.items():
        gen_probs[cell, u, 0] = 0.0
        for j, (image, p) in enumerate(images):
            gen_images[cell, u, j], gen_probs[cell, u, j] = image, p
    return TransitionTable(image=gen_images[:, :, 0], nominal_share=gen_probs[:, :, 0],
                           gen_images=gen_images, gen_probs=gen_probs)


def test_sure_chain_counts_steps_and_self_loops_are_eliminated_exactly():
    # 1 → 2 → 3 (target); cell 2 stays put with p = 0.75: E[steps from 2] = 1 / 0.25 = 4.
    table = _gen_table({(1, 0): [(2, 1.0)], (2, 0): [(2, 0.75), (3, 0.25)],
                        (2, 1): [(0, 1.0)], (1, 1): [(0, 1.0)]})
    result = compile_expected_time_schedules(table, [3])
    assert result.expected_steps[0, 2] == pytest.approx(4.0)
    assert result.expected_steps[0, 1] == pytest.approx(5.0)
    assert result.best_input[0, 1] == 0 and result.best_input[0, 2] == 0
    assert result.lookup(0, 1) == (0, STEPS_NOT_STORED, 2)
    assert result.lookup(0, 3)[:2] == (UNREACHABLE, 0)            # in the target set
    assert result.plan(0, 1).cells[0] == 2


def test_sink_risk_loses_to_a_sure_detour():
    # Input 0: to the target with p = 0.9, else the sink (where the centre goes: the nominal
    # image, listed first, is the sink); input 1: a sure 3-step detour.
    table = _gen_table({(1, 0): [(0, 0.1), (5, 0.9)], (1, 1): [(2, 1.0)],
                        (2, 0): [(3, 1.0)], (3, 0): [(5, 1.0)]})
    result = compile_expected_time_schedules(table, [5])
    assert result.best_input[0, 1] == 1
    assert result.expected_steps[0, 1] == pytest.approx(3.0)


def test_forbidden_and_stuck_cells_are_unreachable():
    table = _gen_table({(1, 0): [(2, 1.0)], (2, 0): [(3, 1.0)], (4, 0): [(4, 1.0)],
                        (4, 1): [(4, 1.0)]})
    blocked = compile_expected_time_schedules(table, [3], forbidden_cells=[2])
    assert blocked.best_input[0, 1] == UNREACHABLE and not blocked.reachable(0)[1]
    assert blocked.best_input[0, 4] == UNREACHABLE            # never leaves: stuck


@pytest.fixture(scope="module")
def double_integrator():
    accel, dt_cell_s, n = 1.0, 0.1, 41
    grid = SparseCellGrid.uniform([-2, -2], [2, 2], [n, n])
    table, _, _ = compute_transitions(DoubleIntegrator(effort_limit_nm=accel), grid,
                                      dt_cell_s=dt_cell_s, integration_step_s=0.01,
                                      n_samples=16, progress=False, workers=0,
                                      max_dwell_steps=1)
    centres = grid.centres()[1:]
    h = 4.0 / n
    target = [i + 1 for i, c in enumerate(centres) if np.all(np.abs(c) <= h + 1e-9)]
    return grid, table, compile_expected_time_schedules(table, [target]), dt_cell_s, accel


def test_double_integrator_expected_time_against_closed_form(double_integrator):
    """Expected time from each cell centre against the closed-form minimum time to the origin.

    Tolerance: the target set is 3 × 3 cells (0.29 wide: up to ~0.3 s earlier than the
    origin), Δt = 0.1 s, and the chain's numerical diffusion. Measured on this grid (the
    one-Δt mapping, 16 Sobol points a cell): mean |error| 0.11 s, 0.26 s at the 90th
    percentile; bound 0.2 s mean, 0.5 s at the 90th percentile.
    """
    grid, table, result, dt_cell_s, accel = double_integrator
    centres = grid.centres()[1:]
    t_star = double_integrator_min_time(centres[:, 0], centres[:, 1], accel)
    near = t_star < 2.0
    assert np.all(result.reachable(0)[1:][near])
    err = np.abs(result.expected_steps[0, 1:] * dt_cell_s - t_star)[near]
    assert np.mean(err) <= 0.2
    assert np.percentile(err, 90) <= 0.5


def test_value_falls_by_one_step_in_expectation_under_the_policy(double_integrator):
    """Bellman identity: E[V(next)] = V − 1 for the chosen input (away from the target set,
    whose hits count as arrival), and the chosen input is no worse than the other."""
    grid, table, result, _, _ = double_integrator
    value = result.expected_steps[0].astype(np.float64)
    matrices = probability_matrices(table)
    expected_next = np.stack([m @ value for m in matrices], axis=1)       # (rows, U)
    best = result.best_input[0]
    rows = np.flatnonzero((best >= 0) & ~result.at_target[0])
    hits = result.at_target[0][table.image[rows, best[rows]]]
    rows = rows[~hits & (value[rows] < 50)]
    chosen = expected_next[rows, best[rows]]
    assert np.allclose(chosen, value[rows] - 1.0, atol=0.05)
    other = expected_next[rows, 1 - best[rows]]
    assert np.all(chosen <= other + 0.05)
