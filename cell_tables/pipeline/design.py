"""Swath cells in any dimension from sampled time-optimal trajectories, and their refinement.

Per-axis edges are nonuniform: on each position axis a cell is centred on every rest target
(:func:`position_centres`), on each velocity axis a rest cell is centred on
zero (:func:`velocity_edges`), per joint spacings. Only the box cells that a
trajectory sample falls in, dilated by a per-axis margin in cells, and a small box around
every rest target are numbered (:class:`SparseCellGrid`); the dilation runs over the unique
occupied keys, so the cost is (occupied cells) × Π(2 m_a + 1), never the box.

Refinement (:func:`refine_edges`) splits, axis by axis, the intervals in which flagged cells
(image not unique, or the optimal input differs across the image) are most frequent; the swath
is then redesigned from the same samples, with the margins held in physical units.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging

import numpy as np

from ..errors import ConfigError, DimensionError
from ..models import rk4_step
from .cells import SparseCellGrid

_log = logging.getLogger(__name__)


# ----------------------------------------------------------------- axis edges
def _edges_from_centres(centres):
    centres = np.unique(np.asarray(centres, float))
    mid = 0.5 * (centres[1:] + centres[:-1])
    first = centres[0] - (mid[0] - centres[0]) if mid.size else centres[0] - 0.5
    last = centres[-1] + (centres[-1] - mid[-1]) if mid.size else centres[0] + 0.5
    return np.concatenate([[first], mid, [last]])


def position_centres(anchors, low, high, *, spacing_rad: float, min_spacing_rad: float,
                     margin_rad: float) -> np.ndarray:
    """Position cell centres: one on every anchor, gaps filled no wider than ``spacing_rad``.

    Anchors closer than ``min_spacing_rad`` share one centre at their mean (a target cell
    narrower than that could not be landed in); the centres run ``margin_rad`` beyond
    [low, high] (overshoot and mismatch stay inside the swath).
    """
    if not 0 < min_spacing_rad <= spacing_rad:
        raise ConfigError(f"expected 0 < min_position_spacing_rad ≤ position_spacing_rad "
                          f"instead of {min_spacing_rad} and {spacing_rad}")
    points = np.unique(np.concatenate([np.asarray(anchors, float), [low, high]]))
    merged = [[points[0]]]
    for x in points[1:]:
        if x - np.mean(merged[-1]) < min_spacing_rad:
            merged[-1].append(x)
        else:
            merged.append([x])
    centres = [float(np.mean(group)) for group in merged]
    filled = [centres[0]]
    for nxt in centres[1:]:
        gaps = int(np.ceil((nxt - filled[-1]) / spacing_rad - 1e-9))
        filled.extend(np.linspace(filled[-1], nxt, gaps + 1)[1:])
    n_extra = int(np.ceil(margin_rad / spacing_rad - 1e-9))
    before = filled[0] - spacing_rad * np.arange(n_extra, 0, -1)
    after = filled[-1] + spacing_rad * np.arange(1, n_extra + 1)
    return np.concatenate([before, filled, after])


def velocity_edges(max_speed_rads: float, *, zero_width_rads: float,
                   spacing_rads: float) -> np.ndarray:
    """Symmetric velocity edges: a cell of ``zero_width_rads`` centred on rest, then cells of
    ``spacing_rads`` out to beyond ``max_speed_rads``.

    The rest cell is the velocity band of the target sets: wide enough that a Δt step of full
    effort (a velocity change of up to (τmax + m g l)/(m l²)·Δt) cannot jump over it.
    """
    if zero_width_rads <= 0 or spacing_rads <= 0 or max_speed_rads <= 0:
        raise ConfigError("velocity widths and the speed range must be > 0")
    n = int(np.ceil((max_speed_rads - 0.5 * zero_width_rads) / spacing_rads - 1e-9))
    upper = 0.5 * zero_width_rads + spacing_rads * np.arange(max(n, 0) + 1)
    return np.concatenate([-upper[::-1], upper])


@dataclasses.dataclass(frozen=True)
class SwathSpec:
    """How the swath is cut (per joint tuples, SI units in the names).

    position_spacing_rad, velocity_spacing_rads: the largest cell side per joint.
    velocity_zero_width_rads: the rest velocity cell per joint.
    position_margin_rad, velocity_margin_rads: the axis ranges beyond the samples, and the
    tube's half-width around every sample (rounded up to whole cells).
    rest_position_radius_rad, rest_velocity_radius_rads: the box around each rest target that
    is in the swath whatever the trajectories (landing and fine-motion corrections).
    rest_split_levels: per joint, how many times the target's own cells are split towards
    the rest state (default 0: not): level L puts edges at ±h/2, …, ±h/2^L about every rest
    position (h the target cell's half-side) and about zero velocity, so the cell holding a
    rest state is 2^L times narrower on that joint's two axes and the handoff to fine motion
    happens nearer rest. The split intervals nest, so the cells further out stay coarse.
    rest_velocity_split_levels: the same for the velocity axes alone (None: as
    rest_split_levels); rest_split_levels then counts for the position axes only.
    min_position_spacing_rad: per joint, rest targets closer than this share one position
    centre (:func:`position_centres`); None: the position spacing. Below
    the spacing, targets one spacing apart keep a centre each (with min = spacing, float
    rounding of the gaps merges some: the pendulum's 123 cells over its range became 145).
    """

    position_spacing_rad: tuple
    velocity_spacing_rads: tuple
    velocity_zero_width_rads: tuple
    position_margin_rad: tuple
    velocity_margin_rads: tuple
    rest_position_radius_rad: tuple
    rest_velocity_radius_rads: tuple
    rest_split_levels: tuple = (0, 0, 0)
    rest_velocity_split_levels: tuple | None = None
    min_position_spacing_rad: tuple | None = None

    def scaled(self, factor: float) -> "SwathSpec":
        """The same design with every cell side (not the margins) times ``factor``."""
        scale = lambda v: tuple(float(x) * factor for x in v)  # noqa: E731
        return dataclasses.replace(self, position_spacing_rad=scale(self.position_spacing_rad),
                                   velocity_spacing_rads=scale(self.velocity_spacing_rads),
                                   velocity_zero_width_rads=scale(
                                       self.velocity_zero_width_rads),
                                   min_position_spacing_rad=None
                                   if self.min_position_spacing_rad is None
                                   else scale(self.min_position_spacing_rad))


def sample_trajectory(model, initial_state, efforts, interval_s, step_s) -> np.ndarray:
    """(K, 2n) states every ≤ ``step_s`` under piecewise-constant ``efforts`` (N, n), RK4.

    Each effort holds for ``interval_s``, integrated in ceil(interval_s / step_s) equal steps
    (an OCP solution's efforts re-integrated densely: the swath's samples).
    """
    substeps = max(1, int(np.ceil(interval_s / step_s - 1e-9)))
    h = interval_s / substeps
    state = np.asarray(initial_state, float)
    out = [state]
    for effort in model.saturate(np.asarray(efforts, float)):
        for _ in range(substeps):
            state = rk4_step(model, state, effort, h)
            out.append(state)
    return np.stack(out)


#: A cell cut by a limit to less than this share of its neighbour's width joins the neighbour.
_SLIVER_SHARE = 0.3


def state_limits(model) -> tuple:
    """``(lo, hi)``, each (2n,) float64: the state constraints of ``model``, its joint position
    limits (rad) then ± its velocity limits (rad/s); ±inf where it has none (the pendulum, a
    joint without a ``<limit>``, a limit overridden to ``.inf``)."""
    n = model.n_joints
    lo, hi = np.full(2 * n, -np.inf), np.full(2 * n, np.inf)
    positions = getattr(model, "position_limits_rad", None)
    if positions is not None:
        lo[:n], hi[:n] = (np.asarray(v, float) for v in positions)
    velocities = getattr(model, "velocity_limits", None)
    if velocities is not None:
        speed = np.broadcast_to(np.asarray(velocities, float), (n,))
        lo[n:], hi[n:] = -speed, speed
    return lo, hi


def within_limits(states, limits) -> np.ndarray:
    """(...,) bool: ``states`` (..., 2n) inside the closed box ``limits`` = (lo, hi) (2n,)."""
    lo, hi = limits
    states = np.asarray(states, float)
    return np.all((states >= lo) & (states <= hi), axis=-1)


def clip_edges(edges, lo: float, hi: float) -> np.ndarray:
    """One axis's ``edges`` ending at ``lo`` and ``hi`` where they reached beyond them.

    A state beyond a limit is then outside every cell (the sink): no schedule routes through
    it, and the cells up to the limit keep their sides (a sliver cut off by the limit, under
    :data:`_SLIVER_SHARE` of its neighbour, joins the neighbour). Edges within the limits are
    returned unchanged, so a model whose limits do not bind compiles as before, bit for bit.
    """
    edges = np.asarray(edges, float)
    if edges[0] < lo:
        inner = edges[edges > lo]
        if inner.size >= 2 and inner[0] - lo < _SLIVER_SHARE * (inner[1] - inner[0]):
            inner = inner[1:]
        edges = np.concatenate([[lo], inner])
    if edges[-1] > hi:
        inner = edges[edges < hi]
        if inner.size >= 2 and hi - inner[-1] < _SLIVER_SHARE * (inner[-1] - inner[-2]):
            inner = inner[:-1]
        edges = np.concatenate([inner, [hi]])
    if edges.size < 2:
        raise ConfigError(f"the state limits [{lo}, {hi}] leave no cell on an axis")
    return edges


def axis_edges(samples, rest_positions, spec: SwathSpec, limits=None) -> tuple:
    """Per-axis edges: position centres on every rest target, a rest cell at zero velocity.

    ``samples`` (K, 2n) set each axis's range (plus the margins); ``rest_positions`` (R, n).
    ``limits``: ``(lo, hi)`` (2n,) state constraints (:func:`state_limits`); the edges end at
    a limit where they would reach beyond it (:func:`clip_edges`).
    """
    samples = np.asarray(samples, float)
    rest = np.asarray(rest_positions, float)
    n = rest.shape[1]
    if samples.shape[1] != 2 * n:
        raise DimensionError(f"samples: expected {2 * n} columns instead of {samples.shape[1]}")
    edges = []
    for j in range(n):
        low = min(samples[:, j].min(), rest[:, j].min())
        high = max(samples[:, j].max(), rest[:, j].max())
        spacing = spec.position_spacing_rad[j]
        centres = position_centres(rest[:, j], low, high, spacing_rad=spacing,
                                   min_spacing_rad=min_position_spacing(spec, j),
                                   margin_rad=spec.position_margin_rad[j])
        # With a min spacing, each rest target's centre (its own, or the mean of the targets
        # merged with it) is made its cell's centre; without one, every target itself (the
        # PUMA's cells, whose rest targets a spacing apart may share a centre).
        own = rest[:, j] if spec.min_position_spacing_rad is None else np.unique(
            centres[np.abs(centres[:, None] - rest[None, :, j]).argmin(axis=0)])
        edges.append(split_towards(_centre_on(_edges_from_centres(centres), own),
                                   rest[:, j], _levels(spec, j)))
    for j in range(n):
        speed = float(np.abs(samples[:, n + j]).max())
        edges.append(split_towards(
            velocity_edges(max(speed, 1e-6) + spec.velocity_margin_rads[j],
                           zero_width_rads=spec.velocity_zero_width_rads[j],
                           spacing_rads=spec.velocity_spacing_rads[j]), [0.0],
            _levels(spec, j, velocity=True)))
    if limits is not None:
        edges = [clip_edges(e, lo, hi) for e, lo, hi in zip(edges, *limits)]
    return tuple(edges)


def min_position_spacing(spec: SwathSpec, joint: int) -> float:
    """Joint ``joint``'s smallest gap between position centres (rad)."""
    if spec.min_position_spacing_rad is None:
        return float(spec.position_spacing_rad[joint])
    return float(spec.min_position_spacing_rad[joint])


def _levels(spec: SwathSpec, joint: int, velocity: bool = False) -> int:
    levels = tuple(spec.rest_split_levels if not velocity or spec.rest_velocity_split_levels
                   is None else spec.rest_velocity_split_levels)
    if joint >= len(levels):
        return 0
    level = int(levels[joint])
    if level < 0 or level != levels[joint]:
        raise ConfigError(f"rest_split_levels: expected whole numbers ≥ 0 instead of {levels}")
    return level


def split_towards(edges, anchors, levels: int) -> np.ndarray:
    """``edges`` with the cell holding each anchor split ``levels`` times towards it.

    For the cell [c − h, c + h] that holds an anchor (with c its centre, the anchor when
    :func:`_centre_on` made it symmetric), edges at c ± h/2, …, c ± h/2^levels: a nest of
    cells, the innermost 2^levels times narrower, centred on the anchor. Cells not holding an
    anchor are kept; levels 0 returns ``edges`` unchanged.
    """
    edges = np.asarray(edges, float)
    if levels <= 0:
        return edges
    extra = []
    for anchor in np.unique(np.asarray(anchors, float)):
        k = int(np.searchsorted(edges, anchor, side="right")) - 1
        if not 0 <= k < edges.size - 1:
            continue
        centre, half = 0.5 * (edges[k] + edges[k + 1]), 0.5 * (edges[k + 1] - edges[k])
        scale = 0.5 ** np.arange(1, levels + 1)
        extra.extend(centre - half * scale)
        extra.extend(centre + half * scale)
    return np.unique(np.concatenate([edges, extra]))


def _centre_on(edges, anchors):
    """``edges`` with the cell holding each anchor made symmetric about it (its nearer edge
    kept): the rest targets are cell centres, so a target cell is landed in symmetrically."""
    edges = np.array(edges, float)
    for anchor in np.unique(anchors):
        k = int(np.searchsorted(edges, anchor, side="right")) - 1
        if 0 <= k < edges.size - 1:
            half = min(anchor - edges[k], edges[k + 1] - anchor)
            if half > 0:
                edges[k], edges[k + 1] = anchor - half, anchor + half
    return np.unique(edges)


def _margins_in_cells(edges, spec: SwathSpec, rest_positions=None):
    radii = tuple(spec.position_margin_rad) + tuple(spec.velocity_margin_rads)
    n = len(edges) // 2
    widths = []
    for a, e in enumerate(edges):
        width = np.diff(e)
        joint = a % n
        if rest_positions is not None and _levels(spec, joint, velocity=a >= n) > 0:
            # The nests of split target cells are thin slices; they must not shrink the
            # typical side that turns the margin into cells (the tube would grow ×(2m+1)).
            mid = 0.5 * (e[1:] + e[:-1])
            if a < n:
                # A target cell is at most one spacing wide, so its nest lies within half
                # a spacing of its anchor; every other cell's midpoint lies farther.
                anchors, reach = np.asarray(rest_positions)[:, joint], \
                    0.5 * spec.position_spacing_rad[joint]
            else:
                anchors, reach = np.zeros(1), 0.5 * spec.velocity_zero_width_rads[joint]
            outside = np.all(np.abs(mid[:, None] - anchors[None]) > reach, axis=1)
            width = width[outside] if np.any(outside) else width
        widths.append(float(np.median(width)))
    # Whole cells, at least one: a margin of 1.2 cells is one cell (the tube's cost grows as
    # Π(2 m_a + 1), so a rounding up on six axes would triple it).
    return [max(1, int(round(r / w))) if r > 0 else 0 for r, w in zip(radii, widths)]


def swath_grid(edges, samples, rest_states, spec: SwathSpec) -> SparseCellGrid:
    """Cells of ``edges`` hit by ``samples`` (K, d), dilated by the margins, plus rest boxes."""
    edges = tuple(np.asarray(e, float) for e in edges)
    d = len(edges)
    counts = np.array([e.size - 1 for e in edges], np.int64)
    probe = SparseCellGrid(edges=edges, keys=np.zeros(0, np.int64))
    keys, inside = probe.keys_of(samples)
    occupied = np.unique(keys[inside])
    idx = np.stack(np.unravel_index(occupied, tuple(counts)), axis=-1)
    margins = _margins_in_cells(edges, spec, np.asarray(rest_states, float)[:, :d // 2])
    offsets = np.array(list(itertools.product(*[range(-m, m + 1) for m in margins])), np.int64)
    boxes = [np.clip(idx[:, None, :] + offsets[None], 0, counts - 1).reshape(-1, d)]
    # Rest boxes: every cell whose range meets [target − radius, target + radius].
    radii = np.array(tuple(spec.rest_position_radius_rad) + tuple(spec.rest_velocity_radius_rads))
    for state in np.asarray(rest_states, float):
        ranges = []
        for a, e in enumerate(edges):
            lo = max(int(np.searchsorted(e, state[a] - radii[a], side="right")) - 1, 0)
            hi = min(int(np.searchsorted(e, state[a] + radii[a], side="left")), e.size - 1)
            ranges.append(range(lo, max(hi, lo + 1)))
        boxes.append(np.array(list(itertools.product(*ranges)), np.int64).reshape(-1, d))
    grid = SparseCellGrid.from_box_indices(edges, np.concatenate(boxes))
    _log.info("swath: %d cells of a %s box (margins %s cells, %d occupied)", grid.n_cells,
              tuple(counts.tolist()), margins, occupied.size)
    return grid


def design_swath(samples, rest_states, spec: SwathSpec, limits=None) -> SparseCellGrid:
    """:func:`axis_edges` then :func:`swath_grid`: the unrefined swath (within ``limits``,
    ``(lo, hi)`` (2n,), if given: no cell beyond a state constraint)."""
    rest_states = np.asarray(rest_states, float)
    n = rest_states.shape[1] // 2
    return swath_grid(axis_edges(samples, rest_states[:, :n], spec, limits), samples,
                      rest_states, spec)


def refine_edges(grid: SparseCellGrid, flagged, *, split_fraction: float = 0.25,
                 min_width=None) -> tuple:
    """New edges: per axis, the ``split_fraction`` of its intervals where flagged cells are the
    largest share of the swath cells are halved (intervals narrower than ``min_width[a]``
    are kept).

    ``flagged``: (n_cells + 1,) bool, row 0 (the sink) ignored.
    """
    flagged = np.asarray(flagged, bool)
    if flagged.shape != (grid.n_cells + 1,):
        raise DimensionError(f"flagged: expected shape ({grid.n_cells + 1},) instead of "
                             f"{flagged.shape}")
    if not 0.0 < split_fraction <= 1.0:
        raise ConfigError(f"split_fraction: expected 0 < f ≤ 1 instead of {split_fraction}")
    idx = grid.box_indices(np.arange(1, grid.n_cells + 1))
    out = []
    for a, e in enumerate(grid.edges):
        cells = np.bincount(idx[:, a], minlength=e.size - 1)
        hits = np.bincount(idx[flagged[1:], a], minlength=e.size - 1)
        share = np.where(cells > 0, hits / np.maximum(cells, 1), 0.0)
        width = np.diff(e)
        if min_width is not None:
            share = np.where(width >= 2 * min_width[a], share, 0.0)
        n_split = int(np.floor(split_fraction * np.count_nonzero(share > 0)))
        chosen = np.argsort(-share, kind="stable")[:n_split]
        chosen = chosen[share[chosen] > 0]
        mids = 0.5 * (e[chosen] + e[chosen + 1])
        out.append(np.unique(np.concatenate([e, mids])))
    return tuple(out)


def flag_cells(transitions, policy_best=None) -> np.ndarray:
    """(n_cells + 1,) bool: cells whose image is not unique under some input, or (with
    ``policy_best`` (T, n_cells + 1) int8) whose optimal input differs across the images of
    the applied input, for some target."""
    flagged = np.zeros(transitions.image.shape[0], bool)
    flagged |= np.any(transitions.nominal_share < 1.0 - 1e-6, axis=1)
    if policy_best is not None:
        policy_best = np.asarray(policy_best)
        for best in policy_best:
            applied = np.maximum(best, 0)
            rows = np.arange(best.size)
            images = transitions.gen_images[rows, applied]                # (rows, K)
            probs = transitions.gen_probs[rows, applied]
            next_best = best[images]
            differs = np.any((probs > 0) & (next_best >= 0) & (next_best != best[:, None]),
                             axis=1)
            flagged |= (best >= 0) & differs
    flagged[0] = False
    return flagged
