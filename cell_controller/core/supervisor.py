"""The gross-motion supervisor (no rclpy): activation times, the Δt cadence, pre-emption,
ownership, holding on loss, and a status for every event.

:class:`CellController` takes one decision per Δt. Around it, the supervisor decides *when*:
which target is in effect (activation stamps, pre-emption), whether this controller commands
the plant at all (the handoff gate), when a Δt decision is due, what happens on a bad, lost or
implausible state, and what fine motion is told to hold. Its inputs and outputs are plain
values, so that the node, ``resimulate``, a benchmark's in-process closed loop and the tests
call this one implementation:

- inputs: :meth:`Supervisor.on_state` (stamp in ns, the state tuple q then q̇ or the reason it
  could not be read), :meth:`~Supervisor.on_target`, :meth:`~Supervisor.on_handoff` (fine
  motion yielded), :meth:`~Supervisor.tick` (wall-clock watchdog and request retries),
  :meth:`~Supervisor.fault` and :meth:`~Supervisor.shutdown`;
- outputs: a list of :class:`Command` (effort for one state), :class:`Handoff` (to fine
  motion, with a finite target whose positions lie in the swath), :class:`ReleaseRequest` and
  :class:`Status` (a JSON-ready dict whose ``event`` is one of :class:`StatusEvent`).

Safety invariants (tested by fuzzing): every effort is finite and one of the tables' bang-bang
inputs or zero; every hold handed to fine motion is finite and inside the swath's position
range (:meth:`StateLimits.safe_hold_position`); a non-finite or implausible state is never
decided on, held or commanded towards.
"""

from __future__ import annotations

import enum
import math
import typing

import numpy as np

from cell_controller.core.controller import CellController, Event, Phase, StartStatus, TargetStatus
from cell_controller.core.handoff import CLOCK_RESTART_STATES, Arrival, OwnershipGate
from cell_controller.core.limits import StateLimits
from cell_tables.errors import ConfigError
from cell_tables.pipeline.cells import SINK


class StatusEvent(enum.Enum):
    """The closed set of ``event`` values in a controller status (docs/ros.md: "Controller status").
    """

    NONE = "none"                        # started: waiting for a target
    TARGET_RECEIVED = "target_received"  # accepted; takes effect at its stamp (phase pending)
    DEFERRED = "deferred"                # accepted, but the arm is where no move to it can
    #                                      start (``reason``): asked for once it is back
    REJECTED = "rejected"                # refused, the current target stays; ``reason`` says why
    SUPERSEDED = "superseded"            # an accepted target replaced before it took effect
    PREEMPTED = "preempted"              # the target in effect replaced by a newer one
    PLANNED = "planned"                  # Δt decisions (CellController.decide) ...
    ON_PLAN = "on_plan"
    REPLANNED = "replanned"
    ARRIVED = "arrived"                  # in the target cell: handed to fine motion
    LOST = "lost"                        # unreachable or outside the swath: fine motion holds
    BAD_STATE = "bad_state"              # a state refused (names, lengths, values, implausible)
    OUT_OF_ORDER = "out_of_order"        # a state older than the newest: dropped
    CLOCK_RESTARTED = "clock_restarted"  # older states kept coming: the stream restarted
    STATE_LOST = "state_lost"            # no state for state_timeout_s: zero effort
    STATE_RESTORED = "state_restored"    # states are back: decided afresh
    FAULT = "fault"                      # an error caught at the callback boundary: safe state
    SHUTDOWN = "shutdown"                # the controller stops: fine motion holds


class StatusPhase(enum.Enum):
    """``phase`` of a status: always the phase of the target the status names."""

    IDLE = "idle"                        # no target
    PENDING = "pending"                  # accepted, waiting for its activation stamp
    MOVING = "moving"
    ARRIVED = "arrived"                  # terminal: success
    UNREACHABLE = "unreachable"          # terminal: held where it is
    OUTSIDE_SWATH = "outside_swath"      # terminal: held at the nearest swath position
    RECOVERING = "recovering"            # terminal here: lost, fine motion takes the arm to
    #                                      the target (``on_lost: target``)
    FAULT = "fault"                      # a bad or lost state: zero effort, decided afresh
    REJECTED = "rejected"                # terminal: never in effect
    SUPERSEDED = "superseded"            # terminal: never in effect
    PREEMPTED = "preempted"              # terminal: replaced while in effect
    STOPPED = "stopped"                  # terminal: the controller shut down or faulted


