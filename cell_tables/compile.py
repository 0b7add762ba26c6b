"""The compile command of a one-joint robot: config → swath → transitions → schedules → file.

Usage::

    compile_tables --config config/pendulum.yaml [--tasks FILE] [--scheduler ADDRESS]
                   --out-dir build/tables

``--tasks FILE``: a task file of rest configurations and moves (the arms' format,
:mod:`cell_tables.arm.tasks`, one position per configuration) instead of the configuration's
``task`` section; ``--scheduler``: the transitions on a Dask cluster.

The tables are compiled by the sparse, dimension-generic pipeline (:mod:`cell_tables.pipeline`,
the PUMA's too) and written in its table format (:mod:`cell_tables.pipeline.tablefile`). The
swath's samples are the one-switch time-optimal trajectories between rest positions every
``swath.rest_spacing_rad`` over the position range; with ``schedules.rest_targets:
every_cell`` every position cell centre of the range is a rest target, so any rest target in
the range is served. Besides the table file the command writes ``task_schedules.csv`` (every
task: the expected time from its start cell, and T* from :mod:`cell_tables.optimum`) and
``cells.png`` (cells and task trajectories in the (q, q̇) plane). The transitions are not kept
(the sparse pipeline stores none), so there is no Table-1-like transitions report; the paper's
Table 1 is checked by ``paper_check``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import logging
import sys
import time
from pathlib import Path

import numpy as np

from .config import CompileConfig, load_compile_config
from .errors import CellMappingError, ConfigError
from .optimum import OneJointDynamics, rest_to_rest_optimum
from .pipeline.cells import SINK
from .pipeline.design import min_position_spacing, position_centres
from .pipeline.moves import compile_moves, snap_bang_bang_to_grid
from .pipeline.pipeline import compile_sparse_tables
from .pipeline.schedules import UNREACHABLE, PlanStatus
from .pipeline.tablefile import save_sparse_tables
from .pipeline.tables import CellMapTables
from .swath_samples import rest_to_rest_trajectories

_log = logging.getLogger(__name__)


class UnreachableTaskError(CellMappingError):
    """The compiled tables leave some task of the design unreachable.

    ``tasks`` lists (start_rad, target_rad, policy) of every unreachable task; the message
    names them all.
    """

    def __init__(self, tasks, hint=""):
        self.tasks = tuple(tasks)
        listed = ", ".join(f"{a:+.4g} → {b:+.4g} rad ({policy})" for a, b, policy in self.tasks)
        super().__init__(f"{len(self.tasks)} task(s) unreachable in the compiled tables: "
                         f"{listed}" + (f". {hint}" if hint else ""))


def rest_cell(tables_or_grid, position_rad: float) -> int:
    """Cell id of the rest state at ``position_rad`` (1-joint tables)."""
    grid = getattr(tables_or_grid, "grid", tables_or_grid)
    return grid.cell_of((position_rad, 0.0))


def task_pairs(config: CompileConfig, tasks=None) -> list[tuple[float, float]]:
    """(start_rad, target_rad) of every task: ``tasks`` (pairs, or objects with ``start_rad``
    and ``target_rad`` such as a tasksets.TaskSet) or the configuration's trips."""
    if tasks is None:
        pairs = [(a, b) for a in config.starts_rad for b in config.targets_rad if a != b]
        if config.return_trips:
            pairs += [(b, a) for a in config.starts_rad for b in config.targets_rad if a != b]
        return pairs
    return [(float(t.start_rad), float(t.target_rad)) if hasattr(t, "start_rad")
            else (float(t[0]), float(t[1])) for t in tasks]


def tasks_from_file(config: CompileConfig, path) -> list[tuple[float, float]]:
    """(start_rad, target_rad) of every move of the task file at ``path``
    (:func:`cell_tables.arm.tasks.load_arm_tasks`: one position per configuration, within the
    model's joint limits), in file order."""
    from .arm.tasks import load_arm_tasks

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"--tasks: no such file {path}")
    task_set = load_arm_tasks(path, config.model.position_limits_rad)
    return [(t.start_rad[0], t.target_rad[0]) for t in task_set.tasks]


