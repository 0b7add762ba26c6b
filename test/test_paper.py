"""The paper's Table 2 compiled from its Table 1 (the compiler is not bent to match)."""

import numpy as np

from cell_tables import PlanStatus, TransitionTable
from cell_tables.paper import compare_table2, main, unrestricted_schedule
from conftest import PAPER_DIR

TABLE1 = PAPER_DIR / "table1_transitions.csv"
TABLE2 = PAPER_DIR / "table2_schedules.csv"
# Rows where Table 1 admits a one-switch route that Table 2 ("by inspection") says is missing.
DISAGREEING = {(4, 39), (8, 39), (17, 39)}


def test_table2_from_table1_row_by_row():
    rows = compare_table2(TABLE1, TABLE2)
    assert len(rows) == 20
    assert {(r.start, r.target) for r in rows if not r.agrees} == DISAGREEING
    for r in rows:
        if r.agrees and r.paper_reached:
            assert r.compiled_sequence == r.paper_sequence


def test_disagreeing_rows_are_valid_one_switch_routes_in_table1():
    table = TransitionTable.from_paper_csv(TABLE1)
    for r in compare_table2(TABLE1, TABLE2):
        if (r.start, r.target) not in DISAGREEING:
            continue
        assert r.compiled_status is PlanStatus.OK and r.compiled_sequence[-1] == r.target
        # Re-walk Table 1 independently: + until some step, then − to the end.
        cells = (r.start,) + r.compiled_sequence
        inputs = [int(np.flatnonzero(table.image[a] == b)[0]) for a, b in zip(cells, cells[1:])]
        assert inputs[0] == 0 and inputs == sorted(inputs)   # + … + − … −: one switch
        assert all(table.nominal_share[a, u] > 0 for a, u in zip(cells, inputs))


def test_unrestricted_schedule_1_to_39_matches_paper_statement():
    plan = unrestricted_schedule(TABLE1, 1, 39)
    assert plan.steps == 10 and plan.switches == 3     # the paper: 10Δt, three switches
    assert plan.cells[-1] == 39


def test_paper_check_command(tmp_path, capsys):
    assert main(["--out-dir", str(tmp_path)]) == 0
    assert "17/20 rows agree" in capsys.readouterr().out
    assert (tmp_path / "paper_comparison.csv").read_text().count("\n") == 21
