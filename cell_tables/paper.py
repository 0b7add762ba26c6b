"""The paper's pendulum example: its Table 2 compiled from its Table 1, row by row.

Usage::

    paper_check [--table1 T1.csv] [--table2 T2.csv] [--out-dir DIR]

Defaults are the copies shipped in ``config/paper/``. Compiles one-switch schedules that apply
full +τ first (the paper's Table 2 rule), compares every row, and the unrestricted minimum-time
schedule 1 → 39 with the paper's statement (10Δt, three switches). Writes
``paper_comparison.csv`` when ``--out-dir`` is given.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import sys
from pathlib import Path

from .pipeline.schedules import PlanStatus, compile_schedules
from .pipeline.transitions import TransitionTable
from .resources import config_dir

PLUS = 0  # input index of +τ (bang-bang convention, see Model.bang_bang_inputs)


def default_paper_dir() -> Path:
    """The shipped copy: next to the sources, or in the installed share/ folder."""
    return config_dir() / "paper"


@dataclasses.dataclass(frozen=True)
class PaperRow:
    start: int
    target: int
    paper_sequence: tuple
    paper_reached: bool
    compiled_status: PlanStatus
    compiled_sequence: tuple

    @property
    def agrees(self) -> bool:
        if self.paper_reached:
            return self.compiled_sequence == self.paper_sequence
        return self.compiled_status is PlanStatus.UNREACHABLE


def compare_table2(table1_path, table2_path) -> list[PaperRow]:
    """Compile Table 2 from Table 1 ("full +τ first, at most one switch") and compare."""
    transitions = TransitionTable.from_paper_csv(table1_path)
    with Path(table2_path).open(newline="") as handle:
        paper = list(csv.DictReader(handle))
    targets = sorted({int(r["target"]) for r in paper})
    schedules = compile_schedules(transitions, targets, max_switches=1)
    rows = []
    for r in paper:
        plan = schedules.plan(schedules.slot_of(int(r["target"])), int(r["start"]),
                              first_input=PLUS)
        rows.append(PaperRow(start=int(r["start"]), target=int(r["target"]),
                             paper_sequence=tuple(int(c) for c in r["sequence"].split()),
                             paper_reached=r["reached"].strip() == "yes",
                             compiled_status=plan.status, compiled_sequence=plan.cells))
    return rows


def unrestricted_schedule(table1_path, start=1, target=39):
    """The minimum-time schedule with any number of switches (the paper: 10Δt, 3 switches)."""
    transitions = TransitionTable.from_paper_csv(table1_path)
    schedules = compile_schedules(transitions, [target], max_switches=None)
    return schedules.plan(0, start)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="paper_check", description=__doc__.split("\n\n")[0])
    parser.add_argument("--table1", type=Path, default=None)
    parser.add_argument("--table2", type=Path, default=None)
    parser.add_argument("--out-dir", type=Path, default=None)
    args = parser.parse_args(argv)
    table1 = args.table1 or default_paper_dir() / "table1_transitions.csv"
    table2 = args.table2 or default_paper_dir() / "table2_schedules.csv"
    rows = compare_table2(table1, table2)
    for row in rows:
        compiled = (" ".join(map(str, row.compiled_sequence))
                    if row.compiled_status is PlanStatus.OK else row.compiled_status.value)
        paper = " ".join(map(str, row.paper_sequence)) + ("" if row.paper_reached
                                                         else " (not reached)")
        print(f"{row.start:>3} → {row.target:<3} {'agrees ' if row.agrees else 'DIFFERS'}  "
              f"compiled: {compiled:<34} paper: {paper}")
    agree = sum(r.agrees for r in rows)
    print(f"{agree}/{len(rows)} rows agree")
    plan = unrestricted_schedule(table1)
    print(f"unrestricted 1 → 39: {plan.steps}Δt, {plan.switches} switches, cells "
          f"1-{'-'.join(map(str, plan.cells))} (paper: 10Δt, 3 switches, "
          f"1-2-6-11-21-27-31-38-41-40-39)")
    if args.out_dir is not None:
        args.out_dir.mkdir(parents=True, exist_ok=True)
        with (args.out_dir / "paper_comparison.csv").open("w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(["start", "target", "paper_sequence", "paper_reached",
                             "compiled_status", "compiled_sequence", "agrees"])
            for r in rows:
                writer.writerow([r.start, r.target, " ".join(map(str, r.paper_sequence)),
                                 r.paper_reached, r.compiled_status.value,
                                 " ".join(map(str, r.compiled_sequence)), r.agrees])
    return 0


if __name__ == "__main__":
    sys.exit(main())
