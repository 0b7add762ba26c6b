"""Compile an arm's tables (n active joints, a 2n-D state; the PUMA 560's joints 1–3, the UR5's):
OCP trajectories → sparse swath → transitions → schedules.

``compile_tables --config config/puma560.yaml --out-dir build/puma``
(``--scheduler tcp://host:8786`` runs the chunks on a Dask cluster). That command is
:mod:`cell_controller.offline.compile`, which hands this module the fine-motion law for
the hand-over cost; ``python -m cell_tables.arm.compile`` compiles configurations without one. The configuration is
documented in ``config/puma560.yaml``; unknown or missing keys are errors naming the key.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from ..errors import ConfigError
from ..model_base import Model
from ..models import model_from_config
from ..pipeline.cells import SINK
from ..pipeline.design import SwathSpec, sample_trajectory
from ..pipeline.executor import run_chunks
from ..pipeline.moves import compile_moves
from ..pipeline.pipeline import SparseCompileOptions, compile_sparse_tables
from ..pipeline.tablefile import save_sparse_tables
from ..resources import check_keys, robot_name
from .tasks import load_arm_tasks

_log = logging.getLogger(__name__)

#: section → {key: type}; every key is required, no other is allowed.
_SCHEMA = {
    "model": {"kind": str, "params": dict, "evaluation": str},
    "tasks_file": str,
    "optimum": {"n_intervals": int, "sample_step_s": float},
    "timing": {"dt_cell_s": float, "integration_step_s": float},
    "cells": {name: list for name in ("position_spacing_rad", "velocity_spacing_rads",
                                      "velocity_zero_width_rads", "position_margin_rad",
                                      "velocity_margin_rads", "rest_position_radius_rad",
                                      "rest_velocity_radius_rads")},
    "transitions": {"n_samples": int, "seed": int},
    "schedules": {"target_position_radius_rad": list, "target_velocity_radius_rads": list,
                  "exit_accel_rad_s2": list, "exit_penalty_steps": float,
                  "exit_halo_cells": float, "halo_penalty_steps": float},
    "refinement": {"passes": int, "split_fraction": float},
    "growth": {"rounds": int, "perturbed_starts": int, "perturb_fraction": float,
               "max_steps": int, "max_outside_steps": int, "seed": int},
    "compute": {"chunk_cells": int, "workers": (int, type(None))},
    "output": {"table_file": str},
}

#: section → {key: (type, default)}: keys that may be left out (the default is the behaviour
#: before the key existed).
_OPTIONAL = {
    "optimum": {"seeds": (str, "min_time"), "bang_bang_slack": (float, 0.03),
                "moves": (bool, False), "moves_slack": (float, 0.005),
                "moves_velocity_fraction": (float, 1.0),
                "moves_effort_margin": (float, 0.0)},
    "cells": {"rest_split_levels": ((list, type(None)), None),
              "rest_velocity_split_levels": ((list, type(None)), None)},
    "transitions": {"max_dwell_steps": (int, 1)},
    "schedules": {"target_braking_accel_rad_s2": ((list, type(None)), None),
                  "handover_fine_motion": ((str, type(None)), None),
                  "handover_max_steps": (int, 60),
                  "horizon_s": ((float, type(None)), None)},
}

#: optimum.seeds: the swath's trajectories.
_SEEDS = ("min_time", "bang_bang")


@dataclasses.dataclass(frozen=True)
class ArmCompileConfig:
    """The parsed ``config/puma560.yaml``: the model, the task file, the swath spec, the
    compile options (without where chunks run) and the OCP settings."""

    model: Model
    tasks_file: Path
    n_intervals: int
    sample_step_s: float
    spec: SwathSpec
    options: SparseCompileOptions
    table_file: str
    source: str = ""
    seeds: str = "min_time"
    bang_bang_slack: float = 0.03
    handover_nodes_file: Path | None = None
    moves: bool = False
    moves_slack: float = 0.005
    moves_velocity_fraction: float = 1.0
    moves_effort_margin: float = 0.0


def _check(section, value, schema, where, optional=None):
    if isinstance(schema, dict):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping instead of {value!r}")
        optional = optional or {}
        check_keys(value, schema, where, optional)
        for key, sub in schema.items():
            _check(key, value[key], sub, f"{where}.{key}",
                   _OPTIONAL.get(key) if schema is _SCHEMA else None)
        for key, (sub, default) in optional.items():
            value.setdefault(key, default)
            _check(key, value[key], sub, f"{where}.{key}")
        return
    # bool is an int to isinstance: `true` is no count of steps.
    ok = (isinstance(value, schema) and not (isinstance(value, bool) and schema is not bool)
          ) or (schema is float and isinstance(value, int) and not isinstance(value, bool))
    if not ok:
        raise ConfigError(f"{where}: expected {getattr(schema, '__name__', schema)} instead of "
                          f"{value!r}")
    # A per-joint list: its length is checked against the model's joints once it is built.
    if schema is list and not (value and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) and x >= 0
            for x in value)):
        raise ConfigError(f"{where}: expected finite numbers ≥ 0, one per active joint, "
                          f"instead of {value!r}")


def _per_joint_keys():
    """(section, key) of every per-joint list of the schema, required or optional."""
    for section, keys in _SCHEMA.items():
        if not isinstance(keys, dict):
            continue
        optional = {key: kind for key, (kind, _) in _OPTIONAL.get(section, {}).items()}
        for key, kind in {**keys, **optional}.items():
            if kind is list or (isinstance(kind, tuple) and list in kind):
                yield section, key


def load_arm_compile_config(path) -> ArmCompileConfig:
    """Read and check ``path`` (see ``config/puma560.yaml``)."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read config: {exc}") from exc
    _check("", doc, _SCHEMA, str(path))
    try:
        model = model_from_config(doc["model"]["kind"], {
            **doc["model"]["params"], "evaluation": doc["model"]["evaluation"]})
    except ConfigError as exc:
        raise ConfigError(f"{path}: model: {exc}") from None
    n_joints = model.n_joints
    if doc["cells"]["rest_split_levels"] is None:       # left out: no split
        doc["cells"]["rest_split_levels"] = [0] * n_joints
    for key in ("rest_split_levels", "rest_velocity_split_levels"):
        if doc["cells"][key] is not None:
            _check(key, doc["cells"][key], list, f"{path}.cells.{key}")
    for section, key in _per_joint_keys():
        value = doc[section].get(key)
        if isinstance(value, list) and len(value) != n_joints:
            raise ConfigError(f"{path}: {section}.{key}: expected {n_joints} numbers, one per "
                              f"active joint of {model.kind}, instead of {value!r}")
    velocity_levels = doc["cells"]["rest_velocity_split_levels"]
    cells = {k: tuple(float(x) for x in v) for k, v in doc["cells"].items()
             if k != "rest_velocity_split_levels"}
    levels = {"rest_split_levels": cells.pop("rest_split_levels"),
              "rest_velocity_split_levels": None if velocity_levels is None
              else tuple(velocity_levels)}
    for key, value in levels.items():
        if value is not None and any(x != int(x) for x in value):
            raise ConfigError(f"{path}: cells.{key} must be whole numbers, got {list(value)}")
    spec = SwathSpec(**cells, **{k: None if v is None else tuple(int(x) for x in v)
                                 for k, v in levels.items()})
    optimum = doc["optimum"]
    if optimum["seeds"] not in _SEEDS:
        raise ConfigError(f"{path}: optimum.seeds: expected one of {list(_SEEDS)} instead of "
                          f"{optimum['seeds']!r}")
    for key in ("bang_bang_slack", "moves_slack"):
        if optimum[key] < 0:
            raise ConfigError(f"{path}: optimum.{key} must be ≥ 0, got {optimum[key]}")
    if not 0 < optimum["moves_velocity_fraction"] <= 1:
        raise ConfigError(f"{path}: optimum.moves_velocity_fraction: expected 0 < f ≤ 1 "
                          f"instead of {optimum['moves_velocity_fraction']}")
    if not 0.0 <= optimum["moves_effort_margin"] < 1.0:
        raise ConfigError(f"{path}: optimum.moves_effort_margin must be in [0, 1), got "
                          f"{optimum['moves_effort_margin']}")
    for key in ("position_spacing_rad", "velocity_spacing_rads", "velocity_zero_width_rads"):
        if min(getattr(spec, key)) <= 0:
            raise ConfigError(f"{path}: cells.{key} must be > 0, got {getattr(spec, key)}")
    if doc["transitions"]["max_dwell_steps"] < 1:
        raise ConfigError(f"{path}: transitions.max_dwell_steps must be ≥ 1, got "
                          f"{doc['transitions']['max_dwell_steps']}")
    sched = doc["schedules"]
    braking = sched["target_braking_accel_rad_s2"]
    if braking is not None:
        _check("target_braking_accel_rad_s2", braking, list,
               f"{path}.schedules.target_braking_accel_rad_s2")
        if min(braking) <= 0:
            raise ConfigError(f"{path}: schedules.target_braking_accel_rad_s2 must be > 0, "
                              f"got {braking}")
    horizon_s = sched["horizon_s"]
    if horizon_s is not None and not horizon_s > 0:
        raise ConfigError(f"{path}: schedules.horizon_s must be > 0, got {horizon_s}")
    if sched["handover_max_steps"] < 1:
        raise ConfigError(f"{path}: schedules.handover_max_steps must be ≥ 1, got "
                          f"{sched['handover_max_steps']}")
    handover_file = sched["handover_fine_motion"]
    if handover_file is not None:
        handover_file = path.parent / handover_file
        if not handover_file.is_file():
            raise ConfigError(f"{path}: schedules.handover_fine_motion: no such file "
                              f"{handover_file}")
    options = SparseCompileOptions(
        dt_cell_s=float(doc["timing"]["dt_cell_s"]),
        integration_step_s=float(doc["timing"]["integration_step_s"]),
        n_samples=doc["transitions"]["n_samples"], seed=doc["transitions"]["seed"],
        max_dwell_steps=doc["transitions"]["max_dwell_steps"],
        target_position_radius_rad=tuple(sched["target_position_radius_rad"]),
        target_velocity_radius_rads=tuple(sched["target_velocity_radius_rads"]),
        target_braking_accel_rad_s2=() if braking is None else tuple(map(float, braking)),
        handover_max_steps=sched["handover_max_steps"],
        exit_accel_rad_s2=tuple(sched["exit_accel_rad_s2"]),
        exit_penalty_steps=float(sched["exit_penalty_steps"]),
        exit_halo_cells=float(sched["exit_halo_cells"]),
        halo_penalty_steps=float(sched["halo_penalty_steps"]),
        **({} if horizon_s is None else
           {"horizon_steps": float(horizon_s) / float(doc["timing"]["dt_cell_s"])}),
        refine_passes=doc["refinement"]["passes"],
        split_fraction=float(doc["refinement"]["split_fraction"]),
        growth_rounds=doc["growth"]["rounds"],
        growth_perturbed_starts=doc["growth"]["perturbed_starts"],
        growth_perturb_fraction=float(doc["growth"]["perturb_fraction"]),
        growth_max_steps=doc["growth"]["max_steps"],
        growth_max_outside_steps=doc["growth"]["max_outside_steps"],
        growth_seed=doc["growth"]["seed"],
        chunk_cells=doc["compute"]["chunk_cells"], workers=doc["compute"]["workers"])
    if options.refine_passes < 0:
        raise ConfigError(f"{path}: refinement.passes must be ≥ 0")
    if options.growth_rounds < 0 or options.growth_perturbed_starts < 0 \
            or options.growth_max_steps < 1 or options.growth_max_outside_steps < 0:
        raise ConfigError(f"{path}: growth.rounds and growth.perturbed_starts must be ≥ 0 and "
                          f"growth.max_steps ≥ 1 and max_outside_steps ≥ 0, got "
                          f"{doc['growth']}")
    return ArmCompileConfig(model=model, tasks_file=path.parent / doc["tasks_file"],
                             n_intervals=doc["optimum"]["n_intervals"],
                             sample_step_s=float(doc["optimum"]["sample_step_s"]),
                             spec=spec, options=options,
                             table_file=doc["output"]["table_file"], source=str(path),
                             seeds=optimum["seeds"],
                             bang_bang_slack=float(optimum["bang_bang_slack"]),
                             handover_nodes_file=handover_file, moves=optimum["moves"],
                             moves_slack=float(optimum["moves_slack"]),
                             moves_velocity_fraction=float(optimum["moves_velocity_fraction"]),
                             moves_effort_margin=float(optimum["moves_effort_margin"]))


