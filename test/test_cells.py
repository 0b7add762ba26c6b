"""The cells: look-up against centres, edges, outside and NaN; read-only; bad input."""

import math

import numpy as np
import pytest

from cell_tables import SINK, DimensionError, SparseCellGrid
from cell_tables.pipeline.transitions import sobol_unit_points


def _random_grid(rng, n_dims, swath_fraction):
    edges = [np.sort(rng.uniform(-3, 3, size=rng.integers(3, 12))) for _ in range(n_dims)]
    edges = [np.unique(e) for e in edges]
    counts = tuple(len(e) - 1 for e in edges)
    mask = rng.random(counts) < swath_fraction
    return SparseCellGrid.from_edges(edges, swath_mask=mask)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("n_dims", [1, 2, 4])
def test_centre_round_trip(seed, n_dims):
    grid = _random_grid(np.random.default_rng(seed), n_dims, 0.6)
    centres = grid.centres()
    ids = np.arange(1, grid.n_cells + 1)
    assert np.array_equal(grid.cells_of(centres[1:]), ids)
    assert [grid.cell_of(c) for c in centres[1:]] == ids.tolist()
    assert np.all(np.isnan(centres[SINK]))


@pytest.mark.parametrize("seed", range(5))
def test_batched_equals_single_including_edges_outside_and_nan(seed):
    rng = np.random.default_rng(seed)
    grid = _random_grid(rng, 2, 0.5)
    lo = np.array([e[0] for e in grid.edges])
    hi = np.array([e[-1] for e in grid.edges])
    states = rng.uniform(lo - 1, hi + 1, size=(5000, 2))
    states[:40, 0] = rng.choice(grid.edges[0], 40)        # exactly on boundaries
    states[40:50] = np.nan
    states[50:55, 1] = np.inf
    batched = grid.cells_of(states)
    assert batched.dtype == np.int32
    assert batched.tolist() == [grid.cell_of(s) for s in states]


def test_outside_box_and_outside_swath_are_sink():
    mask = np.array([[True, False], [True, True]])
    grid = SparseCellGrid.from_edges([[0.0, 1.0, 2.0], [0.0, 1.0, 2.0]], swath_mask=mask)
    assert grid.n_cells == 3
    assert grid.cell_of((0.5, 1.5)) == SINK                    # box cell not in the swath
    assert grid.cell_of((-0.1, 0.5)) == SINK                   # below the box
    assert grid.cell_of((2.0, 0.5)) == SINK                    # upper edge is open
    assert grid.cell_of((math.nan, 0.5)) == SINK
    assert grid.cell_of((0.0, 0.0)) == 1                       # lower edge is closed


def test_lower_upper_contain_the_generalized_mappings_sample_points():
    grid = SparseCellGrid.uniform([-1, -2], [1, 2], [4, 5])
    lower, upper = grid.lower_upper(np.arange(1, 21))
    unit = sobol_unit_points(16, 2, seed=0)                         # (16, 2) in [0, 1)
    samples = lower[:, None, :] + unit[None, :, :] * (upper - lower)[:, None, :]
    ids = np.repeat(np.arange(1, 21)[:, None], 16, axis=1)
    assert np.array_equal(grid.cells_of(samples), ids)


def test_arrays_are_read_only():
    grid = SparseCellGrid.uniform([0], [1], [3])
    with pytest.raises(ValueError):
        grid.keys[0] = 5
    with pytest.raises(ValueError):
        grid.edges[0][0] = 5.0


@pytest.mark.parametrize("bad_edges", [[[0.0, 0.0, 1.0]], [[1.0, 0.0]], [[0.0, np.nan]], [[0.0]]])
def test_bad_edges_raise(bad_edges):
    with pytest.raises(DimensionError):
        SparseCellGrid.from_edges(bad_edges)


def test_wrong_state_length_raises():
    grid = SparseCellGrid.uniform([0, 0], [1, 1], [2, 2])
    with pytest.raises(DimensionError, match="expected 2 values instead of 3"):
        grid.cell_of((0.1, 0.2, 0.3))
    with pytest.raises(DimensionError):
        grid.cells_of(np.zeros((4, 3)))
