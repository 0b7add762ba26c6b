"""Cell-to-cell transitions under every bang-bang input: Hsu's simple cell mapping and the
generalized (probabilistic) one, computed in chunks.

The simple (nominal) mapping integrates each cell's centre; the generalized mapping integrates a
fixed scrambled Sobol set of ``n_samples`` points per cell (the same unit points, scaled into
each cell), so the sample count per cell is a choice, not ``samples_per_axis ** d``: 16 points
in 6-D where a 5-per-axis sub-grid would be 15 625. The probabilities are the shares of the
points landing in each image cell (the percentages of the paper's Table 1), held by
:class:`TransitionTable`.

Chunks of cells are independent (:func:`map_chunk`), so they run on a process pool or a Dask
cluster (:mod:`.executor`) and give the same result anywhere.
"""

from __future__ import annotations

import csv
import dataclasses
import inspect
import logging
from pathlib import Path

import numpy as np

from ..errors import ConfigError, DimensionError, expect_shape, readonly
from ..models import Model, simulate
from ..timing import compute_n_steps
from .cells import SINK, SparseCellGrid
from .executor import chunk_ranges, run_chunks

_log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, eq=False)
class TransitionTable:
    """One-Δt transitions of every cell under every input.

    Attributes
    ----------
    image : ndarray
        (n_cells + 1, n_inputs) int32: nominal image cell (centre mapped). Row ``SINK`` is all
        ``SINK`` (absorbing).
    nominal_share : ndarray
        (n_cells + 1, n_inputs) float32 in [0, 1]: share of the cell that maps into
        ``image`` (the paper's Table 1 percentage / 100).
    gen_images : ndarray
        (n_cells + 1, n_inputs, k_max) int32: image cells of the generalized mapping, most
        probable first, padded with ``SINK``.
    gen_probs : ndarray
        (n_cells + 1, n_inputs, k_max) float32: their probabilities (padding 0); a row sums to
        1 where computed; a row read from the paper sums to the share it prints, the rest
        unknown (treated as lost, i.e. the sink).
    """

    image: np.ndarray
    nominal_share: np.ndarray
    gen_images: np.ndarray
    gen_probs: np.ndarray

    def __post_init__(self):
        image = readonly(self.image, np.int32)
        if image.ndim != 2:
            raise DimensionError(f"image: expected 2 dimensions instead of {image.ndim}")
        n_rows, n_inputs = image.shape
        if np.any(image < 0) or np.any(image >= n_rows):
            raise DimensionError(f"image: cell ids must lie in 0 … {n_rows - 1}")
        if np.any(image[SINK] != SINK):
            raise DimensionError("image: the sink row must map to the sink")
        share = readonly(self.nominal_share, np.float32)
        expect_shape("nominal_share", share, (n_rows, n_inputs))
        gen_images = readonly(self.gen_images, np.int32)
        expect_shape("gen_images", gen_images, (n_rows, n_inputs, None))
        gen_probs = readonly(self.gen_probs, np.float32)
        expect_shape("gen_probs", gen_probs, gen_images.shape)
        for name, value in (("image", image), ("nominal_share", share),
                            ("gen_images", gen_images), ("gen_probs", gen_probs)):
            object.__setattr__(self, name, value)

    @property
    def n_cells(self) -> int:
        return self.image.shape[0] - 1

    @property
    def n_inputs(self) -> int:
        return self.image.shape[1]

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_paper_csv(cls, path) -> "TransitionTable":
        """Read a table laid out as ``cell,plus_image,plus_pct,minus_image,minus_pct``.

        Inputs: index 0 = +τ, index 1 = −τ (the package's bang-bang convention). An empty
        field (no transition listed) maps to the sink with share 0; the unlisted rest of a
        cell's share is likewise taken as lost.
        """
        path = Path(path)
        with path.open(newline="") as handle:
            reader = csv.DictReader(handle)
            expected = ["cell", "plus_image", "plus_pct", "minus_image", "minus_pct"]
            if reader.fieldnames != expected:
                raise ConfigError(f"{path}: expected columns {expected} instead of "
                                  f"{reader.fieldnames}")
            rows = list(reader)
        cell_ids = [int(r["cell"]) for r in rows]
        if cell_ids != list(range(1, len(rows) + 1)):
            raise ConfigError(f"{path}: cells must be numbered 1 … {len(rows)} in order")
        n_rows = len(rows) + 1
        image = np.zeros((n_rows, 2), np.int32)
        share = np.zeros((n_rows, 2), np.float32)
        share[SINK] = 1.0
        for r in rows:
            for u, key in enumerate(("plus", "minus")):
                if r[f"{key}_image"].strip():
                    image[int(r["cell"]), u] = int(r[f"{key}_image"])
                    share[int(r["cell"]), u] = float(r[f"{key}_pct"]) / 100.0
        return cls(image=image, nominal_share=share, gen_images=image[:, :, None],
                   gen_probs=share[:, :, None])



