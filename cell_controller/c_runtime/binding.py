"""The C runtime through ctypes: :class:`CRuntime` (one compiled library) and
:class:`CRuntimeController`, a :class:`CellController` whose decisions the C takes.

The structs below mirror ``cmc_runtime.h`` field for field; :class:`CRuntime` checks their
sizes against the library's (``cmc_sizeof_*``), so a header change that is not made here
fails at load instead of reading garbage.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from cell_controller.core.controller import (MOVE_STEP, CellController, Decision, Event, Phase,
                                             TargetStatus)
from cell_tables.errors import CellMappingError, ConfigError, DimensionError
from cell_tables.pipeline.schedules import PlanStatus

MAX_JOINTS = 8                    # CMC_MAX_JOINTS
MAX_DIMS = 2 * MAX_JOINTS
INPUT_NONE = -2                   # CMC_INPUT_NONE
NO_VALUE = -1                     # the runtime's "None" for slot, move, anticipated, step
BATCH_FIELDS = ("phase", "event", "input_index", "current_cell", "anticipated_cell",
                "target_cell", "steps_to_go", "replans")
#: cmc_move_deviation values, by CellController.MOVE_DEVIATIONS name.
DEVIATIONS = {"cells": 0, "fine_motion": 1}
#: The C enums' order is the Python enums' (cmc_runtime.h says so per enum).
PHASES, EVENTS, TARGET_STATUSES = list(Phase), list(Event), list(TargetStatus)


class ControllerStruct(ctypes.Structure):
    """``cmc_controller``."""

    _fields_ = [("tables", ctypes.c_void_p), ("move_deviation", ctypes.c_int),
                ("phase", ctypes.c_int)] + [
        (name, ctypes.c_int32) for name in (
            "slot", "approach_chosen", "planned", "move", "move_step", "anticipated",
            "target_cell", "replans", "lost_move_step")] + [
        (name, ctypes.c_uint32) for name in ("halo_decisions", "moves_started",
                                             "move_deviations")] + [
        ("target_state", ctypes.c_double * MAX_DIMS)]


class DecisionStruct(ctypes.Structure):
    """``cmc_decision``."""

    _fields_ = [("phase", ctypes.c_int), ("event", ctypes.c_int)] + [
        (name, ctypes.c_int32) for name in BATCH_FIELDS[2:]] + [
        ("effort", ctypes.c_double * MAX_JOINTS)]


def _doubles(values, n: int, what: str):
    if len(values) != n:
        raise DimensionError(f"{what}: expected {n} values instead of {len(values)}")
    return (ctypes.c_double * n)(*(float(x) for x in values))


class CRuntime:
    """A compiled runtime library with one robot's tables (``cmc_tables_<name>``)."""

    def __init__(self, library, name: str):
        self.path = Path(library)
        lib = self.lib = ctypes.CDLL(str(self.path))
        for struct, function in ((ControllerStruct, "cmc_sizeof_controller"),
                                 (DecisionStruct, "cmc_sizeof_decision")):
            getattr(lib, function).restype = ctypes.c_size_t
            if getattr(lib, function)() != ctypes.sizeof(struct):
                raise CellMappingError(f"{self.path}: {function} is "
                                       f"{getattr(lib, function)()} bytes, the binding's "
                                       f"{ctypes.sizeof(struct)}: header and binding differ")
        self.tables_address = ctypes.addressof(ctypes.c_char.in_dll(lib, f"cmc_tables_{name}"))
        pointer = ctypes.c_void_p
        lib.cmc_init.argtypes = [ctypes.POINTER(ControllerStruct), pointer, ctypes.c_int]
        lib.cmc_init.restype = ctypes.c_int
        lib.cmc_set_target.argtypes = [ctypes.POINTER(ControllerStruct), pointer]
        lib.cmc_set_target.restype = ctypes.c_int
        lib.cmc_clear_target.argtypes = [ctypes.POINTER(ControllerStruct)]
        lib.cmc_decide.argtypes = [ctypes.POINTER(ControllerStruct), pointer,
                                   ctypes.POINTER(DecisionStruct)]
        lib.cmc_decide_fixed.argtypes = lib.cmc_decide.argtypes
        lib.cmc_cell_of.argtypes = [pointer, pointer]
        lib.cmc_cell_of.restype = ctypes.c_int32
        lib.cmc_slot_for_target.argtypes = [pointer, pointer, pointer, ctypes.c_double]
        lib.cmc_slot_for_target.restype = ctypes.c_int32
        lib.cmc_run_batch.argtypes = [ctypes.POINTER(ControllerStruct), ctypes.c_int64] + [
            pointer] * 6
        lib.cmc_time_batch.argtypes = [ctypes.POINTER(ControllerStruct), ctypes.c_int64,
                                       pointer]
        lib.cmc_time_batch.restype = ctypes.c_int64
        probe = ControllerStruct()
        if lib.cmc_init(ctypes.byref(probe), self.tables_address, 0) != 0:
            raise CellMappingError(f"{self.path}: cmc_init refused the tables")
        self.n_dims = self._table_int(1)
        self.n_joints = self.n_dims // 2

    def _table_int(self, index: int) -> int:
        # cmc_tables: two pointers, then n_joints, n_dims, ... (int32).
        base = self.tables_address + 2 * ctypes.sizeof(ctypes.c_void_p)
        return ctypes.c_int32.from_address(base + 4 * index).value

    def new_controller(self, move_deviation: str = "cells") -> ControllerStruct:
        if move_deviation not in DEVIATIONS:
            raise ConfigError(f"move_deviation: expected one of {list(DEVIATIONS)} instead of "
                              f"{move_deviation!r}")
        ctrl = ControllerStruct()
        self.lib.cmc_init(ctypes.byref(ctrl), self.tables_address, DEVIATIONS[move_deviation])
        return ctrl

    def cell_of(self, state) -> int:
        return self.lib.cmc_cell_of(self.tables_address, _doubles(state, self.n_dims, "state"))

    def slot_for_target(self, target, approach_from=None, tolerance_rad: float = 0.0) -> int:
        approach = (None if approach_from is None
                    else _doubles(approach_from, self.n_dims, "approach_from"))
        return self.lib.cmc_slot_for_target(self.tables_address,
                                            _doubles(target, self.n_dims, "target"),
                                            approach, tolerance_rad)

    def set_target(self, ctrl, target) -> TargetStatus:
        return TARGET_STATUSES[self.lib.cmc_set_target(
            ctypes.byref(ctrl), _doubles(target, self.n_dims, "target"))]

    def clear_target(self, ctrl) -> None:
        self.lib.cmc_clear_target(ctypes.byref(ctrl))

    def decide(self, ctrl, state) -> DecisionStruct:
        out = DecisionStruct()
        self.lib.cmc_decide(ctypes.byref(ctrl), _doubles(state, self.n_dims, "state"),
                            ctypes.byref(out))
        return out

    def decide_fixed(self, ctrl, state_fixed) -> DecisionStruct:
        out = DecisionStruct()
        values = (ctypes.c_int32 * self.n_dims)(*(int(x) for x in state_fixed))
        self.lib.cmc_decide_fixed(ctypes.byref(ctrl), values, ctypes.byref(out))
        return out

    def run_batch(self, ctrl, states, targets=None, actions=None) -> tuple:
        """Decisions for ``states`` (n, n_dims), each after its target action (0 none,
        1 set ``targets[i]``, 2 clear): ((n,) target statuses, -1 where none; (n, 8) int32
        fields in :data:`BATCH_FIELDS` order; (n, n_joints) efforts)."""
        states = np.ascontiguousarray(states, np.float64)
        n = states.shape[0]
        if states.shape != (n, self.n_dims):
            raise DimensionError(f"states: expected (n, {self.n_dims}) instead of "
                                 f"{states.shape}")
        targets = np.ascontiguousarray(np.zeros_like(states) if targets is None else targets,
                                       np.float64)
        actions = np.ascontiguousarray(np.zeros(n, np.uint8) if actions is None else actions,
                                       np.uint8)
        status = np.empty(n, np.int32)
        fields = np.empty((n, len(BATCH_FIELDS)), np.int32)
        efforts = np.empty((n, self.n_joints), np.float64)
        self.lib.cmc_run_batch(ctypes.byref(ctrl), n, *(a.ctypes.data for a in (
            states, targets, actions, status, fields, efforts)))
        return status, fields, efforts

    def time_batch(self, ctrl, states) -> int:
        states = np.ascontiguousarray(states, np.float64)
        return self.lib.cmc_time_batch(ctypes.byref(ctrl), states.shape[0],
                                       states.ctypes.data)


