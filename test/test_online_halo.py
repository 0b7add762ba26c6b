"""The compile's halo, applied online: a state just outside a sparse swath is decided in its
nearest cell, as the schedules were compiled; beyond the halo it is lost, as before.

Oracles: the nearest cell by brute force over every centre (max norm in the swath cells'
median sides, not the grid's k-d tree), and the schedule's own input for that cell.
"""

import dataclasses

import numpy as np
import pytest
from conftest import compile_small_puma_swath

from cell_controller.core.controller import CellController, Phase
from cell_controller.core.supervisor import ReleaseRequest, Status, Supervisor
from cell_tables.errors import ConfigError
from cell_tables.pipeline.cells import SINK
from cell_tables.pipeline.tablefile import load_sparse_tables, save_sparse_tables

HALO_CELLS = 1.5
REST = (0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def tube():
    """(tables with the halo, the same swath without, start, end): a straight tube at rest
    from ``start`` to ``end`` along joint 1 (a few hundred 6-D cells, seconds)."""
    start, end = np.array([-0.2, 1.0, -1.2]), np.array([0.2, 1.0, -1.2])
    line = start + np.linspace(0.0, 1.0, 9)[:, None] * (end - start)
    samples = np.hstack([line, np.zeros_like(line)])
    rest = np.array([list(start) + list(REST), list(end) + list(REST)])
    with_halo = compile_small_puma_swath(samples, rest, exit_halo_cells=HALO_CELLS,
                                         halo_penalty_steps=2.0)
    without = compile_small_puma_swath(samples, rest)
    return with_halo, without, tuple(start), tuple(end)


def _brute_force_nearest(grid, state, max_distance):
    """The ids of every cell at the least distance (the max norm ties often), or {SINK}."""
    centres, widths = grid.centres()[1:], grid.widths()[1:]
    distance = np.max(np.abs(centres - state) / np.median(widths, axis=0), axis=1)
    least = distance.min()
    if least > max_distance:
        return {SINK}
    return set((np.flatnonzero(distance <= least + 1e-12) + 1).tolist())


def _outside_states(grid, seed, n=400):
    """Seeded states within ±2 median cell sides of random centres, in no cell."""
    rng = np.random.default_rng(seed)
    centres, widths = grid.centres()[1:], grid.widths()[1:]
    scale = np.median(widths, axis=0)
    states = centres[rng.integers(0, len(centres), n)] + rng.uniform(-2.0, 2.0, (n, 6)) * scale
    return [s for s in states if grid.cell_of(tuple(s)) == SINK]


def test_the_halo_is_stored_in_the_table_file(tube, tmp_path):
    with_halo, without, _, _ = tube
    assert with_halo.info["exit_halo_cells"] == HALO_CELLS
    assert without.info["exit_halo_cells"] == 0.0
    loaded = load_sparse_tables(save_sparse_tables(with_halo, tmp_path / "halo.npz"))
    assert CellController(loaded).halo_cells == HALO_CELLS


_LOAD_PROBE = """
import json, sys
from cell_controller.core.controller import CellController
from cell_tables.pipeline import cells
from cell_tables.pipeline.tablefile import load_sparse_tables
tables = load_sparse_tables(sys.argv[1])
before = cells._nearest_kernel.cache_info().currsize
CellController(tables)
print(json.dumps({"before": before, "compiled": len(cells._nearest_kernel().signatures)}))
"""


def test_the_nearest_cell_search_is_compiled_when_the_tables_load(tube, tmp_path):
    """Found with the long PUMA set: the search's first call, in a decision, compiled it
    (a 228 ms period). A fresh process: nothing before the controller, then the kernel's
    one signature compiled by the controller alone."""
    from conftest import kernel_probe

    path = save_sparse_tables(tube[0], tmp_path / "halo.npz")
    probe = kernel_probe(_LOAD_PROBE, tmp_path / "kernels", tmp_path, path)
    assert probe == {"before": 0, "compiled": 1}


@pytest.mark.parametrize("seed", [0, 1])
def test_a_state_in_the_halo_is_decided_in_its_nearest_cell(tube, seed):
    tables, _, start, end = tube
    grid, schedules = tables.grid, tables.generalized
    outside = _outside_states(grid, seed)
    expected = [_brute_force_nearest(grid, s, HALO_CELLS) for s in outside]
    # Both cases occur in the draw: within the halo and beyond it.
    assert sum(c != {SINK} for c in expected) >= 20
    assert sum(c == {SINK} for c in expected) >= 20
    controller = CellController(tables)
    slot = tables.slot_for_target(end + REST)
    moving = 0
    for state, nearest in zip(outside, expected):
        cell = controller.cell_of(tuple(state))
        assert cell in nearest
        controller.set_target(end + REST)
        decision = controller.decide(tuple(state))
        assert decision.current_cell == cell
        if cell == SINK:
            assert decision.phase is Phase.OUTSIDE_SWATH and decision.input_index is None
            continue
        best = int(schedules.best_input[slot, cell])
        if schedules.at_target[slot, cell]:
            assert decision.phase is Phase.ARRIVED
        elif best >= 0:
            assert decision.phase is Phase.MOVING and decision.input_index == best
            moving += 1
    assert moving >= 10
    assert controller.halo_decisions >= moving


def test_without_a_halo_a_state_outside_is_lost(tube):
    _, tables, _, end = tube
    controller = CellController(tables)
    assert controller.halo_cells == 0.0
    for state in _outside_states(tables.grid, 0)[:20]:
        controller.set_target(end + REST)
        assert controller.decide(tuple(state)).phase is Phase.OUTSIDE_SWATH
    assert controller.halo_decisions == 0


def test_non_finite_states_are_never_looked_up_in_the_halo(tube):
    tables, _, start, end = tube
    controller = CellController(tables)
    controller.set_target(end + REST)
    for bad in (float("nan"), float("inf")):
        state = (bad,) + start[1:] + REST
        assert controller.cell_of(state) == SINK
        assert controller.decide(state).phase is Phase.OUTSIDE_SWATH


def test_a_state_in_the_halo_counts_as_inside_for_the_supervisor(tube):
    """A target that arrives while the arm is in the halo is planned at once, not held back
    until the arm is inside (the rule for a state outside the swath)."""
    tables, _, start, end = tube
    scale = np.median(tables.grid.widths()[1:], axis=0)
    state = np.array(start + REST)
    state[1] = tables.grid.edges[1][-1] + 0.2 * scale[1]   # just off the tube's side
    controller = CellController(tables)
    assert tables.grid.cell_of(tuple(state)) == SINK != controller.cell_of(tuple(state))
    sup = Supervisor.from_tables(tables)
    sup.started()
    sup.on_state(0, tuple(state), 0.0)
    actions = sup.on_target(10_000_000, end + REST, "t", 0.01)
    assert any(type(a) is ReleaseRequest for a in actions)
    received = [a.payload for a in actions if type(a) is Status][-1]
    assert received["event"] == "target_received"
    assert "back inside the swath" not in received["message"]


@pytest.mark.parametrize("halo", [-1.0, float("nan"), "wide", True])
def test_a_bad_halo_in_the_tables_is_refused(tube, halo):
    tables = tube[0]
    broken = dataclasses.replace(tables, info={**tables.info, "exit_halo_cells": halo})
    with pytest.raises(ConfigError, match="exit_halo_cells"):
        CellController(broken)