def _distribution(sample_cells, n_rows):
    """Per (cell, input) row: distinct image cells by falling count, and their shares."""
    n_cells, n_inputs, n_samples = sample_cells.shape
    flat = sample_cells.reshape(-1, n_samples).astype(np.int64)
    row = np.repeat(np.arange(flat.shape[0]), n_samples)
    keys, counts = np.unique(row * n_rows + flat.ravel(), return_counts=True)
    key_row, key_cell = keys // n_rows, keys % n_rows
    # Order inside each row: most samples first, then lower cell id (deterministic).
    order = np.lexsort((key_cell, -counts, key_row))
    key_row, key_cell, counts = key_row[order], key_cell[order], counts[order]
    starts = np.searchsorted(key_row, np.arange(flat.shape[0]))
    rank = np.arange(key_row.size) - starts[key_row]
    k_max = int(rank.max()) + 1
    images = np.zeros((flat.shape[0], k_max), np.int32)
    probs = np.zeros((flat.shape[0], k_max), np.float32)
    images[key_row, rank] = key_cell
    probs[key_row, rank] = counts / n_samples
    return (images.reshape(n_cells, n_inputs, k_max), probs.reshape(n_cells, n_inputs, k_max))


def sobol_unit_points(n_samples: int, n_dims: int, seed: int) -> np.ndarray:
    """(n_samples, n_dims) float64 in (0, 1): a seeded scrambled Sobol set (a power of 2)."""
    from scipy.stats import qmc

    if n_samples < 1 or n_samples & (n_samples - 1):
        raise ConfigError(f"n_samples: expected a power of 2 (Sobol balance) instead of "
                          f"{n_samples}")
    return qmc.Sobol(n_dims, scramble=True, rng=np.random.default_rng(seed)).random(n_samples)


@dataclasses.dataclass(frozen=True, eq=False)
class MappingJob:
    """What every chunk needs (sent once per worker).

    model: the compiler's plant model; grid: the cells; dt_cell_s, integration_step_s (s);
    unit_points: (M, d) float64 in (0, 1), the sample set scaled into each cell;
    max_dwell_steps: 1 for the one-Δt mapping, > 1 for the cell-exit mapping
    (:func:`map_chunk`); state_limits: ``(lo, hi)`` (d,) the state constraints
    (:func:`cell_tables.pipeline.design.state_limits`; None: none). A sample ending beyond
    them goes to the sink at :data:`FORBIDDEN_COST_STEPS`, never into the halo.
    """

    model: Model
    grid: SparseCellGrid
    dt_cell_s: float
    integration_step_s: float
    unit_points: np.ndarray
    exit_targets: np.ndarray | None = None
    exit_accel_rad_s2: np.ndarray | None = None
    exit_penalty_steps: float = 0.0
    exit_halo_cells: float = 0.0
    halo_penalty_steps: float = 0.0
    max_dwell_steps: int = 1
    state_limits: tuple | None = None


#: The cost (Δt steps) of a sample that ends beyond a state constraint (a velocity or position
#: limit): forbidden, as :func:`exit_cost_steps` prices a state it cannot price. An input
#: with such a sample is scheduled only where every input has one (its expected time is then
#: ≥ this over the sample count, far above any move's).
FORBIDDEN_COST_STEPS = 1e6


