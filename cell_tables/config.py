"""Compile configuration from YAML; a misspelt or unknown key is an error naming key and file."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import yaml

from .errors import ConfigError
from .models import Model, model_from_config

#: Cell designs (``cells.kind``) and the keys each one takes besides ``kind``.
CELL_KINDS = {
    # Every rest-to-rest move in the position range: a position centre on every task target,
    # velocity finest at rest (the default, with Δt = the controller period).
    "rest_to_rest": {"position_spacing_rad": float, "min_position_spacing_rad": float,
                     "velocity_zero_width_rads": float, "velocity_spacing_rads": float,
                     "position_margin_rad": float, "velocity_margin_cells": int},
    # The first design: the task trips' trajectories, velocity centres at |q̇| quantiles.
    "trajectory_quantiles": {"position_spacing_rad": float, "velocity_levels": int,
                             "swath_margin_cells": int},
}
GENERALIZED_OBJECTIVES = ("expected_time", "discounted_arrival")
TARGET_CELLS = ("all", "task")
MAPPINGS = ("interpolation", "samples")


@dataclasses.dataclass(frozen=True)
class CompileConfig:
    """What the compile command needs (units in the names; see ``config/pendulum.yaml``).

    ``cells`` holds the keys of ``CELL_KINDS[cell_kind]``. ``position_range_rad`` is the range
    of rest positions the swath serves (None: the span of the starts and targets).
    ``target_cells``: ``"task"`` makes one target set per task target, the rest-velocity cells
    whose position centres lie within ``target_position_radius_rad`` of it; ``"all"`` makes
    every cell a target set of its own.
    """

    model: Model
    dt_cell_s: float
    integration_step_s: float
    starts_rad: tuple
    targets_rad: tuple
    return_trips: bool           # also design the swath for target → start trips
    position_range_rad: tuple | None
    cell_kind: str
    cells: dict
    mapping: str                 # generalized mapping: "interpolation" or "samples"
    samples_per_axis: int
    nominal: bool                # also compile the simple-cell-mapping schedules
    max_switches: int | None
    generalized_objective: str   # "expected_time" or "discounted_arrival"
    generalized_discount: float | None  # γ of "discounted_arrival"
    target_cells: str
    target_position_radius_rad: float
    forbidden_cells: tuple
    table_file: str
    store_transitions: bool      # keep the transition table in the file (reports, analysis)
    source: str = ""
    moves: bool = False          # compile every task's law on the Δt grid (cell_tables.moves)

    # Old names, read by reports and tests.
    @property
    def position_spacing_rad(self) -> float:
        return self.cells["position_spacing_rad"]

    def with_task(self, starts_rad, targets_rad, *, return_trips: bool = False,
                  position_range_rad=None) -> "CompileConfig":
        """The same design for another task (e.g. a seeded random task set)."""
        return dataclasses.replace(
            self, starts_rad=tuple(float(x) for x in starts_rad),
            targets_rad=tuple(float(x) for x in targets_rad), return_trips=return_trips,
            position_range_rad=(self.position_range_rad if position_range_rad is None
                                else tuple(float(x) for x in position_range_rad)))

    def resolved_position_range(self) -> tuple:
        if self.position_range_rad is not None:
            return self.position_range_rad
        positions = self.starts_rad + self.targets_rad
        return (min(positions), max(positions))


_OPTIONAL_FLOAT = (float, type(None))
_SCHEMA = {
    "model": {"kind": str, "params": dict},
    "timing": {"dt_cell_s": float, "integration_step_s": float},
    "task": {"starts_rad": list, "targets_rad": list, "return_trips": bool,
             "position_range_rad": (list, type(None))},
    "cells": None,   # per kind: CELL_KINDS
    "transitions": {"mapping": str, "samples_per_axis": int},
    "schedules": {"nominal": bool, "max_switches": (int, type(None)),
                  "generalized_objective": str, "generalized_discount": _OPTIONAL_FLOAT,
                  "target_cells": str, "target_position_radius_rad": float,
                  "forbidden_cells": list},
    "output": {"table_file": str, "store_transitions": bool},
}


def _check_items(value, allowed, name, source):
    unknown = sorted(set(value) - set(allowed))
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {unknown} in section {name!r}; "
                          f"expected {sorted(allowed)}")
    missing = sorted(set(allowed) - set(value))
    if missing:
        raise ConfigError(f"{source}: missing key(s) {missing} in section {name!r}")
    for key, kind in allowed.items():
        item = value[key]
        if kind in (float, _OPTIONAL_FLOAT) and isinstance(item, int) \
                and not isinstance(item, bool):
            item = value[key] = float(item)
        if not isinstance(item, kind) or (isinstance(item, bool) and kind is not bool):
            raise ConfigError(f"{source}: {name}.{key} = {item!r} is not of type {kind}")
        if isinstance(item, float) and not math.isfinite(item):
            raise ConfigError(f"{source}: {name}.{key} must be finite, got {item!r}")
    return value


def _section(doc, name, source):
    value = doc.get(name)
    if not isinstance(value, dict):
        raise ConfigError(f"{source}: section {name!r} is missing or not a mapping")
    if name == "cells":
        value = dict(value)
        kind = value.pop("kind", None)
        if kind not in CELL_KINDS:
            raise ConfigError(f"{source}: cells.kind must be one of {sorted(CELL_KINDS)}, got "
                              f"{kind!r}")
        return kind, _check_items(value, CELL_KINDS[kind], name, source)
    return _check_items(dict(value), _SCHEMA[name], name, source)


def _choice(value, choices, key, source):
    if value not in choices:
        raise ConfigError(f"{source}: {key} must be one of {list(choices)}, got {value!r}")
    return value


def load_compile_config(path) -> CompileConfig:
    """Read and check a compile configuration file."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read configuration: {exc}") from exc
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    unknown = sorted(set(doc) - set(_SCHEMA))
    if unknown:
        raise ConfigError(f"{path}: unknown section(s) {unknown}; expected {sorted(_SCHEMA)}")
    # schedules.moves may be left out (files written before it existed): no compiled moves.
    moves = doc.get("schedules", {}).pop("moves", False) if isinstance(
        doc.get("schedules"), dict) else False
    if not isinstance(moves, bool):
        raise ConfigError(f"{path}: schedules.moves = {moves!r} is not of type bool")
    s = {name: _section(doc, name, path) for name in _SCHEMA}
    cell_kind, cells = s["cells"]
    sched = s["schedules"]
    _choice(sched["target_cells"], TARGET_CELLS, "schedules.target_cells", path)
    _choice(sched["generalized_objective"], GENERALIZED_OBJECTIVES,
            "schedules.generalized_objective", path)
    _choice(s["transitions"]["mapping"], MAPPINGS, "transitions.mapping", path)
    if sched["generalized_objective"] == "discounted_arrival" \
            and sched["generalized_discount"] is None:
        raise ConfigError(f"{path}: schedules.generalized_discount is required with "
                          f"generalized_objective 'discounted_arrival'")
    if sched["target_position_radius_rad"] < 0:
        raise ConfigError(f"{path}: schedules.target_position_radius_rad must be ≥ 0")
    position_range = s["task"]["position_range_rad"]
    if position_range is not None:
        if len(position_range) != 2 or not all(isinstance(x, (int, float))
                                                for x in position_range) \
                or not float(position_range[0]) < float(position_range[1]):
            raise ConfigError(f"{path}: task.position_range_rad must be [low, high] with "
                              f"low < high, got {position_range!r}")
        position_range = tuple(float(x) for x in position_range)
    try:
        model = model_from_config(s["model"]["kind"], s["model"]["params"])
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    return CompileConfig(
        model=model, dt_cell_s=s["timing"]["dt_cell_s"],
        integration_step_s=s["timing"]["integration_step_s"],
        starts_rad=tuple(float(x) for x in s["task"]["starts_rad"]),
        targets_rad=tuple(float(x) for x in s["task"]["targets_rad"]),
        return_trips=s["task"]["return_trips"], position_range_rad=position_range,
        cell_kind=cell_kind, cells=cells,
        mapping=s["transitions"]["mapping"],
        samples_per_axis=s["transitions"]["samples_per_axis"],
        nominal=sched["nominal"], max_switches=sched["max_switches"],
        generalized_objective=sched["generalized_objective"],
        generalized_discount=sched["generalized_discount"],
        target_cells=sched["target_cells"],
        target_position_radius_rad=sched["target_position_radius_rad"],
        forbidden_cells=tuple(int(c) for c in sched["forbidden_cells"]),
        table_file=s["output"]["table_file"],
        store_transitions=s["output"]["store_transitions"], source=str(path), moves=moves)
