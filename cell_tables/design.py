"""Swath design helpers: one-joint time-optimal trajectories, position centres, velocity edges.

The paper designs its pendulum cells by hand around the time-optimal trajectories from rest
starts (left of the axis of symmetry) to rest targets (right of it). Here the same is done by
computation: every start–target pair of a one-joint model gets its one-switch bang-bang
trajectory (full effort towards the target, then full effort against, meeting the target at
rest), whose states are the swath's samples (:func:`cell_tables.compile.swath_samples`); the
per-axis edges are placed by :func:`position_centres` and :func:`velocity_edges`, and the
swath is cut by :mod:`cell_tables.pipeline.design`, for any number of joints.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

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