def swath_samples(model, position_range_rad, rest_spacing_rad: float) -> np.ndarray:
    """(K, 2) states of the one-switch time-optimal trajectories between every two rest
    positions ``rest_spacing_rad`` apart (at most) over ``position_range_rad``: the swath's
    samples (:func:`cell_tables.pipeline.design.design_swath`)."""
    low, high = position_range_rad
    rests = np.linspace(low, high, int(np.ceil((high - low) / rest_spacing_rad - 1e-9)) + 1)
    return np.vstack([t.states for t in rest_to_rest_trajectories(model, rests, rests)])


def rest_positions(config: CompileConfig, target_positions, position_range_rad) -> list:
    """The rest targets' positions (rad): the task targets, and with ``rest_targets:
    every_cell`` every position cell centre in ``position_range_rad`` (the centres the swath's
    axis puts there, :func:`cell_tables.pipeline.design.position_centres`, the task targets among
    them)."""
    if config.rest_targets == "task":
        return sorted(target_positions)
    if config.rest_targets != "every_cell":
        raise ConfigError(f"rest_targets: expected 'every_cell' or 'task' instead of "
                          f"{config.rest_targets!r}")
    low, high = position_range_rad
    centres = position_centres(np.asarray(sorted(target_positions), float), low, high,
                               spacing_rad=config.spec.position_spacing_rad[0],
                               min_spacing_rad=min_position_spacing(config.spec, 0),
                               margin_rad=0.0)
    return [float(c) for c in centres if low - 1e-9 <= c <= high + 1e-9]


def compile_tables(config: CompileConfig, progress=None, *, tasks=None
                   ) -> tuple[CellMapTables, list]:
    """Run the whole offline pipeline; returns the tables and the tasks' trajectories.

    ``tasks``: the rest-to-rest tasks to compile for (pairs or a tasksets.TaskSet; default:
    the configuration's trips); every task target is a rest target (a position cell centred on
    it, a target set of its own), and the swath spans the range and the tasks' positions.
    ``progress(stage_name)`` is called as each stage begins (for a progress display).
    Raises :class:`UnreachableTaskError` if a task's start cannot reach its target.
    """
    def stage(name):
        _log.info("stage: %s", name)
        if progress is not None:
            progress(name)

    if config.model.n_joints != 1:
        raise ConfigError(f"{config.source}: this configuration form is for one joint; "
                          f"{config.model.kind} has {config.model.n_joints}")
    pairs = task_pairs(config, tasks)
    if not pairs:
        raise ConfigError("no tasks to compile for")
    target_positions = sorted({b for _, b in pairs})
    low, high = config.resolved_position_range()
    positions = [q for pair in pairs for q in pair]
    low, high = min(low, *positions), max(high, *positions)
    stage("time-optimal swath trajectories")
    samples = swath_samples(config.model, (low, high), config.rest_spacing_rad)
    if tasks is None:
        starts, targets = config.starts_rad, config.targets_rad
        trajectories = rest_to_rest_trajectories(config.model, starts, targets)
        if config.return_trips:
            trajectories += rest_to_rest_trajectories(config.model, targets, starts)
    else:   # the given tasks' own trajectories (reports, T*), in their order
        starts = sorted({a for a, _ in pairs})
        targets = sorted({b for _, b in pairs})
        by_pair = {(t.start, t.target): t for t in rest_to_rest_trajectories(
            config.model, sorted(set(starts) | set(targets)), sorted(set(starts) | set(targets)))}
        trajectories = [by_pair[pair] for pair in dict.fromkeys(pairs)]
    rest = np.array([(q, 0.0) for q in rest_positions(config, target_positions, (low, high))])
    stage("cells, transitions and schedules")
    info = {"starts_rad": list(starts), "targets_rad": list(targets),
            "tasks": [list(p) for p in pairs], "config": config.source,
            "rest_targets": config.rest_targets, "position_range_rad": [low, high],
            "continuous_optimum_s": {f"{a}->{b}": t_s
                                     for (a, b), t_s in continuous_optima(
                                         config.model, trajectories).items()}}
    tables, _ = compile_sparse_tables(config.model, samples, rest, config.spec,
                                      config.options, info=info)
    tables.info.update(start_cells=[rest_cell(tables, q) for q in starts],
                       target_cells=[rest_cell(tables, q) for q in targets])
    check_tasks_reachable(tables, pairs)
    if config.moves:
        stage("compiled moves")
        tables = dataclasses.replace(tables, moves=one_joint_moves(tables, pairs))
    return tables, trajectories


