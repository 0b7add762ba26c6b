"""The discrete-event gross-motion controller of the paper, as plain Python (no rclpy).

Once per Δt (:meth:`CellController.decide`): find the current cell; in the target set → hand
off to fine motion; in the anticipated cell → go on with the schedule; elsewhere → replan from
the cell it is in. Every decision is a handful of integer look-ups into the compiled tables.

Where the tables hold a compiled move (:mod:`cell_tables.pipeline.moves`) from the cell a target is
first planned in, the schedule is that move's open-loop law on the Δt grid: step k's effort
while the measured cell is the k-th anticipated one, the target handed over at its last step;
a deviation replans from the cell schedules, which take over for the rest of the move, or
(``move_deviation="fine_motion"``) hands the target to fine motion. With ``move_tracking``
(:mod:`cell_controller.core.move_tracking`) a step's effort is corrected towards the move's
reference state, and the move goes on while the error stays in the tracking tube, step by
step in time, instead of while the cell is the anticipated one.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import math
import sys
import typing

import numpy as np

from cell_controller.core.move_replanning import MoveReplanning, ParametricArm, ReplannedMove
from cell_tables.errors import ConfigError, DimensionError
from cell_tables.pipeline.cells import SINK
from cell_tables.pipeline.schedules import UNREACHABLE, PlanStatus
from cell_tables.pipeline.tables import CellMapTables

_log = logging.getLogger(__name__)


class Phase(enum.Enum):
    """What the gross-motion controller is doing."""

    IDLE = "idle"                    # no target
    MOVING = "moving"                # executing a schedule
    ARRIVED = "arrived"              # in the target cell: control handed to fine motion
    UNREACHABLE = "unreachable"      # no schedule from the current cell: hold
    OUTSIDE_SWATH = "outside_swath"  # the state left the cells: hold
    DEVIATED = "deviated"            # left a compiled move: fine motion takes it to the target


class Event(enum.Enum):
    """What the last decision did (for status and recordings)."""

    NONE = "none"                    # no target: nothing decided
    PLANNED = "planned"              # first plan for a new target
    ON_PLAN = "on_plan"              # in the anticipated cell: schedule goes on
    REPLANNED = "replanned"          # elsewhere: new plan from the cell it is in
    ARRIVED = "arrived"
    LOST = "lost"                    # unreachable or outside the swath


class TargetStatus(enum.Enum):
    ACCEPTED = "accepted"
    OUTSIDE_SWATH = "outside_swath"  # the target state is in no cell
    NO_SCHEDULE = "no_schedule"      # the target cell was not compiled as a target
    INVALID = "invalid"              # wrong length or non-finite values


class StartStatus(enum.Enum):
    """Can a move to an accepted target start from the arm's state now?
    (:meth:`CellController.start_status`; a target that is not accepted is refused instead.)"""

    STARTABLE = "startable"
    OUTSIDE_SWATH = "outside_swath"  # the state is in no cell, nor within the halo
    UNREACHABLE = "unreachable"      # the state's cell has no schedule to the target


#: The interpreter's thread switch interval (s) while moves are re-planned on a worker
#: thread (see :meth:`CellController._start_replanning`).
REPLAN_SWITCH_INTERVAL_S = 2e-4

#: ``Decision.input_index`` of a compiled move's step (its effort is not a bang-bang input).
MOVE_STEP = -1


class Decision(typing.NamedTuple):
    """One Δt decision. ``input_index`` is None when no input is to be applied, the bang-bang
    input's index, or ``MOVE_STEP`` for a compiled move's step; ``effort`` (N·m per joint) is
    what to apply whenever ``input_index`` is not None.

    A NamedTuple rather than a frozen dataclass: built once per Δt on the hot path, where a
    frozen dataclass's __init__ alone costs several µs.
    """

    phase: Phase
    event: Event
    input_index: int | None
    current_cell: int
    anticipated_cell: int
    target_cell: int
    steps_to_go: int
    replans: int
    nominal_cells: tuple = ()        # the anticipated cell sequence, on a target's first plan
    effort: tuple | None = None


class CellController:
    """Discrete-event controller over compiled :class:`CellMapTables`.

    Parameters
    ----------
    tables : CellMapTables
        Loaded once at start-up.
    policy : {"generalized", "nominal"}
        ``"generalized"``: the generalized-mapping schedules, whichever objective they were
        compiled for (minimum expected time by default; robust to where in a cell the state
        is). ``"nominal"``: the simple-cell-mapping minimum-time schedules of the paper, with
        their switch bookkeeping (compiled only with ``schedules.nominal: true``).

    move_tracking : MoveTracking, MoveReplanning or None
        How the compiled moves are followed in closed loop. A
        :class:`~cell_controller.core.move_tracking.MoveTracking`: the feed-forward corrected
        by computed torque towards each step's reference state, the move left when the error
        leaves the tube (needs tables whose moves carry their reference states, format 6 on).
        A :class:`~cell_controller.core.move_replanning.MoveReplanning`: each move re-planned
        every period on the payload and friction identified during it, on a worker thread one
        period ahead (:class:`~cell_controller.core.move_replanning.ReplannedMove`), wherever
        the arm is, in the swath or not, until the plan has run out: then it arrives (needs
        an arm with a payload point, a :class:`~cell_tables.serial_arm.SerialArm`). None
        (default): open loop, as compiled, while the measured cell is the anticipated one.

    move_deviation : {"cells", "fine_motion"}
        What a deviation from a compiled move does (:data:`MOVE_DEVIATIONS`): ``"cells"``
        replans from the cell schedules; ``"fine_motion"`` ends the gross motion with a
        ``LOST`` decision in phase ``DEVIATED`` (no input), for a supervisor that then hands
        fine motion the target itself (``on_lost: target``). Under a plant that differs from
        the model (PUMA: a 2 kg payload and friction) the move deviates within a few steps,
        and the cell schedules from there switch on the cells' sides (chatter) and hand over
        moving fast, which fine motion then takes longer to settle than from the deviation.

    A target state is served by a compiled target set that holds its cell: at the first
    decision for it, among the sets holding it, the nearest whose compiled target lies at or
    beyond the target in the direction of approach from the measured state (per joint, short
    by at most :attr:`APPROACH_TOLERANCE_RAD`; :meth:`CellMapTables.slot_for_target`), so the
    arm does not stop short of it by a set's width. Arrival is entering that set, then fine
    motion takes the state to the exact target.
    """

    POLICIES = ("generalized", "nominal")
    MOVE_DEVIATIONS = ("cells", "fine_motion")
    #: A compiled move goes on from a step up to this many steps from the expected one
    #: whose anticipated cell the measured cell is (0: the expected step only).
    MOVE_RESYNC_STEPS = 2
    #: A target planned from within this of a compiled move's start (rad, then rad/s, per
    #: joint) takes that move even from the next cell: a rest configuration may lie on a
    #: cell's side, and a settled arm a few µrad across it.
    MOVE_START_TOLERANCE = (0.01, 0.05)
    #: How far (rad, per joint) a compiled target may lie short of the target, in the
    #: direction of approach, and still serve it first (the pendulum's every-cell tables:
    #: 0.006 rad, under a third of a 0.02 rad cell).
    APPROACH_TOLERANCE_RAD = 0.006

    def __init__(self, tables: CellMapTables, policy: str = "generalized", *,
                 move_deviation: str = "cells", move_tracking=None):
        if move_deviation not in self.MOVE_DEVIATIONS:
            raise ConfigError(f"move_deviation: expected one of {list(self.MOVE_DEVIATIONS)} "
                              f"instead of {move_deviation!r}")
        self.move_deviation = move_deviation
        if policy == "generalized":
            if tables.generalized is None:
                raise ConfigError("policy 'generalized' needs tables compiled with "
                                  "generalized schedules")
            self._schedules = tables.generalized
        elif policy == "nominal":
            if tables.schedules is None:
                raise ConfigError("policy 'nominal' needs tables compiled with "
                                  "schedules.nominal: true")
            self._schedules = tables.schedules
        else:
            raise ConfigError(f"policy: expected one of {self.POLICIES} instead of {policy!r}")
        self.tables, self.policy = tables, policy
        self._grid = tables.grid
        self.halo_cells = self._halo_of(tables)
        #: Decisions taken in the halo (the state outside the swath, in its nearest cell).
        self.halo_decisions = 0
        self._inputs = [tuple(row) for row in tables.model.bang_bang_inputs().tolist()]
        self._n_dims = tables.grid.n_dims
        #: Compiled moves followed, and those left on a deviation (for status and benchmarks).
        self.moves_started = 0
        self.move_deviations = 0
        #: The step of the compiled move at the last loss (the step expected when the
        #: measured cell was none of the anticipated ones), None if the last loss was not a
        #: deviation from a move (for the loss's status).
        self.lost_move_step = None
        self._moves = tables.moves if policy == "generalized" else None
        self.move_tracking = move_tracking
        #: Re-planned moves (``move_tracking`` a MoveReplanning): the estimated plant shared
        #: by every move, the worker thread the plans are made on, and the decisions that
        #: went on without their plan (its wait passed), over the moves done.
        self._replanning = self._replan_arm = self._replan_worker = self._replanner = None
        self.late_plans = 0
        #: The CPU time (ns) of each re-plan of the moves done (on the worker).
        self.replan_cpu_ns = []
        if isinstance(move_tracking, MoveReplanning):
            self._replanning, move_tracking = move_tracking, None
            if self._moves is not None:
                self._start_replanning(tables)
        if move_tracking is not None and self._moves is not None \
                and not self._moves.has_reference:
            raise ConfigError("move_tracking: the tables' compiled moves have no reference "
                              "states (compiled before table format 6); recompile them")
        # The model's small-batch evaluation (one state a call), its kernels compiled here,
        # not in the first tracked decision.
        self._tracking_model = None
        if move_tracking is not None and self._moves is not None:
            self._tracking_model = tables.model.small_batch_model()
            if not callable(getattr(self._tracking_model, "mass_matrix", None)):
                raise ConfigError(f"move_tracking: needs a model with a mass matrix; "
                                  f"{tables.model.kind} has none")
            self._tracking_model.mass_matrix(np.zeros(tables.model.n_joints))
        # Per move its reference states as tuples, for the tracked steps (empty untracked).
        self._move_references = [] if self._moves is None or move_tracking is None else [
            [tuple(row) for row in self._moves.reference_states(m).tolist()]
            for m in range(self._moves.n_moves)]
        # Each move's efforts as floats once, here: a step is then one comparison and a list
        # index, no arithmetic.
        self._move_steps = [] if self._moves is None else [
            ([tuple(row) for row in tables.moves.efforts_nm(m, tables.model.effort_limits)
              .tolist()],
             tables.moves.steps_of(m)[1].tolist()) for m in range(tables.moves.n_moves)]
        n = tables.model.n_joints
        self._start_tolerance = ((self.MOVE_START_TOLERANCE[0],) * n
                                 + (self.MOVE_START_TOLERANCE[1],) * n)
        self.clear_target()

    @property
    def move_replanning(self) -> MoveReplanning | None:
        """The moves' re-planning (its period the tables' Δt), or None."""
        return self._replanning

    def _start_replanning(self, tables) -> None:
        """The re-planner's estimated plant (its kernels compiled now, not in a decision) and
        its worker thread; its period is the tables' Δt, the moves' grid."""
        from concurrent.futures import ThreadPoolExecutor

        settings = dataclasses.replace(self._replanning.settings, period_s=tables.dt_cell_s)
        self._replanning = dataclasses.replace(self._replanning, settings=settings)
        self._replan_arm = ParametricArm(tables.model,
                                         settings.coulomb_smoothing_rads).warm_up(settings)
        self._replan_worker = ThreadPoolExecutor(1, thread_name_prefix="move_replanning")
        # The worker's Python steps between its compiled (GIL-free) calls take the GIL back
        # from a busy loop thread only at the interpreter's switch interval, 5 ms by default:
        # a few of those per re-plan made the long moves' re-plans 4–5× slower than inline.
        sys.setswitchinterval(min(sys.getswitchinterval(), REPLAN_SWITCH_INTERVAL_S))

    def with_policy(self, policy: str) -> "CellController":
        """A fresh controller of the same kind and options over the same tables, following
        ``policy``'s schedules (ConfigError if the tables or the kind have none)."""
        return CellController(self.tables, policy, move_deviation=self.move_deviation,
                              move_tracking=self._replanning or self.move_tracking)

    @staticmethod
    def _halo_of(tables) -> float:
        """The compile's halo in median cell sides (sparse tables' ``exit_halo_cells``; 0
        without one), with the grid's nearest-cell index built now, not in a decision."""
        halo = (tables.info or {}).get("exit_halo_cells", 0.0)
        if (isinstance(halo, bool) or not isinstance(halo, (int, float))
                or not (math.isfinite(halo) and halo >= 0.0)):
            raise ConfigError(f"tables: exit_halo_cells: expected a finite number ≥ 0 "
                              f"instead of {halo!r}")
        if halo > 0.0:
            if not callable(getattr(tables.grid, "nearest_cells", None)):
                raise ConfigError(f"tables: exit_halo_cells {halo} needs a grid with "
                                  f"nearest_cells; {type(tables.grid).__name__} has none")
            tables.grid.nearest_cells(np.zeros((0, tables.grid.n_dims)))   # builds the index
        return float(halo)

    def cell_of(self, state) -> int:
        """The cell a decision for ``state`` uses: the grid's, else (outside the swath) the
        nearest cell within the compile's halo, else ``SINK``.

        The compile maps a sample that leaves the swath within ``halo_cells`` median cell
        sides of a centre to that cell (:func:`cell_tables.pipeline.transitions.map_chunk`), so
        its schedules assume the policy goes on from there; online the same rule keeps a
        state that grazes the tube's surface on its schedule instead of losing it."""
        cell = self._grid.cell_of(state)
        return self._in_halo(state) if cell == SINK else cell

    def _in_halo(self, state) -> int:
        """The nearest cell within the halo of ``state`` (in no cell), else ``SINK``."""
        if self.halo_cells <= 0.0 or not all(map(math.isfinite, state)):
            return SINK
        return int(self._grid.nearest_cells(np.asarray(state, float)[None],
                                            self.halo_cells)[0])

    # ----------------------------------------------------------------- target
    def clear_target(self) -> None:
        self._slot = None
        self._approach_chosen = False
        self.target_state = None
        self.target_cell = SINK
        self._reset_plan()
        self._planned = False
        self.replans = 0
        self.phase = Phase.IDLE

    def _reset_plan(self):
        self._move, self._move_step = None, 0
        if self._replanner is not None:
            self.late_plans += self._replanner.late_plans
            self.replan_cpu_ns.extend(self._replanner.replan_cpu_ns)
        self._replanner = None
        self._anticipated = None
        self._prev_slot = self._schedules.fresh_prev_slot
        self._switches_left = self._schedules.fresh_switches

    def _target_slot(self, target_state):
        if len(target_state) != self._n_dims:
            return TargetStatus.INVALID, None, SINK
        if not all(math.isfinite(x) for x in target_state):
            return TargetStatus.INVALID, None, SINK
        cell = self._grid.cell_of(target_state)
        if cell == SINK:
            return TargetStatus.OUTSIDE_SWATH, None, cell
        slot = self.tables.slot_for_target(target_state)
        if slot is None:
            return TargetStatus.NO_SCHEDULE, None, cell
        return TargetStatus.ACCEPTED, slot, cell

    def check_target(self, target_state) -> TargetStatus:
        """Would :meth:`set_target` accept ``target_state``? (Changes nothing.)"""
        return self._target_slot(target_state)[0]

    def start_status(self, state, target_state) -> StartStatus:
        """Could a move to ``target_state`` (accepted by :meth:`check_target`) start from the
        measured ``state``? Changes nothing: a compiled move from the state's cell or within
        :attr:`MOVE_START_TOLERANCE` of its start, or a schedule from the state's cell, makes
        it startable. Raises DimensionError for a state of the wrong length and ConfigError
        for a target the tables refuse."""
        if len(state) != self._n_dims:
            raise DimensionError(f"state: expected {self._n_dims} values instead of "
                                 f"{len(state)}")
        status, _, _ = self._target_slot(target_state)
        if status is not TargetStatus.ACCEPTED:
            raise ConfigError(f"start_status: target {list(target_state)} is not accepted "
                              f"({status.value})")
        # The set the first decision would serve it with, approached from this state.
        slot = self.tables.slot_for_target(target_state, approach_from=state,
                                           tolerance_rad=self.APPROACH_TOLERANCE_RAD)
        cell = self.cell_of(state)
        if cell == SINK:
            return StartStatus.OUTSIDE_SWATH
        if self._moves is not None and (
                self._moves.find(cell, slot) is not None
                or self._moves.near(state, slot, self._start_tolerance) is not None):
            return StartStatus.STARTABLE
        u, steps, _ = self._schedules.lookup(slot, cell, self._schedules.fresh_prev_slot,
                                             self._schedules.fresh_switches)
        return (StartStatus.UNREACHABLE if u == UNREACHABLE and steps != 0
                else StartStatus.STARTABLE)

    def set_target(self, target_state) -> TargetStatus:
        """Take a target state (q then q̇) from the planner; a new target pre-empts the old."""
        status, slot, cell = self._target_slot(target_state)
        if status is not TargetStatus.ACCEPTED:
            return status
        self.clear_target()
        self._slot, self.target_cell = slot, cell
        self.target_state = tuple(float(x) for x in target_state)
        self.phase = Phase.MOVING
        # One look-up now builds the target's schedule rows (a table may build them lazily):
        # here, not in the first period's decision, and before the node freezes its heap.
        self._schedules.lookup(slot, cell, self._schedules.fresh_prev_slot,
                               self._schedules.fresh_switches)
        return TargetStatus.ACCEPTED

    def effort_of(self, input_index: int) -> tuple:
        """Effort per joint (N·m) of a bang-bang input index (a compiled move's step,
        ``MOVE_STEP``, has its effort in :attr:`Decision.effort` only)."""
        if not 0 <= input_index < len(self._inputs):
            raise DimensionError(f"input_index: expected 0…{len(self._inputs) - 1} instead of "
                                 f"{input_index} (a move step's effort is Decision.effort)")
        return self._inputs[input_index]

    # ----------------------------------------------------------------- decision
    def decide(self, state) -> Decision:
        """One Δt decision for the measured ``state`` (q then q̇; length checked)."""
        if len(state) != self._n_dims:
            raise DimensionError(f"state: expected {self._n_dims} values instead of "
                                 f"{len(state)}")
        cell = self._grid.cell_of(state)
        if cell == SINK and self.halo_cells > 0.0:
            cell = self._in_halo(state)
            if cell != SINK and self._slot is not None:
                self.halo_decisions += 1
                _log.debug("state outside the swath, decided in its nearest cell %d", cell)
        if self._slot is None:
            return self._decision(Event.NONE, None, cell, SINK, 0)
        if not self._approach_chosen:
            # The set serving the target, now that the state it is approached from is known.
            self._approach_chosen = True
            self._slot = self.tables.slot_for_target(
                self.target_state, approach_from=state,
                tolerance_rad=self.APPROACH_TOLERANCE_RAD)
        self.lost_move_step = None
        if self._replanner is not None:
            # A re-planned move goes on wherever the arm is, in the swath or out of it: its
            # law is the measured state's, not the compiled cells'.
            return self._move_decision(cell, Event.ON_PLAN, state)
        if cell == SINK:
            self.phase = Phase.OUTSIDE_SWATH
            self.lost_move_step = self._move_step if self._move is not None else None
            self._reset_plan()
            return self._decision(Event.LOST, None, cell, SINK, UNREACHABLE)
        if not self._planned and self._moves is not None:
            move = self._moves.find(cell, self._slot)
            if move is None:
                move = self._moves.near(state, self._slot, self._start_tolerance)
            if move is not None:
                self._planned, self._move = True, move
                self.moves_started += 1
                if self._replan_arm is not None:
                    self._replanner = ReplannedMove(
                        None, self._moves.efforts_nm(move, self.tables.model.effort_limits),
                        self._replanning.settings, arm=self._replan_arm,
                        worker=self._replan_worker, wait_s=self._replanning.wait_s)
                    self._replanner.reset(self.target_state)
                return self._move_decision(cell, Event.PLANNED, state)
        if self._move is not None:
            if self.move_tracking is not None:
                if self._in_tracking_tube(state):
                    return self._move_decision(cell, Event.ON_PLAN, state)
            else:
                cells, k = self._move_steps[self._move][1], self._move_step
                for step in self._resync_order(k, len(cells)):
                    if cells[step] == cell:
                        self._move_step = step
                        return self._move_decision(cell, Event.ON_PLAN)
            self.move_deviations += 1
            self.lost_move_step = self._move_step
            _log.debug("compiled move %d left at step %d in cell %d", self._move,
                       self._move_step, cell)
            self._reset_plan()
            if self.move_deviation == "fine_motion":
                self.phase = Phase.DEVIATED
                self._slot = None
                return self._decision(Event.LOST, None, cell, SINK, UNREACHABLE)
        if cell == self._anticipated:
            event, prev, left = Event.ON_PLAN, self._prev_slot, self._switches_left
        else:
            # First plan, or off the anticipated cell: a fresh schedule from the cell it is in.
            event = Event.REPLANNED if self._planned else Event.PLANNED
            prev, left = self._schedules.fresh_prev_slot, self._schedules.fresh_switches
        u, steps, anticipated = self._schedules.lookup(self._slot, cell, prev, left)
        if steps == 0:
            return self._arrive(cell)
        if u == UNREACHABLE:
            self.phase = Phase.UNREACHABLE
            self._reset_plan()
            return self._decision(Event.LOST, None, cell, SINK, UNREACHABLE)
        nominal = ()
        if event is Event.PLANNED:
            # The anticipated cell sequence, for status and recordings: once per target (a
            # walk of the schedule; replans, on the hot path, look up the next cell only).
            self._planned = True
            plan = self._schedules.plan(self._slot, cell)
            nominal = plan.cells if plan.status is PlanStatus.OK else ()
        elif event is Event.REPLANNED:
            self.replans += 1
        self.phase = Phase.MOVING
        self._prev_slot, self._switches_left = self._schedules.next_state(prev, left, u)
        self._anticipated = anticipated
        return self._decision(event, u, cell, anticipated, steps, nominal, self._inputs[u])

    def _resync_order(self, k, n_cells):
        """The steps whose anticipated cell may take the measured one, nearest to ``k``
        first: a plant a little slower or faster than the model reaches a cell of the move
        a step or two late or early, and then goes on from that step (the switches then
        follow the cells, not the clock)."""
        order = [k]
        for offset in range(1, self.MOVE_RESYNC_STEPS + 1):
            order.extend(s for s in (k - offset, k + offset) if 0 <= s < n_cells)
        return order

    def _in_tracking_tube(self, state) -> bool:
        """A tracked move: is ``state`` within the tube around the reference of the step due
        now (after its last step: at its end, handed over whatever the error)?"""
        references = self._move_references[self._move]
        k = self._move_step
        return k >= len(references) or self.move_tracking.inside(references[k], state)

    def _arrive(self, cell) -> Decision:
        self.phase = Phase.ARRIVED
        self._reset_plan()
        self._slot = None
        return self._decision(Event.ARRIVED, None, cell, SINK, 0)

    def _move_decision(self, cell, event, state=None) -> Decision:
        """Step ``self._move_step`` of the compiled move, whose anticipated cell ``cell`` is
        (tracked: its effort corrected towards the step's reference from ``state``)."""
        efforts, cells = self._move_steps[self._move]
        k = self._move_step
        if self._replanner is not None:
            return self._replanned_decision(cell, event, state, cells)
        if k == len(efforts):                     # its last step done, in the target's cell
            return self._arrive(cell)
        self._move_step = k + 1
        self.phase = Phase.MOVING
        nominal = tuple(cells) if event is Event.PLANNED else ()
        effort = efforts[k]
        if self.move_tracking is not None:
            effort = self.move_tracking.effort(self._tracking_model, effort,
                                               self._move_references[self._move][k], state)
        return self._decision(event, MOVE_STEP, cell, cells[k + 1], len(efforts) - k, nominal,
                              effort)

    def _replanned_decision(self, cell, event, state, cells) -> Decision:
        """A re-planned move's step: its plan's first, until the plan has run out; then the
        arrival, and fine motion holds the target. (Not the re-planner's own hold first: held
        until the arm was still, or within 1–10 mrad, the moves settled later on the PUMA's
        sets under the mismatch: the hold sticks on the Coulomb friction a few mrad out, and
        fine motion's servo takes those anyway.)"""
        replanner = self._replanner
        if replanner.plan_done:
            return self._arrive(cell)
        k = self._move_step
        self._move_step = k + 1
        self.phase = Phase.MOVING
        effort = tuple(replanner.effort(0.0, state).tolist())
        nominal = tuple(cells) if event is Event.PLANNED else ()
        return self._decision(event, MOVE_STEP, cell, cells[min(k + 1, len(cells) - 1)],
                              replanner.plan.n_steps + 1, nominal, effort)

    def _decision(self, event, u, cell, anticipated, steps, nominal=(), effort=None):
        # Positional: the hot path (keyword arguments cost measurably here).
        return Decision(self.phase, event, u, cell, anticipated, self.target_cell, steps,
                        self.replans, nominal, effort)
