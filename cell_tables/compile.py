"""The compile command: config → cells → transitions → schedules → table file + reports.

Usage::

    cmc-compile --config config/pendulum.yaml --out-dir build/tables

writes the table file, ``transitions_report.csv`` (Table-1-like), ``task_schedules.csv``
(every start → target of the task: steps, switches, cell sequence, continuous optimum) and
``cells.png`` (cells and swath trajectories in the (q, q̇) plane).
"""

from __future__ import annotations

import argparse
import csv
import logging
import sys
import time
from pathlib import Path

import numpy as np

from .config import CompileConfig, load_compile_config
from .design import design_swath_cells, rest_to_rest_trajectories
from .errors import CellMappingError
from .schedules import compile_generalized_schedules, compile_schedules
from .tablefile import CellMapTables, save_tables
from .transitions import TransitionTable

_log = logging.getLogger(__name__)


def rest_cell(tables_or_grid, position_rad: float) -> int:
    """Cell id of the rest state at ``position_rad`` (1-joint tables)."""
    grid = getattr(tables_or_grid, "grid", tables_or_grid)
    return grid.cell_of((position_rad, 0.0))


def compile_tables(config: CompileConfig, progress=None) -> tuple[CellMapTables, list]:
    """Run the whole offline pipeline; returns the tables and the swath trajectories.

    ``progress(stage_name)`` is called as each stage begins (for a progress display).
    """
    def stage(name):
        _log.info("stage: %s", name)
        if progress is not None:
            progress(name)

    stage("time-optimal swath trajectories")
    trajectories = rest_to_rest_trajectories(config.model, config.starts_rad, config.targets_rad)
    if config.return_trips:
        trajectories += rest_to_rest_trajectories(config.model, config.targets_rad,
                                                  config.starts_rad)
    stage("cells")
    rest_points = [(q, 0.0) for q in config.starts_rad + config.targets_rad]
    grid = design_swath_cells(trajectories, position_spacing_rad=config.position_spacing_rad,
                              velocity_levels=config.velocity_levels,
                              swath_margin_cells=config.swath_margin_cells,
                              rest_points=rest_points)
    stage("transitions")
    transitions = TransitionTable.compute(config.model, grid, dt_cell_s=config.dt_cell_s,
                                          integration_step_s=config.integration_step_s,
                                          samples_per_axis=config.samples_per_axis)
    task_targets = [rest_cell(grid, q) for q in config.targets_rad]
    if config.target_cells == "all":
        target_sets = list(range(1, grid.n_cells + 1))
    else:
        target_sets = sorted(set(task_targets))
    stage("schedules")
    schedules = compile_schedules(transitions, target_sets, max_switches=config.max_switches,
                                  forbidden_cells=config.forbidden_cells)
    generalized = None
    if config.generalized_discount is not None:
        stage("generalized-mapping schedules")
        generalized = compile_generalized_schedules(transitions, target_sets,
                                                    discount=config.generalized_discount,
                                                    forbidden_cells=config.forbidden_cells)
    info = {"starts_rad": list(config.starts_rad), "targets_rad": list(config.targets_rad),
            "start_cells": [rest_cell(grid, q) for q in config.starts_rad],
            "target_cells": task_targets, "samples_per_axis": config.samples_per_axis,
            "config": config.source,
            "continuous_optimum_s": {f"{t.start}->{t.target}": t.total_time_s
                                     for t in trajectories}}
    tables = CellMapTables(model=config.model, dt_cell_s=config.dt_cell_s,
                           integration_step_s=config.integration_step_s, grid=grid,
                           transitions=transitions, schedules=schedules, generalized=generalized,
                           info=info)
    return tables, trajectories


def write_transitions_report(tables: CellMapTables, path) -> None:
    """Table-1-like CSV: per cell, the nominal image and its percentage under each input."""
    inputs = tables.model.bang_bang_inputs()
    labels = ["_".join("p" if x > 0 else "m" for x in row) for row in inputs]
    with Path(path).open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["cell"] + [f"{lab}_{col}" for lab in labels
                                    for col in ("image", "pct")])
        for cell_id, per_input in tables.transitions.report_rows():
            writer.writerow([cell_id] + [x for image, pct in per_input
                                         for x in (image, f"{pct:.0f}")])


def task_schedule_rows(tables: CellMapTables, trajectories) -> list[dict]:
    """Per start → target of the task: the compiled schedule against the continuous optimum."""
    rows = []
    for traj in trajectories:
        start, target = rest_cell(tables, traj.start), rest_cell(tables, traj.target)
        slot = tables.schedules.slot_of(target)
        plan = tables.schedules.plan(slot, start)
        rows.append({"start_rad": traj.start, "target_rad": traj.target, "start_cell": start,
                     "target_cell": target, "status": plan.status.value, "steps": plan.steps,
                     "time_s": round(plan.steps * tables.dt_cell_s, 6),
                     "continuous_optimum_s": round(traj.total_time_s, 4),
                     "switches": plan.switches, "cells": " ".join(map(str, plan.cells))})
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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="cmc-compile", description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", required=True, help="compile configuration YAML")
    parser.add_argument("--out-dir", default=".", help="folder for the table file and reports")
    parser.add_argument("--no-plot", action="store_true", help="skip cells.png")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    from tqdm import tqdm

    try:
        config = load_compile_config(args.config)
        out_dir = Path(args.out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        with tqdm(total=6, desc="compile", unit="stage", file=sys.stderr,
                  disable=None) as bar:
            def progress(name):
                bar.set_postfix_str(name)
                bar.update(1)

            tables, trajectories = compile_tables(config, progress)
            compile_s = time.perf_counter() - t0
            table_path = save_tables(tables, out_dir / config.table_file)
            write_transitions_report(tables, out_dir / "transitions_report.csv")
            rows = task_schedule_rows(tables, trajectories)
            with (out_dir / "task_schedules.csv").open("w", newline="") as handle:
                writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
                writer.writeheader()
                writer.writerows(rows)
            if not args.no_plot:
                plot_cells(tables, trajectories, out_dir / "cells.png")
    except CellMappingError as exc:
        print(f"cmc-compile: error: {exc}", file=sys.stderr)
        return 2
    reached = sum(r["status"] == "ok" for r in rows)
    print(f"{tables.grid.n_cells} cells, {tables.schedules.n_targets} target sets, compiled in "
          f"{compile_s:.2f} s → {table_path} ({table_path.stat().st_size / 1024:.0f} KiB)")
    print(f"task: {reached}/{len(rows)} start→target pairs reachable; "
          f"worst ratio to the continuous optimum "
          f"{max(r['time_s'] / r['continuous_optimum_s'] for r in rows if r['steps']):.2f}")
    print(f"reports: {out_dir / 'transitions_report.csv'}, {out_dir / 'task_schedules.csv'}"
          + ("" if args.no_plot else f", {out_dir / 'cells.png'}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
