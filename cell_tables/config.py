"""Compile configuration from YAML; a misspelt or unknown key is an error naming key and file."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import yaml

from .errors import ConfigError
from .models import Model, model_from_config


@dataclasses.dataclass(frozen=True)
class CompileConfig:
    """What the compile command needs (units in the names; see ``config/pendulum.yaml``)."""

    model: Model
    dt_cell_s: float
    integration_step_s: float
    starts_rad: tuple
    targets_rad: tuple
    return_trips: bool           # also design the swath for target → start trips
    position_spacing_rad: float
    velocity_levels: int
    swath_margin_cells: int
    samples_per_axis: int
    max_switches: int | None
    target_cells: str            # "all" (every cell a target) or "task" (the task targets)
    forbidden_cells: tuple
    generalized_discount: float | None  # γ of the generalized-mapping schedules; None: skip
    table_file: str
    source: str = ""


_SCHEMA = {
    "model": {"kind": str, "params": dict},
    "timing": {"dt_cell_s": float, "integration_step_s": float},
    "task": {"starts_rad": list, "targets_rad": list, "return_trips": bool},
    "cells": {"position_spacing_rad": float, "velocity_levels": int, "swath_margin_cells": int},
    "transitions": {"samples_per_axis": int},
    "schedules": {"max_switches": (int, type(None)), "target_cells": str,
                  "forbidden_cells": list, "generalized_discount": (float, type(None))},
    "output": {"table_file": str},
}


def _section(doc, name, source):
    value = doc.get(name)
    if not isinstance(value, dict):
        raise ConfigError(f"{source}: section {name!r} is missing or not a mapping")
    allowed = _SCHEMA[name]
    unknown = sorted(set(value) - set(allowed))
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {unknown} in section {name!r}; "
                          f"expected {sorted(allowed)}")
    missing = sorted(set(allowed) - set(value))
    if missing:
        raise ConfigError(f"{source}: missing key(s) {missing} in section {name!r}")
    for key, kind in allowed.items():
        item = value[key]
        if kind in (float, (float, type(None))) and isinstance(item, int) \
                and not isinstance(item, bool):
            item = value[key] = float(item)
        if not isinstance(item, kind) or (isinstance(item, bool) and kind is not bool):
            raise ConfigError(f"{source}: {name}.{key} = {item!r} is not of type {kind}")
        if isinstance(item, float) and not math.isfinite(item):
            raise ConfigError(f"{source}: {name}.{key} must be finite, got {item!r}")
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
    s = {name: _section(doc, name, path) for name in _SCHEMA}
    if s["schedules"]["target_cells"] not in ("all", "task"):
        raise ConfigError(f"{path}: schedules.target_cells must be 'all' or 'task', got "
                          f"{s['schedules']['target_cells']!r}")
    try:
        model = model_from_config(s["model"]["kind"], s["model"]["params"])
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    return CompileConfig(
        model=model, dt_cell_s=s["timing"]["dt_cell_s"],
        integration_step_s=s["timing"]["integration_step_s"],
        starts_rad=tuple(float(x) for x in s["task"]["starts_rad"]),
        targets_rad=tuple(float(x) for x in s["task"]["targets_rad"]),
        return_trips=s["task"]["return_trips"],
        position_spacing_rad=s["cells"]["position_spacing_rad"],
        velocity_levels=s["cells"]["velocity_levels"],
        swath_margin_cells=s["cells"]["swath_margin_cells"],
        samples_per_axis=s["transitions"]["samples_per_axis"],
        max_switches=s["schedules"]["max_switches"],
        target_cells=s["schedules"]["target_cells"],
        forbidden_cells=tuple(int(c) for c in s["schedules"]["forbidden_cells"]),
        generalized_discount=s["schedules"]["generalized_discount"],
        table_file=s["output"]["table_file"], source=str(path))
