"""Nonuniform rectangular cells in any dimension, integer-numbered, with an explicit sink.

Sink-cell convention (Hsu's): cell id ``SINK = 0`` stands for every state outside the swath
(and for non-finite states); the regular cells are numbered ``1 … n_cells``. Arrays indexed by
cell id therefore have ``n_cells + 1`` rows, row 0 being the sink. The sink is absorbing.

Only the swath's box keys are stored: per-axis edges and a sorted key array.

A box cell is addressed by its per-axis indices ``(k_1, …, k_d)`` or by its linear box key
``Σ k_i · stride_i`` (C order). Only the swath's keys are stored, sorted, so that the cell id
of a key is its rank + 1 (``SINK = 0`` outside).
Look-up is a per-axis bisection then a bisection in the sorted keys: O(d log n_i + log N)
memory O(N + Σ n_i), nothing over the box (an array over the box would hold Π n_i cells,
10¹⁰ in 6-D).
"""

from __future__ import annotations

import bisect
import dataclasses

import numpy as np

from ..errors import ConfigError, DimensionError, expect_shape, readonly

#: The cell id of every state outside the swath (and of non-finite states).
SINK = 0


@dataclasses.dataclass(frozen=True, eq=False)
class SparseCellGrid:
    """Rectangular cells over a box, only the swath's numbered, stored sparsely.

    Attributes
    ----------
    edges : tuple of ndarray
        One strictly increasing (n_i + 1,) float64 array of cell boundaries per state axis
        (rad, rad/s). Cell ``[edges[k], edges[k+1])`` is half-open.
    keys : ndarray
        (n_cells,) int64, strictly increasing linear box keys (C order over the axes) of the
        swath cells; cell id ``i + 1`` is ``keys[i]``.
    """

    edges: tuple
    keys: np.ndarray

    def __post_init__(self):
        edges = tuple(readonly(e, np.float64) for e in self.edges)
        for axis, e in enumerate(edges):
            if e.ndim != 1 or e.size < 2 or not np.all(np.isfinite(e)) or np.any(np.diff(e) <= 0):
                raise DimensionError(f"edges[{axis}] must be a finite, strictly increasing 1-D "
                                     f"array of ≥ 2 values, got {e!r}")
        counts = tuple(int(e.size - 1) for e in edges)
        if float(np.prod([float(c) for c in counts])) >= 2.0 ** 62:
            raise DimensionError(f"box of {counts} cells: the linear key would overflow int64")
        strides = tuple(int(np.prod(counts[i + 1:], dtype=np.int64)) for i in range(len(counts)))
        keys = readonly(self.keys, np.int64)
        expect_shape("keys", keys, (None,))
        n_box = int(np.prod(counts, dtype=np.int64))
        if keys.size and (np.any(np.diff(keys) <= 0) or keys[0] < 0 or keys[-1] >= n_box):
            raise DimensionError(f"keys must be strictly increasing box keys in 0 … {n_box - 1}")
        object.__setattr__(self, "edges", edges)
        object.__setattr__(self, "keys", keys)
        object.__setattr__(self, "counts", counts)
        object.__setattr__(self, "strides", strides)
        # Plain-Python copies for the single-state path: bisect on lists beats numpy on scalars.
        object.__setattr__(self, "_axes", tuple(zip(range(len(edges)),
                                                    (e.tolist() for e in edges),
                                                    counts, strides)))
        object.__setattr__(self, "_key_list", None)
        object.__setattr__(self, "_tree", None)

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_box_indices(cls, edges, box_indices) -> "SparseCellGrid":
        """Cells from per-axis edges and the (n, d) int box indices of the swath (any order,
        duplicates allowed; indices outside the box raise)."""
        edges = tuple(np.asarray(e, float) for e in edges)
        counts = np.array([e.size - 1 for e in edges], np.int64)
        idx = np.asarray(box_indices, np.int64).reshape(-1, len(edges))
        if np.any(idx < 0) or np.any(idx >= counts):
            raise DimensionError(f"box_indices must lie in 0 … counts − 1 = {counts - 1}")
        strides = np.array([int(np.prod(counts[i + 1:])) for i in range(counts.size)], np.int64)
        return cls(edges=edges, keys=np.unique(idx @ strides))

    @classmethod
    def from_edges(cls, edges, swath_mask=None) -> "SparseCellGrid":
        """Cells from per-axis boundaries: every box cell, or those of ``swath_mask``
        ((n_1, …, n_d) bool), numbered in C order over the box."""
        edges = tuple(np.asarray(e, float) for e in edges)
        counts = tuple(e.size - 1 for e in edges)
        if swath_mask is None:
            return cls(edges=edges, keys=np.arange(int(np.prod(counts)), dtype=np.int64))
        mask = np.asarray(swath_mask, dtype=bool)
        expect_shape("swath_mask", mask, counts)
        return cls(edges=edges, keys=np.flatnonzero(mask.ravel()))

    @classmethod
    def uniform(cls, lows, highs, counts) -> "SparseCellGrid":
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
        return int(self.keys.size)

    def box_indices(self, cell_ids) -> np.ndarray:
        """(..., d) int64 per-axis box indices of regular cells (ids 1 … n_cells)."""
        ids = np.asarray(cell_ids, np.int64)
        if np.any(ids < 1) or np.any(ids > self.n_cells):
            raise DimensionError(f"cell ids: expected 1 … {self.n_cells}")
        return np.stack(np.unravel_index(self.keys[ids - 1], self.counts), axis=-1)

    def lower_upper(self, cell_ids):
        """Lower and upper corners, each (..., d) float64, of regular cells."""
        idx = self.box_indices(cell_ids)
        lower = np.stack([self.edges[a][idx[..., a]] for a in range(self.n_dims)], axis=-1)
        upper = np.stack([self.edges[a][idx[..., a] + 1] for a in range(self.n_dims)], axis=-1)
        return lower, upper

    def centres(self) -> np.ndarray:
        """(n_cells + 1, d) float64 cell centres; row ``SINK`` is NaN."""
        if self.n_cells == 0:
            return np.full((1, self.n_dims), np.nan)
        lower, upper = self.lower_upper(np.arange(1, self.n_cells + 1))
        return np.vstack([np.full((1, self.n_dims), np.nan), 0.5 * (lower + upper)])

    def widths(self) -> np.ndarray:
        """(n_cells + 1, d) float64 cell side lengths; row ``SINK`` is NaN."""
        if self.n_cells == 0:
            return np.full((1, self.n_dims), np.nan)
        lower, upper = self.lower_upper(np.arange(1, self.n_cells + 1))
        return np.vstack([np.full((1, self.n_dims), np.nan), upper - lower])

    # ----------------------------------------------------------------- state → cell id
    def cell_of(self, state) -> int:
        """Cell id of one state (a length-d sequence); ``SINK`` outside or non-finite.

        Pure Python on purpose (a few µs in 6-D): d bisections in the edges, one in the keys.
        """
        if len(state) != len(self._axes):
            raise DimensionError(f"state: expected {len(self._axes)} values instead of "
                                 f"{len(state)}")
        key = 0
        for axis, edges, count, stride in self._axes:
            # NaN compares False with every edge, so bisect returns len(edges): the sink.
            k = bisect.bisect_right(edges, state[axis]) - 1
            if k < 0 or k >= count:
                return SINK
            key += k * stride
        keys = self._key_list
        if keys is None:     # made on first use, so that loading stays in milliseconds
            keys = self.keys.tolist()
            object.__setattr__(self, "_key_list", keys)
        i = bisect.bisect_left(keys, key)
        return i + 1 if i < len(keys) and keys[i] == key else SINK

    def keys_of(self, states) -> tuple:
        """(box keys (...,) int64, inside (...,) bool) of states (..., d)."""
        states = np.asarray(states, dtype=np.float64)
        if states.shape[-1:] != (self.n_dims,):
            raise DimensionError(f"states: expected last axis {self.n_dims} instead of "
                                 f"{states.shape[-1:]}")
        key = np.zeros(states.shape[:-1], dtype=np.int64)
        inside = np.ones(states.shape[:-1], dtype=bool)
        with np.errstate(invalid="ignore"):  # NaN: masked out by `inside`
            for axis, edges in enumerate(self.edges):
                x = states[..., axis]
                inside &= (x >= edges[0]) & (x < edges[-1])
                k = np.searchsorted(edges, x, side="right") - 1
                key += np.clip(k, 0, edges.size - 2) * self.strides[axis]
        return key, inside

    def cells_of(self, states) -> np.ndarray:
        """Cell ids (...,) int32 of states (..., d); ``SINK`` outside or non-finite."""
        key, inside = self.keys_of(states)
        return self.cells_of_keys(key, inside)

    def cells_of_keys(self, key, inside=None) -> np.ndarray:
        """Cell ids (...,) int32 of box keys; ``SINK`` where not in the swath (or not inside)."""
        key = np.asarray(key, np.int64)
        if self.n_cells == 0:
            return np.zeros(key.shape, np.int32)
        rank = np.searchsorted(self.keys, key)
        found = self.keys[np.minimum(rank, self.n_cells - 1)] == key
        if inside is not None:
            found &= inside
        return np.where(found, rank + 1, SINK).astype(np.int32)

    def nearest_cells(self, states, max_distance=np.inf, ties: str = "lowest_id") -> np.ndarray:
        """Cell ids (k,) int32 of the cells whose centres are nearest to states (k, d), in
        the max norm over the axes each scaled by the median side of the swath's cells;
        ``SINK`` where the nearest is farther than ``max_distance`` (in those units). For
        states outside the swath (growth, and the compile's halo); the k-d tree is built on
        first use. The median is over the cells, not the edge intervals: thin slices (a
        nest of target cells, a refinement) would otherwise shrink the unit, and the halo.
        Of equally near centres (``ties``): the lowest id (``"lowest_id"``, a stated rule, so
        that any implementation finds the same cell: the online halo and the moves' anticipated
        cells); or (``"any"``) the one the tree finds first, repeatable for a given scipy and
        3–4× faster in 6-D, where most states outside the swath have hundreds of equally near
        centres in the max norm (the compile's bulk halo of leaving samples)."""
        if ties not in ("lowest_id", "any"):
            raise ConfigError(f"ties: expected 'lowest_id' or 'any' instead of {ties!r}")
        if self._tree is None:
            from scipy.spatial import cKDTree

            scale = (np.median(self.widths()[1:], axis=0) if self.n_cells
                     else np.ones(self.n_dims))
            object.__setattr__(self, "_tree", (cKDTree(self.centres()[1:] / scale), scale))
        tree, scale = self._tree
        states = np.asarray(states, np.float64).reshape(-1, self.n_dims)
        if self.n_cells == 0 or states.shape[0] == 0:
            return np.zeros(states.shape[0], np.int32)
        scaled = states / scale
        k = 1 if ties == "any" else min(2, self.n_cells)
        distance, index = tree.query(scaled, k=k, p=np.inf, distance_upper_bound=max_distance)
        distance, index = distance.reshape(len(states), -1), index.reshape(len(states), -1)
        nearest = index[:, 0].copy()
        # With "lowest_id", equally near centres (common in the max norm: cells side by side
        # share their centre on the other axes) go to the lowest id, a stated rule rather
        # than the tree's traversal order, so that the C runtime (issue 18) finds the same.
        tied = np.flatnonzero(np.isfinite(distance[:, 0]) & (distance[:, -1] == distance[:, 0])
                              if distance.shape[1] > 1 else np.zeros(len(states), bool))
        if tied.size:
            nearest[tied] = [min(ball) for ball in tree.query_ball_point(
                scaled[tied], r=distance[tied, 0], p=np.inf)]
        return np.where(np.isfinite(distance[:, 0]), nearest + 1, SINK).astype(np.int32)

    def same_as(self, other: "SparseCellGrid") -> bool:
        return (len(self.edges) == len(other.edges)
                and all(np.array_equal(a, b) for a, b in zip(self.edges, other.edges))
                and np.array_equal(self.keys, other.keys))

    def __getstate__(self):
        return {"edges": self.edges, "keys": self.keys}

    def __setstate__(self, state):
        self.__init__(**state)

    def nbytes(self) -> int:
        """Bytes held by the arrays (edges and keys)."""
        return int(self.keys.nbytes + sum(e.nbytes for e in self.edges))
