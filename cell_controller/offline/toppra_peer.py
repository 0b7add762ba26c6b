"""The path-constrained peer (no ROS): a straight joint-space line timed by TOPP-RA, tracked.

What a ROS/MoveIt user would run on the PUMA 560 instead of the cells: the straight line in
joint space from the start rest configuration to the target one, time-parameterised by
TOPP-RA (``toppra``, :class:`toppra.constraint.JointTorqueConstraint` on the model's inverse
dynamics, the limits scaled by 1 − ``torque_margin``, interpolation discretisation), then
tracked by saturated computed torque with the trajectory's feed-forward,

    τ = sat(M(q)(q̈_d + Kp (q_d − q) + Kd (q̇_d − q̇)) + h(q, q̇)),   Kp = ω², Kd = 2ω,

through ``model.inverse_dynamics``; after the trajectory ends the same law holds the target
(q̈_d = 0, q̇_d = 0, i.e. :class:`cell_controller.core.computed_torque.ComputedTorqueController`,
which has no feed-forward input, hence the law here). The effort is held for a controller
period, so q̈_d is the plan's mean acceleration over that hold, (q̇_d(t + Δ) − q̇_d(t)) / Δ:
sampled at t instead (``hold_s=0``), a switch of the plan inside a period is missed until
the next call, and with the limits nearly used up the feedback cannot catch up (settled/T*
median 1.63 instead of 1.05 on plant = model without margin, ω = 30 rad/s, shipped set).

toppra's torque constraint takes the rigid-body part of the inverse dynamics (see
:func:`_line_friction` for friction); the feedback uses the model's full inverse dynamics.

- :func:`plan_straight_line` → :class:`LineTrajectory` (q_d, q̇_d, q̈_d at any time);
- :class:`ToppraLinePeer`: one task's :class:`~cell_controller.offline.closed_loop.Controller`
  for :func:`~cell_controller.offline.closed_loop.run_tasks`; it plans once per move, at its
  first ``effort`` after ``reset``, and keeps the wall time of that plan in ``plan_time_s``;
- :func:`factory`: the zero-argument callable :func:`run_tasks` wants.

The defaults were chosen by measurement on the shipped task set (``config/puma560_tasks.yaml``,
10 ms hold, RK4 at 1 ms, 2 s window, settle box 0.03 rad / 0.05 rad/s):
:data:`DEFAULT_TORQUE_MARGIN` is the margin with the best median settled time on the mismatch
plant (2 kg payload and the published friction, unmodelled) among those that still settle
every move on plant = model, with ω from the same sweep (margins 0–0.3, ω 20–40 rad/s):
margin 0.3 with ω = 40 rad/s, mismatch settled/T* median 1.54 (0.2: 1.56; 0.1: 1.72;
0 at ω = 30: 1.76), plant = model 1.28 (margin 0: 1.05). Every margin tried settles 12/12
on plant = model. A user would tune both for their own arm.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time

import numpy as np

from cell_tables.errors import CellMappingError, ConfigError, DimensionError, readonly

_log = logging.getLogger(__name__)

#: Fraction of the torque limits kept back from the planner for the feedback (dimensionless).
DEFAULT_TORQUE_MARGIN = 0.3
#: Tracking bandwidth ω (rad/s): Kp = ω² (1/s²), Kd = 2ω (1/s), critically damped.
DEFAULT_OMEGA_RADS = 40.0
#: Grid points of the TOPP-RA discretisation (400 intervals, as the reference numbers).
DEFAULT_GRID_POINTS = 401
#: How long each effort is held, s: the harness's controller period (10 ms zero-order hold).
DEFAULT_HOLD_S = 0.01
#: Joint travel (rad) below which a move is "already there": no path to parameterise.
_ZERO_MOVE_RAD = 1e-9


class PlanningError(CellMappingError, RuntimeError):
    """TOPP-RA found no parameterisation of the line (the message gives its return code)."""


@dataclasses.dataclass(frozen=True, eq=False)
class LineTrajectory:
    """A rest-to-rest trajectory along the straight joint-space line q(s) = q₀ + s (q₁ − q₀).

    The path parameter s ∈ [0, 1] (dimensionless) follows TOPP-RA's grid with a constant s̈
    on each grid interval (toppra's ``ParametrizeConstAccel``), so the torque constraint,
    imposed at both ends of every interval, holds at the grid points exactly.

    Attributes
    ----------
    start_q, target_q : ndarray, shape (n,)
        Start and target positions, rad.
    path_s : ndarray, shape (N + 1,)
        Grid of the path parameter, 0 … 1.
    path_velocity : ndarray, shape (N + 1,)
        ṡ at the grid points, 1/s (0 at both ends: rest to rest).
    path_acceleration : ndarray, shape (N,)
        s̈ on each grid interval, 1/s².
    times_s : ndarray, shape (N + 1,)
        Time of each grid point, s (``times_s[-1]`` is the duration).
    torque_margin : float
        The limits were scaled by 1 − ``torque_margin`` (dimensionless).
    plan_time_s : float
        Wall time TOPP-RA took (constraint evaluation and the two passes), s.
    """

    start_q: np.ndarray
    target_q: np.ndarray
    path_s: np.ndarray
    path_velocity: np.ndarray
    path_acceleration: np.ndarray
    times_s: np.ndarray
    torque_margin: float
    plan_time_s: float

    def __post_init__(self):
        for name in ("start_q", "target_q", "path_s", "path_velocity", "path_acceleration",
                     "times_s"):
            object.__setattr__(self, name, readonly(getattr(self, name), np.float64))

    @property
    def duration_s(self) -> float:
        """Duration of the move, s."""
        return float(self.times_s[-1])

    def evaluate(self, t_s):
        """Desired (q_d, q̇_d, q̈_d) at time(s) ``t_s``.

        Parameters
        ----------
        t_s : float or array_like, shape (...)
            Time since the start of the move, s. Before 0 it is the start at rest, after
            :attr:`duration_s` the target at rest.

        Returns
        -------
        q, qd, qdd : ndarray, shape (..., n)
            rad, rad/s, rad/s².
        """
        t = np.asarray(t_s, dtype=float)
        if not np.all(np.isfinite(t)):
            raise ConfigError(f"t_s: expected finite times, got {t_s!r}")
        n_intervals = self.path_acceleration.shape[0]
        # The interval each time falls in; times outside [0, T] are pinned below.
        index = np.clip(np.searchsorted(self.times_s, t, side="right") - 1, 0,
                        n_intervals - 1)
        dt = t - self.times_s[index]
        u = self.path_acceleration[index]
        sd = self.path_velocity[index] + u * dt
        s = self.path_s[index] + self.path_velocity[index] * dt + 0.5 * u * dt ** 2
        # At t = 0 the move is at rest but already accelerating (the first interval's s̈):
        # the first held effort must carry it.
        before, after = t < 0.0, t >= self.duration_s
        s = np.where(before, 0.0, np.where(after, 1.0, np.clip(s, 0.0, 1.0)))
        moving = ~(before | after)
        sd = np.where(moving, np.maximum(sd, 0.0), 0.0)
        u = np.where(moving, u, 0.0)
        direction = self.target_q - self.start_q
        q = self.start_q + s[..., None] * direction
        return q, sd[..., None] * direction, u[..., None] * direction

    def state(self, t_s) -> np.ndarray:
        """Desired state [q_d (rad), q̇_d (rad/s)], shape (..., 2n), at ``t_s`` (s)."""
        q, qd, _ = self.evaluate(t_s)
        return np.concatenate([q, qd], axis=-1)


def _positions(name, values, n):
    array = np.asarray(values, dtype=float).reshape(-1) if np.ndim(values) else None
    if array is None or array.shape != (n,):
        raise DimensionError(f"{name}: expected {n} joint positions (rad) instead of "
                             f"{np.shape(values)}")
    if not np.all(np.isfinite(array)):
        raise ConfigError(f"{name}: expected finite positions (rad), got {array.tolist()}")
    return array


def _check_margin(torque_margin):
    margin = float(torque_margin)
    if not (math.isfinite(margin) and 0.0 <= margin < 1.0):
        raise ConfigError(f"torque_margin: expected a fraction in [0, 1), got {torque_margin!r}")
    return margin


def _batched_torque_constraint():
    """:class:`toppra.constraint.JointTorqueConstraint` with the inverse dynamics evaluated
    on the whole grid in one call (the project's models are batched over leading axes).

    The parent calls ``inv_dyn`` three times per grid point from Python, which is most of
    the planning time (≈ 0.25 ms a call on the PUMA's closed form); the coefficients are the
    same (``test/test_toppra_peer.py`` checks them against the parent's).
    """
    import toppra.constraint
    from toppra.constraint import DiscretizationType
    from toppra.constraint.linear_constraint import canlinear_colloc_to_interpolate

    class BatchedJointTorqueConstraint(toppra.constraint.JointTorqueConstraint):
        def compute_constraint_params(self, path, gridpoints):
            if path.dof != self.get_dof():
                raise ValueError(f"Wrong dimension: constraint dof ({self.get_dof()}) not "
                                 f"equal to path dof ({path.dof})")
            dof = path.dof
            p, ps, pss = path.eval(gridpoints), path.evald(gridpoints), path.evaldd(gridpoints)
            zeros = np.zeros_like(p)
            c = np.asarray(self.inv_dyn(p, zeros, zeros), float)
            a = np.asarray(self.inv_dyn(p, zeros, ps), float) - c
            b = np.asarray(self.inv_dyn(p, ps, pss), float) - c
            c = c + self.fs_coef * np.sign(ps)
            F = np.concatenate([np.eye(dof), -np.eye(dof)])
            g = np.concatenate([self.tau_lim[:, 1], -self.tau_lim[:, 0]])
            if self.discretization_type == DiscretizationType.Collocation:
                return a, b, c, F, g, None, None
            return canlinear_colloc_to_interpolate(a, b, c, F, g, None, None, gridpoints,
                                                   identical=True)

    return BatchedJointTorqueConstraint


def _line_friction(model, direction):
    """Coulomb friction (N·m) per joint along the line, for toppra's ``fs_coef``.

    toppra writes the torque as a(s) s̈ + b(s) ṡ² + c(s) and takes b from
    ``inv_dyn(q, p', p'')`` − c, so anything in the inverse dynamics that is not quadratic
    in q̇ would land in the wrong term. The planner's ``inv_dyn`` is therefore the rigid body
    alone. Coulomb friction is constant along a straight line (q̇ keeps the sign of the
    displacement), which is exactly toppra's ``fs_coef · sign(p')``; viscous friction is
    linear in ṡ, which that form cannot hold, so a model with it is refused.
    """
    viscous = np.asarray(getattr(model, "viscous_friction_nms", np.zeros(direction.size)))
    if np.any(viscous != 0.0):
        raise ConfigError(f"plan_straight_line: toppra's torque constraint cannot hold viscous "
                          f"friction (linear in the path speed); expected a model with "
                          f"viscous_friction_nms 0, got {viscous.tolist()} (plan on the "
                          f"frictionless model and let the feedback absorb it)")
    positive = np.asarray(getattr(model, "coulomb_friction_pos_nm", np.zeros(direction.size)))
    negative = np.asarray(getattr(model, "coulomb_friction_neg_nm", np.zeros(direction.size)))
    return np.where(direction > 0.0, positive, negative)


def plan_straight_line(model, start_q, target_q, *, torque_margin=DEFAULT_TORQUE_MARGIN,
                       grid_points=DEFAULT_GRID_POINTS) -> LineTrajectory:
    """Time-optimal rest-to-rest timing of the straight line from ``start_q`` to ``target_q``.

    Parameters
    ----------
    model : cell_tables.models.Model
        Needs ``inverse_dynamics(q, qd, qdd)``, ``effort_limits`` and ``n_joints`` (e.g.
        :class:`cell_tables.serial_arm.SerialArm`); friction as :func:`_line_friction` allows.
        Its ``velocity_limits`` (rad/s, where finite) bound the line's joint speeds
        (:class:`toppra.constraint.JointVelocityConstraint`).
    start_q, target_q : array_like, shape (n,)
        Rest positions, rad.
    torque_margin : float, optional
        The planner may use (1 − ``torque_margin``) · τmax; the rest is left to the feedback
        (dimensionless, in [0, 1)).
    grid_points : int, optional
        Points of TOPP-RA's grid on s ∈ [0, 1] (at least 3; uniform).

    Returns
    -------
    LineTrajectory
        Duration 0 (the target at rest throughout) when the two positions coincide.

    Raises
    ------
    ConfigError, DimensionError
        Bad input (non-finite or wrongly sized positions, margin outside [0, 1), too few grid
        points, a model without inverse dynamics or with viscous friction).
    PlanningError
        TOPP-RA found no parameterisation.
    """
    import toppra
    import toppra.algorithm
    import toppra.constraint

    if not callable(getattr(model, "inverse_dynamics", None)):
        raise ConfigError(f"plan_straight_line needs a model with inverse_dynamics; "
                          f"{type(model).__name__} has none")
    n = int(model.n_joints)
    start = _positions("start_q", start_q, n)
    target = _positions("target_q", target_q, n)
    margin = _check_margin(torque_margin)
    if isinstance(grid_points, bool) or not isinstance(grid_points, (int, np.integer)) \
            or grid_points < 3:
        raise ConfigError(f"grid_points: expected an integer ≥ 3, got {grid_points!r}")
    direction = target - start
    if np.max(np.abs(direction)) < _ZERO_MOVE_RAD:
        return LineTrajectory(start, target, [0.0, 1.0], [0.0, 0.0], [0.0], [0.0, 0.0],
                              margin, 0.0)
    fs_coef = _line_friction(model, direction)
    has_friction = callable(getattr(model, "friction_effort", None))

    def rigid_inverse_dynamics(q, qd, qdd):
        tau = np.asarray(model.inverse_dynamics(q, qd, qdd), float)
        return tau - model.friction_effort(qd) if has_friction else tau

    limit = (1.0 - margin) * np.asarray(model.effort_limits, float)
    started = time.perf_counter()
    path = toppra.SplineInterpolator([0.0, 1.0], np.stack([start, target]))
    constraint = _batched_torque_constraint()(
        rigid_inverse_dynamics, np.stack([-limit, limit], axis=1), fs_coef,
        discretization_scheme=toppra.constraint.DiscretizationType.Interpolation)
    constraints = [constraint]
    speed = np.broadcast_to(np.asarray(getattr(model, "velocity_limits", np.inf), float), (n,))
    if np.isfinite(speed).any():
        # The model's velocity limits, as the cells and the OCP honour them (infinite
        # entries are left out of toppra's bounds: a joint without a limit is unbounded).
        bound = np.where(np.isfinite(speed), speed, 1e9)
        constraints.append(toppra.constraint.JointVelocityConstraint(
            np.stack([-bound, bound], axis=1)))
    grid = np.linspace(0.0, 1.0, int(grid_points))
    algorithm = toppra.algorithm.TOPPRA(constraints, path, gridpoints=grid,
                                        solver_wrapper="seidel")
    sdd, sd, _ = algorithm.compute_parameterization(0.0, 0.0)
    plan_time = time.perf_counter() - started
    code = algorithm.problem_data.return_code
    if sd is None or sdd is None or code != toppra.algorithm.ParameterizationReturnCode.Ok \
            or not np.all(np.isfinite(sd)):
        raise PlanningError(f"TOPP-RA found no parameterisation of the line {start.tolist()} → "
                            f"{target.tolist()} rad (torque margin {margin}, {grid_points} "
                            f"grid points): return code {code}")
    sd = np.maximum(np.asarray(sd, float), 0.0)
    sd[0] = sd[-1] = 0.0          # rest to rest; TOPP-RA leaves ~1e-9 there
    ds = np.diff(grid)
    if np.any(sd[:-1] + sd[1:] <= 0.0):
        raise PlanningError(f"TOPP-RA stopped on the line {start.tolist()} → {target.tolist()} "
                            f"rad (zero path speed inside; torque margin {margin})")
    # Constant s̈ per interval, as toppra's ParametrizeConstAccel: exact at the grid points.
    accel = 0.5 * (sd[1:] ** 2 - sd[:-1] ** 2) / ds
    times = np.concatenate([[0.0], np.cumsum(2.0 * ds / (sd[:-1] + sd[1:]))])
    _log.debug("TOPP-RA: %s → %s rad in %.4f s (margin %.3g), planned in %.1f ms",
               start.tolist(), target.tolist(), times[-1], margin, plan_time * 1e3)
    return LineTrajectory(start, target, grid, sd, accel, times, margin, plan_time)


class ToppraLinePeer:
    """One task's controller: plan the line at the first ``effort``, then track it.

    Implements :class:`cell_controller.offline.closed_loop.Controller` (no handoff). The move
    is planned from the measured q of the first state after :meth:`reset` (the move starts at
    rest) to the target q; time in the trajectory counts from that first call.

    Parameters
    ----------
    model : cell_tables.models.Model
        The controller's model (planning and feedback), with ``inverse_dynamics``. Its
        viscous friction, which toppra's torque form cannot hold (:func:`_line_friction`), is
        left out of the plan only, as a user would: the margin and the feedback (on the whole
        model) take it up.
    torque_margin : float, optional
        See :func:`plan_straight_line`.
    omega : float, optional
        Tracking bandwidth ω, rad/s (> 0): Kp = ω² (1/s²), Kd = 2ω (1/s).
    grid_points : int, optional
        See :func:`plan_straight_line`.
    hold_s : float, optional
        How long each effort is held (the controller period), s; q̈_d is averaged over it.
        0: q̈_d sampled at the call time.

    Attributes
    ----------
    trajectory : LineTrajectory or None
        The plan of the current move (None before its first ``effort``).
    plan_time_s : float or None
        Wall time of that plan, s (the online cost once per move).
    """

    has_handoff = False

    def __init__(self, model, *, torque_margin=DEFAULT_TORQUE_MARGIN, omega=DEFAULT_OMEGA_RADS,
                 grid_points=DEFAULT_GRID_POINTS, hold_s=DEFAULT_HOLD_S):
        if not callable(getattr(model, "inverse_dynamics", None)):
            raise ConfigError(f"ToppraLinePeer needs a model with inverse_dynamics; "
                              f"{type(model).__name__} has none")
        omega = float(omega)
        if not (math.isfinite(omega) and omega > 0.0):
            raise ConfigError(f"omega: expected a finite bandwidth > 0 rad/s, got {omega!r}")
        self.model = model
        viscous = np.asarray(getattr(model, "viscous_friction_nms", ()), float)
        self.plan_model = (model.with_params(viscous_friction_nms=(0.0,) * viscous.size)
                           if np.any(viscous != 0.0) else model)
        self.torque_margin = _check_margin(torque_margin)
        self.grid_points = grid_points
        hold_s = float(hold_s)
        if not (math.isfinite(hold_s) and hold_s >= 0.0):
            raise ConfigError(f"hold_s: expected a hold ≥ 0 s, got {hold_s!r}")
        self.hold_s = hold_s
        self.omega = omega
        self._kp, self._kd = omega ** 2, 2.0 * omega
        self.n_joints = int(model.n_joints)
        self.target_q = None
        self.trajectory = None
        self.plan_time_s = None
        self._start_t_s = None

    def reset(self, target_state) -> None:
        """Take a new rest target ``target_state`` (2n,) [q (rad), q̇ (rad/s), q̇ = 0]."""
        n = self.n_joints
        target = np.asarray(target_state, dtype=float).reshape(-1)
        if target.shape != (2 * n,):
            raise DimensionError(f"target_state: expected {2 * n} values instead of "
                                 f"{np.shape(target_state)}")
        if not np.all(np.isfinite(target)):
            raise ConfigError(f"target_state: expected finite values, got {target.tolist()}")
        if np.any(target[n:] != 0.0):
            raise ConfigError(f"target_state: the line is planned rest to rest; expected "
                              f"q̇ = 0, got {target[n:].tolist()} rad/s")
        self.target_q = target[:n]
        self.trajectory = None
        self.plan_time_s = None
        self._start_t_s = None

    def effort(self, t_s, state) -> np.ndarray:
        """(n,) effort, N·m, within the model's limits, for ``state`` (2n,) at ``t_s`` (s)."""
        if self.target_q is None:
            raise ConfigError("ToppraLinePeer.effort before reset(target_state)")
        n = self.n_joints
        state = np.asarray(state, dtype=float).reshape(-1)
        if state.shape != (2 * n,):
            raise DimensionError(f"state: expected {2 * n} values instead of "
                                 f"{np.shape(state)}")
        q, qd = state[:n], state[n:]
        if self.trajectory is None:
            # Once per move: the measured q is the line's start (the move starts at rest).
            self.trajectory = plan_straight_line(self.plan_model, q, self.target_q,
                                                 torque_margin=self.torque_margin,
                                                 grid_points=self.grid_points)
            self.plan_time_s = self.trajectory.plan_time_s
            self._start_t_s = float(t_s)
        t = float(t_s) - self._start_t_s
        q_d, qd_d, qdd_d = self.trajectory.evaluate(t)
        if self.hold_s > 0.0:
            # The effort is held: feed forward the mean q̈_d over the hold, so a switch of
            # the bang-bang-like plan inside a period is not missed for the whole period.
            qdd_d = (self.trajectory.evaluate(t + self.hold_s)[1] - qd_d) / self.hold_s
        qdd_ref = qdd_d + self._kp * (q_d - q) + self._kd * (qd_d - qd)
        return self.model.saturate(np.asarray(self.model.inverse_dynamics(q, qd, qdd_ref),
                                              float))


def factory(model, *, torque_margin=DEFAULT_TORQUE_MARGIN, omega=DEFAULT_OMEGA_RADS,
            grid_points=DEFAULT_GRID_POINTS, hold_s=DEFAULT_HOLD_S):
    """A zero-argument callable returning a fresh :class:`ToppraLinePeer` (for ``run_tasks``).

    The arguments are checked here, once, so a bad value fails before any task runs.
    """
    kwargs = dict(torque_margin=torque_margin, omega=omega, grid_points=grid_points,
                  hold_s=hold_s)
    ToppraLinePeer(model, **kwargs)
    return lambda: ToppraLinePeer(model, **kwargs)


__all__ = ["DEFAULT_GRID_POINTS", "DEFAULT_HOLD_S", "DEFAULT_OMEGA_RADS", "DEFAULT_TORQUE_MARGIN",
           "LineTrajectory", "PlanningError", "ToppraLinePeer", "factory",
           "plan_straight_line"]
