"""The peers a user could pick instead of cell mapping, for the side-by-side benchmark.

- :class:`SaturatedPD`: τ = sat(kp·e − kd·θ̇ + m g l sin θ) (PD with gravity compensation),
  gains from :func:`tune_pd`, a grid search for the best median settled time on a task set.
- :class:`GridDPPolicy` / :class:`GridDPController`: minimum time to reach the settle box on a
  uniform (θ, θ̇) grid by semi-Lagrangian value iteration (inputs ±τmax held one controller
  period, bilinear interpolation of the value), policy stored as one bit per node and target;
  inside the settle box the fine-motion PD takes over. :func:`grid_counts_for_budget` turns a
  table-byte budget into the grid resolution.

Both implement the closed-loop harness's Controller Protocol (and its batch fast path).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time

import numpy as np

from cell_tables.errors import ConfigError, DimensionError
from cell_tables.models import Model, simulate

from .closed_loop import (SETTLE_POSITION_TOL_RAD, SETTLE_VELOCITY_TOL_RADS, LoopSettings,
                          run_tasks)

_log = logging.getLogger(__name__)


# ------------------------------------------------------------------------------ saturated PD
@dataclasses.dataclass(frozen=True)
class PDGains:
    """kp (N·m/rad) and kd (N·m·s/rad) of the one-joint saturated PD."""

    kp: float
    kd: float


class SaturatedPD:
    """τ = sat(kp (θt − θ) − kd θ̇ + g(θ)) on a one-joint ``model``; kp, kd may be (n_batch,)
    arrays (one gain pair per task of a batch, for tuning)."""

    has_handoff = False

    def __init__(self, model: Model, kp, kd):
        if model.n_joints != 1:
            raise DimensionError(f"SaturatedPD: expected a 1-joint model instead of "
                                 f"{model.n_joints} joints")
        self.model = model
        self.kp = np.asarray(kp, float)
        self.kd = np.asarray(kd, float)
        self._limit = float(model.effort_limits[0])
        self.target_state = None

    @classmethod
    def from_gains(cls, model, gains: PDGains) -> "SaturatedPD":
        return cls(model, gains.kp, gains.kd)

    # per task
    def reset(self, target_state) -> None:
        self.target_state = (float(target_state[0]), float(target_state[1]))

    def effort(self, t_s, state) -> np.ndarray:
        q, qd = float(state[0]), float(state[1])
        tau = (float(self.kp) * (self.target_state[0] - q) + float(self.kd)
               * (self.target_state[1] - qd) + float(self.model.gravity_effort(state[:1])[0]))
        return np.array([min(max(tau, -self._limit), self._limit)])

    # batch
    def reset_batch(self, target_states) -> None:
        self._targets = np.asarray(target_states, float)

    def efforts(self, t_s, states) -> np.ndarray:
        q, qd = states[:, 0], states[:, 1]
        tau = (self.kp * (self._targets[:, 0] - q) + self.kd * (self._targets[:, 1] - qd)
               + self.model.gravity_effort(states[:, :1])[:, 0])
        return np.clip(tau, -self._limit, self._limit)[:, None]


@dataclasses.dataclass(frozen=True)
class PDTuning:
    """Result of :func:`tune_pd`: the best gains and the median settled/T* of every pair.

    ``medians`` (len(kp_grid), len(kd_grid)) float64; inf where a task did not settle.
    """

    gains: PDGains
    median_ratio: float
    kp_grid: np.ndarray
    kd_grid: np.ndarray
    medians: np.ndarray
    tuning_s: float


def _pd_grid_medians(model, tasks, optimum_s, kp_grid, kd_grid, settings):
    kp_mesh, kd_mesh = np.meshgrid(kp_grid, kd_grid, indexing="ij")
    n_pairs, n_tasks = kp_mesh.size, len(tasks)
    controller = SaturatedPD(model, np.repeat(kp_mesh.ravel(), n_tasks),
                             np.repeat(kd_mesh.ravel(), n_tasks))
    outcomes = run_tasks(controller, model, list(tasks) * n_pairs, settings)
    optimum = np.tile(np.asarray(optimum_s, float), n_pairs)
    ratio = np.array([math.inf if o.settled_time_s is None else o.settled_time_s / t
                      for o, t in zip(outcomes, optimum)]).reshape(n_pairs, n_tasks)
    return np.median(ratio, axis=1).reshape(kp_mesh.shape)


def tune_pd(model: Model, tasks, optimum_s, settings: LoopSettings = LoopSettings(), *,
            kp_grid=None, kd_grid=None, refine: bool = True) -> PDTuning:
    """Grid search over (kp, kd) for the best median settled/T* on ``tasks`` (plant = model).

    A logarithmic grid (kp 10…1000, kd 1…100 by default), then a finer grid (×0.6…1.6, the
    best pair included) around the best pair if ``refine``. The median moves in steps of the
    10 ms period, so the surface is rough: the fine grid matters.
    """
    t0 = time.perf_counter()
    kp_grid = np.geomspace(10.0, 1000.0, 17) if kp_grid is None else np.asarray(kp_grid, float)
    kd_grid = np.geomspace(1.0, 100.0, 17) if kd_grid is None else np.asarray(kd_grid, float)
    medians = _pd_grid_medians(model, tasks, optimum_s, kp_grid, kd_grid, settings)
    i, j = np.unravel_index(np.argmin(medians), medians.shape)
    best = (kp_grid[i], kd_grid[j], medians[i, j])
    if refine:
        factors = np.geomspace(0.6, 1.6, 15)
        factors[np.argmin(np.abs(np.log(factors)))] = 1.0
        kp_fine, kd_fine = kp_grid[i] * factors, kd_grid[j] * factors
        fine = _pd_grid_medians(model, tasks, optimum_s, kp_fine, kd_fine, settings)
        a, b = np.unravel_index(np.argmin(fine), fine.shape)
        if fine[a, b] < best[2]:
            best = (kp_fine[a], kd_fine[b], fine[a, b])
    return PDTuning(gains=PDGains(kp=float(best[0]), kd=float(best[1])),
                    median_ratio=float(best[2]), kp_grid=kp_grid, kd_grid=kd_grid,
                    medians=medians, tuning_s=time.perf_counter() - t0)


# --------------------------------------------------------------------------- uniform-grid DP
def grid_counts_for_budget(table_bytes: float, n_targets: int) -> int:
    """Nodes per axis n (odd, ≥ 5) of an n × n grid whose 1-bit-per-node policies for
    ``n_targets`` targets fit in ``table_bytes``."""
    if n_targets < 1 or not table_bytes > 0:
        raise ConfigError(f"grid_counts_for_budget: expected table_bytes > 0 and n_targets ≥ 1 "
                          f"instead of {table_bytes!r}, {n_targets!r}")
    nodes = 8.0 * table_bytes / n_targets
    n = int(math.isqrt(int(nodes)))
    if n % 2 == 0:
        n -= 1
    return max(n, 5)


@dataclasses.dataclass(frozen=True)
class GridDPPolicy:
    """Minimum-time bang-bang policies on a uniform (θ, θ̇) grid, one per target.

    Attributes
    ----------
    lows, highs : (2,) float64
        The grid box (rad, rad/s); nodes at ``lows + i · (highs − lows)/(counts − 1)``.
    counts : (2,) int
        Nodes per axis.
    target_positions_rad : (n_targets,) float64
        Rest targets, in slot order.
    bits : (n_targets, ceil(n_nodes / 8)) uint8
        np.packbits of "input 1 (−τmax)" per node (row-major over (θ, θ̇)).
    value_s : (n_targets, n_nodes) float32 or None
        Minimum time to the settle box (s; inf unreachable), kept for checks, not counted.
    """

    model: Model
    lows: np.ndarray
    highs: np.ndarray
    counts: tuple
    target_positions_rad: np.ndarray
    bits: np.ndarray
    value_s: np.ndarray | None
    controller_period_s: float
    settle_position_tol_rad: float
    settle_velocity_tol_rads: float
    compile_s: float
    nearest_node: bool = False

    @property
    def n_nodes(self) -> int:
        return int(self.counts[0] * self.counts[1])

    @property
    def table_bytes(self) -> int:
        """Bytes of the stored policies (1 bit per node and target)."""
        return int(self.bits.size)

    def slot_of(self, target_position_rad: float) -> int | None:
        hit = np.flatnonzero(np.abs(self.target_positions_rad - target_position_rad) < 1e-9)
        return int(hit[0]) if hit.size else None

    def grid_coordinates(self, state):
        """(x, y): ``state`` in node units, clipped into the grid."""
        n_q, n_v = self.counts
        x = (float(state[0]) - self.lows[0]) / (self.highs[0] - self.lows[0]) * (n_q - 1)
        y = (float(state[1]) - self.lows[1]) / (self.highs[1] - self.lows[1]) * (n_v - 1)
        return min(max(x, 0.0), n_q - 1.000001), min(max(y, 0.0), n_v - 1.000001)

    def input_bit(self, slot: int, state) -> int:
        """The input index (0: +τmax, 1: −τmax) for ``state``: the bilinear vote of the bits
        of the four nodes around it (−τmax if their weight is over one half), or the nearest
        node's bit if ``nearest_node``."""
        x, y = self.grid_coordinates(state)
        return _vote(self.bits[slot].tobytes(), self.counts[1], x, y, self.nearest_node)