def exit_cost_steps(states, targets, accel_rad_s2, dt_cell_s, penalty_steps) -> np.ndarray:
    """(..., T) float64: the cost (Δt steps) of leaving the swath at ``states`` (..., 2n).

    Per target, the slowest joint's minimum time to rest at the target as a double integrator
    with ``accel_rad_s2`` (n,), in Δt steps, plus ``penalty_steps``: the boundary value of the
    swath's Markov chain, so that a sample leaving it is a known, finite cost (the sink of a
    thin 6-D tube would otherwise swallow most of the chain) and leaving it is never cheap.
    """
    from ..models import double_integrator_min_time

    states = np.asarray(states, float)
    targets = np.asarray(targets, float)
    n = targets.shape[1] // 2
    accel = np.broadcast_to(np.asarray(accel_rad_s2, float), (n,))
    q, v = states[..., None, :n], states[..., None, n:]                # (..., 1, n)
    time_s = np.max([double_integrator_min_time(q[..., j] - targets[:, j],
                                                v[..., j] - targets[:, n + j], float(accel[j]))
                     for j in range(n)], axis=0)
    cost = time_s / dt_cell_s + penalty_steps
    return np.where(np.isfinite(cost), cost, 1e6)


@dataclasses.dataclass(frozen=True, eq=False)
class ChunkMapping:
    """Transitions of cells ``start + 1 … stop`` (ids), each array's first axis the cells.

    image: (n, U) int32 centre-image cells; gen_images, gen_probs: (n, U, M) int32 / float32,
    distinct sample-image cells by falling share (padded with SINK / 0); exit_cost: (n, U, T)
    float32, the mean over the samples of :func:`exit_cost_steps` for samples leaving the swath
    (0 for those inside; the halo penalty for those landed in a cell by the halo), when the
    job has exit targets; dwell_steps: (n, U) float32, the samples' mean number of Δt steps
    in the mapping (1 for the one-Δt mapping).
    """

    start: int
    image: np.ndarray
    gen_images: np.ndarray
    gen_probs: np.ndarray
    exit_cost: np.ndarray | None = None
    dwell_steps: np.ndarray | None = None


def _cell_id_of(x, edges, edge_offsets, strides, keys):
    """The cell id of state ``x`` (d,) (:meth:`SparseCellGrid.cells_of`, one state, under
    numba): ``edges`` every axis's edges concatenated (axis a's at ``edge_offsets[a] …
    edge_offsets[a + 1]``); ``SINK`` (0) outside the box, off the swath or not finite."""
    key = 0
    for a in range(x.shape[0]):
        e = edges[edge_offsets[a]:edge_offsets[a + 1]]
        if not (x[a] >= e[0] and x[a] < e[e.shape[0] - 1]):     # NaN: False, the sink
            return 0
        key += (np.searchsorted(e, x[a], side="right") - 1) * strides[a]
    i = np.searchsorted(keys, key)
    return i + 1 if i < keys.shape[0] and keys[i] == key else 0


def _exit_map(points, own, taus, friction, n_steps, h, max_dwell, edges, edge_offsets, strides,
              keys, end, cells, dwell):
    """:func:`_integrate_until_exit` in one compiled call: ``points`` (n, P, d) of the cells
    ``own`` (n,), under each of ``taus`` (U, n_joints), one period (``n_steps`` RK4 steps of
    ``h``) at a time until the state leaves its own cell, at most ``max_dwell`` periods; into
    ``end`` (n, U, P, d), ``cells`` (n, U, P) int32 and ``dwell`` (n, U, P) int64."""
    d = points.shape[2]
    x = np.empty(d)
    stages = np.empty((5, d))
    for i in range(points.shape[0]):
        for u in range(taus.shape[0]):
            for p in range(points.shape[1]):
                x[:] = points[i, p]
                cell, steps = 0, 0
                while steps < max_dwell:
                    rk4_in_place(x, taus[u], friction, n_steps, h, stages)   # noqa: F821 (generated)
                    steps += 1
                    cell = _cell_id_of(x, edges, edge_offsets, strides, keys)
                    if cell != own[i]:
                        break
                end[i, u, p] = x
                cells[i, u, p] = cell
                dwell[i, u, p] = steps


