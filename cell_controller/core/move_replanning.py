"""A compiled move re-planned every period for the plant as identified online (no rclpy).

Under a plant the model leaves things out of (the PUMA with an unmodelled 2 kg payload and
its published friction) the compiled moves, planned for the model, run late: tracked, the arm
lags them, and fine motion finishes from behind (issue 16: 1.39 × T* where the plant's own
optimum is 1.06–1.16). This module keeps the move's structure and re-times it for the plant
as it is measured:

- :class:`PlantIdentifier`: per period, from the measured states and the effort held, the
  least-squares estimate (with a Gaussian prior at the model) of the unmodelled payload mass
  and each joint's viscous and Coulomb friction, forward and backward apart (the published
  PUMA friction is not symmetric: 13.6 against 7.7 N·m on joint 2). The model is linear in
  all of them (the payload is a point mass at the model's ``payload_com_m``), so one period
  gives one linear equation per joint: τ − τ_model(q̄, q̄̇, Δq̇/Δt) = Y θ.
- :class:`GridBangBangPlan`: the rest of a move on the Δt grid, as each joint's effort signs
  (the compiled move's, read off its efforts), its switch times (continuous: the step a switch
  falls in holds the time-weighted mean), and the last ``free_steps`` steps' efforts free.
- :func:`solve_plan`: Levenberg–Marquardt on the switch times and the free efforts, so that
  the plan ends at the target on the estimated plant within the joints' position limits, the
  end-state error by forward differences over the rollouts of every perturbed plan; one
  compiled call of :mod:`~cell_controller.core.replan_kernels` (GIL released) where the arm
  has the fused kernels, numpy otherwise.
- :class:`ReplannedMove`: a controller (the :class:`~cell_controller.offline.closed_loop`
  protocol) that identifies, re-plans one period ahead (on a worker thread, or inline) for
  the fewest steps it can still meet, applies the plan's first step, and holds the target by
  computed torque on the estimate once the plan has run out.

The cell controller runs it for each compiled move it follows when asked to
(:class:`MoveReplanning`, node parameter ``move_replanning``), on a worker thread, and hands
the arm to fine motion when the plan has run out. A re-plan on the PUMA takes a median of
1–3 ms of one core, and up to tens of ms where the estimate has moved and the search
lengthens the move (docs/puma560.md, "Re-planned in the nodes").
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
import typing

import numpy as np

from cell_controller.core.replan_kernels import LIMIT_WEIGHT, replan_kernels
from cell_tables.errors import ConfigError, DimensionError
from cell_tables.models import rk4_step

_log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class ReplanSettings:
    """How a move is re-planned.

    period_s (s): Δt of the grid, the controller period; planning_step_s (s): the RK4 step of
    the planner's rollouts (a divisor of period_s; coarser than the plant's, since the plan
    is redone every period); free_steps: the last steps whose efforts are solved for beside
    the switch times (≥ 1; two leave the joints that are not the critical one some slack when
    the move is tight); tolerance: the end-state error accepted (rad, and rad/s ×
    velocity_weight, and the weighted excursion past a position limit); precision: the
    end-state error the Levenberg–Marquardt iterations go on to, within their count (a plan
    ending within a mrad hands fine motion's stiff servo no error to kick the arm out of
    its box with); warm_iterations / cold_iterations: LM iterations per attempt when the
    last period's plan converged (the last 2·free_steps steps get cold_iterations) / when
    it did not (then also with 1 … max_extra_steps more steps, until two in a row end
    further off); coulomb_smoothing_rads (rad/s): the planner's and the identifier's Coulomb
    model, tanh(q̇ / w); hold_omega_rads (rad/s) and hold_damping_ratio: the computed-torque
    hold on the estimate once the plan has run out, overdamped (ζ = 2.5: poles at −2ζω ≈
    −50 /s, which stops the velocity a plan leaves within about two periods, and −ω/(2ζ) ≈
    −2 /s, which corrects the few mrad it leaves without a velocity kick out of the settle
    box); latency_periods: 0, each period's plan is made from the state
    measured in it and applied at once (a bound), or 1, it is made from the state predicted
    for the next period under this period's effort and applied then (a plan has a whole
    period to be computed in, as in a worker beside the loop).
    """

    period_s: float = 0.01
    planning_step_s: float = 0.005
    free_steps: int = 2
    tolerance: float = 2e-3
    precision: float = 5e-4
    velocity_weight: float = 0.1
    warm_iterations: int = 3
    cold_iterations: int = 12
    max_extra_steps: int = 8
    coulomb_smoothing_rads: float = 0.05
    hold_omega_rads: float = 10.0
    hold_damping_ratio: float = 2.5
    latency_periods: int = 1

    def __post_init__(self):
        for name in ("period_s", "planning_step_s", "tolerance", "precision", "velocity_weight",
                     "coulomb_smoothing_rads", "hold_omega_rads", "hold_damping_ratio"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float))
                                               and math.isfinite(value) and value > 0):
                raise ConfigError(f"re-planning: {name}: expected a finite number > 0 "
                                  f"instead of {value!r}")
        for name in ("free_steps", "warm_iterations", "cold_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"re-planning: {name}: expected an integer ≥ 1 instead of "
                                  f"{value!r}")
        if self.latency_periods not in (0, 1) or isinstance(self.latency_periods, bool):
            raise ConfigError(f"re-planning: latency_periods: expected 0 or 1 instead of "
                              f"{self.latency_periods!r}")
        if (isinstance(self.max_extra_steps, bool) or not isinstance(self.max_extra_steps, int)
                or self.max_extra_steps < 0):
            raise ConfigError(f"re-planning: max_extra_steps: expected an integer ≥ 0 "
                              f"instead of {self.max_extra_steps!r}")
        ratio = self.period_s / self.planning_step_s
        if abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(f"re-planning: planning_step_s {self.planning_step_s} s must "
                              f"divide period_s {self.period_s} s")

    @property
    def substeps(self) -> int:
        return int(round(self.period_s / self.planning_step_s))


@dataclasses.dataclass(frozen=True)
class MoveReplanning:
    """The cell controller's compiled moves re-planned every period (a ``move_tracking`` of
    :class:`~cell_controller.core.controller.CellController`): ``settings`` (its period is
    the tables' Δt, set there), and ``wait_s`` (s), how long a decision waits for the plan
    the worker thread made for it (None: as long as it takes, deterministic; see
    :class:`ReplannedMove`)."""

    settings: ReplanSettings = ReplanSettings()
    wait_s: float | None = None

    def __post_init__(self):
        if self.wait_s is not None and (isinstance(self.wait_s, bool)
                                        or not isinstance(self.wait_s, (int, float))
                                        or not (math.isfinite(self.wait_s)
                                                and self.wait_s >= 0.0)):
            raise ConfigError(f"move re-planning: wait_s: expected None or a finite number "
                              f"≥ 0 instead of {self.wait_s!r}")

    @classmethod
    def from_parameters(cls, enabled: bool, wait_s: float) -> "MoveReplanning | None":
        """From node parameters: None when not ``enabled``; a negative ``wait_s``: wait."""
        if not enabled:
            return None
        return cls(wait_s=None if wait_s < 0 else float(wait_s))


@dataclasses.dataclass(frozen=True)
class PlantEstimate:
    """What the model leaves out: ``payload_kg`` (kg) at the model's payload point, and per
    joint ``viscous_nms`` (n,) N·m·s/rad and the Coulomb terms ``coulomb_pos_nm`` (n,) N·m
    moving forward and ``coulomb_neg_nm`` (n,) N·m backward (magnitudes, as
    :class:`~cell_tables.serial_arm.SerialArm` has them; smoothed by tanh(q̇ / w))."""

    payload_kg: float
    viscous_nms: tuple
    coulomb_pos_nm: tuple
    coulomb_neg_nm: tuple

    @classmethod
    def none(cls, n_joints: int) -> "PlantEstimate":
        """Nothing left out: the model itself."""
        return cls(0.0, (0.0,) * n_joints, (0.0,) * n_joints, (0.0,) * n_joints)

    @classmethod
    def from_vector(cls, theta) -> "PlantEstimate":
        """From θ (1 + 3n,): [payload, viscous…, Coulomb forward…, Coulomb backward…]."""
        theta = np.asarray(theta, float)
        n = (theta.size - 1) // 3
        return cls(float(theta[0]), *(tuple(theta[1 + k * n:1 + (k + 1) * n].tolist())
                                      for k in range(3)))

    def vector(self) -> tuple:
        """θ as floats (the fused kernels' estimate)."""
        return ((float(self.payload_kg),) + tuple(map(float, self.viscous_nms))
                + tuple(map(float, self.coulomb_pos_nm))
                + tuple(map(float, self.coulomb_neg_nm)))


class ParametricArm:
    """The model plus a :class:`PlantEstimate`, batched: M = M₀ + m ΔM, h = h₀ + m Δh +
    b q̇ + c⁺ max(s, 0) + c⁻ min(s, 0), s = tanh(q̇ / w), where ΔM, Δh are the model's
    terms with 1 kg more at its payload point less its own (exact: a point mass enters M
    and h linearly). ``model`` is a
    :class:`cell_tables.serial_arm.SerialArm` without friction of its own."""

    def __init__(self, model, coulomb_smoothing_rads: float, *, use_kernels: bool = True):
        if not hasattr(model, "payload_kg"):
            raise ConfigError(f"re-planning needs an arm with a payload point "
                              f"(SerialArm), not {type(model).__name__}")
        if model.has_friction:
            raise ConfigError("re-planning: the model must not have friction of its own "
                              "(the estimate carries it)")
        # Serial numba kernels where the closed form has them: a plan's batches are a few
        # tens of states, where numpy's dispatch is most of the time (5× here).
        model = model.small_batch_model()
        self.model = model
        self.unit = model.with_params(payload_kg=model.payload_kg + 1.0)
        self.n_joints = model.n_joints
        self.width = float(coulomb_smoothing_rads)
        #: The fused kernels of :mod:`~cell_controller.core.replan_kernels` (one compiled
        #: call per solve, GIL released), or None: this class's numpy path.
        self.kernels = replan_kernels(model, self.unit) if use_kernels else None

    def warm_up(self, settings: "ReplanSettings") -> "ParametricArm":
        """Compile (or load) every kernel a re-plan and a hold call, now: a worker thread
        must not be the first to (numba's lazy compilation is not thread-safe)."""
        n, estimate = self.n_joints, PlantEstimate.none(self.n_joints)
        state = np.full(2 * n, 0.1)
        self.terms(state[:n], state[n:])
        self.inverse(state, np.zeros(n), estimate)
        self.period(state, np.zeros(n), estimate, settings)
        return self

    def terms(self, q, qd):
        """(M₀, ΔM, h₀, Δh) at (q, q̇) (..., n)."""
        mass, bias = self.model.mass_matrix(q), self.model.bias_effort(q, qd)
        return (mass, self.unit.mass_matrix(q) - mass, bias,
                self.unit.bias_effort(q, qd) - bias)

    def friction(self, qd, estimate: PlantEstimate):
        sign = np.tanh(qd / self.width)
        return (np.asarray(estimate.viscous_nms) * qd
                + np.asarray(estimate.coulomb_pos_nm) * np.maximum(sign, 0.0)
                + np.asarray(estimate.coulomb_neg_nm) * np.minimum(sign, 0.0))

    def acceleration(self, state, effort, estimate: PlantEstimate):
        """q̈ (..., n) of the estimated plant at ``state`` (..., 2n) under ``effort``."""
        n = self.n_joints
        q, qd = state[..., :n], state[..., n:]
        mass, d_mass, bias, d_bias = self.terms(q, qd)
        m = estimate.payload_kg
        net = effort - bias - m * d_bias - self.friction(qd, estimate)
        return np.linalg.solve(mass + m * d_mass, net[..., None])[..., 0]

    def inverse(self, state, acceleration, estimate: PlantEstimate):
        """τ (..., n) that gives ``acceleration`` at ``state`` on the estimated plant."""
        n = self.n_joints
        q, qd = state[..., :n], state[..., n:]
        mass, d_mass, bias, d_bias = self.terms(q, qd)
        m = estimate.payload_kg
        return (np.einsum("...ij,...j->...i", mass + m * d_mass, acceleration)
                + bias + m * d_bias + self.friction(qd, estimate))

    def period(self, state, effort, estimate: PlantEstimate, settings: ReplanSettings):
        """The state one period on (the models' RK4 at the planning step, the effort held)."""
        if self.kernels is not None:
            states = np.ascontiguousarray(state, float)
            flat = states.reshape(-1, 2 * self.n_joints)
            efforts = np.ascontiguousarray(
                np.broadcast_to(effort, flat.shape[:1] + (self.n_joints,)), float)
            out = np.empty_like(flat)
            self.kernels.periods(flat, efforts, settings.substeps, settings.planning_step_s,
                                 estimate.vector(), self.width, out)
            return out.reshape(states.shape)
        plant = _EstimatedPlant(self, estimate)
        for _ in range(settings.substeps):
            state = rk4_step(plant, state, effort, settings.planning_step_s)
        return state


class _EstimatedPlant(typing.NamedTuple):
    """The estimated plant as :func:`cell_tables.models.rk4_step` integrates it."""

    arm: ParametricArm
    estimate: PlantEstimate

    def derivative(self, state, effort):
        n = self.arm.n_joints
        return np.concatenate([state[..., n:],
                               self.arm.acceleration(state, effort, self.estimate)], axis=-1)


class PlantIdentifier:
    """The least-squares :class:`PlantEstimate` from the periods seen so far.

    Each period k−1 → k gives, at its mid-point (q̄, q̄̇) and mean acceleration a =
    (q̇ₖ − q̇ₖ₋₁)/Δt, one equation per joint τₖ₋₁ − τ_model = ΔM a + Δh for the payload,
    q̄̇ⱼ for the viscous and tanh(q̄̇ⱼ / w) for the Coulomb term. A joint's equation is left
    out where its velocity changes sign in the period or is below ``min_speed_rads``: there
    a Coulomb step is not its mid-point's. The prior (``prior_std``: payload kg, viscous
    N·m·s/rad, Coulomb N·m, about 0, against ``equation_std_nm`` N·m per equation) keeps
    the first periods' estimate at the model.
    """

    def __init__(self, arm: ParametricArm, period_s: float, *, min_speed_rads: float = 0.1,
                 prior_std=(3.0, 5.0, 15.0), equation_std_nm: float = 1.0):
        n = arm.n_joints
        self.arm, self.period_s, self.min_speed_rads = arm, float(period_s), min_speed_rads
        std = np.concatenate([[prior_std[0]], np.full(n, prior_std[1]),
                              np.full(2 * n, prior_std[2])])
        self._normal = np.diag((equation_std_nm / std) ** 2)
        self._right = np.zeros(1 + 3 * n)
        self.n_equations = 0

    def add(self, state_before, state_after, effort) -> None:
        """One period: the measured states (2n,) at its ends and the effort (n,) held."""
        n = self.arm.n_joints
        before, after = np.asarray(state_before, float), np.asarray(state_after, float)
        effort = np.asarray(effort, float)
        if before.shape != (2 * n,) or after.shape != (2 * n,) or effort.shape != (n,):
            raise DimensionError(f"identifier: expected states ({2 * n},) and effort ({n},) "
                                 f"instead of {before.shape}, {after.shape}, {effort.shape}")
        if not (np.all(np.isfinite(before)) and np.all(np.isfinite(after))
                and np.all(np.isfinite(effort))):
            return                      # a non-finite measurement says nothing
        q, qd = 0.5 * (before[:n] + after[:n]), 0.5 * (before[n:] + after[n:])
        acceleration = (after[n:] - before[n:]) / self.period_s
        mass, d_mass, bias, d_bias = self.arm.terms(q, qd)
        residual = effort - mass @ acceleration - bias
        rows = np.zeros((n, 1 + 3 * n))
        rows[:, 0] = d_mass @ acceleration + d_bias
        rows[:, 1:1 + n] = np.diag(qd)
        sign = np.tanh(qd / self.arm.width)
        rows[:, 1 + n:1 + 2 * n] = np.diag(np.maximum(sign, 0.0))
        rows[:, 1 + 2 * n:] = np.diag(np.minimum(sign, 0.0))
        kept = (before[n:] * after[n:] > 0.0) & (np.abs(qd) > self.min_speed_rads)
        rows, residual = rows[kept], residual[kept]
        self._normal += rows.T @ rows
        self._right += rows.T @ residual
        self.n_equations += int(kept.sum())

    def estimate(self) -> PlantEstimate:
        return PlantEstimate.from_vector(np.linalg.solve(self._normal, self._right))


@dataclasses.dataclass(frozen=True)
class GridBangBangPlan:
    """The rest of a move on the Δt grid.

    signs: per joint, the sign (±1) of each of its arcs, in order; switch_steps: per joint,
    the times (in steps of Δt from now, len(signs) − 1 of them) its arcs change at; free:
    (free_steps, n) the efforts (fractions of τmax, in [−1, 1]) of the last steps; n_steps: N,
    the steps left. Step i < N − free_steps holds each joint's time-weighted mean sign over
    [i, i + 1) times τmax.
    """

    signs: tuple
    switch_steps: tuple
    free: np.ndarray
    n_steps: int

    @classmethod
    def from_efforts(cls, efforts_nm, effort_limits, free_steps: int) -> "GridBangBangPlan":
        """The plan of a compiled move's efforts (N, n) N·m: each joint's sign changes where
        its efforts change sign (the switch inside a step that holds a mean, else at the step's
        edge); the last ``free_steps`` steps as they are."""
        fractions = np.asarray(efforts_nm, float) / np.asarray(effort_limits, float)
        if fractions.ndim != 2 or fractions.shape[0] < 1:
            raise DimensionError(f"plan: expected efforts (N ≥ 1, n) instead of "
                                 f"{fractions.shape}")
        n_steps, n = fractions.shape
        free_steps = min(free_steps, n_steps)
        fixed = n_steps - free_steps
        signs, switches = [], []
        for j in range(n):
            arc = [1.0 if fractions[0, j] >= 0.0 else -1.0]
            times = []
            for i in range(fixed - 1):
                value = fractions[i, j]
                if abs(value) >= 0.999 and np.sign(value) == arc[-1]:
                    continue                    # a full step of the arc it is on
                # a step off the arc's full effort holds the switch to the next step's sign
                following = np.sign(fractions[i + 1, j])
                if following != 0.0 and following != arc[-1]:
                    # value = arc·φ + following·(1 − φ): φ of the step on the old sign
                    share = min(max((value - following) / (arc[-1] - following), 0.0), 1.0)
                    times.append(i + share)
                    arc.append(float(following))
            signs.append(tuple(arc))
            switches.append(tuple(times))
        return cls(tuple(signs), tuple(switches), fractions[fixed:].copy(), n_steps)

    @property
    def n_free(self) -> int:
        return self.free.shape[0]

    def efforts(self, effort_limits) -> np.ndarray:
        """(N, n) N·m."""
        limits = np.asarray(effort_limits, float)
        n = len(self.signs)
        fixed = self.n_steps - self.n_free
        out = np.zeros((self.n_steps, n))
        starts = np.arange(fixed, dtype=float)
        for j in range(n):
            edges = np.concatenate([[-np.inf],
                                    np.clip(np.sort(self.switch_steps[j]), 0.0, fixed),
                                    [np.inf]])
            for arc, sign in enumerate(self.signs[j]):
                # the part of each step [i, i + 1) inside arc's [edges[arc], edges[arc + 1])
                inside = (np.minimum(starts + 1.0, edges[arc + 1])
                          - np.maximum(starts, edges[arc]))
                out[:fixed, j] += sign * np.clip(inside, 0.0, 1.0)
        out[fixed:] = self.free
        return out * limits

    def vector(self) -> np.ndarray:
        return np.concatenate([np.asarray(t, float) for t in self.switch_steps]
                              + [self.free.ravel()])

    def bounds(self) -> tuple:
        fixed = max(self.n_steps - self.n_free, 0)
        n_switches = sum(len(t) for t in self.switch_steps)
        lower = np.concatenate([np.zeros(n_switches), -np.ones(self.free.size)])
        upper = np.concatenate([np.full(n_switches, float(fixed)), np.ones(self.free.size)])
        return lower, upper

    def with_vector(self, vector) -> "GridBangBangPlan":
        vector = np.asarray(vector, float)
        switches, k = [], 0
        for times in self.switch_steps:
            switches.append(tuple(vector[k:k + len(times)].tolist()))
            k += len(times)
        return dataclasses.replace(self, switch_steps=tuple(switches),
                                   free=np.clip(vector[k:], -1.0, 1.0).reshape(self.free.shape))

    def advanced(self) -> "GridBangBangPlan":
        """The plan one step later (its first step applied): the switches that step passed
        are gone, their arcs with them."""
        free = self.free[1:] if self.n_steps <= self.n_free else self.free
        signs, switches = [], []
        for arc, times in zip(self.signs, self.switch_steps):
            arc, times = list(arc), [t - 1.0 for t in times]
            while times and times[0] <= 0.0:
                times.pop(0)
                arc.pop(0)
            signs.append(tuple(arc))
            switches.append(tuple(times))
        return GridBangBangPlan(tuple(signs), tuple(switches), free, self.n_steps - 1)

    def resized(self, n_steps: int) -> "GridBangBangPlan":
        """The same switch times over ``n_steps`` steps (the added steps on the last arcs'
        signs, or the fixed steps cut)."""
        free = self.free[max(self.n_free - n_steps, 0):]
        return dataclasses.replace(self, free=free, n_steps=int(n_steps))


def solve_plan(arm: ParametricArm, state, plan: GridBangBangPlan, target_state,
               estimate: PlantEstimate, settings: ReplanSettings, iterations: int) -> tuple:
    """(plan, end error): Levenberg–Marquardt from ``plan`` on its switch times and free
    efforts so that, from ``state`` (2n,), it ends at ``target_state`` (2n,) on the
    estimated plant within the joints' position limits; the end error is the largest
    |error| (rad; rad/s × velocity_weight; and LIMIT_WEIGHT × the largest excursion past a
    position limit at a period's end) of the best plan seen. Every iteration integrates the
    plan and its perturbations as one batch (the fused kernels, where the arm has them: one
    compiled call; else numpy). The LM goes on to ``settings.precision``; the caller judges
    against ``settings.tolerance``."""
    if plan.n_steps < 1:
        return plan, math.inf
    if arm.kernels is not None:
        return _solve_plan_fused(arm, state, plan, target_state, estimate, settings, iterations)
    n = arm.n_joints
    limits = np.asarray(arm.model.effort_limits, float)
    scale = np.concatenate([np.ones(n), np.full(n, settings.velocity_weight)])
    target = np.asarray(target_state, float)
    lower, upper = plan.bounds()
    q_low, q_high = (np.asarray(v, float) for v in arm.model.position_limits_rad)
    vector = plan.vector()
    damping, accepted, best = 1e-2, None, (plan, math.inf)
    for iteration in range(iterations + 1):
        delta = np.where(vector + 1e-3 > upper, -1e-3, 1e-3)   # inward at a bound
        trials = [vector] + list(vector + np.diag(delta))
        efforts = np.stack([plan.with_vector(v).efforts(limits) for v in trials])
        states = np.broadcast_to(np.asarray(state, float), (len(trials), 2 * n)).copy()
        excursion = np.zeros(len(trials))
        for k in range(plan.n_steps):
            states = arm.period(states, efforts[:, k], estimate, settings)
            excursion = np.maximum(excursion, np.max(np.maximum(
                states[:, :n] - q_high, q_low - states[:, :n]), axis=1))
        errors = np.column_stack([(states - target) * scale, LIMIT_WEIGHT * excursion])
        cost = float(errors[0] @ errors[0])
        if accepted is not None and not cost < accepted[2]:
            damping *= 10.0                     # rejected: back, with more damping
            base, jacobian = accepted[0], accepted[1]
        else:
            damping = max(damping / 3.0, 1e-6)
            base = vector
            jacobian = ((errors[1:] - errors[0]) / delta[:, None]).T
            accepted = (vector, jacobian, cost, errors[0])
            worst = float(np.max(np.abs(errors[0])))
            if worst < best[1]:
                best = (plan.with_vector(vector), worst)
        if best[1] <= settings.precision or iteration == iterations:
            break
        residual = accepted[3]
        step = np.linalg.solve(jacobian.T @ jacobian + damping * np.eye(vector.size),
                               -jacobian.T @ residual)
        vector = np.clip(base + step, lower, upper)
    return best


def _solve_plan_fused(arm, state, plan, target_state, estimate, settings, iterations) -> tuple:
    """:func:`solve_plan` as one call of the fused kernel."""
    n = arm.n_joints
    lower, upper = plan.bounds()
    n_arcs = np.array([len(arc) for arc in plan.signs], np.int64)
    signs = np.zeros((n, int(n_arcs.max())))
    for j, arc in enumerate(plan.signs):
        signs[j, :len(arc)] = arc
    vector = plan.vector()
    best = np.empty_like(vector)
    worst = arm.kernels.solve_plan(
        np.asarray(state, float), np.asarray(target_state, float),
        np.concatenate([np.ones(n), np.full(n, settings.velocity_weight)]), vector, lower,
        upper, signs, n_arcs, plan.n_steps - plan.n_free, plan.n_free,
        np.asarray(arm.model.effort_limits, float), settings.substeps,
        settings.planning_step_s, estimate.vector(), arm.width,
        *(np.asarray(v, float) for v in arm.model.position_limits_rad), settings.precision,
        iterations, best)
    return (plan.with_vector(best) if math.isfinite(worst) else plan), worst


class ReplannedMove:
    """A move re-planned every period on the identified plant, then a computed-torque hold
    (one task; the :class:`~cell_controller.offline.closed_loop.Controller` protocol).

    ``move_efforts`` (N, n) N·m: the compiled move from the task's start (its signs and switch
    times are the first plan). Each period applies the plan's first step. With
    ``latency_periods`` 0 the plan is first re-solved (:func:`solve_plan`) from the measured
    state; with 1 the rest is re-solved from the state predicted for the next period under
    the step applied, and applied then: one step shorter where that still meets the target,
    else with 0 … ``max_extra_steps`` more steps, the first that meets it (else the best).
    Every re-plan first adds the last period to the identification. Once no step is left,
    τ = M̂ (ω² e + 2ζω ė) + ĥ on the estimate the last re-plan had (the hold identifies no
    more: it is a few periods long, and its cost stays a decision's). Efforts never exceed
    ±τmax; a non-finite state, from which nothing can be planned, gets a zero effort for
    that period and the plan waits.

    ``worker`` (a :class:`concurrent.futures.Executor` of one thread, latency 1 only): the
    re-plans run on it, beside the loop, one period ahead: a period's decision is then the
    plan's first step, and the next period takes the plan made meanwhile. ``wait_s``: how
    long a decision waits for that plan; None (default) for as long as it takes, which keeps
    a run deterministic (lockstep, benchmarks); past a deadline the plan already held goes
    on a step and the late one is taken up when done (:attr:`late_plans` counts them). The
    fused kernels release the GIL, so on a second core a re-plan runs beside the loop.
    ``arm``: a :class:`ParametricArm` of ``model`` to share between moves (built here if
    None).
    """

    has_handoff = False

    def __init__(self, model, move_efforts, settings: ReplanSettings = ReplanSettings(), *,
                 arm: "ParametricArm | None" = None, worker=None, wait_s: float | None = None):
        if worker is not None and settings.latency_periods != 1:
            raise ConfigError(f"re-planning: a worker needs latency_periods 1 instead of "
                              f"{settings.latency_periods}")
        self.settings = settings
        self.arm = arm or ParametricArm(model, settings.coulomb_smoothing_rads)
        self.limits = np.asarray(self.arm.model.effort_limits, float)
        self.identifier = PlantIdentifier(self.arm, settings.period_s)
        self.plan = GridBangBangPlan.from_efforts(move_efforts, self.limits, settings.free_steps)
        self.estimate = PlantEstimate.none(self.arm.n_joints)
        self.converged = False
        self.worker, self.wait_s = worker, wait_s
        #: Decisions that went on without the plan made for them (``wait_s`` passed), and
        #: the CPU time (ns) of each re-plan on the thread it ran on (its cost, whatever else
        #: ran beside it).
        self.late_plans = 0
        self.replan_cpu_ns = []
        self._last = None                      # (state, effort) of the last period
        self._job = None                       # (future, the period its plan starts at)
        self._period = 0                       # decisions so far

    def reset(self, target_state) -> None:
        self.target = np.asarray(target_state, float)

    @property
    def plan_done(self) -> bool:
        """No step of the plan is left (and none is being made): the hold is on."""
        return self.plan.n_steps < 1 and self._job is None

    def effort(self, t_s, state) -> np.ndarray:
        state = np.asarray(state, float)
        self._collect()
        last, finite = self._last, bool(np.all(np.isfinite(state)))
        if not finite:
            effort = np.zeros_like(self.limits)
        elif self.plan.n_steps < 1:
            effort = self._hold(state)
        elif self.settings.latency_periods == 0:
            self.plan, self.estimate = self._replan(last, state, None, self.plan)
            effort = self.plan.efforts(self.limits)[0]
            self.plan = self.plan.advanced()
        else:
            # One period of latency: this period applies the step planned last period for
            # it, and the plan for the next one starts from the state predicted under it.
            effort = self.plan.efforts(self.limits)[0]    # within ±τmax by construction
            rest = self.plan.advanced()
            self.plan = rest                   # what goes on should the re-plan be late
            if rest.n_steps < 1 or self._job is not None:
                # Nothing left to plan (the hold identifies no more), or one re-plan at a
                # time: a late one is still being made.
                pass
            elif self.worker is None:
                self.plan, self.estimate = self._replan(last, state, effort, rest)
            else:
                self._job = (self.worker.submit(self._replan, last, state, effort, rest),
                             self._period + 1)
        self._period += 1
        effort = np.clip(effort, -self.limits, self.limits)
        self._last = (state, effort) if finite else None
        return effort

    def _collect(self) -> None:
        """Take up the plan the worker made for this period (waiting ``wait_s``), advanced
        by the periods it was late."""
        if self._job is None:
            return
        future, starts_at = self._job
        try:
            plan, estimate = future.result(timeout=self.wait_s)
        except TimeoutError:
            self.late_plans += 1
            return
        self._job = None
        for _ in range(self._period - starts_at):
            plan = plan.advanced()
        self.plan, self.estimate = plan, estimate

    def _replan(self, last, state, effort, plan) -> tuple:
        """(plan, estimate): the last period identified, then ``plan`` re-solved from
        ``state`` (latency 0, ``effort`` None) or from the state predicted under ``effort``
        one period on."""
        started = time.thread_time_ns()
        if last is not None:
            self.identifier.add(last[0], state, last[1])
        estimate = self.identifier.estimate()
        if plan.n_steps >= 1:
            if effort is not None:
                state = self.arm.period(state[None], effort[None], estimate, self.settings)[0]
            plan = self._search(state, plan, estimate)
        self.replan_cpu_ns.append(time.thread_time_ns() - started)
        return plan, estimate

    def _search(self, state, plan, estimate) -> GridBangBangPlan:
        """The plan from ``state`` on ``estimate``, warm-started at ``plan``: one step
        shorter where that still meets the target after the last period's plan did, else
        the fewest steps up to ``max_extra_steps`` more that meet it (else the best)."""
        settings, best = self.settings, None
        if self.converged:
            # The last few steps are where the end error is settled, and their rollouts the
            # cheapest: they get the cold iterations, towards the precision.
            iterations = (settings.warm_iterations if plan.n_steps > 2 * settings.free_steps
                          else settings.cold_iterations)
            warm = solve_plan(self.arm, state, plan, self.target, estimate, settings,
                              iterations)
            if warm[1] <= settings.tolerance:
                best = warm
                if warm[0].n_steps > 1:
                    shorter = solve_plan(self.arm, state, warm[0].resized(warm[0].n_steps - 1),
                                         self.target, estimate, settings,
                                         settings.warm_iterations + 2)
                    if shorter[1] <= settings.tolerance:
                        best = shorter
        self.converged = best is not None
        if best is None:
            worse = 0
            for extra in range(settings.max_extra_steps + 1):
                trial = solve_plan(self.arm, state, plan.resized(plan.n_steps + extra),
                                   self.target, estimate, settings, settings.cold_iterations)
                worse = worse + 1 if best is not None and trial[1] >= best[1] else 0
                if best is None or trial[1] < best[1]:
                    best = trial
                if trial[1] <= settings.tolerance:
                    self.converged = True
                    break
                if worse >= 2:
                    break       # two more steps ended further off each: more will not do
        if best[1] > settings.tolerance:
            _log.debug("re-plan: %d steps end %.2e from the target", best[0].n_steps, best[1])
        return best[0]

    def _hold(self, state) -> np.ndarray:
        n, omega = self.arm.n_joints, self.settings.hold_omega_rads
        error = self.target - state
        acceleration = (omega ** 2 * error[:n]
                        + 2.0 * self.settings.hold_damping_ratio * omega * error[n:])
        return self.arm.inverse(state, acceleration, self.estimate)


__all__ = ["GridBangBangPlan", "MoveReplanning", "ParametricArm", "PlantEstimate",
           "PlantIdentifier", "ReplanSettings", "ReplannedMove", "solve_plan"]