#: Phases after which a target gets no further status.
TERMINAL_PHASES = frozenset({StatusPhase.ARRIVED, StatusPhase.UNREACHABLE,
                             StatusPhase.OUTSIDE_SWATH, StatusPhase.RECOVERING,
                             StatusPhase.REJECTED,
                             StatusPhase.SUPERSEDED, StatusPhase.PREEMPTED,
                             StatusPhase.STOPPED})

#: Status levels (diagnostic_msgs: OK, WARN, ERROR).
LEVELS = ("ok", "warn", "error")

#: Every key a status can have, in order. The first twelve are always there; the decision
#: keys only on a Δt decision, ``hold`` and ``hold_cell`` (the swath cell of the hold's
#: state, 0 = SINK: in none) when fine motion was handed a hold, ``nominal_cells`` on a
#: target's first plan; on a loss (event ``lost``) also the measured ``state`` (q then q̇),
#: the Δt ``step`` of the target it came at (0: its first decision) and ``move_step``, the
#: step of the compiled move it left (None: it was not following one).
STATUS_KEYS = ("stamp_ns", "phase", "event", "level", "message", "target_id", "reason",
               "owner", "target", "target_cell", "replans", "target_started_ns",
               "current_cell", "anticipated_cell", "steps_to_go", "input_index", "effort",
               "hold", "nominal_cells", "hold_cell", "state", "step", "move_step")


class Command(typing.NamedTuple):
    """Effort per joint (N·m) for the state stamped ``stamp_ns``."""

    effort: tuple
    stamp_ns: int


class Handoff(typing.NamedTuple):
    """Control passes to fine motion for every state newer than ``after_ns``; it is to hold
    ``target`` (q then q̇; finite, positions inside the swath)."""

    after_ns: int
    target: tuple


class ReleaseRequest(typing.NamedTuple):
    """Ask fine motion to yield at the first state stamped ``activation_ns`` or later."""

    activation_ns: int


class Status(typing.NamedTuple):
    """One status: ``payload`` has every key of :data:`STATUS_KEYS`."""

    payload: dict

    @property
    def event(self) -> StatusEvent:
        return StatusEvent(self.payload["event"])

    @property
    def level(self) -> str:
        return self.payload["level"]


_HOLD_SEARCH_STEPS = 64

#: What fine motion is handed when a move is lost (unreachable or outside the swath):
#: ``hold`` the position (back inside the swath), or take the arm to the ``target`` itself
#: (for a fine-motion law that reaches it from anywhere a loss leaves the arm, such as
#: computed torque on an arm; the task then ends at fine motion's settling, not at a cell).
ON_LOST = ("hold", "target")


class _BadState(typing.NamedTuple):
    reason: str


class _Pending(typing.NamedTuple):
    activation_ns: int
    target: tuple
    target_id: str