#: The module text of the compiled cell-exit mapping (after the model's period RK4).
_EXIT_MAP_SOURCE = "\n\n".join([
    inspect.getsource(_cell_id_of), inspect.getsource(_exit_map),
    "_cell_id_of = numba.njit(cache=_CACHE, nogil=True)(_cell_id_of)\n"
    "_exit_map = numba.njit(cache=_CACHE, nogil=True)(_exit_map)\n"])


def _integrate_until_exit(job: MappingJob, ids, points, inputs):
    """(end (n, U, 1 + M, d), cells (n, U, 1 + M), dwell (n, U, 1 + M) int): every point
    integrated Δt by Δt under its input until it leaves its own cell, at most
    ``job.max_dwell_steps`` steps (one step for the one-Δt mapping).

    A model with a compiled period (:meth:`Model.period_kernel_with`) does it in one call
    (:func:`_exit_map`): the same RK4 and look-ups bit for bit, without the batches' arrays
    between the stages (a fifth of a PUMA chunk's time)."""
    grid, model = job.grid, job.model
    n_steps = compute_n_steps(job.dt_cell_s, job.integration_step_s,
                              what="dt_cell_s / integration_step_s")
    compiled = model.period_kernel_with("cell_exit", _EXIT_MAP_SOURCE, "_exit_map")
    if compiled is not None:
        kernel, friction = compiled
        shape = points.shape[:1] + inputs.shape[:1] + points.shape[1:]
        end, cells, dwell = (np.empty(shape), np.empty(shape[:-1], np.int32),
                             np.empty(shape[:-1], np.int64))
        edges = np.concatenate(grid.edges)
        edge_offsets = np.cumsum([0] + [e.size for e in grid.edges]).astype(np.int64)
        kernel(np.ascontiguousarray(points, float), np.asarray(ids, np.int64),
               np.ascontiguousarray(model.saturate(inputs), float), friction, n_steps,
               job.dt_cell_s / n_steps, int(job.max_dwell_steps), edges, edge_offsets,
               np.asarray(grid.strides, np.int64), grid.keys, end, cells, dwell)
        return end, cells, dwell
    end = simulate(model, points[:, None, :, :], inputs[None, :, None, :], job.dt_cell_s,
                   job.integration_step_s)                              # (n, U, 1 + M, d)
    cells = grid.cells_of(end)
    dwell = np.ones(cells.shape, np.int64)
    own = np.broadcast_to(ids[:, None, None], cells.shape)
    effort = np.broadcast_to(inputs[None, :, None, :], cells.shape + inputs.shape[-1:])
    for _ in range(job.max_dwell_steps - 1):
        # Still in its own cell: the controller would hold the same input for another Δt.
        inside = np.nonzero(cells == own)
        if not inside[0].size:
            break
        moved = simulate(model, end[inside], effort[inside], job.dt_cell_s,
                         job.integration_step_s)
        end[inside] = moved
        cells[inside] = grid.cells_of(moved)
        dwell[inside] += 1
    return end, cells, dwell


def _beyond_limits(job: MappingJob, states) -> np.ndarray:
    """(...,) bool: ``states`` (..., d) beyond the job's state constraints (all False
    without any: the model's limits do not change its mapping)."""
    if job.state_limits is None or not np.isfinite(np.concatenate(job.state_limits)).any():
        return np.zeros(states.shape[:-1], bool)
    lo, hi = job.state_limits
    return np.any((states < lo) | (states > hi), axis=-1)