class CRuntimeController(CellController):
    """A :class:`CellController` whose targets and decisions the C runtime takes.

    Everything that is not a decision (target checks, start statuses, the effort of an
    input) is the Python controller's own; after each C call the Python attributes the
    supervisor reads (phase, replans, the loss's move step, …) are copied from the C
    struct. The status-only ``nominal_cells`` of a first plan is the one thing the C does
    not compute; it is walked here, in Python, as the Python controller walks it.
    """

    def __init__(self, tables, runtime: CRuntime, policy: str = "generalized", *,
                 move_deviation: str = "cells"):
        if policy != "generalized":
            raise ConfigError(f"policy: the C backend runs the generalized schedules only, "
                              f"not {policy!r}")
        self.runtime = runtime
        self._c = runtime.new_controller(move_deviation)
        super().__init__(tables, policy, move_deviation=move_deviation)

    def with_policy(self, policy: str) -> "CRuntimeController":
        """The same C runtime, afresh (ConfigError for any policy but the generalized)."""
        return CRuntimeController(self.tables, self.runtime, policy,
                                  move_deviation=self.move_deviation)

    @property
    def move_deviation(self) -> str:
        return self._move_deviation

    @move_deviation.setter
    def move_deviation(self, value: str) -> None:
        if value not in DEVIATIONS:
            raise ConfigError(f"move_deviation: expected one of {list(DEVIATIONS)} instead of "
                              f"{value!r}")
        self._move_deviation = value
        self._c.move_deviation = DEVIATIONS[value]

    def clear_target(self) -> None:
        super().clear_target()
        self.runtime.clear_target(self._c)

    def set_target(self, target_state) -> TargetStatus:
        status = super().set_target(target_state)
        if status is TargetStatus.ACCEPTED:
            c_status = self.runtime.set_target(self._c, target_state)
            if c_status is not TargetStatus.ACCEPTED:
                raise CellMappingError(f"C runtime: target {list(target_state)} "
                                       f"{c_status.value}, the Python controller accepted it")
        return status

    def decide(self, state) -> Decision:
        if len(state) != self._n_dims:
            raise DimensionError(f"state: expected {self._n_dims} values instead of "
                                 f"{len(state)}")
        d = self.runtime.decide(self._c, state)
        c = self._c
        self.phase = PHASES[c.phase]
        self.replans = c.replans
        self.lost_move_step = None if c.lost_move_step == NO_VALUE else c.lost_move_step
        self._slot = None if c.slot == NO_VALUE else c.slot
        self._move = None if c.move == NO_VALUE else c.move
        self._move_step = c.move_step
        self._anticipated = None if c.anticipated == NO_VALUE else c.anticipated
        self._planned, self._approach_chosen = bool(c.planned), bool(c.approach_chosen)
        self.moves_started, self.move_deviations = c.moves_started, c.move_deviations
        self.halo_decisions = c.halo_decisions
        event = EVENTS[d.event]
        u = None if d.input_index == INPUT_NONE else d.input_index
        nominal = ()
        if event is Event.PLANNED and u is not None:
            if u == MOVE_STEP:
                nominal = tuple(self._move_steps[self._move][1])
            else:
                plan = self._schedules.plan(self._slot, d.current_cell)
                nominal = plan.cells if plan.status is PlanStatus.OK else ()
        effort = None if u is None else tuple(d.effort[:self.tables.model.n_joints])
        return Decision(PHASES[d.phase], event, u, d.current_cell, d.anticipated_cell,
                        d.target_cell, d.steps_to_go, d.replans, nominal, effort)




