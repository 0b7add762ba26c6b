"""A compiled move re-planned every period for the plant as identified online (no rclpy).

Under a plant the model leaves things out of (the PUMA with an unmodelled 2 kg payload and
its published friction) the compiled moves, planned for the model, run late: tracked, the arm
lags them, and fine motion finishes from behind (issue 16: 1.39 × T* where the plant's own
optimum is 1.06–1.16). This module keeps the move's structure and re-times it for the plant
as it is measured:

- :class:`PlantIdentifier`: per period, from the measured states and the effort held, the
  least-squares estimate (with a Gaussian prior at the model) of the unmodelled payload mass
  and each joint's viscous and Coulomb friction. The model is linear in all of them (the
  payload is a point mass at the model's ``payload_com_m``), so one period gives one linear
  equation per joint: τ − τ_model(q̄, q̄̇, Δq̇/Δt) = Y θ.
- :class:`GridBangBangPlan`: the rest of a move on the Δt grid, as each joint's effort signs
  (the compiled move's, read off its efforts), its switch times (continuous: the step a switch
  falls in holds the time-weighted mean), and the last ``free_steps`` steps' efforts free.
- :func:`solve_plan`: Levenberg–Marquardt on the switch times and the free efforts, so that
  the plan ends at the target on the estimated plant, the end-state error by forward
  differences over one batched rollout of every perturbed plan.
- :class:`ReplannedMove`: a controller (the :class:`~cell_controller.offline.closed_loop`
  protocol) that identifies, re-plans from the measured state every period for the fewest
  steps it can still meet, applies the plan's first step, and holds the target by computed
  torque on the estimate once the plan has run out.

It is not yet an online law: each period's re-plan is a search of tens of batched rollouts
(numba closed form, numpy around it: tens of ms to seconds a period on the PUMA, where the
period is 10 ms). By default a plan is made one period ahead, from the state predicted under
the effort being applied, and applied in the next period, as a worker beside the loop would
hand it over; the controller waits for it in the benchmark's loop. The benchmark runs it
beside the cells (``benchmark --only puma --puma-peers replanned_moves``) to measure what
the route gives; in the nodes it needs a rollout compiled whole and a worker thread
(docs/puma560.md, "Re-planned every period on the identified plant").
"""

from __future__ import annotations

import dataclasses
import logging
import math
import typing