def map_chunk(job: MappingJob, start: int, stop: int) -> ChunkMapping:
    """Centre and sample images of cells ids ``start + 1 … stop`` under every input.

    With ``job.max_dwell_steps`` > 1 this is the cell-exit mapping: a point is integrated on
    until it leaves its cell (the online controller holds a cell's input for as long as the
    state stays in it), and the transition costs its mean dwell. A one-Δt mapping of cells
    several Δt across is mostly self-transitions, and its chain spreads the state over the
    neighbours at every step; the exit mapping sends each point where its own trajectory
    leaves the cell.
    """
    grid, model = job.grid, job.model
    ids = np.arange(start + 1, stop + 1)
    lower, upper = grid.lower_upper(ids)                                # (n, d)
    points = np.concatenate([0.5 * (lower + upper)[:, None, :],
                             lower[:, None, :] + job.unit_points[None] * (upper - lower)[:, None]],
                            axis=1)                                     # (n, 1 + M, d)
    inputs = model.bang_bang_inputs()                                   # (U, n_joints)
    end, cells, dwell = _integrate_until_exit(job, ids, points, inputs)
    n_samples = job.unit_points.shape[0]
    n_halo = np.zeros(cells.shape[:2], np.int64)                       # (n, U)
    forbidden = _beyond_limits(job, end[:, :, 1:])                      # (n, U, M) bool
    if job.exit_halo_cells > 0:
        # A sample just outside the swath lands in the nearest boundary cell (plus a
        # penalty): the tube's boundary then behaves as if the tube went on, instead of the
        # exit bound dominating the policy of a thin tube's surface cells. Not beyond a
        # limit: the tube does not go on there.
        where = np.nonzero((cells[:, :, 1:] == SINK) & ~forbidden)
        if where[0].size:
            near = grid.nearest_cells(end[:, :, 1:][where], job.exit_halo_cells)
            samples_end = cells[:, :, 1:]                               # a view: written
            samples_end[where] = near
            np.add.at(n_halo, (where[0], where[1]), near != SINK)
    images, probs = _distribution(cells[:, :, 1:], grid.n_cells + 1)
    pad = n_samples - images.shape[-1]
    images = np.pad(images, ((0, 0), (0, 0), (0, pad)))
    probs = np.pad(probs, ((0, 0), (0, 0), (0, pad)))
    exit_cost = None
    if job.exit_targets is not None:
        out = (cells[:, :, 1:] == SINK) & ~forbidden                    # (n, U, M)
        exit_cost = np.zeros(out.shape[:2] + (job.exit_targets.shape[0],), np.float64)
        where = np.nonzero(out)
        if where[0].size:
            cost = exit_cost_steps(end[:, :, 1:][where], job.exit_targets,
                                   job.exit_accel_rad_s2, job.dt_cell_s,
                                   job.exit_penalty_steps)              # (k, T)
            np.add.at(exit_cost, (where[0], where[1]), cost)
        if forbidden.any():
            count = forbidden.sum(axis=-1)                              # (n, U)
            exit_cost += (FORBIDDEN_COST_STEPS * count)[..., None]
        exit_cost = ((exit_cost + job.halo_penalty_steps * n_halo[..., None]) / n_samples
                     ).astype(np.float32)
    return ChunkMapping(start=start, image=cells[:, :, 0].astype(np.int32),
                        gen_images=images.astype(np.int32), gen_probs=probs.astype(np.float32),
                        exit_cost=exit_cost,
                        dwell_steps=dwell[:, :, 1:].mean(axis=-1).astype(np.float32))


