"""Offline core of cell_mapping_control: cells, transitions, schedules and table files.

Imports no rclpy and no message package: the ROS nodes are thin adapters over this library.
"""

from .cells import SINK, CellGrid
from .errors import (CellMappingError, ConfigError, DimensionError, TableFileError,
                     TimingError)
from .models import DoubleIntegrator, Model, Pendulum, SerialArm, simulate
from .schedules import (UNREACHABLE, GeneralizedScheduleTable, Plan, PlanStatus,
                        ScheduleTable, compile_generalized_schedules, compile_schedules)
from .tablefile import CellMapTables, load_tables, save_tables
from .timing import compute_n_steps
from .transitions import TransitionTable

__all__ = [
    "SINK", "UNREACHABLE", "GeneralizedScheduleTable", "CellGrid", "CellMapTables",
    "CellMappingError", "ConfigError", "DimensionError", "DoubleIntegrator", "Model",
    "Pendulum", "Plan", "PlanStatus", "ScheduleTable", "SerialArm", "TableFileError",
    "TimingError", "TransitionTable", "compile_generalized_schedules", "compile_schedules",
    "compute_n_steps", "load_tables", "save_tables", "simulate",
]