#: The decision backends of the cell_controller node's ``backend`` parameter.
BACKENDS = ("python", "c")


def controller_for_backend(backend: str, tables, tables_file, policy: str = "generalized",
                           cache_dir=None, move_tracking=None) -> CellController:
    """The controller a node runs: the Python core (``"python"``), or (``"c"``) the C
    runtime built from ``tables`` (loaded from ``tables_file``, whose checksum keys the
    build cache, :func:`cell_controller.c_runtime.build.build_shared_library`).
    ``move_tracking`` (a :class:`~cell_controller.core.move_tracking.MoveTracking` or None)
    is the Python core's only: the C runtime follows a move open loop."""
    if backend == "python":
        return CellController(tables, policy, move_tracking=move_tracking)
    if backend == "c":
        if move_tracking is not None:
            raise ConfigError("backend c follows compiled moves open loop: move tracking "
                              "(move_tracking_omega_rads > 0) and re-planning "
                              "(move_replanning: true) need backend python")
        from cell_tables.pipeline.tablefile import table_meta

        from .build import build_shared_library

        checksum = table_meta(tables_file).get("checksum_sha256", "")
        library, name = build_shared_library(tables, checksum, cache_dir)
        return CRuntimeController(tables, CRuntime(library, name), policy)
    raise ConfigError(f"backend: expected one of {list(BACKENDS)} instead of {backend!r}")


__all__ = ["BACKENDS", "BATCH_FIELDS", "CRuntime", "CRuntimeController", "ControllerStruct",
           "DecisionStruct", "controller_for_backend"]