def compute_transitions(model: Model, grid: SparseCellGrid, *, dt_cell_s: float,
                        integration_step_s: float, n_samples: int = 16, seed: int = 0,
                        chunk_cells: int = 2048, scheduler=None, workers=None,
                        progress: bool = True, exit_targets=None, exit_accel_rad_s2=None,
                        exit_penalty_steps: float = 0.0, exit_halo_cells: float = 0.0,
                        halo_penalty_steps: float = 0.0, max_dwell_steps: int = 1,
                        state_limits=None):
    """(TransitionTable, exit_cost, dwell_steps) of ``grid`` (centre images + Sobol
    generalized mapping).

    ``exit_cost``: (n_cells + 1, U, T) float32 (see :class:`ChunkMapping`) when
    ``exit_targets`` (T, d) are given, else None. ``exit_halo_cells`` > 0: samples leaving
    the swath within that many (median) cell sides of a cell centre land in that cell, at
    ``halo_penalty_steps`` each (:meth:`SparseCellGrid.nearest_cells`). ``max_dwell_steps``
    > 1: the cell-exit mapping (:func:`map_chunk`); ``dwell_steps`` (n_cells + 1, U)
    float32 is each transition's mean duration in Δt steps (all 1 for the one-Δt mapping).
    ``state_limits`` ``(lo, hi)`` (d,): samples ending beyond them are forbidden
    (:data:`FORBIDDEN_COST_STEPS` each, in ``exit_cost``; no halo).

    Peak memory per chunk ~ chunk_cells · U · (1 + M) · d · 8 bytes times the ~10 temporaries
    of an RK4 step; the assembled table holds (N + 1) · U · K_max ids and probabilities.
    """
    compute_n_steps(dt_cell_s, integration_step_s, what="dt_cell_s / integration_step_s")
    if int(max_dwell_steps) != max_dwell_steps or max_dwell_steps < 1:
        raise ConfigError(f"max_dwell_steps: expected an integer ≥ 1 instead of "
                          f"{max_dwell_steps!r}")
    if grid.n_dims != 2 * model.n_joints:
        raise DimensionError(f"grid: expected {2 * model.n_joints} axes for "
                             f"{model.n_joints} joints instead of {grid.n_dims}")
    job = MappingJob(model=model, grid=grid, dt_cell_s=dt_cell_s,
                     integration_step_s=integration_step_s,
                     unit_points=sobol_unit_points(n_samples, grid.n_dims, seed),
                     exit_targets=None if exit_targets is None else np.asarray(exit_targets,
                                                                               float),
                     exit_accel_rad_s2=(None if exit_accel_rad_s2 is None
                                        else np.asarray(exit_accel_rad_s2, float)),
                     exit_penalty_steps=float(exit_penalty_steps),
                     exit_halo_cells=float(exit_halo_cells),
                     halo_penalty_steps=float(halo_penalty_steps),
                     max_dwell_steps=int(max_dwell_steps),
                     state_limits=None if state_limits is None else tuple(
                         np.asarray(v, float) for v in state_limits))
    chunks = run_chunks(map_chunk, job, chunk_ranges(grid.n_cells, chunk_cells),
                        scheduler=scheduler, workers=workers, progress=progress,
                        label="transitions")
    n_inputs = model.bang_bang_inputs().shape[0]
    k_max = max([1] + [int(np.max(np.count_nonzero(c.gen_probs, axis=-1))) for c in chunks])
    image = np.zeros((grid.n_cells + 1, n_inputs), np.int32)
    gen_images = np.zeros((grid.n_cells + 1, n_inputs, k_max), np.int32)
    gen_probs = np.zeros((grid.n_cells + 1, n_inputs, k_max), np.float32)
    exit_cost = (None if exit_targets is None else
                 np.zeros((grid.n_cells + 1, n_inputs, job.exit_targets.shape[0]), np.float32))
    dwell_steps = np.ones((grid.n_cells + 1, n_inputs), np.float32)
    for c in chunks:
        rows = slice(c.start + 1, c.start + 1 + c.image.shape[0])
        image[rows] = c.image
        gen_images[rows] = c.gen_images[..., :k_max]
        gen_probs[rows] = c.gen_probs[..., :k_max]
        if exit_cost is not None:
            exit_cost[rows] = c.exit_cost
        dwell_steps[rows] = c.dwell_steps
    del chunks
    gen_probs[SINK, :, 0] = 1.0          # the sink maps to itself with certainty
    share = np.where(gen_images == image[:, :, None], gen_probs, 0.0).sum(axis=-1)
    share[SINK] = 1.0
    _log.info("transitions: %d cells × %d inputs, %d Sobol samples, k_max %d", grid.n_cells,
              n_inputs, n_samples, k_max)
    return TransitionTable(image=image, nominal_share=share, gen_images=gen_images,
                           gen_probs=gen_probs), exit_cost, dwell_steps


def unique_image_share(transitions: TransitionTable) -> dict:
    """Shares of cells whose image is unique: every sample (and the centre) in one cell.

    ``per_input``: over (cell, input) pairs; ``all_inputs``: cells unique under every input.
    """
    unique = transitions.nominal_share[1:] >= 1.0 - 1e-6               # (N, U)
    return {"per_input": float(unique.mean()) if unique.size else 0.0,
            "all_inputs": float(unique.all(axis=1).mean()) if unique.size else 0.0}
