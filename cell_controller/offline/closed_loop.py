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
    """

    start_state: tuple
    target_state: tuple
    arrival_time_s: float | None
    settled_time_s: float | None
    peak_effort: float          # max |commanded effort| over the task, N·m
    times_s: np.ndarray
    states: np.ndarray
    efforts: np.ndarray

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
    has_handoff = getattr(batch, "has_handoff", False)
    outcomes = []
    for i, task in enumerate(tasks):
        handoff = handoffs[i]
        entry, settled = settle_times(times, states[:, i], targets[i], settings,
                                      after_s=handoff if has_handoff else None)
        if has_handoff:
            arrival = handoff
            if handoff is None:
                settled = None          # never handed off: not settled, whatever the state
        else:
            arrival = entry
        outcomes.append(TaskOutcome(
            start_state=tuple(starts[i]), target_state=tuple(targets[i]),
            arrival_time_s=arrival, settled_time_s=settled,
            peak_effort=float(np.max(np.abs(efforts[:, i]))) if n_periods else 0.0,
            times_s=times, states=states[:, i].copy(), efforts=efforts[:, i].copy()))
    return outcomes


# ------------------------------------------------------------------- this package's controller
def fine_motion_gains_from_nodes_config(path=None):
    """The fine-motion gains and tolerances the demo uses (``config/nodes.yaml``)."""
    import yaml

    from cell_controller.core.fine_motion import FineMotionGains
    from cell_tables.resources import config_dir

    path = Path(path) if path is not None else config_dir() / "nodes.yaml"
    params = (yaml.safe_load(path.read_text()) or {}).get("fine_motion", {}) \
        .get("ros__parameters", {})
    defaults = FineMotionGains()
    fields = {f.name for f in dataclasses.fields(FineMotionGains)}
    values = {k: (tuple(v) if isinstance(v, list) else v) for k, v in params.items()
              if k in fields}
    return dataclasses.replace(defaults, **values)


class CellMappingLoop:
    """This package's controller in the loop, as the nodes run it (one task).

    CellController decides every Δt (``tables.dt_cell_s``) and its bang-bang effort is held in
    between; on ARRIVED the target goes to FineMotionController, which commands from the same
    state on (the node hands over the state it did not command); on a lost target (unreachable
    or outside the swath) fine motion holds the current position, as the node does.
    ``decision_ns``, ``decision_states`` and ``events`` collect the time, the measured state and
    the event of each ``decide`` call (for the benchmark).
    """

    has_handoff = True

    def __init__(self, tables, policy: str, gains=None, controller_period_s: float = 0.01):
        from cell_controller.core.controller import CellController
        from cell_controller.core.fine_motion import FineMotionController

        self.core = CellController(tables, policy)
        self.fine = FineMotionController(tables.model, gains or
                                         fine_motion_gains_from_nodes_config())
        self.periods_per_decision = compute_n_steps(tables.dt_cell_s, controller_period_s,
                                                    what="dt_cell_s / controller_period_s")
        self.decision_ns = []
        self.decision_states = []
        self.events = []

    def reset(self, target_state) -> None:
        self.target_state = tuple(float(x) for x in target_state)
        self.target_status = self.core.set_target(self.target_state)
        # A rejected target: fine motion holds the first measured position (as the node).
        self._hold_first = self.target_status.value != "accepted"
        self.fine_target = None
        self.handoff_time_s = None
        self._period = 0
        self._effort = None

    def effort(self, t_s, state):
        from cell_controller.core.controller import Event

        k, self._period = self._period, self._period + 1
        if self._hold_first:
            self._hold_first = False
            self.fine_target = self._hold_at(state)
        if self.fine_target is not None:
            return self.fine.effort(state, self.fine_target)
        if k % self.periods_per_decision:
            return self._effort
        state_tuple = tuple(float(x) for x in state)
        t0 = time.perf_counter_ns()
        decision = self.core.decide(state_tuple)
        if decision.input_index is not None:
            self._effort = np.asarray(self.core.effort_of(decision.input_index), float)
        self.decision_ns.append(time.perf_counter_ns() - t0)
        self.decision_states.append(state_tuple)
        self.events.append(decision.event.value)
        if decision.event is Event.ARRIVED:
            self.handoff_time_s = float(t_s)
            self.fine_target = self.target_state
            return self.fine.effort(state, self.fine_target)
        if decision.input_index is None:
            self.fine_target = self._hold_at(state_tuple)
            return self.fine.effort(state, self.fine_target)
        return self._effort

    @staticmethod
    def _hold_at(state):
        n = len(state) // 2
        return tuple(float(x) for x in state[:n]) + (0.0,) * n


def cell_mapping_factory(tables, policy, gains=None, controller_period_s=0.01):
    """A factory of :class:`CellMappingLoop` for :func:`run_tasks`."""
    return lambda: CellMappingLoop(tables, policy, gains, controller_period_s)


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
