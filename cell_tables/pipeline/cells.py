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
import functools
import importlib.util
import inspect
import logging

import numpy as np

from ..errors import DimensionError, expect_shape, readonly

_log = logging.getLogger(__name__)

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
        object.__setattr__(self, "_halo_index", None)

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

    def nearest_cells(self, states, max_distance=np.inf) -> np.ndarray:
        """Cell ids (k,) int32 of the cells whose centres are nearest to states (k, d), in
        the max norm over the axes each scaled by the median side of the swath's cells;
        ``SINK`` where none is nearer than ``max_distance`` (in those units, strictly) and
        for non-finite states. For states outside the swath (growth, the compile's halo,
        the online halo). The median is over the cells, not the edge intervals: thin slices
        (a nest of target cells, a refinement) would otherwise shrink the unit, and the halo.
        Of equally near centres, the lowest id: a stated rule, so that any implementation
        (the C runtime's ``halo_cell_of``) finds the same cell. Common in the max norm: cells
        side by side share their centre on the other axes, and in 6-D most states outside
        the swath have hundreds of equally near centres.

        A search of the sorted keys as a trie, one axis per level
        (:func:`_nearest_lowest_id`, under numba): about 3 µs a state on the PUMA's swath,
        3× a k-d tree that picks any of the equally near (the compile's bulk halo, ~10⁵
        leaving samples per chunk). The index (and the kernel) is made on first use, with
        no states too: a controller makes it when it loads its tables, not in a decision."""
        states = np.asarray(states, np.float64).reshape(-1, self.n_dims)
        if self.n_cells == 0:
            return np.zeros(states.shape[0], np.int32)
        if self._halo_index is None:
            scale = np.median(self.widths()[1:], axis=0)
            centres = np.concatenate([0.5 * (e[:-1] + e[1:]) / scale[axis]
                                      for axis, e in enumerate(self.edges)])
            offsets = np.cumsum([0] + list(self.counts)).astype(np.int64)
            object.__setattr__(self, "_halo_index", (
                _nearest_kernel(), scale, centres, offsets, np.asarray(self.strides, np.int64),
                int(max(self.counts))))
        kernel, scale, centres, offsets, strides, width = self._halo_index
        out = np.empty(states.shape[0], np.int32)
        # Called with no states too: numba compiles (or loads) the kernel at its first call.
        kernel(np.ascontiguousarray(states / scale), centres, offsets, strides, self.keys,
               float(max_distance), width, out)
        return out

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


# ----------------------------------------------------------------------------- nearest cell
def _lower_bound(keys, lo, hi, key):
    """The first index in ``lo … hi`` of sorted ``keys`` whose key is ≥ ``key`` (``hi`` if
    none)."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return lo


def _nearest_lowest_id(scaled, centres, offsets, strides, keys, max_distance, width, out):
    """:meth:`SparseCellGrid.nearest_cells` of ``scaled`` (n, d) states (divided by the unit):
    ``centres`` the scaled interval centres of every axis, concatenated (axis a's at
    ``offsets[a] … offsets[a + 1]``), ``width`` the most intervals of an axis; the ids into
    ``out`` (n,) int32.

    Depth first over the axes in key order, so a level is a run of the sorted keys (found by
    bisection within its parent's run) and an empty run prunes its subtree. On each axis the
    intervals within the bound are visited nearest first: the first cell found bounds the
    rest, and an axis's farther intervals are cut as soon as one is farther than the best.
    A cell equally near as the best replaces it only with a lower id, and a run whose lowest
    id is above the best's is not entered at the best's distance: the lowest id wins, in
    any visiting order."""
    n, d = scaled.shape
    order = np.empty((d, width), np.int64)     # per axis: the candidate intervals, nearest first
    gap = np.empty((d, width))                 # and their distances along the axis
    n_candidates = np.empty(d, np.int64)
    position = np.empty(d, np.int64)
    prefix = np.empty(d, np.int64)
    run_lo = np.empty(d, np.int64)
    run_hi = np.empty(d, np.int64)
    reach = np.empty(d)                        # the distance over the axes above
    for s in range(n):
        out[s] = 0
        finite = True
        for a in range(d):
            x = scaled[s, a]
            if not np.isfinite(x):
                finite = False
                break
            c = centres[offsets[a]:offsets[a + 1]]
            right = np.searchsorted(c, x)
            left = right - 1
            m = 0
            while m < c.shape[0]:
                to_left = abs(x - c[left]) if left >= 0 else np.inf
                to_right = abs(x - c[right]) if right < c.shape[0] else np.inf
                if to_left <= to_right:
                    if not to_left < max_distance:
                        break
                    order[a, m], gap[a, m] = left, to_left
                    left -= 1
                else:
                    if not to_right < max_distance:
                        break
                    order[a, m], gap[a, m] = right, to_right
                    right += 1
                m += 1
            n_candidates[a] = m
            if m == 0:
                finite = False
                break
        if not finite:
            continue
        best, found = max_distance, 0
        a = 0
        prefix[0], run_lo[0], run_hi[0], reach[0], position[0] = 0, 0, keys.shape[0], 0.0, -1
        while a >= 0:
            position[a] += 1
            if position[a] >= n_candidates[a]:
                a -= 1
                continue
            distance = max(reach[a], gap[a, position[a]])
            if distance > best or (found == 0 and distance >= best):
                a -= 1                         # this axis's other intervals are farther still
                continue
            base = prefix[a] + order[a, position[a]] * strides[a]
            lo = _lower_bound(keys, run_lo[a], run_hi[a], base)
            if distance == best and lo + 1 > found:
                continue                       # as near as the best, and no lower id in it
            hi = _lower_bound(keys, lo, run_hi[a], base + strides[a])
            if lo == hi:
                continue                       # no cell of the swath in this run
            if a == d - 1:
                best, found = distance, lo + 1
                continue
            a += 1
            prefix[a], run_lo[a], run_hi[a], reach[a], position[a] = base, lo, hi, distance, -1
        out[s] = found


@functools.cache
def _nearest_kernel():
    """:func:`_nearest_lowest_id` under numba, compiled once per process or loaded from the
    kernel cache (:func:`cell_tables.closed_form.load_generated`); the plain function, with
    a warning, where numba is missing (the same ids, ~100× slower)."""
    if importlib.util.find_spec("numba") is None:
        _log.warning("numba is not installed: nearest cells are searched in pure Python")
        return _nearest_lowest_id
    from ..closed_form import load_generated

    header = ("# Generated by cell_tables.pipeline.cells: the nearest-cell search.\n"
              "import numba\nimport numpy as np\n")
    body = "\n\n".join([inspect.getsource(_lower_bound), inspect.getsource(_nearest_lowest_id),
                         "_lower_bound = numba.njit(cache=_CACHE, nogil=True)(_lower_bound)\n"
                         "_nearest_lowest_id = numba.njit(cache=_CACHE, nogil=True)("
                         "_nearest_lowest_id)\n"])
    return load_generated("nearest_cells", header, body)["_nearest_lowest_id"]