import numpy as np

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
    velocity_weight); warm_iterations / cold_iterations: LM iterations per attempt when the
    last period's plan converged / when it did not (then also with 1 … max_extra_steps more
    steps); coulomb_smoothing_rads (rad/s): the planner's and the identifier's Coulomb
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
    velocity_weight: float = 0.1
    warm_iterations: int = 3
    cold_iterations: int = 12
    max_extra_steps: int = 8
    coulomb_smoothing_rads: float = 0.05
    hold_omega_rads: float = 10.0
    hold_damping_ratio: float = 2.5
    latency_periods: int = 1

    def __post_init__(self):
        for name in ("period_s", "planning_step_s", "tolerance", "velocity_weight",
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
class PlantEstimate:
    """What the model leaves out: ``payload_kg`` (kg) at the model's payload point, and per
    joint ``viscous_nms`` (n,) N·m·s/rad and ``coulomb_nm`` (n,) N·m (symmetric, smoothed)."""

    payload_kg: float
    viscous_nms: tuple
    coulomb_nm: tuple

    @classmethod
    def none(cls, n_joints: int) -> "PlantEstimate":
        """Nothing left out: the model itself."""
        return cls(0.0, (0.0,) * n_joints, (0.0,) * n_joints)

    @classmethod
    def from_vector(cls, theta) -> "PlantEstimate":
        """From θ (1 + 2n,): [payload, viscous…, Coulomb…]."""
        theta = np.asarray(theta, float)
        n = (theta.size - 1) // 2
        return cls(float(theta[0]), tuple(theta[1:1 + n].tolist()),
                   tuple(theta[1 + n:].tolist()))


class ParametricArm:
    """The model plus a :class:`PlantEstimate`, batched: M = M₀ + m ΔM, h = h₀ + m Δh +
    b q̇ + c tanh(q̇ / w), where ΔM, Δh are the model's terms with 1 kg more at its payload
    point less its own (exact: a point mass enters M and h linearly). ``model`` is a
    :class:`cell_tables.serial_arm.SerialArm` without friction of its own."""

    def __init__(self, model, coulomb_smoothing_rads: float):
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

    def terms(self, q, qd):
        """(M₀, ΔM, h₀, Δh) at (q, q̇) (..., n)."""
        mass, bias = self.model.mass_matrix(q), self.model.bias_effort(q, qd)
        return (mass, self.unit.mass_matrix(q) - mass, bias,
                self.unit.bias_effort(q, qd) - bias)

    def friction(self, qd, estimate: PlantEstimate):
        return (np.asarray(estimate.viscous_nms) * qd
                + np.asarray(estimate.coulomb_nm) * np.tanh(qd / self.width))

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
                              np.full(n, prior_std[2])])
        self._normal = np.diag((equation_std_nm / std) ** 2)
        self._right = np.zeros(1 + 2 * n)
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
        rows = np.zeros((n, 1 + 2 * n))
        rows[:, 0] = d_mass @ acceleration + d_bias
        rows[:, 1:1 + n] = np.diag(qd)
        rows[:, 1 + n:] = np.diag(np.tanh(qd / self.arm.width))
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
    estimated plant; the end error is the largest |error| (rad; rad/s × velocity_weight) of
    the best plan seen. Every iteration integrates the plan and its perturbations as one
    batch."""
    if plan.n_steps < 1:
        return plan, math.inf
    n = arm.n_joints
    limits = np.asarray(arm.model.effort_limits, float)
    scale = np.concatenate([np.ones(n), np.full(n, settings.velocity_weight)])
    target = np.asarray(target_state, float)
    lower, upper = plan.bounds()
    vector = plan.vector()
    damping, accepted, best = 1e-2, None, (plan, math.inf)
    for iteration in range(iterations + 1):
        delta = np.where(vector + 1e-3 > upper, -1e-3, 1e-3)   # inward at a bound
        trials = [vector] + list(vector + np.diag(delta))
        efforts = np.stack([plan.with_vector(v).efforts(limits) for v in trials])
        states = np.broadcast_to(np.asarray(state, float), (len(trials), 2 * n)).copy()
        for k in range(plan.n_steps):
            states = arm.period(states, efforts[:, k], estimate, settings)
        errors = (states - target) * scale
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
        if best[1] <= settings.tolerance or iteration == iterations:
            break
        residual = accepted[3]
        step = np.linalg.solve(jacobian.T @ jacobian + damping * np.eye(vector.size),
                               -jacobian.T @ residual)
        vector = np.clip(base + step, lower, upper)
    return best


class ReplannedMove:
    """A move re-planned every period on the identified plant, then a computed-torque hold
    (one task; the :class:`~cell_controller.offline.closed_loop.Controller` protocol).

    ``move_efforts`` (N, n) N·m: the compiled move from the task's start (its signs and switch
    times are the first plan). Each period: the last period joins the identification; the
    plan is re-solved on the estimate (:func:`solve_plan`) from the measured state and its
    first step applied (``latency_periods`` 0), or its first step is applied and the rest
    re-solved from the state predicted for the next period (1): one step shorter where that
    still meets the target, else with 0 … ``max_extra_steps`` more steps, the first that
    meets it (else the best). Once no step is left, τ = M̂ (ω² e + 2ω ė) + ĥ on the
    estimate (Kp = ω², Kd = 2ζω). Efforts never exceed ±τmax; a non-finite state, from which nothing can be
    planned, gets a zero effort for that period.
    """

    has_handoff = False

    def __init__(self, model, move_efforts, settings: ReplanSettings = ReplanSettings()):
        self.settings = settings
        self.arm = ParametricArm(model, settings.coulomb_smoothing_rads)
        self.limits = np.asarray(model.effort_limits, float)
        self.identifier = PlantIdentifier(self.arm, settings.period_s)
        self.plan = GridBangBangPlan.from_efforts(move_efforts, self.limits, settings.free_steps)
        self.converged = False
        self._last = None                      # (state, effort) of the last period

    def reset(self, target_state) -> None:
        self.target = np.asarray(target_state, float)

    def effort(self, t_s, state) -> np.ndarray:
        state = np.asarray(state, float)
        if self._last is not None:
            self.identifier.add(self._last[0], state, self._last[1])
        if not np.all(np.isfinite(state)):
            effort = np.zeros_like(self.limits)
        elif self.plan.n_steps < 1:
            effort = self._hold(state)
        else:
            effort = self._replanned(state)
        effort = np.clip(effort, -self.limits, self.limits)
        self._last = (state, effort)
        return effort

    def _replanned(self, state) -> np.ndarray:
        estimate = self.identifier.estimate()
        if self.settings.latency_periods == 0:
            best = self._search(state, self.plan, estimate)
            self.plan = best.advanced()
            return best.efforts(self.limits)[0]
        # One period of latency: this period applies the step planned last period for it,
        # and the plan for the next one starts from the state predicted under it.
        effort = self.plan.efforts(self.limits)[0]        # within ±τmax by construction
        rest = self.plan.advanced()
        if rest.n_steps >= 1:
            predicted = self.arm.period(state[None], effort[None], estimate, self.settings)[0]
            rest = self._search(predicted, rest, estimate)
        self.plan = rest
        return effort

    def _search(self, state, plan, estimate) -> GridBangBangPlan:
        """The plan from ``state`` on ``estimate``, warm-started at ``plan``: one step
        shorter where that still meets the target after the last period's plan did, else
        the fewest steps up to ``max_extra_steps`` more that meet it (else the best)."""
        settings, best = self.settings, None
        if self.converged:
            warm = solve_plan(self.arm, state, plan, self.target, estimate, settings,
                              settings.warm_iterations)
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
            for extra in range(settings.max_extra_steps + 1):
                trial = solve_plan(self.arm, state, plan.resized(plan.n_steps + extra),
                                   self.target, estimate, settings, settings.cold_iterations)
                if best is None or trial[1] < best[1]:
                    best = trial
                if trial[1] <= settings.tolerance:
                    self.converged = True
                    break
        if best[1] > settings.tolerance:
            _log.debug("re-plan: %d steps end %.2e from the target", best[0].n_steps, best[1])
        return best[0]

    def _hold(self, state) -> np.ndarray:
        n, omega = self.arm.n_joints, self.settings.hold_omega_rads
        error = self.target - state
        acceleration = (omega ** 2 * error[:n]
                        + 2.0 * self.settings.hold_damping_ratio * omega * error[n:])
        return self.arm.inverse(state, acceleration, self.identifier.estimate())


__all__ = ["GridBangBangPlan", "ParametricArm", "PlantEstimate", "PlantIdentifier",
           "ReplanSettings", "ReplannedMove", "solve_plan"]
