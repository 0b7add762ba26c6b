"""Compile configuration of a one-joint robot (``config/pendulum.yaml``) from YAML.

The tables are compiled by the sparse, dimension-generic pipeline (:mod:`cell_tables.pipeline`),
so the sections name its inputs: the swath (:class:`cell_tables.pipeline.design.SwathSpec`), the
transitions and schedules (:class:`cell_tables.pipeline.pipeline.SparseCompileOptions`). Per-joint
values are lists with one entry per joint. Every key is required; a misspelt or unknown key
is an error naming the key and the file.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from .errors import ConfigError
from .models import Model, model_from_section
from .pipeline.design import SwathSpec
from .pipeline.pipeline import SparseCompileOptions
from .resources import check_keys, read_yaml_mapping

#: schedules.rest_targets: which rest positions get a target set of their own.
REST_TARGETS = (
    "every_cell",   # every position-cell centre in the range (the task targets among them)
    "task",         # the task targets only
)

class _PerJoint:
    """Schema marker: a list of one number ≥ 0 per joint."""


_PER_JOINT = _PerJoint
_OPTIONAL_LIST = (list, type(None))
_SCHEMA = {
    "model": None,               # kind, params, optionally evaluation: model_from_section
    "timing": {"dt_cell_s": float, "integration_step_s": float},
    "task": {"starts_rad": list, "targets_rad": list, "return_trips": bool,
             "position_range_rad": _OPTIONAL_LIST},
    "swath": {"rest_spacing_rad": float, "position_spacing_rad": _PER_JOINT,
              "min_position_spacing_rad": _PER_JOINT, "velocity_spacing_rads": _PER_JOINT,
              "velocity_zero_width_rads": _PER_JOINT, "position_margin_rad": _PER_JOINT,
              "velocity_margin_rads": _PER_JOINT, "rest_position_radius_rad": _PER_JOINT,
              "rest_velocity_radius_rads": _PER_JOINT},
    "transitions": {"n_samples": int, "seed": int},
    "schedules": {"rest_targets": str, "target_position_radius_rad": _PER_JOINT,
                  "target_velocity_radius_rads": _PER_JOINT, "exit_accel_rad_s2": _PER_JOINT,
                  "exit_penalty_steps": float},
    "output": {"table_file": str},
}
#: Swath keys that are no SwathSpec field.
_SWATH_ONLY = ("rest_spacing_rad",)


@dataclasses.dataclass(frozen=True)
class CompileConfig:
    """What the compile command needs (units in the names; see ``config/pendulum.yaml``).

    ``position_range_rad`` is the range of rest positions the swath serves (None: the span of
    the starts and targets). ``rest_spacing_rad``: the swath's samples are the one-switch
    time-optimal trajectories between rest positions this far apart over the range.
    ``rest_targets``: :data:`REST_TARGETS`. ``spec`` and ``options`` are the sparse
    pipeline's (``options`` without where the chunks run).
    """

    model: Model
    starts_rad: tuple
    targets_rad: tuple
    return_trips: bool           # also the target → start trips
    position_range_rad: tuple | None
    rest_spacing_rad: float
    spec: SwathSpec
    options: SparseCompileOptions
    rest_targets: str
    table_file: str
    source: str = ""
    moves: bool = False          # every task's law on the Δt grid (cell_tables.pipeline.moves)

    @property
    def dt_cell_s(self) -> float:
        return self.options.dt_cell_s

    @property
    def integration_step_s(self) -> float:
        return self.options.integration_step_s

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


def _check_items(value, allowed, name, source, n_joints):
    check_keys(value, allowed, str(source), section=name)
    for key, kind in allowed.items():
        item = value[key]
        if kind is float and isinstance(item, int) and not isinstance(item, bool):
            item = value[key] = float(item)
        if kind is _PER_JOINT:
            kind = list
        if not isinstance(item, kind) or (isinstance(item, bool) and kind is not bool):
            raise ConfigError(f"{source}: {name}.{key} = {item!r} is not of type {kind}")
        if isinstance(item, float) and not math.isfinite(item):
            raise ConfigError(f"{source}: {name}.{key} must be finite, got {item!r}")
        if allowed[key] is _PER_JOINT:
            if len(item) != n_joints or not all(
                    isinstance(x, (int, float)) and not isinstance(x, bool)
                    and math.isfinite(x) and x >= 0 for x in item):
                raise ConfigError(f"{source}: {name}.{key}: expected {n_joints} finite "
                                  f"number(s) ≥ 0 (one per joint) instead of {item!r}")
            value[key] = tuple(float(x) for x in item)
    return value


def load_compile_config(path) -> CompileConfig:
    """Read and check a compile configuration file."""
    path = Path(path)
    doc = read_yaml_mapping(path, "a compile configuration")
    unknown = sorted(set(doc) - set(_SCHEMA))
    if unknown:
        raise ConfigError(f"{path}: unknown section(s) {unknown}; expected {sorted(_SCHEMA)}")
    for name in _SCHEMA:
        if not isinstance(doc.get(name), dict):
            raise ConfigError(f"{path}: section {name!r} is missing or not a mapping")
    model = model_from_section(doc["model"], path)
    n = model.n_joints
    # schedules.moves may be left out (files written before it existed): no compiled moves.
    moves = doc["schedules"].pop("moves", False)
    if not isinstance(moves, bool):
        raise ConfigError(f"{path}: schedules.moves = {moves!r} is not of type bool")
    s = {name: _check_items(dict(doc[name]), _SCHEMA[name], name, path, n)
         for name in _SCHEMA if name != "model"}
    sched, swath = s["schedules"], s["swath"]
    if sched["rest_targets"] not in REST_TARGETS:
        raise ConfigError(f"{path}: schedules.rest_targets must be one of {list(REST_TARGETS)}, "
                          f"got {sched['rest_targets']!r}")
    for key in ("position_spacing_rad", "min_position_spacing_rad", "velocity_spacing_rads",
                "velocity_zero_width_rads"):
        if min(swath[key]) <= 0:
            raise ConfigError(f"{path}: swath.{key} must be > 0, got {list(swath[key])}")
    if swath["rest_spacing_rad"] <= 0:
        raise ConfigError(f"{path}: swath.rest_spacing_rad must be > 0")
    if any(m > p for m, p in zip(swath["min_position_spacing_rad"],
                                 swath["position_spacing_rad"])):
        raise ConfigError(f"{path}: swath.min_position_spacing_rad "
                          f"{list(swath['min_position_spacing_rad'])} must not exceed "
                          f"position_spacing_rad {list(swath['position_spacing_rad'])}")
    if s["transitions"]["n_samples"] < 1:
        raise ConfigError(f"{path}: transitions.n_samples must be ≥ 1")
    position_range = s["task"]["position_range_rad"]
    if position_range is not None:
        if len(position_range) != 2 or not all(isinstance(x, (int, float))
                                                for x in position_range) \
                or not float(position_range[0]) < float(position_range[1]):
            raise ConfigError(f"{path}: task.position_range_rad must be [low, high] with "
                              f"low < high, got {position_range!r}")
        position_range = tuple(float(x) for x in position_range)
    timing = s["timing"]
    options = SparseCompileOptions(
        dt_cell_s=timing["dt_cell_s"], integration_step_s=timing["integration_step_s"],
        n_samples=s["transitions"]["n_samples"], seed=s["transitions"]["seed"],
        max_dwell_steps=1,
        target_position_radius_rad=sched["target_position_radius_rad"],
        target_velocity_radius_rads=sched["target_velocity_radius_rads"],
        exit_accel_rad_s2=sched["exit_accel_rad_s2"],
        exit_penalty_steps=sched["exit_penalty_steps"], exit_halo_cells=0.0,
        halo_penalty_steps=0.0, refine_passes=0, growth_rounds=0, workers=0, progress=False)
    spec = SwathSpec(**{k: v for k, v in swath.items() if k not in _SWATH_ONLY},
                     rest_split_levels=(0,) * n)
    return CompileConfig(
        model=model, starts_rad=tuple(float(x) for x in s["task"]["starts_rad"]),
        targets_rad=tuple(float(x) for x in s["task"]["targets_rad"]),
        return_trips=s["task"]["return_trips"], position_range_rad=position_range,
        rest_spacing_rad=swath["rest_spacing_rad"], spec=spec, options=options,
        rest_targets=sched["rest_targets"], table_file=s["output"]["table_file"],
        source=str(path), moves=moves)
