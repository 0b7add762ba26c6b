"""Sparse cells against a brute-force box look-up, swath design and refinement (oracles)."""

import numpy as np
import pytest

from cell_tables import SINK, DimensionError
from cell_tables.pipeline import SparseCellGrid
from cell_tables.pipeline.design import (SwathSpec, design_swath, flag_cells, refine_edges,
                                         swath_grid)


def _random_box(rng, n_dims, swath_fraction):
    edges = [np.unique(np.sort(rng.uniform(-3, 3, size=rng.integers(3, 10))))
             for _ in range(n_dims)]
    counts = tuple(len(e) - 1 for e in edges)
    return edges, rng.random(counts) < swath_fraction


def _brute_force_cells(edges, mask, states):
    """The oracle: per axis the interval [e_k, e_k+1) holding x (searchsorted), the box cell
    of those indices, its rank among the mask's cells in C order + 1; SINK elsewhere."""
    ids = np.zeros(mask.size, np.int64)
    ids[mask.ravel()] = np.arange(1, int(mask.sum()) + 1)
    out = np.zeros(len(states), np.int64)
    for n, state in enumerate(states):
        index = []
        for e, x in zip(edges, state):
            k = int(np.searchsorted(e, x, side="right")) - 1
            if not np.isfinite(x) or k < 0 or k >= e.size - 1:
                break
            index.append(k)
        else:
            out[n] = ids[np.ravel_multi_index(index, mask.shape)]
    return out


def _states(rng, grid, n=4000):
    lo = np.array([e[0] for e in grid.edges])
    hi = np.array([e[-1] for e in grid.edges])
    states = rng.uniform(lo - 1, hi + 1, size=(n, grid.n_dims))
    for a in range(grid.n_dims):                   # exactly on boundaries, every axis
        states[a * 40:(a + 1) * 40, a] = rng.choice(grid.edges[a], 40)
    states[-20:-10] = np.nan
    states[-10:-5, 0] = np.inf
    return states


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("n_dims", [2, 4])
def test_look_ups_equal_a_brute_force_box_look_up(seed, n_dims):
    rng = np.random.default_rng(seed)
    edges, mask = _random_box(rng, n_dims, 0.5)
    grid = SparseCellGrid.from_edges(edges, swath_mask=mask)
    assert grid.n_cells == int(mask.sum())
    states = _states(rng, grid)
    expected = _brute_force_cells(edges, mask, states)
    assert np.array_equal(grid.cells_of(states), expected)
    assert [grid.cell_of(s) for s in states] == expected.tolist()
    ids = np.arange(1, grid.n_cells + 1)
    box = np.argwhere(mask)                                  # C order: the cells' order
    np.testing.assert_array_equal(grid.box_indices(ids), box)
    lower, upper = grid.lower_upper(ids)
    for a in range(n_dims):
        np.testing.assert_array_equal(lower[:, a], edges[a][box[:, a]])
        np.testing.assert_array_equal(upper[:, a], edges[a][box[:, a] + 1])
    np.testing.assert_array_equal(grid.centres()[1:], 0.5 * (lower + upper))


def test_from_box_indices_numbers_in_key_order_and_drops_duplicates():
    edges = [np.arange(5.0), np.arange(4.0), np.arange(3.0)]
    idx = np.array([[3, 2, 1], [0, 0, 0], [3, 2, 1], [1, 0, 1]])
    grid = SparseCellGrid.from_box_indices(edges, idx)
    assert grid.n_cells == 3
    np.testing.assert_array_equal(grid.box_indices([1, 2, 3]), [[0, 0, 0], [1, 0, 1], [3, 2, 1]])
    assert grid.cell_of([3.5, 2.5, 1.5]) == 3
    assert grid.cell_of([2.5, 2.5, 1.5]) == SINK                   # in the box, not the swath
    with pytest.raises(DimensionError):
        SparseCellGrid.from_box_indices(edges, [[4, 0, 0]])
    with pytest.raises(DimensionError):
        grid.cell_of([0.5, 0.5])