class Supervisor:
    """The gross controller's supervisor; see the module docstring.

    Parameters
    ----------
    core : CellController
    limits : StateLimits
        Swath and plausible boxes of the same tables.
    controller_period_s : float
        Period of the states and commands (s); divides the tables' Δt.
    state_timeout_s : float
        No state for this long (wall, the ``now_s`` given to the inputs) while in charge:
        zero effort.
    release_retry_s : float
        A release request not answered within this long (wall) is sent again.
    on_lost : {"hold", "target"}
        What fine motion is handed on a loss (:data:`ON_LOST`).
    return_wait_s : float
        A target received while fine motion has the arm where no move to it can start
        (outside the swath, or in a cell without a schedule to it: bringing it back after a
        loss, recovering towards an earlier target, a start outside) is deferred (status
        ``deferred``, with the reason) and asks for control at the first state from which it
        can start. Deferred for longer than this (plant time, from the later of its
        activation and its deferral) it is taken up where the arm is, and its first decision
        reports the loss: fine motion then holds, or (``on_lost: target``) takes the arm to
        it. Plant time, so that a plant that is down (restarted) does not use it up.
    move_deviation : {"cells", "fine_motion"}
        What the core does on a deviation from a compiled move
        (:attr:`CellController.MOVE_DEVIATIONS`), set on ``core``. ``"fine_motion"`` needs
        ``on_lost: target``: fine motion is handed the target at the deviation, which under
        a mismatched plant settles sooner than the cell schedules' fallback (PUMA, 2 kg
        payload and friction, the time-optimal servo as fine motion: median settled/T* 1.38
        against 1.49 on the shipped task set).
    """

    def __init__(self, core: CellController, limits: StateLimits, controller_period_s: float,
                 *, state_timeout_s: float = 0.5, release_retry_s: float = 0.5,
                 on_lost: str = "hold", return_wait_s: float = 1.0,
                 move_deviation: str = "cells"):
        self.core, self.limits = core, limits
        self.on_lost = self.check_on_lost(on_lost)
        if move_deviation not in CellController.MOVE_DEVIATIONS:
            raise ConfigError(f"move_deviation: expected one of "
                              f"{list(CellController.MOVE_DEVIATIONS)} instead of "
                              f"{move_deviation!r}")
        if move_deviation == "fine_motion" and self.on_lost != "target":
            # Fine motion is handed the target only with on_lost: target; a hold would end
            # the task where it deviated.
            raise ConfigError("move_deviation: 'fine_motion' needs on_lost: 'target'")
        self.move_deviation = core.move_deviation = move_deviation
        self.periods_per_cell_step = core.tables.check_matches(
            controller_period_s=controller_period_s)
        self.dt_cell_ns = int(round(core.tables.dt_cell_s * 1e9))
        self.period_ns = int(round(controller_period_s * 1e9))
        self.n_joints = limits.n_joints
        self.zero = (0.0,) * self.n_joints
        self.state_timeout_s = float(state_timeout_s)
        self.release_retry_s = float(release_retry_s)
        self.gate = OwnershipGate(owner=False)     # fine motion holds at start
        self.awaiting_release = False
        self._release_sent_s = None
        self.return_wait_s = float(return_wait_s)
        self._deferred_reason = None               # why the pending target waits (or None)
        self._deferred_since_ns = None             # plant time from which it has waited
        #: Losses (event ``lost``) since start, and deferrals: counts for diagnostics.
        self.losses = 0
        self.deferrals = 0
        self.pending: _Pending | None = None
        self.target_id = ""
        self.target_started_ns = None
        self.last_decision_ns = None
        self.effort = self.zero
        self.state_lost = False
        self._last_state_s = None
        self._last_good = None                     # newest plausible state (for holds)
        # Rest positions in the swath, for holds: computed here (≈ 50 ms at 10⁵ cells), not
        # in the callback of a loss, where the last bang-bang input would be held meanwhile.
        self._rest_positions, self._rest_scale = self._rest_cells()
        self._reported_bad = None                  # last bad-state reason reported unowned
        self.last_status: dict = {}

    @classmethod
    def from_tables(cls, tables, policy: str = "generalized", controller_period_s=None,
                    *, move_tracking=None, **kwargs) -> "Supervisor":
        """A supervisor over a fresh :class:`CellController` (``controller_period_s``
        defaults to Δt: one command per decision, as an in-process closed loop wants;
        ``move_tracking`` as the controller takes it)."""
        period = tables.dt_cell_s if controller_period_s is None else controller_period_s
        return cls(CellController(tables, policy, move_tracking=move_tracking),
                   StateLimits.from_tables(tables), period, **kwargs)

    # ----------------------------------------------------------------- settings
    @staticmethod
    def check_on_lost(value) -> str:
        """``value`` if it is one of :data:`ON_LOST`; raises ConfigError otherwise."""
        if value not in ON_LOST:
            raise ConfigError(f"on_lost: expected one of {list(ON_LOST)} instead of {value!r}")
        return value

    @property
    def policy(self) -> str:
        return self.core.policy

    def policy_change(self, policy: str):
        """Check a switch of schedules; returns a callable that applies it. Raises
        ConfigError while a target is in effect or pending, for an unknown policy, or for
        schedules the tables do not have."""
        if policy == self.core.policy:
            return lambda: None
        if self.core.phase is Phase.MOVING or self.pending is not None:
            raise ConfigError(f"policy: can change only between targets (target "
                              f"{self.pending.target_id if self.pending else self.target_id} "
                              f"is in effect or pending)")
        core = self.core.with_policy(policy)     # the same kind: a C backend stays C

        def apply():
            self.core = core
        return apply

    def set_policy(self, policy: str) -> None:
        """Switch schedules between targets (see :meth:`policy_change`)."""
        self.policy_change(policy)()

    # ----------------------------------------------------------------- inputs
    def started(self) -> list:
        """The first status: idle, waiting for a target."""
        out = []
        self._status(out, StatusEvent.NONE, StatusPhase.IDLE, "ok", "waiting for a target")
        return out

    def on_state(self, stamp_ns: int, state, now_s: float, error: str | None = None) -> list:
        """A measured state (q then q̇), or ``error``: why the message was unreadable."""
        out = []
        self._last_state_s = now_s
        if error is None:
            reason = self.limits.implausible(state)
            if reason is not None:
                error = f"implausible state: {reason}"
        payload = _BadState(error) if error is not None else tuple(state)
        arrival = self.gate.arrive(stamp_ns, payload, readable=error is None)
        if arrival is Arrival.OUT_OF_ORDER:
            self._status(out, StatusEvent.OUT_OF_ORDER, self._active_phase(), "warn",
                         f"state stamp {stamp_ns} ns older than {self.gate.last_stamp_ns}"
                         f" ns: dropped", stamp_ns=stamp_ns)
            return out
        if self.gate.restarted_from_ns is not None:
            # Not a stray message: the stream's clock went back (a restarted plant), or one
            # state was stamped far ahead. Start again from this state.
            self._status(out, StatusEvent.CLOCK_RESTARTED, self._active_phase(), "warn",
                         f"{CLOCK_RESTART_STATES} states in a row older than "
                         f"{self.gate.restarted_from_ns} ns: the state clock restarted at "
                         f"{stamp_ns} ns", stamp_ns=stamp_ns)
            self.last_decision_ns = None
        if arrival is Arrival.RESEND:
            if self.gate.owns(stamp_ns):
                self._command(out, self.effort, stamp_ns)   # the plant did not get it: again
            return out
        if error is None:
            self._last_good = payload
        if self.state_lost:
            self.state_lost = False
            self.last_decision_ns = None        # replan from wherever it is now
            self._status(out, StatusEvent.STATE_RESTORED, self._active_phase(), "ok",
                         "joint states are back")
        if self.gate.owns(stamp_ns):
            self._control(out, stamp_ns, payload)
        elif self._deferred_reason is not None and error is None:
            self._follow_deferral(out, stamp_ns, now_s)
        elif error is not None and error != self._reported_bad:
            # Not in charge: nothing to command, but say so once per kind of fault (tables
            # for another robot would otherwise start silently).
            self._status(out, StatusEvent.BAD_STATE, self._active_phase(), "error",
                         f"joint state refused: {error}", reason=error)
        self._reported_bad = error
        return out

    def on_target(self, activation_ns: int, target, target_id: str, now_s: float,
                  error: str | None = None) -> list:
        """A target (q then q̇) taking effect at plant time ``activation_ns`` (0: at once), or
        ``error``: why the message was unreadable."""
        out = []
        if error is None:
            result = self.core.check_target(target)
            if result is not TargetStatus.ACCEPTED:
                error, reason = (f"target {list(target)} rejected: {result.value}",
                                 result.value)
        else:
            reason = TargetStatus.INVALID.value
        if error is not None:
            # The target in effect, if any, stays; nothing is handed over.
            self._status(out, StatusEvent.REJECTED, StatusPhase.REJECTED, "error",
                         f"target {target_id}: {error}", target_id=target_id, reason=reason,
                         target=target if error is None else None)
            return out
        target = tuple(float(x) for x in target)
        if self.pending is not None:
            old = self.pending
            self._status(out, StatusEvent.SUPERSEDED, StatusPhase.SUPERSEDED, "warn",
                         f"target {old.target_id} replaced by {target_id} before it took "
                         f"effect", target_id=old.target_id, target=old.target)
        self.pending = _Pending(int(activation_ns), target, target_id)
        self._status(out, StatusEvent.TARGET_RECEIVED, StatusPhase.PENDING, "ok",
                     f"target {target_id} {list(target)} takes effect at "
                     f"{activation_ns * 1e-9:.3f} s", target_id=target_id, target=target)
        self._deferred_reason = self._deferred_since_ns = None
        if not self.gate.owner:
            # Every new target asks again, with its own activation time: fine motion takes the
            # latest request, so an earlier target is never held up by a later one. Unless
            # the arm is where no move to it can start (and no request is in flight, which
            # fine motion may already act on): then it waits for the arm (on_state).
            blocked = None if self.awaiting_release else self._start_blocked(target)
            if blocked is None:
                self._release(out, now_s)
            else:
                self._defer(out, blocked)
        # As owner, the target takes effect at the first state from activation_ns (_control).
        return out

    def on_handoff(self, after_ns: int, now_s: float) -> list:
        """Fine motion yielded: this controller commands every state newer than ``after_ns``.
        Ignored unless a release was requested (a stale or stray handoff)."""
        out = []
        if not self.awaiting_release:
            return out
        self.awaiting_release = False
        self._release_sent_s = None
        self._deferred_reason = self._deferred_since_ns = None
        if self._last_state_s is None:
            self._last_state_s = now_s          # the state watchdog runs from now
        latest = self.gate.take(int(after_ns))
        if latest is not None:
            self._control(out, *latest)
        return out

    def tick(self, now_s: float) -> list:
        """Wall-clock duties: the state watchdog while in charge, and release retries."""
        out = []
        if (self.gate.owner and not self.state_lost and self._last_state_s is not None
                and now_s - self._last_state_s > self.state_timeout_s):
            self.state_lost = True
            self._command(out, self.zero, self.gate.last_commanded_ns)
            self._status(out, StatusEvent.STATE_LOST, StatusPhase.FAULT, "error",
                         f"no joint states for {self.state_timeout_s} s: zero effort")
        if (self.awaiting_release and self.pending is not None
                and self._release_sent_s is not None
                and now_s - self._release_sent_s >= self.release_retry_s):
            self._release(out, now_s)
        return out

    def fault(self, reason: str, now_s: float) -> list:
        """An error was caught at a callback boundary: stop, and leave the arm held.

        In charge: fine motion holds the newest plausible position clamped into the swath
        (zero effort if there is none); the target in effect and a pending one end with a
        ``fault`` status (phase ``stopped``)."""
        return self._stop(StatusEvent.FAULT, f"fault: {reason}")

    def shutdown(self) -> list:
        """The controller stops: as :meth:`fault`, with a ``shutdown`` status."""
        return self._stop(StatusEvent.SHUTDOWN, "shutting down")

    # ----------------------------------------------------------------- control
    def _control(self, out, stamp_ns, state):
        if self.pending is not None and stamp_ns >= self.pending.activation_ns:
            self._activate_pending(out, stamp_ns)
        if isinstance(state, _BadState):
            self._command(out, self.zero, stamp_ns)   # the state is unusable: no drive
            self.last_decision_ns = None              # decide afresh at the next good state
            self._status(out, StatusEvent.BAD_STATE, StatusPhase.FAULT, "error",
                         f"joint state refused: {state.reason}", stamp_ns=stamp_ns,
                         reason=state.reason)
            return
        if self.core.phase is not Phase.MOVING:
            # In charge, but no target in effect yet (it waits for its activation time).
            self._command(out, self.zero, stamp_ns)
            return
        due = (self.last_decision_ns is None
               or stamp_ns - self.last_decision_ns >= self.dt_cell_ns - self.period_ns // 2)
        if not due:
            self._command(out, self.effort, stamp_ns)     # hold the input for the rest of Δt
            return
        self.last_decision_ns = stamp_ns
        if self.target_started_ns is None:
            self.target_started_ns = stamp_ns
        decision = self.core.decide(state)
        if decision.input_index is None and self.pending is not None:
            # Done with this target while the next one waits: take it up now rather than
            # hand over and back (the handoff could cross a release request in flight).
            self._activate_pending(out, stamp_ns)
            self._control(out, stamp_ns, state)
            return
        if decision.event is Event.ARRIVED:
            target = self.core.target_state
            hold = self._hand_to_fine_motion(out, target[:self.n_joints],
                                             target[self.n_joints:], goal=True)
            self._status(out, StatusEvent.ARRIVED, StatusPhase.ARRIVED, "ok",
                         f"in target cell {decision.current_cell}: handed to fine motion",
                         decision=decision, stamp_ns=stamp_ns, hold=hold)
            return
        if decision.input_index is None:
            self._lost(out, stamp_ns, state, decision)
            return
        self._command(out, decision.effort, stamp_ns)
        self._status(out, StatusEvent(decision.event.value), StatusPhase.MOVING, "ok",
                     f"cell {decision.current_cell} → {decision.anticipated_cell}"
                     + (f", {decision.steps_to_go} Δt to go" if decision.steps_to_go >= 0
                        else ""), decision=decision, stamp_ns=stamp_ns)

    def _lost(self, out, stamp_ns, state, decision):
        """A loss (unreachable, outside the swath, or a deviation from a compiled move): fine
        motion is handed the target (``on_lost: target``) or a hold inside the swath; the
        status carries the state, the cell, the step and the hold's cell."""
        self.losses += 1
        loss = {"state": [float(x) for x in state],
                "step": (stamp_ns - self.target_started_ns) // self.dt_cell_ns,
                "move_step": self.core.lost_move_step}
        what = ("left the compiled move" if decision.phase is Phase.DEVIATED
                else decision.phase.value)
        where_lost = (f"{what} from cell {decision.current_cell} at step {loss['step']}"
                      + (f" (move step {loss['move_step']})" if loss["move_step"] is not None
                         else ""))
        if self.on_lost == "target":
            # Lost, and fine motion's law reaches the target from here: hand it the target
            # (an accepted target: its state is in a swath cell).
            target = self.core.target_state
            hold = self._hand_to_fine_motion(out, target[:self.n_joints],
                                             target[self.n_joints:], goal=True)
            cell = self._cell_of_hold(hold)
            self._status(out, StatusEvent.LOST, StatusPhase.RECOVERING, "warn",
                         f"{where_lost}: fine motion takes the arm to the target "
                         + (f"(in swath cell {cell}; on_lost: target)" if cell != SINK else
                            "(in no swath cell; on_lost: target)"),
                         decision=decision, stamp_ns=stamp_ns, hold=hold, loss=loss)
            return
        # Unreachable, or outside the swath: fine motion holds the position clamped into the
        # swath, which brings an arm that left it back to where targets are accepted.
        hold = self._hand_to_fine_motion(out, state[:self.n_joints])
        cell = self._cell_of_hold(hold)
        if cell == SINK:
            where = "outside the swath: it has no rest cell to hold in"
        elif decision.phase is Phase.OUTSIDE_SWATH:
            where = f"back inside the swath, in cell {cell}"
        else:
            where = f"here, in cell {cell}"
        phase = (StatusPhase.UNREACHABLE if decision.phase is Phase.DEVIATED
                 else StatusPhase(decision.phase.value))
        self._status(out, StatusEvent.LOST, phase, "error",
                     f"{where_lost}: fine motion holds "
                     f"{[round(q, 4) for q in hold[:self.n_joints]]} ({where})",
                     decision=decision, stamp_ns=stamp_ns, hold=hold, loss=loss)

    def _cell_of_hold(self, hold) -> int:
        """The swath cell of the state fine motion is to hold (SINK: none)."""
        return int(self.core.tables.grid.cell_of(tuple(hold)))

    def _activate_pending(self, out, stamp_ns):
        pending, self.pending = self.pending, None
        if self.core.phase is Phase.MOVING:
            self._status(out, StatusEvent.PREEMPTED, StatusPhase.PREEMPTED, "ok",
                         f"target {self.target_id} replaced by {pending.target_id}",
                         stamp_ns=stamp_ns)
        self.core.set_target(pending.target)      # checked when it was received
        self.target_id = pending.target_id
        self.target_started_ns = None
        self.last_decision_ns = None

    def _stop(self, event, message):
        out = []
        if self.pending is not None:
            old, self.pending = self.pending, None
            self._status(out, event, StatusPhase.STOPPED, "error",
                         f"target {old.target_id}: {message} before it took effect",
                         target_id=old.target_id, target=old.target)
        hold = None
        if self.gate.owner or self.awaiting_release:
            # In charge, or fine motion may be about to yield to us: it holds instead (a
            # handoff to fine motion also cancels a release it has not acted on yet).
            if self._last_good is not None:
                hold = self._hand_to_fine_motion(out, self._last_good[:self.n_joints])
            elif self.gate.owner:
                self._command(out, self.zero, self.gate.last_stamp_ns)
        self.awaiting_release = False
        self._deferred_reason = self._deferred_since_ns = None
        moving = self.core.phase is Phase.MOVING
        self.core.clear_target()
        self.last_decision_ns = None
        phase = StatusPhase.STOPPED if moving else StatusPhase.IDLE
        level = "error" if moving or event is StatusEvent.FAULT else "ok"
        self._status(out, event, phase, level,
                     message + (f": fine motion holds {list(hold[:self.n_joints])}" if hold
                                else ""), hold=hold)
        return out

    # ----------------------------------------------------------------- outputs
    def _command(self, out, effort, stamp_ns):
        self.effort = effort
        out.append(Command(effort, stamp_ns))
        self.gate.commanded(stamp_ns)

    def _hand_to_fine_motion(self, out, positions, velocities=None, *, goal=False) -> tuple:
        """Hand control over with a hold target inside the swath; returns the target.

        ``goal``: an accepted target (in a cell already), kept as it is within the swath's
        position range; otherwise a measured position, clamped to where holding is safe."""
        if goal:
            q = tuple(min(max(float(x), lo), hi) for x, lo, hi in zip(
                positions, self.limits.position_lo, self.limits.position_hi))
        else:
            q = self._hold_in_a_cell(self.limits.safe_hold_position(positions))
        qd = tuple(float(v) if math.isfinite(v) else 0.0 for v in velocities) \
            if velocities is not None else (0.0,) * self.n_joints
        target = q + qd
        out.append(Handoff(self.gate.give_up(), target))
        return target

    def _hold_in_a_cell(self, q) -> tuple:
        """``q`` if at rest there is in a swath cell; else the first such position on the way
        to the middle of the swath (the swath mask need not fill its box); else the nearest
        centre of a rest cell (in a sparse 6-D tube a straight line can miss every cell);
        ``q`` itself only if the swath holds no rest state at all (:meth:`holds_in_a_cell`
        then says so)."""
        grid, rest = self.core.tables.grid, (0.0,) * self.n_joints
        if grid.cell_of(q + rest) != SINK:
            return q
        middle = [0.5 * (lo + hi) for lo, hi in zip(self.limits.position_lo,
                                                     self.limits.position_hi)]
        for k in range(1, _HOLD_SEARCH_STEPS + 1):
            f = k / _HOLD_SEARCH_STEPS
            candidate = tuple(a + f * (m - a) for a, m in zip(q, middle))
            if grid.cell_of(candidate + rest) != SINK:
                return candidate
        positions = self._rest_positions
        if positions.shape[0] == 0:
            return q
        distance = np.max(np.abs(positions - np.asarray(q, float)) / self._rest_scale, axis=1)
        return tuple(float(x) for x in positions[int(np.argmin(distance))])

    def _start_blocked(self, target) -> str | None:
        """Why no move to the accepted ``target`` can start from the newest plausible state
        (a :class:`StartStatus` value: ``outside_swath``, ``unreachable``), or None: it can,
        or there is no state yet (the first decision will tell)."""
        if self._last_good is None:
            return None
        status = self.core.start_status(self._last_good, target)
        return None if status is StartStatus.STARTABLE else status.value

    def _defer(self, out, reason):
        """The pending target waits for the arm: a ``deferred`` status with the reason."""
        first = self._deferred_reason is None
        self._deferred_reason = reason
        if first:
            self.deferrals += 1
            self._deferred_since_ns = max(self.pending.activation_ns,
                                          self.gate.last_stamp_ns or 0)
        where = ("outside the swath" if reason == StartStatus.OUTSIDE_SWATH.value
                 else "in a cell with no schedule to it")
        self._status(out, StatusEvent.DEFERRED, StatusPhase.PENDING, "warn",
                     f"target {self.pending.target_id} deferred: the arm is {where} (fine "
                     f"motion has it); it starts once the arm is where it can (at most "
                     f"{self.return_wait_s:g} s of plant time)",
                     target_id=self.pending.target_id, target=self.pending.target,
                     reason=reason)

    def _follow_deferral(self, out, stamp_ns, now_s):
        """A plausible state while the pending target waits for the arm: ask for control if
        it can start from here, or once it has waited ``return_wait_s`` (plant time)."""
        reason = self._start_blocked(self.pending.target)
        waited_s = (stamp_ns - self._deferred_since_ns) * 1e-9
        if reason is not None and waited_s < self.return_wait_s:
            if reason != self._deferred_reason:
                self._defer(out, reason)            # a new reason is reported, once
            return
        # It can start (or has waited long enough: its first decision reports the loss).
        self._deferred_reason = self._deferred_since_ns = None
        self._release(out, now_s)

    def holds_in_a_cell(self, hold) -> bool:
        """Is the rest state at ``hold`` (positions) in a swath cell? (The velocities of
        ``hold``, if any, are not used: at rest.)"""
        return self.core.tables.grid.cell_of(tuple(hold[:self.n_joints])
                                              + (0.0,) * self.n_joints) != SINK

    def _rest_cells(self):
        """((k, n) positions, (n,) scale): the centres of the swath cells that hold their
        centre position at rest and lie within the safe hold range, and the swath cells'
        median position side per joint (the distance's units)."""
        grid, n = self.core.tables.grid, self.n_joints
        ids = np.arange(1, grid.n_cells + 1)
        lower, upper = grid.lower_upper(ids)
        centres = 0.5 * (lower + upper)[:, :n]
        states = np.concatenate([centres, np.zeros_like(centres)], axis=1)
        keep = np.asarray(grid.cells_of(states)) == ids
        limits = self.limits
        lo = np.asarray(limits.hold_lo if limits.hold_lo is not None else limits.position_lo)
        hi = np.asarray(limits.hold_hi if limits.hold_hi is not None else limits.position_hi)
        keep &= np.all((centres >= lo) & (centres <= hi), axis=1)
        scale = (np.median((upper - lower)[:, :n], axis=0) if ids.size
                 else np.ones(n))
        return np.unique(centres[keep], axis=0), scale

    def _release(self, out, now_s):
        self.awaiting_release = True
        self._release_sent_s = now_s
        out.append(ReleaseRequest(self.pending.activation_ns))

    def _active_phase(self) -> StatusPhase:
        phase = self.core.phase
        if phase is Phase.MOVING:
            return StatusPhase.MOVING
        if phase is Phase.DEVIATED:
            return StatusPhase.RECOVERING     # only with on_lost: target (move_deviation)
        return StatusPhase.IDLE if phase is Phase.IDLE else StatusPhase(phase.value)

    def _status(self, out, event, phase, level, message, *, decision=None, stamp_ns=None,
                target_id=None, target=None, reason=None, hold=None, loss=None):
        # Fields about the target in effect only when the status names it.
        active = target_id is None or (target_id == self.target_id and self.pending is None)
        core = self.core
        if active:
            target = core.target_state
            target_cell = core.target_cell
        else:
            target_cell = core.tables.grid.cell_of(target) if target is not None and len(
                target) == 2 * self.n_joints and all(map(math.isfinite, target)) else 0
        status = {"stamp_ns": self.gate.last_stamp_ns if stamp_ns is None else stamp_ns,
                  "phase": phase.value, "event": event.value, "level": level,
                  "message": message,
                  "target_id": self.target_id if target_id is None else target_id,
                  "reason": reason, "owner": self.gate.owner,
                  "target": list(target) if target is not None else [],
                  "target_cell": int(target_cell),
                  "replans": core.replans if active else 0,
                  "target_started_ns": self.target_started_ns if active else None}
        if hold is not None:
            status["hold"] = list(hold)
            status["hold_cell"] = self._cell_of_hold(hold)
        if loss is not None:
            status.update(loss)
        if decision is not None:
            status.update(current_cell=decision.current_cell,
                          anticipated_cell=decision.anticipated_cell,
                          steps_to_go=decision.steps_to_go, input_index=decision.input_index,
                          target_cell=decision.target_cell or status["target_cell"],
                          replans=decision.replans, effort=list(self.effort))
            if decision.nominal_cells:
                status["nominal_cells"] = list(decision.nominal_cells)
        self.last_status = status
        out.append(Status(status))
