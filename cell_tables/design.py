"""Cell design for a task swath: time-optimal bang-bang trajectories → nonuniform cells.

The paper designs its pendulum cells by hand around the time-optimal trajectories from rest
starts (left of the axis of symmetry) to rest targets (right of it). Here the same is done by
computation for one-joint models: every start–target pair gets its one-switch bang-bang
trajectory (full effort towards the target, then full effort against, meeting the target at
rest); the cell boundaries are placed around the states those trajectories visit, and only the
cells near them form the swath.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
from scipy import ndimage

from .cells import CellGrid
from .errors import ConfigError, DimensionError
from .models import Model, rk4_step

_log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class SwathTrajectory:
    """One time-optimal rest-to-rest trajectory.

    Attributes
    ----------
    start, target : float
        Joint positions (rad), both at rest.
    switch_time_s, total_time_s : float
        Time of the single effort switch and of arrival (s).
    states : ndarray
        (K, 2) float64 samples [q, q̇] along the trajectory (rad, rad/s), every ``sample_step_s``.
    """

    start: float
    target: float
    switch_time_s: float
    total_time_s: float
    states: np.ndarray


def _integrate_path(model, state, effort, step_s, n_steps, backward):
    """(n_steps + 1, batch, 2) RK4 samples; ``backward`` integrates back in time."""
    h = -step_s if backward else step_s
    out = np.empty((n_steps + 1,) + state.shape)
    out[0] = state
    for i in range(n_steps):
        state = rk4_step(model, state, effort, h)
        out[i + 1] = state
    return out


def rest_to_rest_trajectories(model: Model, starts, targets, *, sample_step_s=2e-3,
                              horizon_s=2.5) -> list[SwathTrajectory]:
    """Time-optimal one-switch trajectories for every (start, target) pair of a 1-joint model.

    The forward flow under full effort towards the target from the start and the backward flow
    under full effort away from it from the target meet on the switching curve; the crossing
    is found on the sampled curves and refined by linear interpolation (error ~ sample_step_s).
    """
    if model.n_joints != 1:
        raise DimensionError(f"rest_to_rest_trajectories: expected a 1-joint model instead of "
                             f"{model.n_joints} joints")
    tau = float(model.effort_limits[0])
    n_steps = int(round(horizon_s / sample_step_s))
    starts = np.atleast_1d(np.asarray(starts, float))
    targets = np.atleast_1d(np.asarray(targets, float))
    # One batched integration per flow, for both directions of travel: (steps, 2, batch, 2).
    signs = np.array([1.0, -1.0])[:, None, None]
    fwd = _integrate_path(model, np.stack([np.stack([starts, 0 * starts], -1)] * 2),
                          signs * tau, sample_step_s, n_steps, backward=False)
    bwd = _integrate_path(model, np.stack([np.stack([targets, 0 * targets], -1)] * 2),
                          -signs * tau, sample_step_s, n_steps, backward=True)
    trajectories = []
    for i, start in enumerate(starts):
        for j, target in enumerate(targets):
            if target == start:
                continue
            d = 0 if target > start else 1
            trajectories.append(_join(start, target, 1.0 - 2.0 * d, fwd[:, d, i],
                                      bwd[:, d, j], sample_step_s))
    return trajectories


def _join(start, target, direction, fwd, bwd, step_s):
    # In the direction of travel both curves are monotonic in q while the speed is positive.
    qf, vf = direction * fwd[:, 0], direction * fwd[:, 1]
    qb, vb = direction * bwd[:, 0], direction * bwd[:, 1]
    moving_b = np.flatnonzero(vb[1:] <= 0)
    last_b = (moving_b[0] + 1) if moving_b.size else vb.size
    qb_inc, vb_inc = qb[:last_b][::-1], vb[:last_b][::-1]
    inside = (qf >= qb_inc[0]) & (qf <= qb_inc[-1])
    gap = np.where(inside, vf - np.interp(qf, qb_inc, vb_inc), -np.inf)
    crossing = np.flatnonzero((gap[1:] >= 0) & (gap[:-1] < 0))
    if crossing.size == 0:
        raise ConfigError(f"no one-switch trajectory from {float(start)} to {float(target)} rad "
                          f"within the horizon: is the effort limit large enough?")
    i = crossing[0]
    frac = -gap[i] / (gap[i + 1] - gap[i])
    switch_time_s = (i + frac) * step_s
    q_switch = qf[i] + frac * (qf[i + 1] - qf[i])
    j = int(np.searchsorted(-qb[:last_b], -q_switch))  # first backward sample at/below q_switch
    states = np.vstack([fwd[: i + 1], bwd[:j][::-1]])
    return SwathTrajectory(start=float(start), target=float(target),
                           switch_time_s=float(switch_time_s),
                           total_time_s=float(switch_time_s + j * step_s), states=states)


def _edges_from_centres(centres):
    centres = np.unique(np.asarray(centres, float))
    mid = 0.5 * (centres[1:] + centres[:-1])
    first = centres[0] - (mid[0] - centres[0]) if mid.size else centres[0] - 0.5
    last = centres[-1] + (centres[-1] - mid[-1]) if mid.size else centres[0] + 0.5
    return np.concatenate([[first], mid, [last]])


def design_swath_cells(trajectories, *, position_spacing_rad: float, velocity_levels: int,
                       swath_margin_cells: int = 1, rest_points=()) -> CellGrid:
    """Nonuniform cells around ``trajectories`` (1-joint: axes q, q̇).

    Position cell centres lie on every start and target and fill the gaps no wider than
    ``position_spacing_rad``; velocity cell centres lie at 0 and at ± the quantiles of the
    trajectories' |q̇| (finer where the trajectories spend their time). The swath is every cell
    within ``swath_margin_cells`` (Chebyshev) of a trajectory sample or a rest point.
    """
    if position_spacing_rad <= 0 or velocity_levels < 1 or swath_margin_cells < 0:
        raise ConfigError("position_spacing_rad > 0, velocity_levels ≥ 1 and "
                          "swath_margin_cells ≥ 0 are required")
    samples = np.vstack([t.states for t in trajectories] + [np.asarray(rest_points, float)
                                                            .reshape(-1, 2)])
    anchors = np.unique(np.concatenate([[t.start for t in trajectories],
                                        [t.target for t in trajectories]]))
    pos_centres = [anchors[0]]
    for nxt in anchors[1:]:
        gaps = int(np.ceil((nxt - pos_centres[-1]) / position_spacing_rad - 1e-9))
        pos_centres.extend(np.linspace(pos_centres[-1], nxt, gaps + 1)[1:])
    # Extend past the anchors so the overshoot of a coarse cell still lands inside the swath.
    q_lo, q_hi = samples[:, 0].min(), samples[:, 0].max()
    while pos_centres[0] > q_lo - position_spacing_rad:
        pos_centres.insert(0, pos_centres[0] - position_spacing_rad)
    while pos_centres[-1] < q_hi + position_spacing_rad:
        pos_centres.append(pos_centres[-1] + position_spacing_rad)
    speed = np.abs(samples[:, 1])
    levels = np.quantile(speed[speed > 0], (np.arange(velocity_levels) + 1) / velocity_levels)
    vel_centres = np.concatenate([-levels[::-1], [0.0], levels])
    edges = (_edges_from_centres(pos_centres), _edges_from_centres(vel_centres))
    full = CellGrid.from_edges(edges)
    cells = full.cells_of(samples)
    idx = full.box_indices(cells[cells != 0])
    hit = np.zeros(full.counts, dtype=bool)
    hit[idx[:, 0], idx[:, 1]] = True
    size = 2 * swath_margin_cells + 1
    swath = ndimage.binary_dilation(hit, structure=np.ones((size, size), dtype=bool))
    _log.info("designed %d swath cells of a %s box", int(swath.sum()), full.counts)
    return CellGrid.from_edges(edges, swath_mask=swath)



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


def design_rest_cells(model: Model, position_range_rad, anchors_rad, *,
                      position_spacing_rad: float, min_position_spacing_rad: float,
                      velocity_zero_width_rads: float, velocity_spacing_rads: float,
                      position_margin_rad: float, velocity_margin_cells: int,
                      swath_anchor_spacing_rad: float = 0.1):
    """Cells for every rest-to-rest move inside ``position_range_rad`` (1-joint models).

    The swath is every cell that a one-switch time-optimal trajectory between two rest
    positions of the range passes (rest positions every ``swath_anchor_spacing_rad``), with the holes between those trajectories filled, dilated by one position cell
    and ``velocity_margin_cells`` velocity cells. Position centres lie on every anchor (the
    task targets: a target set centred on its target), velocity cells are finest at rest.

    Returns (grid, trajectories): the CellGrid and the trajectories of the anchors' envelope.
    """
    low, high = (float(x) for x in position_range_rad)
    if not high > low:
        raise ConfigError(f"position range: expected low < high instead of {low}, {high}")
    anchors = np.asarray(anchors_rad, float)
    outside = anchors[(anchors < low - 1e-12) | (anchors > high + 1e-12)]
    if outside.size:
        raise ConfigError(f"task positions {outside.tolist()} lie outside the position range "
                          f"[{low}, {high}]")
    # Rest positions every swath_anchor_spacing_rad: the moves between the range's ends bound
    # every other one (A > g/l: a full-effort arc from further away is faster everywhere).
    rests = np.linspace(low, high, int(np.ceil((high - low) / swath_anchor_spacing_rad)) + 1)
    trajectories = rest_to_rest_trajectories(model, rests, rests)
    samples = np.vstack([t.states for t in trajectories])
    max_speed = float(np.max(np.abs(samples[:, 1])))
    q_centres = position_centres(anchors, low, high, spacing_rad=position_spacing_rad,
                                 min_spacing_rad=min_position_spacing_rad,
                                 margin_rad=position_margin_rad)
    v_edges = velocity_edges(max_speed + velocity_margin_cells * velocity_spacing_rads,
                             zero_width_rads=velocity_zero_width_rads,
                             spacing_rads=velocity_spacing_rads)
    edges = (_edges_from_centres(q_centres), v_edges)
    full = CellGrid.from_edges(edges)
    rest_states = np.stack([q_centres, np.zeros_like(q_centres)], axis=-1)
    cells = full.cells_of(np.vstack([samples, rest_states]))
    idx = full.box_indices(cells[cells != 0])
    hit = np.zeros(full.counts, dtype=bool)
    hit[idx[:, 0], idx[:, 1]] = True
    hit = ndimage.binary_fill_holes(hit)
    structure = np.ones((3, 2 * velocity_margin_cells + 1), dtype=bool)
    swath = ndimage.binary_dilation(hit, structure=structure)
    _log.info("designed %d rest-to-rest cells of a %s box", int(swath.sum()), full.counts)
    return CellGrid.from_edges(edges, swath_mask=swath), trajectories
