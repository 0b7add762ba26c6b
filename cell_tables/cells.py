"""Nonuniform rectangular cells with integer ids and an explicit sink.

Sink-cell convention (Hsu's): cell id ``SINK = 0`` stands for every state outside the swath
(and for non-finite states); the regular cells are numbered ``1 … n_cells``. Arrays indexed by
cell id therefore have ``n_cells + 1`` rows, row 0 being the sink. The sink is absorbing.
"""

from __future__ import annotations

import bisect
import dataclasses
import itertools

import numpy as np

from .errors import DimensionError, expect_shape, readonly

SINK = 0


def _axis_lut(edges):
    """Look-up table for one axis: (edges, lut, 1/width) with ≤ 1 edge per super-bin.

    Super-bins are half the narrowest cell wide, so the cell of ``x`` is ``lut[k]`` or the one
    after it; ``lut[k]`` is the cell containing the super-bin's lower end.
    """
    width = 0.5 * float(np.min(np.diff(edges)))
    n_bins = int(np.ceil((edges[-1] - edges[0]) / width)) + 1
    lower_ends = edges[0] + width * np.arange(n_bins)
    lut = np.clip(np.searchsorted(edges, lower_ends, side="right") - 1, 0, edges.size - 2)
    return edges, lut.astype(np.int64), 1.0 / width