#: Move laws on the grid: tried with moves_slack, then this many Δt steps more each time.
_MOVE_RETRIES = 3


def _move_law(model, solution, config):
    """The move's open-loop law on the Δt grid (:mod:`cell_tables.pipeline.moves`): the optimum's
    efforts tracked in ceil((1 + moves_slack)·T*/Δt) steps, or one step more per failure."""
    from .ocp import solve_bang_bang_seed

    dt = config.options.dt_cell_s
    slack = config.moves_slack
    for _ in range(_MOVE_RETRIES + 1):
        law = solve_bang_bang_seed(model, solution, dt, slack=slack, objective="track_optimum",
                                   velocity_fraction=config.moves_velocity_fraction)
        if law.success:
            return law
        # One Δt step more: the slack whose ceil((1 + slack)·T*/Δt) is exactly that count
        # (a slack rounded up by a hair would skip a step).
        slack = (law.final_time_s + 0.5 * dt) / solution.final_time_s - 1.0
    raise ConfigError(f"{config.source}: the move law of {solution.task_name} failed "
                      f"({law.solver_status}) up to {law.final_time_s:.3f} s")


def _margin_move_law(model, task, config):
    """The move law of ``task`` with ``config.moves_effort_margin`` m > 0: the minimum-time
    OCP and its law on the grid solved with efforts within (1 − m)·τmax, so that a tracking
    controller (:mod:`cell_controller.core.move_tracking`) keeps m·τmax to correct with."""
    from .ocp import solve_task

    scale = 1.0 - config.moves_effort_margin
    reduced = model.with_params(effort_limits_nm=tuple(scale * model.effort_limits))
    solution = solve_task(reduced, task, n_intervals=config.n_intervals)
    if not solution.success:
        raise ConfigError(f"{config.source}: the minimum-time OCP of {task.name} at "
                          f"{scale:g}·τmax failed ({solution.solver_status})")
    return _move_law(reduced, solution, config)


