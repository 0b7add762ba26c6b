"""Time-optimal input schedules compiled from a transition table.

Three compiles share this module: the simple cell mapping's minimum-time schedules (Hsu's
unravelling, :func:`compile_schedules`, the paper's "nominal" ones); the generalized mapping's
minimum expected time (:func:`compile_expected_time_schedules`); and the same with a known
exit cost at the swath's boundary (:func:`compile_exit_cost_schedules`), which the pipeline
compiles for every robot.

For every target set the minimum number of Δt steps from every cell is found by a backward
dynamic-programming sweep over the cell graph, so that the online controller does integer
look-ups only. With a limit on input switches the search runs over the augmented state
(cell, previous input, switches left); without one, over cells alone.

Table shapes: ``steps_to_go`` and ``best_input`` are (n_targets, n_cells + 1, n_prev,
n_switch), where ``n_prev = n_inputs + 1`` (the last slot meaning "no input applied yet") and
``n_switch = max_switches + 1`` when switches are limited and 1 when they are not (the previous
input is tracked either way, so that ties between equally fast inputs keep the applied input
and schedules switch no more than needed). ``UNREACHABLE = -1`` in both.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.sparse as sparse

from ..errors import DimensionError, expect_shape, readonly
from .cells import SINK
from .transitions import TransitionTable

_log = logging.getLogger(__name__)

UNREACHABLE = -1
_INF = np.int32(1 << 30)


class PlanStatus(enum.Enum):
    """Outcome of planning from one cell (a value, not an exception)."""

    OK = "ok"
    AT_TARGET = "at_target"
    UNREACHABLE = "unreachable"
    OUTSIDE_SWATH = "outside_swath"


@dataclasses.dataclass(frozen=True)
class Plan:
    """An input schedule and the cells it is anticipated to pass.

    ``inputs[k]`` is applied during step k; ``cells[k]`` is the cell anticipated after it
    (``cells[-1]`` is in the target set). Both empty unless ``status`` is ``OK``.
    """

    status: PlanStatus
    start_cell: int
    inputs: tuple = ()
    cells: tuple = ()

    @property
    def steps(self) -> int:
        return len(self.inputs)

    @property
    def switches(self) -> int:
        return sum(a != b for a, b in zip(self.inputs, self.inputs[1:]))


def _target_sets(target_sets, n_rows):
    """Normalise ``target_sets`` (ints or iterables of ints) and check the ids.

    Returns (members (T, k_max) int32 padded with SINK, is_target (T, n_rows) bool).
    """
    sets = [[int(t)] if np.isscalar(t) else [int(c) for c in t] for t in target_sets]
    if not sets or any(not s for s in sets):
        raise DimensionError("target_sets: expected at least one non-empty set")
    bad = sorted({c for s in sets for c in s if not 1 <= c < n_rows})
    if bad:
        raise DimensionError(f"target cells {bad}: expected ids in 1 … {n_rows - 1}")
    members = np.zeros((len(sets), max(len(s) for s in sets)), np.int32)
    is_target = np.zeros((len(sets), n_rows), dtype=bool)
    for slot, s in enumerate(sets):
        members[slot, :len(s)] = s
        is_target[slot, s] = True
    return members, is_target


def _member_mask(members, n_rows) -> np.ndarray:
    """(T, n_rows) bool of padded target members (T, k) (SINK = padding), checked as
    :func:`_target_sets` checks them, without a Python loop over the cells."""
    valid = members != SINK
    if members.shape[0] == 0 or not valid.any(axis=1).all():
        raise DimensionError("target_sets: expected at least one non-empty set")
    bad = np.unique(members[valid & ((members < 1) | (members >= n_rows))])
    if bad.size:
        raise DimensionError(f"target cells {bad.tolist()}: expected ids in 1 … {n_rows - 1}")
    mask = np.zeros((members.shape[0], n_rows), dtype=bool)
    mask[np.nonzero(valid)[0], members[valid]] = True
    return mask


def _blocked_cells(n_rows, forbidden_cells) -> np.ndarray:
    """(n_rows,) bool: the sink and the forbidden cells (never entered)."""
    blocked = np.zeros(n_rows, dtype=bool)
    blocked[SINK] = True
    blocked[list(forbidden_cells)] = True
    return blocked


def _slot_map(members) -> dict:
    """frozenset of target cells → its first slot."""
    slots = {}
    for slot, row in enumerate(members.tolist()):
        slots.setdefault(frozenset(c for c in row if c != SINK), slot)
    return slots


@dataclasses.dataclass(frozen=True, eq=False)
class ScheduleTable:
    """Minimum-time schedules of every cell for each target set.

    Attributes
    ----------
    image : ndarray
        (n_cells + 1, n_inputs) int32, the nominal transitions the schedules were compiled on.
    target_members : ndarray
        (n_targets, k_max) int32: the cells of each target set, padded with ``SINK``.
    steps_to_go : ndarray
        (n_targets, n_cells + 1, n_prev, n_switch) int16: Δt steps to the target set,
        ``UNREACHABLE`` where the set cannot be reached; 0 inside it.
    best_input : ndarray
        Same shape, int8: the input index to apply next (``UNREACHABLE`` where none).
    max_switches : int or None
        The switch limit compiled for (None: unlimited).
    forbidden : ndarray
        (n_cells + 1,) bool: cells the schedules never enter (travel limits; the sink too).
    """

    image: np.ndarray
    target_members: np.ndarray
    steps_to_go: np.ndarray
    best_input: np.ndarray
    max_switches: int | None
    forbidden: np.ndarray

    def __post_init__(self):
        image = readonly(self.image, np.int32)
        members = readonly(self.target_members, np.int32)
        steps = readonly(self.steps_to_go, np.int16)
        best = readonly(self.best_input, np.int8)
        n_rows, n_inputs = image.shape
        n_prev = n_inputs + 1
        n_switch = 1 if self.max_switches is None else self.max_switches + 1
        expect_shape("target_members", members, (None, None))
        expect_shape("steps_to_go", steps, (members.shape[0], n_rows, n_prev, n_switch))
        expect_shape("best_input", best, steps.shape)
        forbidden = readonly(self.forbidden, bool)
        expect_shape("forbidden", forbidden, (n_rows,))
        for name, value in (("image", image), ("target_members", members),
                            ("steps_to_go", steps), ("best_input", best),
                            ("forbidden", forbidden)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "_slot_of_set", _slot_map(members))
        # Python copies for the online path (list indexing beats numpy on single elements),
        # made per target slot on first use so that loading stays in milliseconds.
        object.__setattr__(self, "_image_list", image.tolist())
        object.__setattr__(self, "_slot_lists", {})

    @property
    def n_targets(self) -> int:
        return self.target_members.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.image.shape[1]

    @property
    def fresh_prev_slot(self) -> int:
        """The previous-input slot of a schedule that has applied no input yet."""
        return self.n_inputs

    @property
    def fresh_switches(self) -> int:
        return 0 if self.max_switches is None else self.max_switches

    def slot_of(self, target_cells) -> int | None:
        """Slot of the target set ``target_cells`` (an int or an iterable), None if absent."""
        cells = frozenset([target_cells] if isinstance(target_cells, (int, np.integer))
                          else (int(c) for c in target_cells))
        return self._slot_of_set.get(cells)

    def _lists(self, slot):
        lists = self._slot_lists.get(slot)
        if lists is None:
            lists = (self.steps_to_go[slot].tolist(), self.best_input[slot].tolist())
            self._slot_lists[slot] = lists
        return lists

    def next_state(self, prev_slot: int, switches_left: int, input_index: int):
        """Augmented (prev_slot, switches_left) after applying ``input_index``."""
        if self.max_switches is None:
            return input_index, 0
        switched = prev_slot != self.n_inputs and prev_slot != input_index
        return input_index, switches_left - int(switched)

    def lookup(self, slot: int, cell_id: int, prev_slot: int, switches_left: int):
        """(input_index, steps_to_go, anticipated_cell) — integer look-ups only.

        ``input_index`` is ``UNREACHABLE`` (and the cell ``SINK``) when the target set cannot
        be reached, and ``UNREACHABLE`` with 0 steps inside the target set.
        """
        steps_list, best_list = self._lists(slot)
        steps = steps_list[cell_id][prev_slot][switches_left]
        u = best_list[cell_id][prev_slot][switches_left]
        return u, steps, (self._image_list[cell_id][u] if u >= 0 else SINK)

    def plan(self, slot: int, start_cell: int, *, first_input: int | None = None,
             prev_slot: int | None = None, switches_left: int | None = None) -> Plan:
        """Walk the schedule from ``start_cell``: inputs and anticipated cells to the target.

        ``first_input`` forces the first input (the paper's "full +τ first"); the rest is then
        time-optimal within the remaining switch budget.
        """
        if not 0 <= slot < self.n_targets:
            raise DimensionError(f"slot: expected 0 … {self.n_targets - 1} instead of {slot}")
        if start_cell == SINK:
            return Plan(PlanStatus.OUTSIDE_SWATH, start_cell)
        prev = self.fresh_prev_slot if prev_slot is None else prev_slot
        left = self.fresh_switches if switches_left is None else switches_left
        steps_list, best_list = self._lists(slot)
        cell = start_cell
        steps = steps_list[cell][prev][left]
        if steps == 0:
            return Plan(PlanStatus.AT_TARGET, start_cell)
        inputs, cells = [], []
        if first_input is not None:
            nxt = self._image_list[cell][first_input]
            prev, left = self.next_state(prev, left, first_input)
            if self.forbidden[nxt] or steps_list[nxt][prev][left] < 0:
                return Plan(PlanStatus.UNREACHABLE, start_cell)
            inputs.append(first_input)
            cells.append(nxt)
            cell = nxt
        elif steps < 0:
            return Plan(PlanStatus.UNREACHABLE, start_cell)
        while steps_list[cell][prev][left] > 0:
            u = best_list[cell][prev][left]
            cell = self._image_list[cell][u]
            prev, left = self.next_state(prev, left, u)
            inputs.append(u)
            cells.append(cell)
        return Plan(PlanStatus.OK, start_cell, tuple(inputs), tuple(cells))


def compile_schedules(transitions: TransitionTable, target_sets, *, max_switches=None,
                      forbidden_cells=()) -> ScheduleTable:
    """Minimum-time schedules from every cell to each of ``target_sets``.

    Parameters
    ----------
    transitions : TransitionTable
        Its nominal ``image`` is the cell graph (any table, e.g. one read from the paper).
    target_sets : sequence of int or sequence of sequences of int
        One target set per slot; a bare int is a one-cell set.
    max_switches : int or None
        Largest number of input changes along a schedule (the paper's one-switch schedules:
        1); None for unlimited (true minimum time on the graph).
    forbidden_cells : iterable of int
        Cells never entered (travel limits). The sink is always forbidden.

    Among schedules of equal time the one with fewest input switches wins, then the lower
    input index; the result is deterministic.
    """
    image = transitions.image.astype(np.intp)
    n_rows, n_inputs = image.shape
    if max_switches is not None and max_switches < 0:
        raise DimensionError(f"max_switches: expected None or ≥ 0 instead of {max_switches}")
    members, is_target = _target_sets(target_sets, n_rows)
    forbidden = _blocked_cells(n_rows, forbidden_cells)

    limited = max_switches is not None
    n_prev, n_switch = n_inputs + 1, (max_switches + 1 if limited else 1)
    prev = np.arange(n_prev)[:, None]
    switched = (prev != n_inputs) & (prev != np.arange(n_inputs)[None, :])     # (P, U)
    # After input u from augmented state (p, s): previous input u, switches left s - switched.
    next_left = np.arange(n_switch)[None, :, None] - (switched[:, None, :] if limited else 0)
    next_left = np.broadcast_to(next_left, (n_prev, n_switch, n_inputs))
    feasible = next_left >= 0                                                 # (P, S, U)
    next_left = np.maximum(next_left, 0)
    # Lexicographic cost: Δt steps first, then input switches (among the minimum-time
    # schedules the one with fewest switches wins), then the lower input index (strict <
    # below, inputs visited in order).
    step_cost = np.int32(1 << 12)
    switch_cost = switched.astype(np.int32)

    # Layout (cell, prev, switches, target): every gather below moves contiguous target rows.
    n_targets = members.shape[0]
    goal = np.ascontiguousarray(is_target.T)[:, None, None, :]                # (rows,1,1,T)
    blocked = (forbidden[:, None] & ~is_target.T)[:, None, None, :]
    cost = np.where(goal, 0, _INF).astype(np.int32)
    cost = np.broadcast_to(cost, (n_rows, n_prev, n_switch, n_targets)).copy()
    for sweep in range(n_rows * n_prev * n_switch + 1):
        new = np.full_like(cost, _INF)
        best = np.full(cost.shape, UNREACHABLE, dtype=np.int8)
        for u in range(n_inputs):
            after = cost[image[:, u], u]                       # (rows, S, T): prev slot = u
            for p in range(n_prev):
                cand = after[:, next_left[p, :, u]]            # (rows, S, T)
                cand = np.where(feasible[p, :, u][None, :, None] & (cand < _INF),
                                cand + (step_cost + switch_cost[p, u]), _INF)
                better = cand < new[:, p]
                new[:, p] = np.where(better, cand, new[:, p])
                best[:, p] = np.where(better, u, best[:, p])
        new = np.where(goal, 0, np.where(blocked, _INF, new))
        if np.array_equal(new, cost):
            break
        cost = new
    best = np.where((cost < _INF) & (cost > 0), best, UNREACHABLE)
    _log.info("schedules: %d target sets, %d sweeps", n_targets, sweep)
    steps = cost // step_cost
    # Back to the documented layout (target, cell, prev, switches).
    cost, steps, best = (np.moveaxis(a, -1, 0) for a in (cost, steps, best))
    steps_out = np.where(cost < _INF, steps, UNREACHABLE)
    if steps_out.max() > np.iinfo(np.int16).max:
        raise DimensionError("steps_to_go exceeds int16; use fewer, larger cells")
    return ScheduleTable(image=transitions.image, target_members=members,
                         steps_to_go=steps_out, best_input=best, max_switches=max_switches,
                         forbidden=forbidden)


#: ``steps_to_go`` reported by :class:`ExpectedTimeScheduleTable` outside the target set: the
#: expected time is not stored in table files (it would not compress), so it is unknown online.
STEPS_NOT_STORED = -1


@dataclasses.dataclass(frozen=True, eq=False)
class ExpectedTimeScheduleTable:
    """Minimum expected time to the target set on the generalized cell mapping.

    The generalized mapping read as a Markov chain (the Markov-chain approximation of Kushner
    and Dupuis): from every cell, the input that minimises the expected number of Δt steps to
    the target set (a stochastic shortest path; the sink and forbidden cells cost
    ``penalty_steps``). The values are real, so there are no integer-step ties near the
    switching surfaces, and a Δt much shorter than a cell's crossing time is fine (a cell's
    self-transition is eliminated exactly: E[T] = (1 + Σ_{j≠i} p_j E_j) / (1 − p_ii)). The
    policy is stationary: one input per cell and target, nothing else is needed online.

    Offers the look-up interface of :class:`ScheduleTable` (``lookup``, ``next_state``,
    ``plan``), so the online controller runs it like the others.

    Attributes
    ----------
    best_input : ndarray
        (n_targets, n_cells + 1) int8: the input index to apply, ``UNREACHABLE`` where the
        target set cannot be reached and inside it.
    at_target : ndarray
        (n_targets, n_cells + 1) bool: the target sets as a mask (derived from
        ``target_members``).
    image : ndarray
        (n_cells + 1, n_inputs) int32: the cell of each centre's image (the anticipated cell).
    target_members : ndarray
        (n_targets, k_max) int32, padded with ``SINK``.
    expected_steps : ndarray or None
        (n_targets, n_cells + 1) float32 expected Δt steps (``penalty_steps`` where
        unreachable), kept from the compile for reports and tests; not stored in table files.
    """

    best_input: np.ndarray
    image: np.ndarray
    target_members: np.ndarray
    expected_steps: np.ndarray | None = None

    def __post_init__(self):
        best = readonly(self.best_input, np.int8)
        image = readonly(self.image, np.int32)
        members = readonly(self.target_members, np.int32)
        expect_shape("image", image, (best.shape[1], None))
        expect_shape("target_members", members, (best.shape[0], None))
        at_target = _member_mask(members, best.shape[1])
        for name, item in (("best_input", best), ("image", image),
                           ("target_members", members), ("at_target", readonly(at_target, bool))):
            object.__setattr__(self, name, item)
        if self.expected_steps is not None:
            steps = readonly(self.expected_steps, np.float32)
            expect_shape("expected_steps", steps, best.shape)
            object.__setattr__(self, "expected_steps", steps)
        object.__setattr__(self, "_slot_of_set", _slot_map(members))
        # No whole-table Python lists at load (10⁵ cells × 8 inputs would take ~50 ms): a
        # decision indexes ``image`` directly, and a target's row becomes lists at its first
        # use (:meth:`_lists`), when the target is set, not at a decision.
        object.__setattr__(self, "_slot_lists", {})

    n_targets = ScheduleTable.n_targets
    slot_of = ScheduleTable.slot_of
    fresh_prev_slot = 0
    fresh_switches = 0

    @property
    def n_inputs(self) -> int:
        return self.image.shape[1]

    def reachable(self, slot: int) -> np.ndarray:
        """(n_cells + 1,) bool: cells from which target set ``slot`` is reached (or in it)."""
        return (self.best_input[slot] >= 0) | self.at_target[slot]

    def _lists(self, slot):
        lists = self._slot_lists.get(slot)
        if lists is None:
            best = self.best_input[slot]
            steps = np.where(self.at_target[slot], 0,
                             np.where(best >= 0, STEPS_NOT_STORED, UNREACHABLE))
            lists = (steps.tolist(), best.tolist())
            self._slot_lists[slot] = lists
        return lists

    def next_state(self, prev_slot, switches_left, input_index):
        return 0, 0

    def lookup(self, slot, cell_id, prev_slot=0, switches_left=0):
        """(input_index, steps_to_go, anticipated_cell), as :meth:`ScheduleTable.lookup`.

        ``steps_to_go`` is 0 in the target set, ``UNREACHABLE`` with no route and
        ``STEPS_NOT_STORED`` otherwise.
        """
        steps_list, best_list = self._lists(slot)
        u = best_list[cell_id]
        return u, steps_list[cell_id], (int(self.image[cell_id, u]) if u >= 0 else SINK)

    def plan(self, slot, start_cell, *, max_steps=200, **_ignored) -> Plan:
        """The most probable cell sequence under the policy (for status and reports)."""
        if start_cell == SINK:
            return Plan(PlanStatus.OUTSIDE_SWATH, start_cell)
        u, steps, _ = self.lookup(slot, start_cell)
        if steps == 0:
            return Plan(PlanStatus.AT_TARGET, start_cell)
        if u < 0:
            return Plan(PlanStatus.UNREACHABLE, start_cell)
        inputs, cells, cell, seen = [], [], start_cell, set()
        while len(inputs) < max_steps:
            u, steps, nxt = self.lookup(slot, cell)
            if steps == 0 or u < 0 or cell in seen:
                break
            seen.add(cell)
            inputs.append(u)
            cells.append(nxt)
            cell = nxt
        members = set(self.target_members[slot].tolist())
        status = PlanStatus.OK if cells and cells[-1] in members else PlanStatus.UNREACHABLE
        return Plan(status, start_cell, tuple(inputs), tuple(cells))


def probability_matrices(transitions: TransitionTable):
    """One (n_cells + 1)² CSR matrix of the generalized mapping per input (float64).

    Row ``SINK`` is empty (the sink is handled by the caller).
    """

    images, probs = transitions.gen_images, transitions.gen_probs.astype(np.float64)
    n_rows, n_inputs, k = images.shape
    rows = np.repeat(np.arange(1, n_rows), k)
    out = []
    for u in range(n_inputs):
        matrix = sparse.csr_matrix((probs[1:, u].ravel(), (rows, images[1:, u].ravel())),
                                   shape=(n_rows, n_rows))
        matrix.sum_duplicates()
        matrix.eliminate_zeros()
        out.append(matrix)
    return out


def compile_expected_time_schedules(transitions: TransitionTable, target_sets, *,
                                    forbidden_cells=(), penalty_steps: float = 1.0e4,
                                    tolerance_steps: float = 1e-3,
                                    max_sweeps: int = 20_000) -> ExpectedTimeScheduleTable:
    """Value iteration for :class:`ExpectedTimeScheduleTable`, vectorised over target sets.

    Each sweep is one sparse product per input with the (cells × targets) value matrix.
    A step whose nominal image (the cell the centre maps into) lies in the target set counts
    as arriving, as online arrival is judged by the cell the state is in. Ties go to the
    lower input index. Cells whose expected time reaches ``penalty_steps`` / 2 are
    unreachable (``UNREACHABLE``): from there the sink or a forbidden cell is as likely as
    not, or the chain never leaves.
    """

    if not penalty_steps > 1:
        raise DimensionError(f"penalty_steps: expected > 1 instead of {penalty_steps}")
    n_rows, n_inputs = transitions.image.shape
    members, is_target = _target_sets(target_sets, n_rows)
    lost = _blocked_cells(n_rows, forbidden_cells)
    goal = np.ascontiguousarray(is_target.T)                           # (rows, T)
    lost_rows = lost[:, None] & ~goal
    dtype = np.float32
    cap = dtype(penalty_steps)
    # Per input: E[T | u] = c + M V with M = P_off / (1 − p_stay) and c = 1 / (1 − p_stay);
    # a cell that never leaves (p_stay = 1) has M = 0 and c = cap.
    scaled, constant, arrive = [], [], []
    for u, matrix in enumerate(probability_matrices(transitions)):
        stay = matrix.diagonal()
        leaves = stay < 1.0 - 1e-9
        inv = np.where(leaves, 1.0 / np.where(leaves, 1.0 - stay, 1.0), 0.0)
        matrix = (sparse.diags(inv) @ (matrix - sparse.diags(stay))).tocsr()
        matrix.eliminate_zeros()
        scaled.append(matrix.astype(dtype))
        constant.append(np.where(leaves, inv, penalty_steps).astype(dtype)[:, None])
        arrive.append(np.nonzero(goal[transitions.image[:, u]]))     # (rows, targets) pairs
    goal_at = np.nonzero(goal)
    lost_at = np.nonzero(lost_rows)
    value = np.zeros(goal.shape, dtype)
    value[lost_at] = cap
    # In-place updates: the sparse products are a small part of a sweep, the elementwise
    # passes over the (cells × targets) matrix the rest; convergence is checked every
    # few sweeps only.
    check_every = 4
    for sweep in range(max_sweeps):
        candidates = []
        for matrix, c, hit in zip(scaled, constant, arrive):
            q = matrix @ value
            q += c
            q[hit] = 1
            candidates.append(q)
        new = candidates[0].copy() if len(candidates) == 1 else np.minimum(candidates[0],
                                                                           candidates[1])
        for q in candidates[2:]:
            np.minimum(new, q, out=new)
        np.minimum(new, cap, out=new)
        new[goal_at] = 0
        new[lost_at] = cap
        if sweep % check_every == check_every - 1:
            change = float(np.max(np.abs(new - value)))
            value = new
            if change < tolerance_steps:
                break
        value = new
    else:
        _log.warning("expected-time schedules: no convergence after %d sweeps", max_sweeps)
    best = np.argmin(np.stack(candidates), axis=0).astype(np.int8)         # (rows, T)
    best = np.where(goal | (value >= 0.5 * cap), UNREACHABLE, best)
    _log.info("expected-time schedules: %d target sets, %d sweeps", members.shape[0], sweep + 1)
    return ExpectedTimeScheduleTable(best_input=best.T, image=transitions.image,
                                     target_members=members, expected_steps=value.T)


# ----------------------------------------------------------------- exit-cost schedules
# Minimum expected-time schedules on a sparse swath whose boundary has a known exit cost.
#
# :func:`compile_expected_time_schedules` treats every sample that leaves
# the swath as lost (a large penalty). That suits a 2-D swath that covers the region of motion;
# a 6-D swath is a thin tube around trajectories, most of its cells lie at its surface, and the
# penalty would make almost every cell "unreachable". Here a sample leaving the swath costs
# what it is: the exit state's time to go by a simple bound (:func:`.transitions.exit_cost_steps`,
# per-joint double integrators, plus a penalty), and the chain is otherwise the same stochastic
# shortest path: E_i = min_u (1 + Σ_{j≠i} p_ij E_j + c_iu) / (1 − p_ii), one scipy.sparse product
# per input and sweep, vectorised over the targets, with the same arrival convention (a step
# whose nominal image is in the target set arrives), into an :class:`ExpectedTimeScheduleTable`.

#: Expected steps at or above this are unreachable (a cell that can never leave).
_NEVER = np.float32(1e6)


def _terminal_values(target_sets, handover_steps, shape) -> np.ndarray:
    """(rows, T) float32: each target set's hand-over steps on its cells, 0 elsewhere."""
    terminal = np.zeros(shape, np.float32)
    if handover_steps is None:
        return terminal
    if len(handover_steps) != len(target_sets):
        raise DimensionError(f"handover_steps: expected one array per target set "
                             f"({len(target_sets)}) instead of {len(handover_steps)}")
    for slot, (members, steps) in enumerate(zip(target_sets, handover_steps)):
        members = np.asarray(members, np.int64)
        steps = np.asarray(steps, np.float32)
        if steps.shape != members.shape:
            raise DimensionError(f"handover_steps[{slot}]: expected shape {members.shape} "
                                 f"instead of {steps.shape}")
        if not np.all(np.isfinite(steps) & (steps >= 0)):
            raise DimensionError(f"handover_steps[{slot}]: expected finite steps ≥ 0")
        terminal[members, slot] = steps
    return terminal


