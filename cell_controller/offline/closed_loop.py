"""The closed-loop harness of the benchmark (no ROS): any controller against the plant model.

One loop for every controller compared side by side: the plant is
:func:`cell_tables.models.simulate` (RK4 at ``integration_step_s``, 1 ms), the effort a
zero-order hold over each controller period (10 ms), the measured state optionally with seeded
position noise, the plant optionally another model (a mismatch). Tasks run in lockstep as one
batch so the plant is integrated once per period for all of them; each task has its own
controller instance.

Per task (:class:`TaskOutcome`): the arrival time (when a gross-motion controller hands off to
fine motion; for controllers without a handoff, the first entry into the settle box), the
settled time (inside the settle box for good, until the end of the task window), the peak
|effort| commanded, and the trajectory at the controller instants.

This package's controller runs here as the nodes run it, not as a re-implementation:
:class:`InProcessNodes` is the node's :class:`~cell_controller.core.supervisor.Supervisor`
(activation times, the Δt cadence, handoff and release requests, holds) and fine motion's side
of the handoff protocol (:class:`FineMotionSide`, the law of
:class:`~cell_controller.core.fine_motion.FineMotionController`), its messages delivered in
process. :class:`CellMappingLoop` is one task of it for :func:`run_tasks`;
:func:`run_sequence` runs a task list as ``bringup`` does in lockstep (task_planner's
activation rule, one plant), and ``test/test_nodes_match_core.py`` checks that the nodes give
the same trajectory and per-task times, bit for bit.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
import typing
from pathlib import Path

import numpy as np

from cell_tables.errors import ConfigError
from cell_tables.models import Model, simulate
from cell_tables.timing import compute_n_steps

_log = logging.getLogger(__name__)

#: The settle box of issue 7: within 0.03 rad and 0.05 rad/s of the target.
SETTLE_POSITION_TOL_RAD = 0.03
SETTLE_VELOCITY_TOL_RADS = 0.05


class Controller(typing.Protocol):
    """One task's controller, called once per controller period.

    ``has_handoff``: True for a gross-motion controller that hands over to fine motion; then
    ``handoff_time_s`` is the time of the handoff (None before it). ``effort`` returns
    (n_joints,) N·m; the harness records it as commanded (the plant saturates anyway, so an
    effort beyond the limit shows in ``peak_effort`` rather than being hidden).
    """

    has_handoff: bool

    def reset(self, target_state) -> None: ...

    def effort(self, t_s: float, state: np.ndarray) -> np.ndarray: ...


class BatchController(typing.Protocol):
    """Optional fast path: every task of a batch in one call (no handoff)."""

    def reset_batch(self, target_states: np.ndarray) -> None: ...

    def efforts(self, t_s: float, states: np.ndarray) -> np.ndarray: ...


@dataclasses.dataclass(frozen=True)
class LoopSettings:
    """Timing and disturbances of the loop.

    ``window_s``: every task runs this long (settled = inside the box from some time on until
    the end). ``noise_position_std_rad`` with ``noise_seed``: Gaussian noise on the measured
    position (the controller's view only; the settle box is judged on the true state).
    """

    controller_period_s: float = 0.01
    integration_step_s: float = 0.001
    window_s: float = 3.0
    noise_position_std_rad: float = 0.0
    noise_seed: int = 0
    settle_position_tol_rad: float = SETTLE_POSITION_TOL_RAD
    settle_velocity_tol_rads: float = SETTLE_VELOCITY_TOL_RADS

    @property
    def n_periods(self) -> int:
        return compute_n_steps(self.window_s, self.controller_period_s,
                               what="window_s / controller_period_s")


@dataclasses.dataclass(frozen=True)
class TaskOutcome:
    """The closed loop of one task.

    ``times_s`` (K+1,) s and ``states`` (K+1, 2n) true states at the controller instants;
    ``efforts`` (K, n) N·m, the commanded effort held over each period. ``arrival_time_s`` /
    ``settled_time_s`` are None when it never arrived / did not settle by the window's end.
    ``recovery_time_s``: when a lost move was handed to fine motion towards the target
    (``on_lost: target``; None otherwise); it may settle without an arrival.
    """

    start_state: tuple
    target_state: tuple
    arrival_time_s: float | None
    settled_time_s: float | None
    peak_effort: float          # max |commanded effort| over the task, N·m
    times_s: np.ndarray
    states: np.ndarray
    efforts: np.ndarray
    recovery_time_s: float | None = None

    @property
    def settled(self) -> bool:
        return self.settled_time_s is not None


def settle_times(times_s, states, target_state, settings: LoopSettings, after_s=None):
    """(first entry into the settle box, time from which it stays inside to the end).

    Either is None if it never happens. ``after_s``: only times ≥ this count (e.g. after a
    handoff). ``states`` (K, 2n), ``target_state`` (2n,).
    """
    states = np.asarray(states, float)
    target = np.asarray(target_state, float)
    n = states.shape[1] // 2
    error = np.abs(states - target)
    inside = ((error[:, :n] <= settings.settle_position_tol_rad).all(1)
              & (error[:, n:] <= settings.settle_velocity_tol_rads).all(1))
    if after_s is not None:
        inside &= np.asarray(times_s) >= after_s - 1e-12
    first = np.flatnonzero(inside)
    entry = float(times_s[first[0]]) if first.size else None
    if not inside[-1]:
        return entry, None
    outside = np.flatnonzero(~inside)
    k = outside[-1] + 1 if outside.size else 0
    return entry, float(times_s[k])


#: |effort| below this share of the joint's limit counts as no sign: a reversal through the
#: band counts once, and a servo's flicker around zero at rest does not count.
SIGN_DEADBAND = 0.01


def sign_changes(efforts, effort_limits, deadband: float = SIGN_DEADBAND) -> np.ndarray:
    """(n,) int: how often each joint's effort reverses sign over ``efforts`` (K, n) N·m,
    efforts within ``deadband`` × ``effort_limits`` (n,) of zero left out (the optimum's
    switch count, for a bang-bang move; torque reversals through a gearbox otherwise)."""
    efforts = np.asarray(efforts, float).reshape(-1, len(effort_limits))
    signs = np.where(np.abs(efforts) > deadband * np.asarray(effort_limits, float),
                     np.sign(efforts), 0.0)
    counts = []
    for column in signs.T:
        nonzero = column[column != 0.0]
        counts.append(int(np.count_nonzero(nonzero[1:] != nonzero[:-1])))
    return np.array(counts, int)


def outcome_sign_changes(outcome, effort_limits, period_s: float, *,
                         until: str = "settled") -> np.ndarray | None:
    """(n,) sign changes of ``outcome``'s efforts from its start to its settled time
    (``until="settled"``) or its hand-over to fine motion (``"handover"``: the arrival, or
    where a lost or deviated move was handed over); None if that never came."""
    if until not in ("settled", "handover"):
        raise ConfigError(f"until: expected 'settled' or 'handover' instead of {until!r}")
    end_s = (outcome.settled_time_s if until == "settled" else
             outcome.arrival_time_s if outcome.arrival_time_s is not None
             else outcome.recovery_time_s)
    if end_s is None:
        return None
    return sign_changes(outcome.efforts[:int(round(end_s / period_s))], effort_limits)


class _PerTaskBatch:
    """A batch of per-task :class:`Controller` instances behind the batch interface."""

    def __init__(self, controllers):
        self.controllers = list(controllers)

    def reset_batch(self, target_states):
        for controller, target in zip(self.controllers, target_states):
            controller.reset(tuple(float(x) for x in target))

    def efforts(self, t_s, states):
        return np.array([np.asarray(c.effort(t_s, s), float).reshape(-1)
                         for c, s in zip(self.controllers, states)])

    def handoff_times(self):
        return [getattr(c, "handoff_time_s", None) if getattr(c, "has_handoff", False)
                else None for c in self.controllers]

    def recovery_times(self):
        return [getattr(c, "recovery_time_s", None) for c in self.controllers]

    @property
    def has_handoff(self):
        return any(getattr(c, "has_handoff", False) for c in self.controllers)


def run_tasks(controller, plants, tasks, settings: LoopSettings = LoopSettings()):
    """Run every task in lockstep; returns a list of :class:`TaskOutcome` in task order.

    Parameters
    ----------
    controller : callable returning a Controller, or a BatchController
        A factory is called once per task (each task its own instance).
    plants : Model or sequence of Model
        One plant for all tasks, or one per task (a mismatch may differ per task; tasks
        sharing a plant are integrated as one batch).
    tasks : sequence of objects with ``start_state`` and ``target_state``
    """
    tasks = list(tasks)
    n_tasks = len(tasks)
    if n_tasks == 0:
        return []
    plant_list = [plants] * n_tasks if isinstance(plants, Model) else list(plants)
    if len(plant_list) != n_tasks:
        raise ConfigError(f"plants: expected one per task ({n_tasks}) instead of "
                          f"{len(plant_list)}")
    starts = np.array([t.start_state for t in tasks], float)
    targets = np.array([t.target_state for t in tasks], float)
    n_state = starts.shape[1]
    n_joints = n_state // 2
    if hasattr(controller, "efforts") and hasattr(controller, "reset_batch"):
        batch = controller
    else:
        batch = _PerTaskBatch(controller() for _ in range(n_tasks))
    batch.reset_batch(targets)
    groups = {}
    for i, plant in enumerate(plant_list):
        groups.setdefault(plant, []).append(i)
    groups = [(plant, np.array(idx)) for plant, idx in groups.items()]
    rng = np.random.default_rng(settings.noise_seed)
    period = settings.controller_period_s
    n_periods = settings.n_periods
    states = np.empty((n_periods + 1, n_tasks, n_state))
    efforts = np.empty((n_periods, n_tasks, n_joints))
    states[0] = starts
    state = starts.copy()
    for k in range(n_periods):
        measured = state.copy()
        if settings.noise_position_std_rad > 0.0:
            measured[:, :n_joints] += rng.normal(0.0, settings.noise_position_std_rad,
                                                 size=(n_tasks, n_joints))
        effort = np.asarray(batch.efforts(k * period, measured), float).reshape(n_tasks,
                                                                               n_joints)
        efforts[k] = effort
        for plant, idx in groups:
            state[idx] = simulate(plant, state[idx], effort[idx], period,
                                  settings.integration_step_s)
        states[k + 1] = state
    times = np.arange(n_periods + 1) * period
    handoffs = batch.handoff_times() if hasattr(batch, "handoff_times") else [None] * n_tasks
    recoveries = (batch.recovery_times() if hasattr(batch, "recovery_times")
                  else [None] * n_tasks)
    has_handoff = getattr(batch, "has_handoff", False)
    outcomes = []
    for i, task in enumerate(tasks):
        handoff = handoffs[i]
        handed = handoff if handoff is not None else recoveries[i]
        entry, settled = settle_times(times, states[:, i], targets[i], settings,
                                      after_s=handed if has_handoff else None)
        if has_handoff:
            arrival = handoff
            if handed is None:
                settled = None          # never handed off: not settled, whatever the state
        else:
            arrival = entry
        outcomes.append(TaskOutcome(
            start_state=tuple(starts[i]), target_state=tuple(targets[i]),
            arrival_time_s=arrival, settled_time_s=settled,
            peak_effort=float(np.max(np.abs(efforts[:, i]))) if n_periods else 0.0,
            times_s=times, states=states[:, i].copy(), efforts=efforts[:, i].copy(),
            recovery_time_s=recoveries[i]))
    return outcomes


# ------------------------------------------------------------------- this package's controller
#: A default meaning "as the robot's params file says" where None is a value (no tracking).
_FROM_NODES_CONFIG = object()


def _node_params(node_name, path=None, model=None) -> dict:
    """The ``ros__parameters`` of ``node_name`` in a params file (by default the file shipped
    for ``model``'s robot, :func:`cell_tables.resources.nodes_params_file`)."""
    import yaml

    from cell_tables.resources import nodes_params_file, robot_name

    if path is None:
        path = nodes_params_file(robot_name(model.kind, model.params()) if model is not None
                                 else "pendulum")
    return (yaml.safe_load(Path(path).read_text()) or {}).get(node_name, {}) \
        .get("ros__parameters", {})


def on_lost_from_nodes_config(path=None, model=None) -> str:
    """cell_controller's ``on_lost`` in a params file (as :func:`_node_params` finds it)."""
    return _node_params("cell_controller", path, model).get("on_lost", "hold")


def move_deviation_from_nodes_config(path=None, model=None) -> str:
    """cell_controller's ``move_deviation`` in a params file (default ``cells``)."""
    return _node_params("cell_controller", path, model).get("move_deviation", "cells")


def move_tracking_from_nodes_config(path=None, model=None):
    """cell_controller's move tracking in a params file (None: the moves open loop)."""
    from cell_controller.core.move_tracking import move_tracking_from_parameters

    return move_tracking_from_parameters(_node_params("cell_controller", path, model))


def fine_motion_gains_from_nodes_config(path=None, model=None):
    """The fine-motion gains and tolerances a params file gives the node (by default the
    file shipped for ``model``'s robot, :func:`cell_tables.resources.nodes_params_file`), of the
    law it names for ``model`` (``auto`` if none is named; without a
    model, ``auto`` is PD plus gravity, the one-joint law)."""
    from cell_controller.core.fine_motion_laws import LAWS, make_gains, resolve_law

    params = _node_params("fine_motion", path, model)
    law = params.get("law", "auto")
    law = resolve_law(model, law) if model is not None else \
        ("pd_gravity" if law == "auto" else law)
    fields = {f.name for f in dataclasses.fields(LAWS[law][1])}
    return make_gains(law, **{k: v for k, v in params.items() if k in fields})


def _reset_law(law) -> None:
    from cell_controller.core.fine_motion_laws import reset_law

    reset_law(law)


class FineMotionSide:
    """fine_motion's side of the handoff protocol, without rclpy (one robot, in process).

    The same rules as :mod:`cell_controller.nodes.fine_motion` for a live start (no latched
    history): at the first state it takes control and holds that position (``hold_on_start``),
    unless a release request or a handoff came first; a release request is answered at the
    first state stamped from its activation time on (at once if it is not in charge or that
    time has passed) with a handoff (``after_ns``: the last state it commanded); a handoff
    makes it command every newer state towards the handed target, clamped into the swath.
    The law is the one its gains belong to (:mod:`cell_controller.core.fine_motion_laws`).

    Outputs are plain values: ``("command", effort, stamp_ns)``, ``("handoff", after_ns)``
    (to the gross controller) and ``("status", dict)`` (the node's ``control`` status keys
    that the planner reads: ``stamp_ns``, ``active``, ``target``, ``settled``).
    """

    def __init__(self, tables, gains, hold_on_start: bool = True):
        from cell_controller.core.fine_motion_laws import make_fine_motion, with_period
        from cell_controller.core.handoff import OwnershipGate
        from cell_controller.core.limits import StateLimits

        self.controller = make_fine_motion(tables.model, with_period(gains, tables.dt_cell_s))
        self.limits = StateLimits.from_tables(tables)
        self.effort_limits = np.asarray(tables.model.effort_limits, float)
        self._effort_limits = self.effort_limits.tolist()
        self.n_joints = tables.model.n_joints
        self.gate = OwnershipGate(owner=False)
        self.hold_on_start = hold_on_start
        self.started = False          # the node's start-up decision (first state or message)
        self.hold_pending = False
        self.target = None
        self.yield_at_ns = None
        self.effort = [0.0] * self.n_joints
        self.period_ns = int(round(tables.dt_cell_s * 1e9))
        self.law_stamp_ns = -(1 << 62)     # the last state the law commanded (none yet)

    def on_handoff(self, after_ns: int, target) -> list:
        self.started = True
        _reset_law(self.controller)             # the last period was another controller's
        safe = self._safe_target(target)
        if safe is not None:
            self.target, self.hold_pending = safe, False
        elif self.target is None:
            self.hold_pending = True   # a refused target and no hold yet: hold where it is
        self.yield_at_ns = None
        pending = self.gate.take(int(after_ns))
        return self._control(*pending) if pending is not None else []

    def on_release(self, activation_ns: int) -> list:
        self.started = True
        if self.gate.owner and self.gate.last_commanded_ns < activation_ns:
            self.yield_at_ns = int(activation_ns)   # hold until the target takes effect
            return []
        return self._yield()

    def on_state(self, stamp_ns: int, state) -> list:
        from cell_controller.core.handoff import Arrival

        if not self.started:
            self.started = True
            if self.hold_on_start:
                self.gate.take(-1)
                self.hold_pending = True
        arrival = self.gate.arrive(stamp_ns, tuple(state))
        if arrival is not Arrival.NEW:
            return []
        if self.yield_at_ns is not None and stamp_ns >= self.yield_at_ns and self.gate.owner:
            return self._yield()
        if self.gate.owns(stamp_ns):
            return self._control(stamp_ns, tuple(state))
        return []

    def _yield(self) -> list:
        self.yield_at_ns = None
        self.hold_pending = False
        return [("handoff", self.gate.give_up())]

    def _safe_target(self, target):
        if self.limits.implausible(target) is not None:
            return None
        n = self.n_joints
        q = self.limits.hold_position(target[:n])
        qd = tuple(min(max(v, -vmax), vmax)
                   for v, vmax in zip(target[n:], self.limits.velocity_abs))
        return tuple(q) + qd

    def _control(self, stamp_ns, state) -> list:
        bad = self.limits.implausible(state) is not None
        if bad:
            effort = [0.0] * self.n_joints           # never commanded towards a bad state
            _reset_law(self.controller)              # a period the law did not command
        else:
            if self.hold_pending or self.target is None:
                self.target = tuple(self.limits.hold_position(state[:self.n_joints])) \
                    + (0.0,) * self.n_joints
                self.hold_pending = False
            if stamp_ns - self.law_stamp_ns != self.period_ns:
                _reset_law(self.controller)          # a missed state: not one period apart
            self.law_stamp_ns = stamp_ns
            # Plain floats, as the node checks them: numpy's reductions on a 3-vector were
            # a fifth of fine motion's period here.
            effort = np.asarray(self.controller.effort(state, self.target), float).tolist()
            if not all(math.isfinite(x) and abs(x) <= limit
                       for x, limit in zip(effort, self._effort_limits)):
                effort = [0.0] * self.n_joints           # the node's defence in depth
        self.effort = effort
        self.gate.commanded(stamp_ns)
        out = [("command", tuple(effort), stamp_ns)]
        if not bad:
            out.append(("status", {"stamp_ns": stamp_ns, "active": True,
                                   "target": list(self.target), "event": "control",
                                   "settled": self.controller.settled(state, self.target)}))
        return out


class InProcessNodes:
    """cell_controller and fine_motion as the nodes run them, without rclpy: the real
    :class:`~cell_controller.core.supervisor.Supervisor` and :class:`FineMotionSide`, with
    every handoff and release request delivered at once (in lockstep the nodes' messages
    reach each other before the plant's next state).

    :meth:`state` feeds one plant state to both and returns the effort commanded for it
    (exactly one controller commands each state; zero if neither does, as a lockstep plant
    would step without a command only after its time-out). Everything the nodes would
    publish is kept: ``statuses`` (controller), ``fine_statuses``, ``handoffs``
    (``(new owner, after_ns)``) and ``commands`` (``(stamp_ns, effort)``). ``on_lost``: the
    controller's rule for a lost move (default: the robot's params file, as the node has it).
    """

    def __init__(self, tables, policy: str = "generalized", gains=None,
                 controller_period_s: float = 0.01, hold_on_start: bool = True,
                 on_lost: str | None = None, move_deviation: str | None = None,
                 move_tracking=_FROM_NODES_CONFIG):
        from cell_controller.core.supervisor import Supervisor

        if move_tracking is _FROM_NODES_CONFIG:
            move_tracking = move_tracking_from_nodes_config(model=tables.model)
        self.supervisor = Supervisor.from_tables(
            tables, policy, controller_period_s, state_timeout_s=math.inf,
            release_retry_s=math.inf, move_tracking=move_tracking,
            on_lost=on_lost or on_lost_from_nodes_config(model=tables.model),
            move_deviation=move_deviation or move_deviation_from_nodes_config(
                model=tables.model))
        self.fine = FineMotionSide(tables, gains or fine_motion_gains_from_nodes_config(
                                       model=tables.model),
                                   hold_on_start)
        self.n_joints = tables.model.n_joints
        self.statuses, self.fine_statuses, self.handoffs, self.commands = [], [], [], []
        self._now_s = 0.0
        self._route(self.supervisor.started())

    def target(self, activation_ns: int, target, target_id: str) -> None:
        """A target taking effect at plant time ``activation_ns`` (0: at once)."""
        self._route(self.supervisor.on_target(int(activation_ns), tuple(target), target_id,
                                              self._now_s))

    def state(self, stamp_ns: int, state) -> tuple:
        """One plant state (q then q̇, stamped ``stamp_ns``): the effort commanded for it."""
        self._now_s = stamp_ns * 1e-9     # the supervisor's watchdogs run on plant time here
        first = len(self.commands)
        self._route(self.supervisor.on_state(stamp_ns, tuple(state), self._now_s))
        self._route(self.supervisor.tick(self._now_s))     # the node's timer, on plant time
        self._route_fine(self.fine.on_state(stamp_ns, state))
        mine = [effort for stamp, effort in self.commands[first:] if stamp == stamp_ns]
        return mine[0] if mine else (0.0,) * self.n_joints

    def _route(self, actions) -> None:
        from cell_controller.core.supervisor import Command, Handoff, ReleaseRequest, Status

        for action in actions:
            kind = type(action)
            if kind is Command:
                self.commands.append((action.stamp_ns, tuple(action.effort)))
            elif kind is Status:
                self.statuses.append(action.payload)
            elif kind is Handoff:
                self.handoffs.append(("fine_motion", action.after_ns))
                self._route_fine(self.fine.on_handoff(action.after_ns, action.target))
            elif kind is ReleaseRequest:
                self._route_fine(self.fine.on_release(action.activation_ns))

    def _route_fine(self, actions) -> None:
        for action in actions:
            if action[0] == "command":
                self.commands.append((action[2], action[1]))
            elif action[0] == "status":
                self.fine_statuses.append(action[1])
            else:
                self.handoffs.append(("cell_controller", action[1]))
                self._route(self.supervisor.on_handoff(action[1], self._now_s))


#: Status events of a Δt decision (the supervisor's decision statuses).
DECISION_EVENTS = ("planned", "on_plan", "replanned", "arrived", "lost")


class CellMappingLoop:
    """This package's controller in the loop, through the nodes' own implementation (one
    task): :class:`InProcessNodes`, i.e. the node's Supervisor and fine motion's handoff
    rules, with the task's target in effect from the first state (stamp 0).

    ``handoff_time_s``: the stamp of the ``arrived`` status; ``recovery_time_s``: of a
    ``recovering`` one (a lost move handed to fine motion towards the target). ``decision_ns``,
    ``decision_states`` and ``events`` collect the time of each state's supervisor call that
    took a Δt decision, its measured state and the decision's event (for the benchmark).
    """

    has_handoff = True

    def __init__(self, tables, policy: str, gains=None, controller_period_s: float = 0.01,
                 move_deviation: str | None = None, nodes_file=None,
                 move_tracking=_FROM_NODES_CONFIG):
        # The robot's params file (``nodes_file``, default the one shipped for the tables'
        # robot) is read once here, not at every task's reset.
        self.move_tracking = (move_tracking_from_nodes_config(nodes_file, model=tables.model)
                              if move_tracking is _FROM_NODES_CONFIG else move_tracking)
        self.tables, self.policy = tables, policy
        model = tables.model
        self.gains = gains or fine_motion_gains_from_nodes_config(nodes_file, model=model)
        self.on_lost = on_lost_from_nodes_config(nodes_file, model=model)
        self.move_deviation = move_deviation or move_deviation_from_nodes_config(
            nodes_file, model=model)
        self.controller_period_s = controller_period_s
        self.decision_ns = []
        self.decision_states = []
        self.events = []

    def reset(self, target_state) -> None:
        self.target_state = tuple(float(x) for x in target_state)
        self.nodes = InProcessNodes(self.tables, self.policy, self.gains,
                                    self.controller_period_s, on_lost=self.on_lost,
                                    move_deviation=self.move_deviation,
                                    move_tracking=self.move_tracking)
        self.nodes.target(0, self.target_state, "task")
        self.handoff_time_s = None
        self.recovery_time_s = None

    def effort(self, t_s, state):
        stamp_ns = int(round(t_s * 1e9))
        state_tuple = tuple(float(x) for x in state)
        statuses = self.nodes.statuses
        seen = len(statuses)
        t0 = time.perf_counter_ns()
        effort = self.nodes.state(stamp_ns, state_tuple)
        elapsed_ns = time.perf_counter_ns() - t0
        for status in statuses[seen:]:
            if status["event"] in DECISION_EVENTS and "current_cell" in status:
                self.decision_ns.append(elapsed_ns)
                self.decision_states.append(state_tuple)
                self.events.append(status["event"])
                if status["event"] == "arrived" and self.handoff_time_s is None:
                    self.handoff_time_s = float(t_s)
                if status["phase"] == "recovering" and self.recovery_time_s is None:
                    self.recovery_time_s = float(t_s)
        return np.asarray(effort, float)


def cell_mapping_factory(tables, policy, gains=None, controller_period_s=0.01,
                         move_deviation=None, nodes_file=None,
                         move_tracking=_FROM_NODES_CONFIG):
    """A factory of :class:`CellMappingLoop` for :func:`run_tasks` (``move_tracking``: the
    robot's params file's by default, None for open-loop moves)."""
    return lambda: CellMappingLoop(tables, policy, gains, controller_period_s, move_deviation,
                                   nodes_file, move_tracking)


# -------------------------------------------------------------------- a task list, as bringup
@dataclasses.dataclass(frozen=True)
class PlannerSettings:
    """task_planner's rules (its parameters and the tasks file's ``timeout_s``/``settle``):
    the first target takes effect at ``first_activation_s`` (plant time), each next one
    ``activation_lead_s`` after the previous task ended (fine motion reported it settled at
    the target, or it failed or timed out)."""

    first_activation_s: float = 0.5
    activation_lead_s: float = 0.1
    timeout_s: float = 4.0
    settle: bool = True


@dataclasses.dataclass(frozen=True)
class SequenceTask:
    """One task of a sequence as the planner saw it (stamps in ns of plant time; None when
    it did not happen). ``settled_ns``: fine motion's first ``settled`` at the target."""

    target_id: str
    target_state: tuple
    activation_ns: int
    started_ns: int | None
    arrival_ns: int | None
    settled_ns: int | None
    status: str                   # succeeded / failed / rejected / timeout


@dataclasses.dataclass(frozen=True)
class SequenceRun:
    """A task list through :class:`InProcessNodes` on one plant, as ``bringup`` runs it.

    ``stamps_ns`` (K,) the plant's state stamps, ``states`` (K, 2n) the states published,
    ``applied`` (K, n) N·m the effort applied over the step that led to each state (zero for
    the first); the nodes' outputs as :class:`InProcessNodes` keeps them.
    """

    joint_names: tuple
    stamps_ns: np.ndarray
    states: np.ndarray
    applied: np.ndarray
    tasks: list
    statuses: list
    fine_statuses: list
    handoffs: list
    commands: list


_FAILED_PHASES = {"unreachable": "failed", "outside_swath": "failed", "preempted": "failed",
                  "stopped": "failed", "rejected": "rejected", "superseded": "rejected"}


def run_sequence(tables, plant: Model, start_state, targets, *, policy="generalized",
                 gains=None, planner: PlannerSettings = PlannerSettings(),
                 controller_period_s: float = 0.01, integration_step_s: float = 0.001,
                 end_ns: int | None = None, max_s: float = 600.0,
                 on_lost: str | None = None, move_deviation: str | None = None
                 ) -> SequenceRun:
    """The task list ``targets`` (each q then q̇) in order from ``start_state`` at rest, as
    ``bringup`` runs it in lockstep: the plant (:func:`simulate`, ``integration_step_s``)
    stepped once per controller period under the effort commanded for its last state, the
    nodes' implementation in process, and task_planner's activation rule (``planner``).

    Target ``i`` gets the id ``"<i>:<name>"`` when ``targets`` holds ``(name, state)`` pairs,
    else ``"<i>:task<i>"``. Runs until the planner is done, or to ``end_ns`` (plant time)
    when given; at most ``max_s`` of plant time. ``on_lost``, ``move_deviation``: the
    controller's rules for a lost move and a deviation from a compiled move (default: the
    robot's params file).
    """
    named = [(f"task{i}", t) if not (len(t) == 2 and isinstance(t[0], str)) else t
             for i, t in enumerate(targets)]
    period_ns = int(round(controller_period_s * 1e9))
    lead_ns = int(round(planner.activation_lead_s * 1e9))
    nodes = InProcessNodes(tables, policy, gains, controller_period_s, on_lost=on_lost,
                           move_deviation=move_deviation)
    n = tables.model.n_joints
    state = np.asarray(start_state, float).copy()
    stamps, states, applied = [], [], []
    effort_applied = np.zeros(n)
    tasks = []
    current = None
    latest_ns = 0
    index = -1

    def send_next(after_ns):
        nonlocal index, current
        index += 1
        if index >= len(named):
            current = None
            return
        name, target = named[index]
        target = tuple(float(x) for x in target)
        activation = (max(int(round(planner.first_activation_s * 1e9)), latest_ns + lead_ns)
                      if index == 0 else (after_ns if after_ns is not None else latest_ns)
                      + lead_ns)
        current = {"id": f"{index}:{name}", "target": target, "activation_ns": activation,
                   "started_ns": None, "arrival_ns": None, "handed": False}
        nodes.target(activation, target, current["id"])

    def finish(status, after_ns=None, settled_ns=None):
        tasks.append(SequenceTask(current["id"], current["target"], current["activation_ns"],
                                  current["started_ns"], current["arrival_ns"], settled_ns,
                                  status))
        send_next(after_ns)

    def timed_out(stamp_ns):
        return (current["started_ns"] is not None and
                (stamp_ns - current["started_ns"]) * 1e-9 > planner.timeout_s)

    stamp_ns = 0
    done = False
    while stamp_ns <= int(max_s * 1e9):
        seen, seen_fine = len(nodes.statuses), len(nodes.fine_statuses)
        effort = nodes.state(stamp_ns, tuple(state))
        stamps.append(stamp_ns)
        states.append(state.copy())
        applied.append(effort_applied)
        # The planner, after the state (controller statuses first, as its executor takes them).
        for status in nodes.statuses[seen:]:
            latest_ns = max(latest_ns, status["stamp_ns"])
            if current is None or status.get("target_id") != current["id"]:
                continue
            if status.get("target_started_ns") is not None and current["started_ns"] is None:
                current["started_ns"] = status["target_started_ns"]
            if timed_out(status["stamp_ns"]):
                finish("timeout")
            elif status["phase"] in _FAILED_PHASES or (status["phase"] == "recovering"
                                                       and not planner.settle):
                finish(_FAILED_PHASES.get(status["phase"], "failed"))
            elif status["phase"] == "recovering":
                current["handed"] = True          # fine motion takes the arm to the target
            elif status["event"] == "arrived":
                current["arrival_ns"], current["handed"] = status["stamp_ns"], True
                if not planner.settle:
                    finish("succeeded")
        for status in nodes.fine_statuses[seen_fine:]:
            latest_ns = max(latest_ns, status["stamp_ns"])
            if current is None or not current["handed"]:
                continue
            if timed_out(status["stamp_ns"]):
                finish("timeout")
            elif status["active"] and status["settled"] and all(
                    abs(a - b) < 1e-9 for a, b in zip(status["target"], current["target"])):
                finish("succeeded", after_ns=status["stamp_ns"],
                       settled_ns=status["stamp_ns"])
        if index < 0:
            send_next(None)            # the first target: once the nodes are up (state 0)
        done = current is None and index >= len(named)
        if (end_ns is None and done) or (end_ns is not None and stamp_ns >= end_ns):
            break
        effort_applied = np.asarray(plant.saturate(np.asarray(effort, float)), float)
        state = simulate(plant, state, effort_applied, controller_period_s, integration_step_s)
        stamp_ns += period_ns
    return SequenceRun(joint_names=tuple(tables.joint_names), stamps_ns=np.array(stamps),
                       states=np.array(states).reshape(-1, 2 * n),
                       applied=np.array(applied).reshape(-1, n), tasks=tasks,
                       statuses=nodes.statuses, fine_statuses=nodes.fine_statuses,
                       handoffs=nodes.handoffs, commands=nodes.commands)


# ------------------------------------------------------------------------------- summaries
@dataclasses.dataclass(frozen=True)
class RatioSummary:
    """Times over T* for one controller on one task set.

    A task without a value (did not arrive / settle) counts as ∞: the median and the worst are
    over every task, so a controller that fails tasks cannot look better for it.
    """

    median: float
    worst: float
    within_1_05: int
    within_1_10: int
    count: int                  # tasks with a (finite) value
    n_tasks: int

    @classmethod
    def of(cls, ratios) -> "RatioSummary":
        values = np.array([math.inf if r is None or not math.isfinite(r) else r
                           for r in ratios], float)
        if values.size == 0:
            return cls(math.nan, math.nan, 0, 0, 0, 0)
        return cls(median=float(np.median(values)), worst=float(values.max()),
                   within_1_05=int((values <= 1.05).sum()),
                   within_1_10=int((values <= 1.10).sum()),
                   count=int(np.isfinite(values).sum()), n_tasks=int(values.size))


def ratios_to_optimum(outcomes, optimum_s):
    """(settled/T*, arrival/T*) lists (None where not settled / not arrived)."""
    settled = [None if o.settled_time_s is None else o.settled_time_s / t
               for o, t in zip(outcomes, optimum_s)]
    arrival = [None if o.arrival_time_s is None else o.arrival_time_s / t
               for o, t in zip(outcomes, optimum_s)]
    return settled, arrival