def _solve_tasks(job, start: int, stop: int) -> list:
    """[(name, T* s, [samples (K, 2n)], move law (N, n) N·m or None)] of tasks ``start …
    stop − 1`` of ``job = (config, tasks)`` (see :func:`optimal_trajectories`)."""
    from .ocp import solve_bang_bang_seed, solve_task

    config, tasks = job
    model = config.model
    out = []
    for task in tasks[start:stop]:
        solution = solve_task(model, task, n_intervals=config.n_intervals)
        if not solution.success:
            raise ConfigError(f"{config.source}: the minimum-time OCP of {task.name} failed "
                              f"({solution.solver_status})")
        efforts, interval = solution.efforts, solution.final_time_s / solution.n_intervals
        if config.seeds == "bang_bang":
            seed = solve_bang_bang_seed(model, solution, config.options.dt_cell_s,
                                        slack=config.bang_bang_slack)
            if not seed.success:
                raise ConfigError(f"{config.source}: the bang-bang seed of {task.name} failed "
                                  f"({seed.solver_status})")
            efforts, interval = seed.efforts, seed.interval_s
        samples = [sample_trajectory(model, solution.states[0], efforts, interval,
                                     config.sample_step_s)]
        law = None
        if config.moves:
            law = (_margin_move_law(model, task, config) if config.moves_effort_margin > 0
                   else _move_law(model, solution, config))
            samples.append(sample_trajectory(model, solution.states[0], law.efforts,
                                             law.interval_s, config.sample_step_s))
            law = np.asarray(law.efforts)
        out.append((task.name, solution.final_time_s, samples, law))
    return out