def one_joint_moves(tables: CellMapTables, pairs):
    """The compiled moves (:mod:`cell_tables.pipeline.moves`) of every rest-to-rest task ``pairs``:
    the closed-form one-switch optimum snapped onto the Δt grid."""
    model = tables.model
    dynamics = OneJointDynamics.from_model(model)
    entries = []
    for start_rad, target_rad in pairs:
        optimum = rest_to_rest_optimum(dynamics, start_rad, target_rad)
        slot = tables.slot_for_target((target_rad, 0.0))
        if slot is None or optimum.total_time_s <= 0.0:
            continue
        law = snap_bang_bang_to_grid(
            model, (start_rad, 0.0), (target_rad, 0.0),
            lambda t, o=optimum: o.input_sign(t)[..., None], optimum.total_time_s,
            tables.dt_cell_s, tables.integration_step_s)
        if law is not None:
            entries.append((f"{start_rad:+.4g}->{target_rad:+.4g}", (start_rad, 0.0), slot,
                            law))
    moves = compile_moves(model, tables.grid.cell_of, entries, tables.integration_step_s,
                          tables.dt_cell_s)
    _log.info("compiled moves: %d of %d tasks", 0 if moves is None else moves.n_moves,
              len(pairs))
    return moves


def check_tasks_reachable(tables: CellMapTables, pairs) -> None:
    """Raise :class:`UnreachableTaskError` naming every task a compiled policy cannot do."""
    bad = []
    for start, target in pairs:
        start_cell = rest_cell(tables, start)
        slot = tables.slot_for_target((target, 0.0))
        if start_cell == SINK or slot is None:
            bad.append((start, target, "generalized"))
            continue
        u, steps, _ = tables.generalized.lookup(slot, start_cell)
        if steps != 0 and u == UNREACHABLE:
            bad.append((start, target, "generalized"))
    if bad:
        raise UnreachableTaskError(
            bad, hint=f"Δt = {tables.dt_cell_s} s with {tables.grid.n_cells} cells: widen the "
            "swath's margins, make the cells finer or change Δt")


def continuous_optima(model, trajectories) -> dict:
    """(start, target) → T* (s) of each trajectory's move, from :mod:`cell_tables.optimum`
    (quadrature, independent of the design step and of its 2 ms sampling grid); the design
    step's own time where that module does not cover the model (friction, more joints)."""
    try:
        dynamics = OneJointDynamics.from_model(model)
    except CellMappingError:
        return {(t.start, t.target): t.total_time_s for t in trajectories}
    return {(t.start, t.target): rest_to_rest_optimum(dynamics, t.start, t.target).total_time_s
            for t in trajectories}


def task_schedule_rows(tables: CellMapTables, trajectories) -> list[dict]:
    """Per task: the compiled schedule against the continuous optimum of the design step.

    The expected-time schedules' expected time from the start cell (when the compile kept
    it: table files do not store it).
    The tasks are ``trajectories``' start → target pairs, or the tables' ``info["tasks"]``.
    """
    optimum = continuous_optima(tables.model, trajectories)
    pairs = list(optimum) or [tuple(p) for p in tables.info.get("tasks", [])]
    rows = []
    for start_rad, target_rad in pairs:
        start = rest_cell(tables, start_rad)
        slot = tables.slot_for_target((target_rad, 0.0))
        row = {"start_rad": start_rad, "target_rad": target_rad, "start_cell": start,
               "target_cell": rest_cell(tables, target_rad), "slot": slot}
        if slot is None or start == SINK:
            row.update(status=PlanStatus.UNREACHABLE.value, steps=0, time_s=0.0)
        else:
            table = tables.generalized
            reached = bool(table.lookup(slot, start)[0] >= 0 or table.lookup(slot, start)[1] == 0)
            expected = getattr(table, "expected_steps", None)
            steps = float(expected[slot, start]) if expected is not None and reached else 0.0
            row.update(status=(PlanStatus.OK if reached else PlanStatus.UNREACHABLE).value,
                       steps=round(steps, 2), time_s=round(steps * tables.dt_cell_s, 6))
        if (start_rad, target_rad) in optimum:
            row["continuous_optimum_s"] = round(optimum[(start_rad, target_rad)], 4)
        rows.append(row)
    return rows


