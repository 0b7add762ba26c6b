"""lost_moves: how often a move leaves the tube, over task sets (issue 19).

Usage::

    python -m cell_controller.offline.lost_moves --tables T.npz [--tasks FILE ...]
        [--window-s 2.0] [--json out.json]

Each task set's moves (default: the shipped one) run in the in-process loop of the nodes
(:class:`~cell_controller.offline.closed_loop.CellMappingLoop`: the node's supervisor with
the robot's ``on_lost`` and ``move_deviation``, and fine motion's handoff rules), on plant =
model and on the PUMA's mismatched plant (2 kg payload + published friction, unmodelled).
Every ``lost`` status is listed with the measured state, the cell, the step of the move (and
of the compiled move it left), the hold handed to fine motion and that hold's swath cell. A
task set whose targets the tables did not compile is skipped, with the reason.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

#: Fields of a ``lost`` status kept for each loss.
LOSS_FIELDS = ("phase", "stamp_ns", "current_cell", "step", "move_step", "state", "hold",
               "hold_cell", "message")


def lost_moves(tables_path, tasks_files=(None,), *, window_s: float = 2.0) -> dict:
    """``{task set: {plant: {"moves", "lost", "settled", "losses": [...]}} or {"skipped"}}``."""
    from cell_controller.offline.closed_loop import CellMappingLoop, LoopSettings, run_tasks
    from cell_controller.offline.puma_benchmark import moves_of
    from cell_tables.arm import load_arm_tasks
    from cell_tables.pipeline.tablefile import open_tables
    from cell_tables.resources import benchmark_mismatch

    tables = open_tables(tables_path)
    model = tables.model
    compiled = np.asarray(tables.target_states, float)
    plants = {"plant = model": model,
              "2 kg payload + published friction": model.with_params(
                  **benchmark_mismatch("puma560"))}
    report = {}
    for tasks_file in tasks_files:
        label = str(tasks_file) if tasks_file is not None else "shipped"
        moves = moves_of(load_arm_tasks(tasks_file, model.position_limits_rad))
        foreign = [m.name for m in moves if not np.any(
            np.all(np.isclose(compiled, m.target_state, atol=1e-9), axis=1))]
        if foreign:
            report[label] = {"skipped": f"no compiled target for {foreign}: compile the "
                                        f"tables for it (compile_tables --config config/puma560.yaml --tasks)"}
            continue
        report[label] = {}
        for plant_label, plant in plants.items():
            loops = []

            def factory():
                loops.append(CellMappingLoop(tables, "generalized"))
                return loops[-1]

            outcomes = run_tasks(factory, plant, moves, LoopSettings(window_s=window_s))
            losses = []
            for move, loop in zip(moves, loops):
                for status in loop.nodes.statuses:
                    if status["event"] == "lost":
                        losses.append({"move": move.name,
                                       **{k: status.get(k) for k in LOSS_FIELDS}})
            report[label][plant_label] = {
                "moves": len(moves), "lost": len({x["move"] for x in losses}),
                "settled": sum(o.settled_time_s is not None for o in outcomes),
                "holds_in_a_swath_cell": sum(bool(x["hold_cell"]) for x in losses),
                "losses": losses}
    return report


def format_report(report) -> str:
    lines = []
    for label, plants in report.items():
        if "skipped" in plants:
            lines.append(f"{label}: skipped ({plants['skipped']})")
            continue
        for plant_label, r in plants.items():
            lines.append(f"{label}, {plant_label}: {r['lost']} of {r['moves']} moves left the "
                         f"tube; {r['settled']}/{r['moves']} settled; holds in a swath cell "
                         f"{r['holds_in_a_swath_cell']}/{len(r['losses'])}")
            for x in r["losses"]:
                state = [round(v, 3) for v in x["state"]]
                lines.append(f"  {x['move']}: {x['phase']} at step {x['step']} (move step "
                             f"{x['move_step']}), cell {x['current_cell']}, state {state}, "
                             f"hold cell {x['hold_cell']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="lost_moves", description=__doc__.split("\n\n")[0])
    parser.add_argument("--tables", type=Path, required=True)
    parser.add_argument("--tasks", type=Path, nargs="+", default=[None],
                        help="PUMA task files (default: the shipped task set)")
    parser.add_argument("--window-s", type=float, default=2.0)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    report = lost_moves(args.tables, args.tasks, window_s=args.window_s)
    print(format_report(report))
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