def optimal_trajectories(config: ArmCompileConfig, tasks, cache_dir=None, *, scheduler=None,
                         workers=None):
    """(samples (K, 2n), T* per task name, move laws): the plain minimum-time OCPs (torque,
    position and velocity limits: :func:`.ocp.solve_min_time`), re-integrated densely.

    With ``config.seeds == "bang_bang"`` the samples are those of
    :func:`.ocp.solve_bang_bang_seed` instead (the move redone on the cells' Δt grid in
    (1 + bang_bang_slack)·T*, as near full effort as the ends allow); T* stays the plain
    optimum's. With ``config.moves`` each task's law on the grid (:func:`_move_law`) is
    returned too, name → efforts (N, n) N·m, and its trajectory is added to the samples, so
    the swath holds every step of it; without, the laws are ``{}``. With
    ``config.moves_effort_margin`` > 0 the laws are :func:`_margin_move_law`'s.

    With ``cache_dir`` the result is kept in ``<robot>_ocp_<hash>.npz`` there (the hash covers
    the model, the tasks and the OCP settings), since the 12 solves take about a minute.
    ``scheduler``, ``workers``: where the tasks are solved, one a chunk
    (:func:`cell_tables.pipeline.executor.run_chunks`; default the config's workers).
    """
    model = config.model
    settings = {"model": model.params(), "n": config.n_intervals,
                "step": config.sample_step_s}
    if config.seeds != "min_time":   # the old key for the old seeds: caches stay valid
        settings.update(seeds=config.seeds, slack=config.bang_bang_slack,
                        dt=config.options.dt_cell_s)
    if config.moves:
        settings.update(moves_slack=config.moves_slack, dt=config.options.dt_cell_s)
    # The old key without the newer settings at their defaults: caches stay valid.
    if config.moves and config.moves_velocity_fraction != 1.0:
        settings.update(moves_velocity_fraction=config.moves_velocity_fraction)
    if config.moves and config.moves_effort_margin > 0:
        settings.update(moves_effort_margin=config.moves_effort_margin)
    key = hashlib.sha256(json.dumps({**settings,
                                     "tasks": [(t.name, t.start_rad, t.target_rad)
                                               for t in tasks]}, sort_keys=True).encode()
                         ).hexdigest()[:16]
    robot = robot_name(model.kind, model.params())
    cache = None if cache_dir is None else Path(cache_dir) / f"{robot}_ocp_{key}.npz"
    if cache is not None and cache.is_file():
        with np.load(cache) as archive:
            names = archive["names"].tolist()
            laws = {name: archive[f"law_{k}"] for k, name in enumerate(names)
                    if f"law_{k}" in archive.files}
            return archive["samples"], dict(zip(names, archive["t_star"].tolist())), laws
    # Each task's solves are independent: one task a chunk, on the compile's workers (or
    # its Dask cluster), in task order whatever finishes first.
    solved = run_chunks(_solve_tasks, (config, tuple(tasks)), [(k, k + 1) for k in
                                                               range(len(tasks))],
                        scheduler=scheduler, workers=config.options.workers if workers is None
                        else workers, progress=False, label="OCPs")
    samples, t_star, laws = [], {}, {}
    for chunk in solved:
        for name, task_t_star, task_samples, law in chunk:
            t_star[name] = task_t_star
            samples.extend(task_samples)
            if law is not None:
                laws[name] = law
    samples = np.vstack(samples)
    if cache is not None:
        names = list(t_star)
        np.savez(cache, samples=samples, names=np.array(names),
                 t_star=np.array(list(t_star.values())),
                 **{f"law_{k}": laws[name] for k, name in enumerate(names) if name in laws})
    return samples, t_star, laws