def plot_cells(tables: CellMapTables, trajectories, path, highlight_cells=()) -> None:
    """PNG of the swath cells in the (q, q̇) plane with the time-optimal trajectories."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    grid = tables.grid
    ids = np.arange(1, grid.n_cells + 1)
    lower, upper = grid.lower_upper(ids)
    boxes = [[(lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])]
             for lo, hi in zip(lower, upper)]
    fig, ax = plt.subplots(figsize=(11, 7), dpi=110)
    ax.add_collection(PolyCollection(boxes, facecolors="#eef3fb", edgecolors="#7a8fb0",
                                     linewidths=0.6))
    targets = set(tables.info.get("target_cells", []))
    starts = set(tables.info.get("start_cells", []))
    for cell_id, lo, hi in zip(ids, lower, upper):
        colour = "#c0392b" if cell_id in targets else "#1e8449" if cell_id in starts else None
        if colour or cell_id in highlight_cells:
            ax.add_patch(plt.Rectangle(lo, *(hi - lo), facecolor=colour or "#f5cba7",
                                       alpha=0.35))
        if grid.n_cells <= 600:
            ax.text(*(0.5 * (lo + hi)), str(cell_id), fontsize=4.5, ha="center", va="center",
                    color="#34495e")
    for traj in trajectories:
        ax.plot(traj.states[:, 0], traj.states[:, 1], color="#2c3e50", linewidth=0.9)
    ax.autoscale_view()
    ax.set_xlabel("θ (rad)")
    ax.set_ylabel("θ̇ (rad/s)")
    ax.set_title(f"{grid.n_cells} swath cells, Δt = {tables.dt_cell_s} s; time-optimal "
                 f"trajectories (starts green, targets red)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None, *, prog="compile_tables") -> int:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", required=True, help="compile configuration YAML")
    parser.add_argument("--out-dir", default=".", help="folder for the table file and reports")
    parser.add_argument("--no-plot", action="store_true", help="skip cells.png")
    parser.add_argument("--tasks", type=Path, default=None,
                        help="task file (configurations and moves, one position each) "
                             "instead of the configuration's task section")
    parser.add_argument("--scheduler", default=None,
                        help="Dask distributed scheduler address for the transitions "
                             "(default: this process)")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    from tqdm import tqdm

    try:
        config = load_compile_config(args.config)
        tasks = None if args.tasks is None else tasks_from_file(config, args.tasks)
        if args.scheduler is not None:
            config = dataclasses.replace(config, options=dataclasses.replace(
                config.options, scheduler=args.scheduler))
        out_dir = Path(args.out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        with tqdm(total=4, desc="compile", unit="stage", file=sys.stderr,
                  disable=None) as bar:
            def progress(name):
                bar.set_postfix_str(name)
                bar.update(1)

            tables, trajectories = compile_tables(config, progress, tasks=tasks)
            compile_s = time.perf_counter() - t0
            table_path = save_sparse_tables(tables, out_dir / config.table_file)
            rows = task_schedule_rows(tables, trajectories)
            with (out_dir / "task_schedules.csv").open("w", newline="") as handle:
                fields = list(dict.fromkeys(k for r in rows for k in r))
                writer = csv.DictWriter(handle, fieldnames=fields)
                writer.writeheader()
                writer.writerows(rows)
            if not args.no_plot:
                plot_cells(tables, trajectories, out_dir / "cells.png")
    except CellMappingError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    reached = sum(r["status"] == "ok" for r in rows)
    print(f"{tables.grid.n_cells} cells, {tables.n_targets} target sets, compiled in "
          f"{compile_s:.2f} s → {table_path} ({table_path.stat().st_size / 1024:.0f} KiB)")
    ratios = [r["time_s"] / r["continuous_optimum_s"] for r in rows
              if r["steps"] and r.get("continuous_optimum_s")]
    print(f"task: {reached}/{len(rows)} start→target pairs reachable"
          + (f"; expected time / design-step optimum: median {np.median(ratios):.3f}, worst "
             f"{max(ratios):.3f}" if ratios else ""))
    print(f"reports: {out_dir / 'task_schedules.csv'}"
          + ("" if args.no_plot else f", {out_dir / 'cells.png'}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
