"""A one-joint robot's swath samples: its time-optimal rest-to-rest trajectories.

The paper designs its pendulum cells by hand around the time-optimal trajectories from rest
starts (left of the axis of symmetry) to rest targets (right of it). Here the same is done by
computation: every start–target pair of a one-joint model gets its one-switch bang-bang
trajectory (full effort towards the target, then full effort against, meeting the target at
rest), whose states are the swath's samples (:func:`cell_tables.compile.swath_samples`), as an
arm's are its OCP trajectories (:mod:`cell_tables.arm.ocp`); the pipeline's design stage
(:mod:`cell_tables.pipeline.design`) cuts the swath from them.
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