def compile_arm_tables(config: ArmCompileConfig, *, scheduler=None, workers=None,
                        progress=True, cache_dir=None, handover_law=None):
    """(CellMapTables, report) for the configuration's task set.

    ``handover_law``: with ``schedules.handover_fine_motion`` set, a callable
    ``(model, nodes_file, dt_cell_s) → (law, (position_tol_rad, velocity_tol_rads), info)``
    that builds the fine-motion law of that node-parameters file
    (:class:`cell_tables.pipeline.handover.BatchedLaw`; ``compile_tables`` passes
    :func:`cell_controller.offline.compile.fine_motion_handover`). The law lives with
    the online code, so it is handed in rather than imported here.
    """
    if config.handover_nodes_file is not None and handover_law is None:   # before the OCPs
        raise ConfigError(f"{config.source}: schedules.handover_fine_motion needs the "
                          f"fine-motion law of {config.handover_nodes_file}: compile with "
                          f"compile_tables (cell_controller.offline.compile)")
    task_set = load_arm_tasks(config.tasks_file, config.model.position_limits_rad)
    samples, t_star, laws = optimal_trajectories(config, task_set.tasks, cache_dir,
                                                 scheduler=scheduler, workers=workers)
    at_rest = [0.0] * config.model.n_joints
    rest = np.array([list(q) + at_rest for _, q in task_set.configurations])
    # The closed loop's starts for growth: every task's start at rest, towards its target.
    names = [name for name, _ in task_set.configurations]
    starts = np.array([list(t.start_rad) + at_rest for t in task_set.tasks])
    slots = np.array([names.index(t.target_name) for t in task_set.tasks], np.int64)
    options = dataclasses.replace(config.options, scheduler=scheduler, progress=progress,
                                  workers=config.options.workers if workers is None
                                  else workers)
    info = {"tasks": [t.name for t in task_set.tasks],
            "configurations": [name for name, _ in task_set.configurations],
            "t_star_s": t_star, "source": config.source,
            "tasks_file": config.tasks_file.name}
    if config.handover_nodes_file is not None:
        law, box, law_info = handover_law(config.model, config.handover_nodes_file,
                                          options.dt_cell_s)
        options = dataclasses.replace(options, handover_law=law,
                                      handover_settle_box=tuple(map(float, box)))
        # The tables are finished by this law: a reader can check it is the one it runs.
        info["handover"] = {**law_info, "max_steps": options.handover_max_steps,
                            "quiet_steps": options.handover_quiet_steps,
                            "settle_box": list(options.handover_settle_box)}
    tables, report = compile_sparse_tables(config.model, samples, rest, config.spec, options,
                                           info=info, rollout_starts=starts,
                                           rollout_slots=slots)
    if laws:
        tables = dataclasses.replace(tables, moves=_compiled_moves(tables, task_set.tasks,
                                                                   laws, options))
    return tables, report


