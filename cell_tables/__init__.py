"""Offline core of cell_mapping_control: models, the one pipeline, and its table file.

Imports no rclpy and no message package: the ROS nodes are thin adapters over this library.
The pipeline's stages live in :mod:`cell_tables.pipeline`, in the order the data flows.
"""

from .errors import CellMappingError, ConfigError, DimensionError, TableFileError, TimingError
from .models import DoubleIntegrator, Model, Pendulum, SerialArm, simulate
from .pipeline.cells import SINK, SparseCellGrid
from .pipeline.schedules import (UNREACHABLE, ExpectedTimeScheduleTable, Plan, PlanStatus,
                                 ScheduleTable, compile_expected_time_schedules, compile_schedules)
from .pipeline.tablefile import load_sparse_tables, open_tables, save_sparse_tables
from .pipeline.tables import CellMapTables
from .pipeline.transitions import TransitionTable, compute_transitions
from .timing import compute_n_steps

__all__ = [
    "SINK", "UNREACHABLE", "CellMapTables", "CellMappingError", "ConfigError",
    "DimensionError", "DoubleIntegrator", "ExpectedTimeScheduleTable", "Model", "Pendulum",
    "Plan", "PlanStatus", "ScheduleTable", "SerialArm", "SparseCellGrid", "TableFileError",
    "TimingError", "TransitionTable", "compile_expected_time_schedules", "compile_schedules",
    "compute_n_steps", "compute_transitions", "load_sparse_tables", "open_tables",
    "save_sparse_tables", "simulate",
]
