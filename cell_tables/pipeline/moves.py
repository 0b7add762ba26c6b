"""The compiled moves: each task's open-loop minimum-time law on the Δt grid, in integer form.

The paper's controller is an open-loop optimal law with feedback monitoring and correction:
it keeps the scheduled input while the measured cell is the one anticipated, and replans from
the cell it is in on a deviation. The cell schedules alone switch where the cells' sides
fall, not where the optimum does (on the PUMA they chattered: 5 sign changes per joint and
move, against the optimum's 1–3). So for every compiled task (a start at rest, a compiled
target) the table also stores the move's law on the grid: the minimum-time optimum redone
with efforts held per Δt (:func:`cell_tables.arm.ocp.solve_bang_bang_seed` with
``objective="track_optimum"``), quantised to integer ticks, and the cell each step starts in
(the cells' own :meth:`cell_of`, the compile's halo included), found by integrating the
quantised efforts on the compile's model. Online
(:meth:`cell_controller.core.controller.CellController.decide`) a target whose current cell is
a move's start cell follows that move step by step while the measured cell is the anticipated
one; any other cell is a deviation, and the cell schedules take over from there.

Efforts are ticks of ``τmax / EFFORT_TICKS`` per joint (int16): the quantisation is 3·10⁻⁵
of the limit, and the anticipated cells are those of the quantised law, so the table holds
what is applied.

Optionally (table format 6 on) a move also stores its reference: the state each step starts
in on the compile's model under the quantised law, as int16 ticks (positions relative to the
move's start state in ``REFERENCE_POSITION_TICK_RAD``, velocities in
``REFERENCE_VELOCITY_TICK_RADS``). A controller that tracks the move
(:class:`cell_controller.core.move_tracking.MoveTracking`) corrects the step's effort by the
error to it, so that a plant a little off the model stays on the move instead of leaving it.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from ..errors import DimensionError, TableFileError, expect_shape, readonly
from ..models import simulate
from .cells import SINK

_log = logging.getLogger(__name__)

#: Effort resolution: ±EFFORT_TICKS is ±τmax.
EFFORT_TICKS = 32767
#: Reference positions: ticks of this (rad) relative to the move's start; ±32767 ticks is
#: ±6.55 rad, beyond any joint's travel (the quantisation, 1e-4 rad, is ≪ a 0.12 rad cell).
REFERENCE_POSITION_TICK_RAD = 2e-4
#: Reference velocities: ticks of this (rad/s); ±32.8 rad/s (the PUMA's moves peak at ~8).
REFERENCE_VELOCITY_TICK_RADS = 1e-3
#: Newton steps :func:`snap_bang_bang_to_grid` takes at most (it converges in 2–4).
_NEWTON_ITERATIONS = 12


@dataclasses.dataclass(frozen=True, eq=False)   # holds arrays
class CompiledMoves:
    """M compiled moves, their N_m steps concatenated.

    start_cells: (M,) int32, the cell a move starts from (its start state's, at rest).
    target_slots: (M,) int32, the compiled target (slot into the tables' target sets).
    n_steps: (M,) int32, N_m ≥ 1, the move's Δt steps.
    effort_ticks: (ΣN_m, n_joints) int16, the effort of each step in ticks of
    τmax / ``EFFORT_TICKS`` per joint (|ticks| ≤ EFFORT_TICKS).
    anticipated_cells: (ΣN_m + M,) int32, per move the N_m + 1 cells its steps start in and
    the one it ends in (its target's cell); never ``SINK``.
    start_states: (M, 2n) float64, [q (rad), q̇ (rad/s)] the move starts from (a task's start
    at rest): a target planned from a state within a tolerance of it but in the next cell
    (a rest configuration on a cell's side) takes the move too.
    names: (M,) task names, for logs and statuses (not used in a decision).
    reference_ticks: None, or (ΣN_m, 2n) int16, the state each step starts in on the
    compile's model under the quantised law: q − start q in ticks of
    ``REFERENCE_POSITION_TICK_RAD``, then q̇ in ticks of ``REFERENCE_VELOCITY_TICK_RADS``
    (:meth:`reference_states`).
    """

    start_cells: np.ndarray
    target_slots: np.ndarray
    n_steps: np.ndarray
    effort_ticks: np.ndarray
    anticipated_cells: np.ndarray
    start_states: np.ndarray
    names: tuple = ()
    reference_ticks: np.ndarray | None = None

    def __post_init__(self):
        for name, dtype in (("start_cells", np.int32), ("target_slots", np.int32),
                            ("n_steps", np.int32), ("effort_ticks", np.int16),
                            ("anticipated_cells", np.int32)):
            object.__setattr__(self, name, readonly(getattr(self, name), dtype))
        object.__setattr__(self, "start_states", readonly(self.start_states, np.float64))
        n_moves = self.start_cells.shape[0]
        expect_shape("start_states", self.start_states,
                     (n_moves, 2 * self.effort_ticks.shape[1]) if self.effort_ticks.ndim == 2
                     else (n_moves, None))
        expect_shape("target_slots", self.target_slots, (n_moves,))
        expect_shape("n_steps", self.n_steps, (n_moves,))
        if np.any(self.n_steps < 1):
            raise DimensionError(f"n_steps: expected every move ≥ 1 step instead of "
                                 f"{self.n_steps.tolist()}")
        total = int(self.n_steps.sum())
        expect_shape("effort_ticks", self.effort_ticks, (total, None))
        expect_shape("anticipated_cells", self.anticipated_cells, (total + n_moves,))
        if np.any(np.abs(self.effort_ticks.astype(np.int32)) > EFFORT_TICKS):
            raise DimensionError(f"effort_ticks: expected |ticks| ≤ {EFFORT_TICKS}")
        if np.any(self.anticipated_cells == SINK) or np.any(self.start_cells == SINK):
            raise DimensionError("compiled moves: a start or anticipated cell is the sink")
        if self.reference_ticks is not None:
            object.__setattr__(self, "reference_ticks", readonly(self.reference_ticks,
                                                                 np.int16))
            expect_shape("reference_ticks", self.reference_ticks,
                         (total, self.start_states.shape[1]))
        if self.names and len(self.names) != n_moves:
            raise DimensionError(f"names: expected {n_moves} instead of {len(self.names)}")
        object.__setattr__(self, "names", tuple(self.names))
        steps = np.concatenate([[0], np.cumsum(self.n_steps)]).astype(np.int64)
        object.__setattr__(self, "_step_offsets", steps)
        index = {}
        for move, key in enumerate(zip(self.start_cells.tolist(), self.target_slots.tolist())):
            index.setdefault(key, move)            # the first compiled move wins a tie
        object.__setattr__(self, "_index", index)

    @property
    def n_moves(self) -> int:
        return int(self.start_cells.shape[0])

    def find(self, start_cell: int, target_slot: int) -> int | None:
        """The move from ``start_cell`` to the target ``target_slot``, or None."""
        return self._index.get((start_cell, target_slot))

    def near(self, state, target_slot: int, tolerance) -> int | None:
        """The move to ``target_slot`` whose start state is nearest to ``state`` (2n,), if
        within ``tolerance`` (2n,) on every axis; else None."""
        candidates = np.flatnonzero(self.target_slots == target_slot)
        if candidates.size == 0:
            return None
        error = np.abs(self.start_states[candidates] - np.asarray(state, float))
        inside = np.all(error <= np.asarray(tolerance, float), axis=1)
        if not inside.any():
            return None
        return int(candidates[inside][np.argmin(error[inside].max(axis=1))])

    def steps_of(self, move: int) -> tuple:
        """(effort_ticks (N, n) int16, anticipated_cells (N + 1,) int32) of ``move``."""
        first, last = self._step_offsets[move], self._step_offsets[move + 1]
        return (self.effort_ticks[first:last],
                self.anticipated_cells[first + move:last + move + 1])

    @property
    def has_reference(self) -> bool:
        """Whether the moves carry their reference states (:meth:`reference_states`)."""
        return self.reference_ticks is not None

    def reference_states(self, move: int) -> np.ndarray:
        """(N, 2n) float64 [q (rad), q̇ (rad/s)]: the state each of ``move``'s steps starts in
        on the compile's model (to the ticks' resolution); raises without references."""
        if self.reference_ticks is None:
            raise TableFileError("compiled moves: no reference states (compiled before table "
                                 "format 6); recompile the tables to track the moves")
        first, last = self._step_offsets[move], self._step_offsets[move + 1]
        return _reference_from_ticks(self.reference_ticks[first:last], self.start_states[move])

    def efforts_nm(self, move: int, effort_limits) -> np.ndarray:
        """(N, n) float64, N·m: ``move``'s efforts as applied (ticks × τmax / EFFORT_TICKS)."""
        return self.steps_of(move)[0] * (np.asarray(effort_limits, float) / EFFORT_TICKS)

    def check_matches(self, n_cells: int, n_targets: int, n_joints: int) -> None:
        """Raise :class:`TableFileError` unless the moves fit tables of these sizes."""
        cells = np.concatenate([self.start_cells, self.anticipated_cells])
        if cells.size and (cells.min() < 1 or cells.max() > n_cells):
            raise TableFileError(f"compiled moves: expected cells in 1…{n_cells} instead of "
                                 f"{cells.min()}…{cells.max()}")
        if self.target_slots.size and (self.target_slots.min() < 0
                                       or self.target_slots.max() >= n_targets):
            raise TableFileError(f"compiled moves: expected target slots in 0…{n_targets - 1} "
                                 f"instead of {self.target_slots.min()}…"
                                 f"{self.target_slots.max()}")
        if self.effort_ticks.shape[1] != n_joints:
            raise TableFileError(f"compiled moves: expected {n_joints} joints instead of "
                                 f"{self.effort_ticks.shape[1]}")


def quantise_efforts(efforts_nm, effort_limits) -> np.ndarray:
    """(N, n) int16 ticks of ``efforts_nm`` (N, n) N·m, rounded and clipped to ±τmax."""
    limits = np.asarray(effort_limits, float)
    ticks = np.rint(np.asarray(efforts_nm, float) / limits * EFFORT_TICKS)
    return np.clip(ticks, -EFFORT_TICKS, EFFORT_TICKS).astype(np.int16)


def _reference_scale(n_joints: int) -> np.ndarray:
    """(2n,) the reference ticks' units: rad for positions, rad/s for velocities."""
    return np.repeat([REFERENCE_POSITION_TICK_RAD, REFERENCE_VELOCITY_TICK_RADS], n_joints)


def quantise_reference(states, start_state) -> np.ndarray:
    """(N, 2n) int16 ticks of ``states`` (N, 2n) relative to ``start_state`` (2n,)'s positions
    (velocities absolute); raises :class:`DimensionError` for a state beyond the ticks' range
    (a move of over 6.5 rad on a joint, or faster than 32 rad/s) or not finite."""
    states = np.asarray(states, float)
    n = states.shape[1] // 2
    relative = states.copy()
    relative[:, :n] -= np.asarray(start_state, float)[:n]
    ticks = np.rint(relative / _reference_scale(n))
    if not np.all(np.isfinite(ticks)) or np.any(np.abs(ticks) > EFFORT_TICKS):
        worst = np.abs(relative).max(axis=0)          # NaN where one is not finite
        raise DimensionError(f"reference states: expected |q − q_start| ≤ "
                             f"{EFFORT_TICKS * REFERENCE_POSITION_TICK_RAD:.2f} rad and |q̇| ≤ "
                             f"{EFFORT_TICKS * REFERENCE_VELOCITY_TICK_RADS:.1f} rad/s, finite, "
                             f"instead of up to {np.round(worst, 3).tolist()}")
    return ticks.astype(np.int16)


def _reference_from_ticks(ticks, start_state) -> np.ndarray:
    ticks = np.asarray(ticks)
    n = ticks.shape[1] // 2
    states = ticks * _reference_scale(n)
    states[:, :n] += np.asarray(start_state, float)[:n]
    return states


def snap_bang_bang_to_grid(model, start_state, target_state, reference_sign, t_star_s: float,
                           dt_cell_s: float, integration_step_s: float, *,
                           tolerance: float = 1e-6):
    """A bang-bang optimum's law on the Δt grid, by shooting: (N, n) efforts N·m, or None.

    ``reference_sign(t_s) → (..., n)`` is the optimum's effort sign (±1, 0 after T*) of a move
    of ``t_star_s`` s. Its N = ceil(T*/Δt) steps take the sign at full effort; the steps
    inside which a joint's sign changes (one interior effort stands in for a switch between
    grid times) and the last step are then solved for (Newton's method within the limits)
    so that the move ends at ``target_state``. None if that leaves more than ``tolerance``
    (rad, rad/s) after a few Newton steps: for the one-switch optimum of a one-joint plant
    (:mod:`cell_tables.optimum`) the two unknowns meet the two end conditions; a multi-joint
    optimum with interior arcs needs the OCP
    (:func:`cell_tables.arm.ocp.solve_bang_bang_seed`).
    """
    limits = np.asarray(model.effort_limits, float)
    n_steps = int(np.ceil(t_star_s / dt_cell_s - 1e-9))
    if n_steps < 1:
        return None
    starts_s = np.arange(n_steps) * dt_cell_s
    sign = np.asarray(reference_sign(starts_s), float).reshape(n_steps, -1)
    # A step inside which the sign changes (a switch, or T*) is solved for.
    changed = sign != np.asarray(reference_sign(starts_s + dt_cell_s * (1 - 1e-9)),
                                 float).reshape(n_steps, -1)
    changed[-1] = True
    efforts = sign * limits
    free = np.argwhere(changed)
    target = np.asarray(target_state, float)
    bound = limits[free[:, 1]]
    first = int(free[:, 0].min())
    # The steps before the first free one are fixed: integrated once.
    prefix = np.asarray(start_state, float)
    for effort in efforts[:first]:
        prefix = simulate(model, prefix, effort, dt_cell_s, integration_step_s)

    def end_errors(values):
        """(K, 2n) end-state errors of K candidate values (K, m), integrated as one batch."""
        trial = np.broadcast_to(efforts[first:], (len(values),) + efforts[first:].shape).copy()
        trial[:, free[:, 0] - first, free[:, 1]] = values
        state = np.broadcast_to(prefix, (len(values), prefix.size)).copy()
        for k in range(trial.shape[1]):
            state = simulate(model, state, trial[:, k], dt_cell_s, integration_step_s)
        return state - target

    # Newton's method within the limits, the Jacobian by forward differences, every
    # candidate of an iteration in one batched integration (a few per move).
    values = 0.5 * efforts[free[:, 0], free[:, 1]]
    step_nm = 1e-4 * bound
    for _ in range(_NEWTON_ITERATIONS):
        trials = np.vstack([values, values + np.diag(step_nm)])
        errors = end_errors(trials)
        if np.max(np.abs(errors[0])) <= tolerance:
            break
        jacobian = ((errors[1:] - errors[0]) / step_nm[:, None]).T
        values = np.clip(values + np.linalg.lstsq(jacobian, -errors[0], rcond=None)[0],
                         -bound, bound)
    else:
        errors = end_errors(values[None])
    residual = float(np.max(np.abs(errors[0])))
    if residual > tolerance:
        _log.warning("grid law: %d steps end %.2e from the target; none", n_steps, residual)
        return None
    efforts[free[:, 0], free[:, 1]] = values
    return efforts


def compile_moves(model, cell_of, moves, integration_step_s: float,
                  dt_cell_s: float, *, with_reference: bool = False) -> CompiledMoves | None:
    """The compiled moves of ``moves``, a sequence of ``(name, start_state (2n,),
    target_slot, efforts_nm (N, n))``: each law quantised, integrated on ``model`` (RK4 at
    ``integration_step_s``, held ``dt_cell_s``) from its start, and the cell of every step
    taken by ``cell_of(state) → cell id`` (the online rule). A move some step of which lands
    in no cell is left out (logged): the cell schedules serve it. None if none is left.
    ``with_reference``: the states of that integration at each step's start are kept too
    (:attr:`CompiledMoves.reference_ticks`)."""
    moves = list(moves)
    if not moves:
        return None
    ticks = [quantise_efforts(efforts, model.effort_limits) for _, _, _, efforts in moves]
    # Every move integrated at once, one batched step per Δt (rows are independent: each is
    # the state the move alone reaches; past its end a move coasts, and is read no further).
    n_max = max(len(t) for t in ticks)
    applied = np.zeros((n_max, len(moves), model.n_joints))
    for m, t in enumerate(ticks):
        applied[:len(t), m] = t * (model.effort_limits / EFFORT_TICKS)
    state = np.stack([np.asarray(start, float) for _, start, _, _ in moves])
    trajectory = [state]
    for k in range(n_max):
        state = simulate(model, state, applied[k], dt_cell_s, integration_step_s)
        trajectory.append(state)
    kept = []
    for m, (name, start, slot, _) in enumerate(moves):
        cells = [cell_of(trajectory[k][m]) for k in range(len(ticks[m]) + 1)]
        if SINK in cells:
            _log.warning("compiled move %s: step %d of %d lands in no cell; left out (the cell "
                         "schedules serve it)", name, cells.index(SINK), len(ticks[m]))
            continue
        reference = (quantise_reference([trajectory[k][m] for k in range(len(ticks[m]))],
                                        start) if with_reference else None)
        kept.append((name, cells, slot, ticks[m], np.asarray(start, float), reference))
    if not kept:
        return None
    return CompiledMoves(start_cells=[k[1][0] for k in kept], target_slots=[k[2] for k in kept],
                         n_steps=[len(k[3]) for k in kept],
                         effort_ticks=np.concatenate([k[3] for k in kept]),
                         anticipated_cells=np.concatenate([k[1] for k in kept]),
                         start_states=np.stack([k[4] for k in kept]),
                         names=tuple(k[0] for k in kept),
                         reference_ticks=np.concatenate([k[5] for k in kept])
                         if with_reference else None)


def moves_arrays(moves: CompiledMoves) -> dict:
    """The table file's members of ``moves`` (names go to the metadata; the reference
    states, ``move_reference_ticks``, only when the moves have them)."""
    arrays = {"move_start_cells": moves.start_cells, "move_target_slots": moves.target_slots,
              "move_n_steps": moves.n_steps, "move_effort_ticks": moves.effort_ticks,
              "move_anticipated_cells": moves.anticipated_cells,
              "move_start_states": moves.start_states}
    if moves.reference_ticks is not None:
        arrays["move_reference_ticks"] = moves.reference_ticks
    return arrays


def moves_from_arrays(contents, names) -> CompiledMoves | None:
    """:class:`CompiledMoves` from a table file's members, None if it has none."""
    if "move_start_cells" not in contents:
        return None
    return CompiledMoves(start_cells=contents["move_start_cells"],
                         target_slots=contents["move_target_slots"],
                         n_steps=contents["move_n_steps"],
                         effort_ticks=contents["move_effort_ticks"],
                         anticipated_cells=contents["move_anticipated_cells"],
                         start_states=contents["move_start_states"],
                         names=tuple(names or ()),
                         reference_ticks=contents["move_reference_ticks"]
                         if "move_reference_ticks" in contents else None)


__all__ = ["CompiledMoves", "EFFORT_TICKS", "REFERENCE_POSITION_TICK_RAD",
           "REFERENCE_VELOCITY_TICK_RADS", "compile_moves", "moves_arrays", "moves_from_arrays",
           "quantise_efforts", "quantise_reference", "snap_bang_bang_to_grid"]