def test_six_d_box_is_never_materialised():
    # 60⁶ ≈ 4.7e10 box cells: a dense box_to_cell would need 187 GB; the sparse grid holds 3.
    edges = [np.linspace(-1, 1, 61)] * 6
    grid = SparseCellGrid.from_box_indices(edges, [[0] * 6, [30] * 6, [59] * 6])
    assert grid.nbytes() < 10_000
    assert grid.cells_of(np.array([[0.01] * 6, [0.99] * 6, [0.5] * 6])).tolist() == [2, 3, 0]


def _spec(**overrides):
    values = dict(position_spacing_rad=(0.2,) * 2, velocity_spacing_rads=(1.0,) * 2,
                  velocity_zero_width_rads=(0.6,) * 2, position_margin_rad=(0.2,) * 2,
                  velocity_margin_rads=(1.0,) * 2, rest_position_radius_rad=(0.2,) * 2,
                  rest_velocity_radius_rads=(0.5,) * 2)
    values.update(overrides)
    return SwathSpec(**values)


def test_swath_covers_samples_margins_and_rest_boxes():
    t = np.linspace(0, 1, 200)[:, None]
    samples = np.hstack([t * [1.0, -0.5], np.sin(np.pi * t) * [3.0, -1.5]])   # (K, 4)
    rest = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, -0.5, 0.0, 0.0]])
    grid = design_swath(samples, rest, _spec())
    assert np.all(grid.cells_of(samples) != SINK)
    for state in rest:
        assert grid.cell_of(state.tolist()) != SINK
        # Rest targets sit at cell centres (position axes) and in the zero-velocity cell.
        centre = grid.centres()[grid.cell_of(state.tolist())]
        np.testing.assert_allclose(centre, state, atol=1e-12)
    # The margin: one position cell beside every sample is in the swath too.
    shifted = samples + [0.2, 0.0, 0.0, 0.0]
    inside = np.array([e[0] <= x < e[-1] for x, e in zip(shifted.T[0], [grid.edges[0]] * 200)])
    assert np.all(grid.cells_of(shifted[inside]) != SINK)


def test_refinement_splits_only_flagged_intervals():
    t = np.linspace(0, 1, 100)[:, None]
    samples = np.hstack([t * [1.0, 1.0], np.ones_like(t) * [0.5, 0.5]])
    rest = np.array([[0.0, 0.0, 0.0, 0.0]])
    grid = design_swath(samples, rest, _spec())
    flagged = np.zeros(grid.n_cells + 1, bool)
    first = grid.box_indices(np.arange(1, grid.n_cells + 1))[:, 0] == 0
    flagged[1:] = first                                 # every cell of interval 0 on axis 0
    edges = refine_edges(grid, flagged, split_fraction=1.0)
    assert edges[0].size == grid.edges[0].size + 1
    assert np.isclose(edges[0][1], 0.5 * (grid.edges[0][0] + grid.edges[0][1]))
    for a in range(4):                                  # only splits: every old edge stays
        assert set(grid.edges[a].tolist()) <= set(edges[a].tolist())
    finer = swath_grid(edges, samples, rest, _spec())
    assert finer.n_cells > grid.n_cells


def test_flag_cells_marks_spread_images():
    from cell_tables.pipeline.transitions import TransitionTable
    image = np.array([[0, 0], [1, 2], [2, 2]], np.int32)
    gen_images = np.array([[[0, 0], [0, 0]], [[1, 0], [2, 1]], [[2, 0], [2, 0]]], np.int32)
    gen_probs = np.array([[[1, 0], [1, 0]], [[1, 0], [0.5, 0.5]], [[1, 0], [1, 0]]], np.float32)
    share = np.array([[1, 1], [1, 0.5], [1, 1]], np.float32)
    table = TransitionTable(image=image, nominal_share=share, gen_images=gen_images,
                            gen_probs=gen_probs)
    assert flag_cells(table).tolist() == [False, True, False]
    # Optimal input 0 in cell 2, 1 in cell 1: applied input 0 from cell 1 lands in 1 only.
    best = np.array([[-1, 1, 0]], np.int8)
    assert flag_cells(table, best).tolist() == [False, True, False]