def _compiled_moves(tables, tasks, laws, options):
    """The tasks' move laws as :class:`~cell_tables.pipeline.moves.CompiledMoves` of ``tables``: the
    cells of their steps by the online rule (the grid's cell, else the nearest within the
    compile's halo, as :meth:`CellController.cell_of`)."""
    grid, halo = tables.grid, options.exit_halo_cells

    def cell_of(state):
        cell = grid.cell_of(state)
        if cell == SINK and halo > 0 and np.all(np.isfinite(state)):
            cell = int(grid.nearest_cells(np.asarray(state, float)[None], halo)[0])
        return cell

    rest = (0.0,) * tables.model.n_joints
    entries = []
    for task in tasks:
        target = tuple(task.target_rad) + rest
        slot = tables.slot_for_target(target)
        if slot is None or task.name not in laws:
            continue
        entries.append((task.name, tuple(task.start_rad) + rest, slot, laws[task.name]))
    moves = compile_moves(tables.model, cell_of, entries, tables.integration_step_s,
                          tables.dt_cell_s, with_reference=True)
    _log.info("compiled moves: %d of %d tasks", 0 if moves is None else moves.n_moves,
              len(tasks))
    return moves


def main(argv=None, *, handover_law=None, prog="python -m cell_tables.arm.compile") -> int:
    """The command line; ``handover_law`` as :func:`compile_arm_tables` takes it."""
    parser = argparse.ArgumentParser(
        prog=prog, description="Compile an arm's sparse cell-mapping tables.")
    parser.add_argument("--config", required=True, help="compile configuration (YAML)")
    parser.add_argument("--out-dir", default=".", help="folder for the table file")
    parser.add_argument("--scheduler", default=None,
                        help="Dask distributed scheduler address (default: local processes)")
    parser.add_argument("--workers", type=int, default=None,
                        help="local worker processes (default: the config's, else every core)")
    parser.add_argument("--tasks", type=Path, default=None,
                        help="task file instead of the config's tasks_file (e.g. "
                             "config/puma560_tasks_second.yaml)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        config = load_arm_compile_config(args.config)
        if args.tasks is not None:
            if not args.tasks.is_file():
                raise ConfigError(f"--tasks: no such file {args.tasks}")
            config = dataclasses.replace(config, tasks_file=args.tasks)
        out_dir = Path(args.out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        started = time.perf_counter()
        tables, report = compile_arm_tables(config, scheduler=args.scheduler,
                                             workers=args.workers,
                                             progress=not args.no_progress, cache_dir=out_dir,
                                             handover_law=handover_law)
        path = save_sparse_tables(tables, out_dir / config.table_file)
    except ConfigError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    last = report["passes"][-1]
    print(f"{path}: {tables.grid.n_cells} cells, {path.stat().st_size} bytes, "
          f"unique images {last['unique_per_input']:.3f} per input, "
          f"{time.perf_counter() - started:.1f} s, peak {last['peak_rss_mib']} MiB "
          f"(workers {last['peak_worker_rss_mib']} MiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