def _vote(row: bytes, n_v: int, x: float, y: float, nearest: bool) -> int:
    """The policy's input at node coordinates (x, y) from one target's packed bits ``row``."""
    i, j = int(x), int(y)
    fx, fy = x - i, y - j
    if nearest:
        node = (i + (fx >= 0.5)) * n_v + j + (fy >= 0.5)
        return (row[node >> 3] >> (7 - (node & 7))) & 1
    node = i * n_v + j
    b00 = (row[node >> 3] >> (7 - (node & 7))) & 1
    node += 1
    b01 = (row[node >> 3] >> (7 - (node & 7))) & 1
    node += n_v
    b11 = (row[node >> 3] >> (7 - (node & 7))) & 1
    node -= 1
    b10 = (row[node >> 3] >> (7 - (node & 7))) & 1
    vote = (1 - fx) * ((1 - fy) * b00 + fy * b01) + fx * ((1 - fy) * b10 + fy * b11)
    return 1 if vote > 0.5 else 0


def _bilinear_matrix(points, lows, steps, counts):
    """Sparse (n_points, n_nodes) bilinear interpolation; rows of points outside are empty."""
    from scipy import sparse

    rel = (points - lows) / steps
    outside = ((rel < 0) | (rel > np.asarray(counts) - 1)).any(axis=1)
    rel = np.clip(rel, 0, np.asarray(counts) - 1 - 1e-9)
    base = np.floor(rel).astype(np.int64)
    frac = rel - base
    rows, cols, weights = [], [], []
    for di in (0, 1):
        for dj in (0, 1):
            w = (frac[:, 0] if di else 1 - frac[:, 0]) * (frac[:, 1] if dj else 1 - frac[:, 1])
            node = (base[:, 0] + di) * counts[1] + (base[:, 1] + dj)
            keep = ~outside
            rows.append(np.flatnonzero(keep))
            cols.append(np.minimum(node[keep], counts[0] * counts[1] - 1))
            weights.append(w[keep])
    return sparse.csr_matrix((np.concatenate(weights), (np.concatenate(rows),
                                                        np.concatenate(cols))),
                             shape=(points.shape[0], counts[0] * counts[1])), outside