def _nearest_oracle(grid, states):
    """By brute force over every centre: the lowest-id nearest in the scaled max norm; the
    nearest distances; how many centres are at it."""
    scale = np.median(grid.widths()[1:], axis=0)
    distance = np.max(np.abs(states[:, None, :] / scale - grid.centres()[1:] / scale), axis=-1)
    nearest = distance.min(axis=1)
    lowest = np.argmax(distance <= nearest[:, None], axis=1) + 1
    at_nearest = (distance <= nearest[:, None]).sum(axis=1)
    return lowest, nearest, at_nearest


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("lattice", [False, True], ids=["random_edges", "lattice"])
def test_nearest_cells_equal_a_brute_force_search(seed, lattice):
    """Nearest centre in the max norm over axes scaled by the swath cells' median side, the
    lowest id of equally near ones; SINK beyond the bound (strictly). On a lattice with
    states on half steps, most states tie (as outside the PUMA's 6-D swath)."""
    rng = np.random.default_rng(seed)
    if lattice:
        edges = [np.arange(0.0, 7.0) * (axis + 1) for axis in range(5)]
        grid = SparseCellGrid.from_edges(edges, rng.random((6,) * 5) < 0.2)
        states = rng.integers(-2, 15, size=(300, 5)) * 0.5 * np.arange(1, 6)
    else:
        grid = SparseCellGrid.from_edges(*_random_box(rng, 4, 0.3))
        states = rng.uniform(-4, 4, size=(300, 4))
    lowest, nearest, at_nearest = _nearest_oracle(grid, states)
    found = grid.nearest_cells(states)
    np.testing.assert_array_equal(found, lowest)
    if lattice:
        assert np.sum(at_nearest > 1) > 150                     # ties are exercised
    for bound in (0.5 * float(np.sort(nearest)[150] + np.sort(nearest)[151]),  # between two
                  float(np.median(nearest))):                                # at one: strict
        np.testing.assert_array_equal(grid.nearest_cells(states, bound),
                                      np.where(nearest < bound, lowest, SINK))
    assert grid.nearest_cells(np.zeros((0, states.shape[1]))).shape == (0,)
    assert grid.nearest_cells(np.full((1, states.shape[1]), np.nan)).tolist() == [SINK]


def test_the_nearest_cell_search_is_the_same_without_numba():
    """The search's plain function (what runs where numba is missing) and its compiled
    kernel give the same ids."""
    from cell_tables.pipeline import cells

    rng = np.random.default_rng(7)
    grid = SparseCellGrid.from_edges(*_random_box(rng, 4, 0.3))
    states = rng.uniform(-4, 4, size=(100, 4))
    compiled = grid.nearest_cells(states, 1.0)
    _, scale, centres, offsets, strides, width = grid._halo_index
    plain = np.empty(len(states), np.int32)
    cells._nearest_lowest_id(states / scale, centres, offsets, strides, grid.keys, 1.0,
                             width, plain)
    assert cells._nearest_kernel() is not cells._nearest_lowest_id       # numba is installed
    np.testing.assert_array_equal(plain, compiled)
    assert np.any(compiled != SINK) and np.any(compiled == SINK)


def test_thin_slices_do_not_shrink_the_nearest_cell_unit():
    """Found with nests of target cells: the unit was the median edge interval, so thin
    slices near a target (most of an axis's intervals, few of the swath's cells) shrank the
    halo everywhere. It is the swath cells' median side."""
    wide = np.arange(0.0, 11.0)
    thin = np.unique(np.concatenate([wide, 5.0 + np.linspace(-0.5, 0.5, 21)]))
    assert np.median(np.diff(thin)) < 0.1                     # most intervals are thin
    along = np.arange(0.0, 21.0)
    widths = np.diff(thin)
    tube = [(i, j) for i in np.flatnonzero(widths >= 0.5) for j in range(along.size - 1)]
    nest = [(i, 0) for i in np.flatnonzero(widths < 0.5)]    # the nest, at one end only
    grid = SparseCellGrid.from_box_indices((thin, along), np.array(tube + nest))
    np.testing.assert_allclose(np.median(grid.widths()[1:], axis=0), [1.0, 1.0])
    # 0.9 units beyond the last centre on axis 0 (9.5, side 1): within 1 unit, not 0.8
    # (with the thin unit, 0.05, it would be 18 "units" away).
    last = grid.cells_of(np.array([[9.5, 19.5]]))
    assert grid.nearest_cells(np.array([[10.4, 19.5]]), 1.0).tolist() == last.tolist()
    assert grid.nearest_cells(np.array([[10.4, 19.5]]), 0.8).tolist() == [0]