#: Expected Δt steps beyond which a cell has no way to the target: 10 s at the shipped
#: Δt = 10 ms, ten times any compiled move and the swath's exit cost. Cells past it are
#: loops that leak towards the target a few samples in a thousand: their values rose to
#: 10³–10⁶ steps, converging by a fraction of a step a sweep (the PUMA's long set: 5000
#: sweeps, unconverged), and a schedule that expects a 10 s trip is no time-optimal one.
HORIZON_STEPS = 1000.0
#: Sweeps after which a value iteration not yet converged looks for trapped cells (the
#: PUMA's shipped tables converge in ~130).
_TRAPPED_CHECK_SWEEPS = 400


def _almost_sure_cells(off_diagonal, inv_leave, arrive, goal, each=map) -> np.ndarray:
    """(rows, T) bool: the cells from which some policy reaches target set t or the swath's
    exit (the sink) with probability 1, the targets and the sink included.

    The classic fixed point of almost-sure reachability in an MDP: keep only the inputs whose
    whole image stays among the candidates (or that arrive by the centre's image), find what
    reaches the goal through them, make that the candidates, until nothing changes. An input
    that never leaves its cell (``inv_leave`` infinite) takes no one anywhere.
    """
    absorbing = goal.copy()
    absorbing[SINK] = True
    hits = []
    for hit, _ in arrive:
        mask = np.zeros(goal.shape, bool)
        mask[hit] = True
        hits.append(mask)
    leaves = [np.isfinite(inv[:, 0])[:, None] for inv in inv_leave]
    candidates = ~absorbing
    while True:
        outside = (~(candidates | absorbing)).astype(np.float32)
        allowed = list(each(lambda u: hits[u] | (leaves[u] & ((off_diagonal[u] @ outside) == 0)),
                            range(len(hits))))
        reached = absorbing.copy()
        while True:
            into = reached.astype(np.float32)
            grown = np.zeros(goal.shape, bool)
            for step in each(lambda u: allowed[u] & (hits[u] | ((off_diagonal[u] @ into) > 0)),
                             range(len(hits))):
                grown |= step
            grown &= candidates
            if not np.any(grown & ~reached):
                break
            reached |= grown
        kept = reached & ~absorbing
        if np.array_equal(kept, candidates):
            return reached
        candidates = kept