def compile_grid_dp(model: Model, target_positions_rad, *, nodes_per_axis: int, box,
                    controller_period_s: float = 0.01, integration_step_s: float = 0.001,
                    settle_position_tol_rad: float = SETTLE_POSITION_TOL_RAD,
                    settle_velocity_tol_rads: float = SETTLE_VELOCITY_TOL_RADS,
                    horizon_s: float = 4.0, keep_value: bool = True,
                    targets_per_chunk: int = 16) -> GridDPPolicy:
    """Semi-Lagrangian value iteration for the minimum time to each target's settle box.

    V(x) = min_u [h + (0 if x⁺ in the box else V(x⁺))], x⁺ = one period of RK4 under u = ±τmax
    from node x, V(x⁺) bilinear over the nodes (inf outside the grid); iterated to a fixed
    point. ``box`` = (θ_low, θ_high, θ̇_low, θ̇_high). Values are capped at ``horizon_s``
    (= unreachable within the horizon; inf in ``value_s``).
    """
    t0 = time.perf_counter()
    if model.n_joints != 1:
        raise DimensionError(f"compile_grid_dp: expected a 1-joint model instead of "
                             f"{model.n_joints} joints")
    lows = np.array([box[0], box[2]], float)
    highs = np.array([box[1], box[3]], float)
    counts = (int(nodes_per_axis), int(nodes_per_axis))
    steps = (highs - lows) / (np.asarray(counts) - 1)
    axes = [lows[d] + steps[d] * np.arange(counts[d]) for d in range(2)]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 2)
    inputs = model.bang_bang_inputs()                       # (2, 1)
    images = simulate(model, nodes[None, :, :], inputs[:, None, :], controller_period_s,
                      integration_step_s)                   # (2, n_nodes, 2)
    interp = [_bilinear_matrix(images[u], lows, steps, counts) for u in range(2)]
    targets = np.asarray(target_positions_rad, float).reshape(-1)
    h = controller_period_s
    # "Unreachable" is the horizon itself, not a huge number: a node whose image straddles
    # the reachable set's edge then gets a finite blend and the set can grow through it.
    big = float(horizon_s)
    n_nodes = nodes.shape[0]
    bits = np.zeros((targets.size, (n_nodes + 7) // 8), np.uint8)
    values = np.empty((targets.size, n_nodes), np.float32) if keep_value else None
    for c0 in range(0, targets.size, targets_per_chunk):
        chunk = targets[c0:c0 + targets_per_chunk]
        in_box_node = ((np.abs(nodes[:, :1] - chunk[None, :]) <= settle_position_tol_rad)
                       & (np.abs(nodes[:, 1:]) <= settle_velocity_tol_rads))
        in_box_image = [((np.abs(images[u][:, :1] - chunk[None, :]) <= settle_position_tol_rad)
                         & (np.abs(images[u][:, 1:]) <= settle_velocity_tol_rads))
                        for u in range(2)]
        value = np.full((n_nodes, chunk.size), big)
        value[in_box_node] = 0.0
        for _ in range(3 * int(math.ceil(horizon_s / h))):
            q = []
            for u in range(2):
                next_value = interp[u][0] @ value
                next_value[interp[u][1]] = big
                next_value[in_box_image[u]] = 0.0
                q.append(np.minimum(next_value + h, big))
            new = np.minimum(q[0], q[1])
            new[in_box_node] = 0.0
            done = np.max(np.abs(new - value)) < 1e-9
            value = new
            if done:
                break
        choice = (q[1] < q[0]).T                           # (chunk, n_nodes): −τmax
        bits[c0:c0 + chunk.size] = np.packbits(choice, axis=1)
        if values is not None:
            values[c0:c0 + chunk.size] = np.where(value.T >= horizon_s, np.inf, value.T)
    return GridDPPolicy(model=model, lows=lows, highs=highs, counts=counts,
                        target_positions_rad=targets, bits=bits, value_s=values,
                        controller_period_s=controller_period_s,
                        settle_position_tol_rad=settle_position_tol_rad,
                        settle_velocity_tol_rads=settle_velocity_tol_rads,
                        compile_s=time.perf_counter() - t0)


def dp_terminal_gains():
    """The grid DP's PD inside the settle box: kp 100 N·m/rad, kd 80 N·m·s/rad (unit inertia).

    Chosen by a small grid search on the default trips (201² DP), plant = model and the
    mismatch of issue 7. Heavily damped on purpose: from inside the 0.03 rad × 0.05 rad/s box
    the demo's fine-motion gains (kp 60, kd 12, ζ 0.77) overshoot the velocity tolerance and
    leave the box, costing ~0.3 s on a 0.5 s move (settled/T* 1.38 against 1.03 here); a soft
    PD (kp ≤ 16) stays inside with the nominal plant but cannot hold the mismatch's gravity
    offset within 0.03 rad. kd·h/I = 0.8 < 2 keeps the 10 ms hold stable.
    """
    from cell_controller.core.fine_motion import FineMotionGains

    return FineMotionGains(kp=(100.0,), kd=(80.0,))


class GridDPController:
    """The grid-DP policy in the loop: bang-bang from the stored bits until the state is in the
    settle box, then PD for good (a handoff, as to fine motion: the PD alone would leave the
    0.05 rad/s box on its way in, and bang-bang from there chatters). The PD is this
    package's fine-motion law with :func:`dp_terminal_gains` unless ``gains`` are given."""

    has_handoff = True

    def __init__(self, policy: GridDPPolicy, gains=None):
        from cell_controller.core.fine_motion import FineMotionController

        self.policy = policy
        self.fine = FineMotionController(policy.model, gains or dp_terminal_gains())
        self._inputs = policy.model.bang_bang_inputs()
        self.slot = None

    def reset(self, target_state) -> None:
        self.slot = self.policy.slot_of(float(target_state[0]))
        if self.slot is None:
            raise ConfigError(f"GridDPController: target {target_state[0]} rad was not "
                              f"compiled; expected one of "
                              f"{self.policy.target_positions_rad.tolist()}")
        self.target_state = (float(target_state[0]), 0.0)
        self.handoff_time_s = None
        self._row = self.policy.bits[self.slot].tobytes()     # the hot path reads bytes

    def effort(self, t_s, state) -> np.ndarray:
        p = self.policy
        if self.handoff_time_s is None and (
                abs(state[0] - self.target_state[0]) <= p.settle_position_tol_rad
                and abs(state[1]) <= p.settle_velocity_tol_rads):
            self.handoff_time_s = float(t_s)
        if self.handoff_time_s is not None:
            return self.fine.effort(state, self.target_state)
        x, y = p.grid_coordinates(state)
        return self._inputs[_vote(self._row, p.counts[1], x, y, p.nearest_node)]


def dp_box_for(model: Model, position_range_rad, *, position_margin_rad: float = 0.2,
               velocity_margin: float = 1.2) -> tuple:
    """(θ_low, θ_high, θ̇_low, θ̇_high): the range with a margin, and ± the optimal peak speed
    of the longest move of the range (both directions), times ``velocity_margin``."""
    from cell_tables.optimum import rest_to_rest_optimum

    low, high = position_range_rad
    peak = max(rest_to_rest_optimum(model, low, high).peak_speed_rads,
               rest_to_rest_optimum(model, high, low).peak_speed_rads)
    return (low - position_margin_rad, high + position_margin_rad,
            -velocity_margin * peak, velocity_margin * peak)


__all__ = ["PDGains", "SaturatedPD", "PDTuning", "tune_pd", "grid_counts_for_budget",
           "GridDPPolicy", "compile_grid_dp", "GridDPController", "dp_box_for",
           "dp_terminal_gains"]
