"""The compiled tables in memory: what the online controller reads, and what it came from."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..errors import DimensionError, TableFileError, expect_shape, readonly
from ..model_base import Model
from ..timing import compute_n_steps
from .cells import SparseCellGrid
from .moves import CompiledMoves
from .schedules import ExpectedTimeScheduleTable, ScheduleTable
from .transitions import TransitionTable


@dataclasses.dataclass(frozen=True, eq=False)
class CellMapTables:
    """Everything the online controller needs, and what it was compiled from.

    Attributes
    ----------
    model : Model
        The compiler's plant model (kind and parameters are stored).
    dt_cell_s, integration_step_s : float
        The cell-map interval Δt and the RK4 step it was integrated with (s).
    grid : SparseCellGrid
    transitions : TransitionTable or None
        Kept in memory by a compile; a table file does not store them.
    schedules : ScheduleTable or None
        The simple cell mapping's minimum-time ("nominal") schedules, if compiled.
    generalized : ExpectedTimeScheduleTable or None
        The generalized mapping's minimum expected-time schedules.
    info : dict
        JSON-able compile facts (task starts/targets, sample count, options).
    moves : CompiledMoves or None
        Each compiled task's open-loop law on the Δt grid (:mod:`cell_tables.pipeline.moves`), which
        the controller follows while the measured cell is the anticipated one.
    """

    model: Model
    dt_cell_s: float
    integration_step_s: float
    grid: SparseCellGrid
    transitions: TransitionTable | None
    schedules: ScheduleTable | None
    generalized: ExpectedTimeScheduleTable | None = None
    info: dict = dataclasses.field(default_factory=dict)
    target_states: np.ndarray | None = None
    moves: "CompiledMoves | None" = None

    def __post_init__(self):
        compute_n_steps(self.dt_cell_s, self.integration_step_s,
                        what="dt_cell_s / integration_step_s")
        tables = [t for t in (self.schedules, self.generalized) if t is not None]
        if not tables:
            raise TableFileError("tables without any schedules: compile nominal or "
                                 "generalized schedules")
        members = tables[0].target_members
        if any(not np.array_equal(t.target_members, members) for t in tables[1:]):
            raise DimensionError("nominal and generalized schedules must have the same "
                                 "target sets")
        if self.target_states is None:
            first = members[:, 0]
            states = self.grid.centres()[first]
        else:
            states = np.asarray(self.target_states, dtype=np.float64)
        expect_shape("target_states", states, (members.shape[0], self.grid.n_dims))
        object.__setattr__(self, "target_states", readonly(states, np.float64))
        slots_of_cell = {}
        for slot, row in enumerate(members.tolist()):
            for cell in row:
                if cell:
                    slots_of_cell.setdefault(cell, []).append(slot)
        object.__setattr__(self, "_slots_of_cell", slots_of_cell)
        object.__setattr__(self, "_target_list", states.tolist())
        if self.moves is not None:
            self.moves.check_matches(self.grid.n_cells, members.shape[0], self.model.n_joints)

    @property
    def target_members(self) -> np.ndarray:
        """(n_targets, k_max) int32: the cells of each target set, padded with ``SINK``."""
        return (self.generalized or self.schedules).target_members

    @property
    def n_targets(self) -> int:
        return self.target_members.shape[0]

    def slot_for_target(self, target_state, approach_from=None, tolerance_rad: float = 0.0):
        """The target set serving ``target_state`` (None if no set holds its cell).

        Among the sets holding its cell: without ``approach_from``, the one whose compiled
        target state is nearest. With ``approach_from`` (the state the move starts from, q
        then q̇), the directional rule: the nearest of those whose compiled target lies at or
        beyond the target in the direction of approach on every joint (short of it by at most
        ``tolerance_rad``), else the nearest. A set's near side is then within about half a
        set of the target, so the arm arrives short of the target by less than the set's
        half-width and fine motion finishes forward (on the pendulum's every-cell tables,
        worst settled/T* on 100 random targets 1.33 → 1.11). Where one set holds the cell
        (compiled targets far apart, as on the PUMA) that set serves, whatever the rule.
        """
        slots = self._slots_of_cell.get(self.grid.cell_of(target_state))
        if not slots:
            return None
        if len(slots) == 1:
            return slots[0]
        targets = self._target_list
        if approach_from is None:
            return min(slots, key=lambda s: sum((a - b) ** 2 for a, b in
                                                zip(targets[s], target_state)))
        n = len(target_state) // 2
        direction = [math.copysign(1.0, t - a) if t != a else 0.0
                     for t, a in zip(target_state[:n], approach_from[:n])]

        def key(slot):
            beyond = [(c - t) * d for c, t, d in zip(targets[slot][:n], target_state[:n],
                                                     direction)]
            short = any(x < -tolerance_rad - 1e-9 for x in beyond)
            return (short, sum((a - b) ** 2 for a, b in zip(targets[slot], target_state)))

        return min(slots, key=key)

    @property
    def joint_names(self):
        return self.model.joint_names

    def check_matches(self, *, joint_names=None, model: Model | None = None,
                      controller_period_s: float | None = None) -> int:
        """Refuse tables made for other joints, another model or an incompatible period.

        Returns the number of controller periods per Δt (1 if no period is given).
        """
        if joint_names is not None and tuple(joint_names) != tuple(self.joint_names):
            raise TableFileError(f"table joints {list(self.joint_names)} do not match the "
                                 f"controller's joints {list(joint_names)}")
        if model is not None and (model.kind != self.model.kind
                                  or model.params() != self.model.params()):
            raise TableFileError(f"table model {self.model.kind} {self.model.params()} does not "
                                 f"match {model.kind} {model.params()}")
        if controller_period_s is None:
            return 1
        return compute_n_steps(self.dt_cell_s, controller_period_s,
                               what="table dt_cell_s / controller_period_s")