def compile_exit_cost_schedules(transitions: TransitionTable, exit_cost, target_sets, *,
                                dwell_steps=None, handover_steps=None,
                                tolerance_steps: float = 1e-3,
                                max_sweeps: int = 5000,
                                horizon_steps: float = HORIZON_STEPS,
                                threads: int | None = None) -> ExpectedTimeScheduleTable:
    """Value iteration for the minimum expected number of Δt steps to each target set.

    ``exit_cost``: (n_cells + 1, U, T) float32, per cell, input and target the expected exit
    cost of the samples that leave the swath (their probability is in the sink column, whose
    value is 0). ``dwell_steps``: (n_cells + 1, U), each transition's mean duration in Δt
    steps (the cell-exit mapping, :func:`.transitions.map_chunk`); None: one step each.
    ``handover_steps``: per target set, (len(set),) Δt steps fine motion takes from each of
    its cells, in the set's order (:mod:`.handover`): the target cells' value, so the
    schedules minimise arrival plus hand-over; None: 0 (the time to the set alone).
    Ties go to the lower input index. A cell whose expected steps exceed ``horizon_steps``
    is unreachable (:data:`HORIZON_STEPS`). ``threads``: the inputs' backups of a sweep run on
    this many threads (None: every core; 1: this thread alone); scipy's sparse products and
    numpy's large-array loops release the GIL, and the result is the same bit for bit.
    """
    n_rows, n_inputs = transitions.image.shape
    members, is_target = _target_sets(target_sets, n_rows)
    exit_cost = np.asarray(exit_cost, np.float32)
    if exit_cost.shape != (n_rows, n_inputs, members.shape[0]):
        raise DimensionError(f"exit_cost: expected shape {(n_rows, n_inputs, members.shape[0])} "
                             f"instead of {exit_cost.shape}")
    goal = np.ascontiguousarray(is_target.T)                          # (rows, T)
    terminal = _terminal_values(target_sets, handover_steps, goal.shape)
    dwell = (np.ones((n_rows, n_inputs), np.float32) if dwell_steps is None
             else np.asarray(dwell_steps, np.float32))
    if dwell.shape != (n_rows, n_inputs):
        raise DimensionError(f"dwell_steps: expected shape {(n_rows, n_inputs)} instead of "
                             f"{dwell.shape}")
    off_diagonal, inv_leave, arrive, constant = [], [], [], []
    for u, matrix in enumerate(probability_matrices(transitions)):
        stay = matrix.diagonal()
        # The diagonal out by a mask on the (canonical, row-major) entries: the same matrix
        # as setdiag(0) + eliminate_zeros, without a LIL round trip (seconds at 10⁵ cells).
        coo = matrix.tocoo()
        off = coo.row != coo.col
        off_diagonal.append(sparse.csr_matrix(
            (coo.data[off].astype(np.float32), (coo.row[off], coo.col[off])),
            shape=matrix.shape))
        with np.errstate(divide="ignore"):
            inv = np.where(stay < 1.0 - 1e-6, 1.0 / np.maximum(1.0 - stay, 1e-30), np.inf)
        inv_leave.append(inv.astype(np.float32)[:, None])
        constant.append(dwell[:, u, None] + exit_cost[:, u, :])
        # The arrival convention decides on the centre's image; the step costs the samples'
        # mean dwell, as every other step: the state entering the cell is anywhere in it.
        image = transitions.image[:, u]
        hit = np.nonzero(goal[image])
        arrive.append((hit, dwell[hit[0], u] + terminal[image[hit[0]], hit[1]]))
    goal_at = np.nonzero(goal)
    value = terminal.copy()

    def backup(u):
        """Input u's expected steps to each target set from every cell, given ``value``."""
        hit, hit_steps = arrive[u]
        q = off_diagonal[u] @ value
        q += constant[u]
        with np.errstate(invalid="ignore", over="ignore"):
            q *= inv_leave[u]                 # never leaves: inf, capped below
        np.minimum(q, _NEVER, out=q)
        q[hit] = hit_steps
        return q

    n_threads = min(n_inputs, threads or len(os.sched_getaffinity(0)))
    pool = ThreadPoolExecutor(n_threads) if n_threads > 1 and n_rows > 4096 else None
    trapped = None
    try:
        each = pool.map if pool else map
        for sweep in range(max_sweeps):
            candidates = list(each(backup, range(n_inputs)))
            new = np.minimum.reduce(candidates)
            new[goal_at] = terminal[goal_at]
            new[0] = 0                        # the sink: its exit cost is in `constant`
            if trapped is not None:
                new[trapped] = _NEVER
            # Iterated from below, a value past the horizon stays past it: no way there.
            new[new > horizon_steps] = _NEVER
            change = float(np.max(np.abs(new - value)))
            value = new
            if change < tolerance_steps:
                break
            if trapped is None and sweep + 1 >= _TRAPPED_CHECK_SWEEPS:
                # Values still rising this late: cells no input takes out of a loop (their
                # value grows a step or so a sweep towards 10⁶). Fixed at "never" from here.
                trapped = ~_almost_sure_cells(off_diagonal, inv_leave, arrive, goal, each)
                _log.info("exit-cost schedules: after %d sweeps, %d cell-target pairs can "
                          "reach neither the target nor the swath's exit for sure: "
                          "unreachable", sweep + 1, int(trapped.sum()))
        else:
            _log.warning("exit-cost schedules: no convergence after %d sweeps (change %.3g)",
                         max_sweeps, change)
    finally:
        if pool:
            pool.shutdown()
    best = np.argmin(np.stack(candidates), axis=0).astype(np.int8)   # (rows, T)
    best = np.where(goal | (value >= 0.5 * _NEVER), UNREACHABLE, best)
    best[0] = UNREACHABLE
    value[0] = _NEVER
    finite = value[1:][value[1:] < 0.5 * _NEVER]
    _log.info("exit-cost schedules: %d target sets, %d sweeps, expected steps up to %.1f",
              members.shape[0], sweep + 1, float(finite.max()) if finite.size else 0.0)
    return ExpectedTimeScheduleTable(best_input=best.T, image=transitions.image,
                                     target_members=members, expected_steps=value.T)