@dataclasses.dataclass(frozen=True, eq=False)
class CellGrid:
    """Rectangular cells over a box, only those in the swath numbered.

    Attributes
    ----------
    edges : tuple of ndarray
        One strictly increasing (n_i + 1,) float64 array of cell boundaries per state axis
        (rad for positions, rad/s for velocities). Cell ``[edges[k], edges[k+1])`` is half-open.
    box_to_cell : ndarray
        (n_1 * … * n_d,) int32: box index (C order over the axes) → cell id, ``SINK`` where the
        box cell is not part of the swath.
    """

    edges: tuple
    box_to_cell: np.ndarray

    def __post_init__(self):
        edges = tuple(readonly(e, np.float64) for e in self.edges)
        for axis, e in enumerate(edges):
            if e.ndim != 1 or e.size < 2 or not np.all(np.isfinite(e)) or np.any(np.diff(e) <= 0):
                raise DimensionError(f"edges[{axis}] must be a finite, strictly increasing 1-D "
                                     f"array of ≥ 2 values, got {e!r}")
        counts = tuple(e.size - 1 for e in edges)
        box_to_cell = readonly(self.box_to_cell, np.int32)
        expect_shape("box_to_cell", box_to_cell, (int(np.prod(counts)),))
        active = box_to_cell[box_to_cell != SINK]
        if not np.array_equal(np.sort(active), np.arange(1, active.size + 1)):
            raise DimensionError("box_to_cell must number the swath cells 1 … n_cells once each")
        strides = tuple(int(np.prod(counts[i + 1:])) for i in range(len(counts)))
        cell_box = np.full(active.size + 1, -1, dtype=np.int64)
        cell_box[box_to_cell[box_to_cell != SINK]] = np.flatnonzero(box_to_cell != SINK)
        object.__setattr__(self, "edges", edges)
        object.__setattr__(self, "box_to_cell", box_to_cell)
        object.__setattr__(self, "counts", counts)
        object.__setattr__(self, "strides", strides)
        object.__setattr__(self, "cell_box", readonly(cell_box, np.int64))
        # Plain-Python copies for the single-state path: bisect on lists beats numpy on scalars.
        object.__setattr__(self, "_edge_lists", tuple(e.tolist() for e in edges))
        object.__setattr__(self, "_box_list", box_to_cell.tolist())
        object.__setattr__(self, "_axes", tuple(zip(range(len(edges)), self._edge_lists,
                                                    counts, strides)))
        object.__setattr__(self, "_luts", tuple(_axis_lut(e) for e in edges))

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_edges(cls, edges, swath_mask=None) -> "CellGrid":
        """Cells from per-axis boundaries; ``swath_mask`` (n_1, …, n_d) bool keeps a subset."""
        counts = tuple(len(e) - 1 for e in edges)
        if swath_mask is None:
            swath_mask = np.ones(counts, dtype=bool)
        swath_mask = np.asarray(swath_mask, dtype=bool)
        expect_shape("swath_mask", swath_mask, counts)
        flat = swath_mask.ravel()
        box_to_cell = np.zeros(flat.size, dtype=np.int32)
        box_to_cell[flat] = np.arange(1, int(flat.sum()) + 1)
        return cls(edges=tuple(edges), box_to_cell=box_to_cell)

    @classmethod
    def uniform(cls, lows, highs, counts) -> "CellGrid":
        """A full box of equal cells: ``counts[i]`` cells from ``lows[i]`` to ``highs[i]``."""
        if not (len(lows) == len(highs) == len(counts)):
            raise DimensionError(f"lows, highs, counts: expected equal lengths instead of "
                                 f"{len(lows)}, {len(highs)}, {len(counts)}")
        return cls.from_edges([np.linspace(lo, hi, n + 1)
                               for lo, hi, n in zip(lows, highs, counts)])

    # ----------------------------------------------------------------- properties
    @property
    def n_dims(self) -> int:
        return len(self.edges)

    @property
    def n_cells(self) -> int:
        """Number of regular cells (the sink not counted)."""
        return self.cell_box.size - 1

    def box_indices(self, cell_ids) -> np.ndarray:
        """(..., d) int64 per-axis box indices of regular cells."""
        box = self.cell_box[np.asarray(cell_ids)]
        return np.stack(np.unravel_index(box, self.counts), axis=-1)

    def lower_upper(self, cell_ids):
        """Lower and upper corners, each (..., d) float64, of regular cells."""
        idx = self.box_indices(cell_ids)
        lower = np.stack([self.edges[a][idx[..., a]] for a in range(self.n_dims)], axis=-1)
        upper = np.stack([self.edges[a][idx[..., a] + 1] for a in range(self.n_dims)], axis=-1)
        return lower, upper

    def centres(self) -> np.ndarray:
        """(n_cells + 1, d) float64 cell centres; row ``SINK`` is NaN."""
        lower, upper = self.lower_upper(np.arange(1, self.n_cells + 1))
        return np.vstack([np.full((1, self.n_dims), np.nan), 0.5 * (lower + upper)])

    # ----------------------------------------------------------------- state → cell id
    def cell_of(self, state) -> int:
        """Cell id of one state (a length-d sequence); ``SINK`` outside or non-finite.

        Pure Python on purpose: ~1 µs per call, several times faster than numpy on one state.
        """
        if len(state) != len(self._axes):
            raise DimensionError(f"state: expected {len(self._axes)} values instead of "
                                 f"{len(state)}")
        box = 0
        for axis, edges, count, stride in self._axes:
            # NaN compares False with every edge, so bisect returns len(edges): the sink.
            k = bisect.bisect_right(edges, state[axis]) - 1
            if k < 0 or k >= count:
                return SINK
            box += k * stride
        return self._box_list[box]

    def cells_of(self, states) -> np.ndarray:
        """Cell ids (...,) int32 of states (..., d); ``SINK`` outside or non-finite."""
        states = np.asarray(states, dtype=np.float64)
        if states.shape[-1:] != (self.n_dims,):
            raise DimensionError(f"states: expected last axis {self.n_dims} instead of "
                                 f"{states.shape[-1:]}")
        box = np.zeros(states.shape[:-1], dtype=np.int64)
        inside = np.ones(states.shape[:-1], dtype=bool)
        with np.errstate(invalid="ignore"):  # NaN: masked out by `inside` below
            for axis, (edges, lut, inv_width) in enumerate(self._luts):
                x = states[..., axis]
                inside &= (x >= edges[0]) & (x < edges[-1])
                # Exact bin: the look-up gives the cell at the super-bin's lower end; one
                # comparison moves to the next cell if an edge lies inside the super-bin.
                k = np.clip(((x - edges[0]) * inv_width).astype(np.int64), 0, lut.size - 1)
                cell = lut[k]
                cell += x >= edges[cell + 1]
                cell -= x < edges[cell]  # rounding of k at a super-bin boundary
                # Outside states may step past the last cell; `inside` discards them anyway.
                box += np.clip(cell, 0, edges.size - 2) * self.strides[axis]
        return np.where(inside, self.box_to_cell[box], SINK).astype(np.int32, copy=False)

    # ----------------------------------------------------------------- sampling
    def sample_points(self, per_axis: int) -> np.ndarray:
        """(n_cells, per_axis**d, d) points on a centred sub-grid of each regular cell.

        Sub-cell centres of a ``per_axis``-per-side split: the generalized cell mapping's
        sample points, spread evenly (the same share of the cell each).
        """
        if per_axis < 1:
            raise DimensionError(f"per_axis: expected ≥ 1 instead of {per_axis}")
        lower, upper = self.lower_upper(np.arange(1, self.n_cells + 1))
        fractions = (np.arange(per_axis) + 0.5) / per_axis
        grid = np.array(list(itertools.product(fractions, repeat=self.n_dims)))  # (M, d)
        return lower[:, None, :] + grid[None, :, :] * (upper - lower)[:, None, :]

    def same_as(self, other: "CellGrid") -> bool:
        return (len(self.edges) == len(other.edges)
                and all(np.array_equal(a, b) for a, b in zip(self.edges, other.edges))
                and np.array_equal(self.box_to_cell, other.box_to_cell))
