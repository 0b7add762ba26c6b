import csv
import shutil

import pytest
import yaml

from cell_tables import ConfigError, PlanStatus
from cell_tables.compile import main as compile_main
from cell_tables.config import load_compile_config
from conftest import DEFAULT_CONFIG


def _edited(tmp_path, edit):
    doc = yaml.safe_load(DEFAULT_CONFIG.read_text())
    edit(doc)
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_unknown_key_names_key_and_file(tmp_path):
    path = _edited(tmp_path, lambda d: d["cells"].update(velocity_level=3))
    with pytest.raises(ConfigError, match=r"velocity_level.*cells") as err:
        load_compile_config(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize("edit, match", [
    (lambda d: d.pop("timing"), "timing"),
    (lambda d: d["timing"].update(dt_cell_s="fast"), "dt_cell_s"),
    (lambda d: d["model"]["params"].update(mass=1.0), "mass"),
    (lambda d: d["schedules"].update(target_cells="some"), "target_cells"),
    (lambda d: d.update(extra={}), "extra"),
])
def test_bad_config_is_refused(tmp_path, edit, match):
    with pytest.raises(ConfigError, match=match):
        load_compile_config(_edited(tmp_path, edit))


def test_default_task_is_reachable_and_near_continuous_optimum(default_tables):
    from cell_tables.compile import task_schedule_rows

    tables, _, trajectories = default_tables
    rows = task_schedule_rows(tables, trajectories)
    assert len(rows) == 32 and all(r["status"] == PlanStatus.OK.value for r in rows)
    for r in rows:
        # Cells are coarse: the schedule may arrive in the target cell a little early or late.
        assert 0.6 * r["continuous_optimum_s"] <= r["time_s"] <= 2.0 * r["continuous_optimum_s"]


def test_swath_cells_cover_trajectories(default_tables):
    tables, _, trajectories = default_tables
    for traj in trajectories:
        assert (tables.grid.cells_of(traj.states) > 0).all()
    counts = tables.grid.counts
    assert tables.grid.n_cells < counts[0] * counts[1]       # only the swath is numbered


def test_compile_command_writes_table_reports_and_picture(tmp_path, capsys):
    config = tmp_path / "pendulum.yaml"
    shutil.copy(DEFAULT_CONFIG, config)
    assert compile_main(["--config", str(config), "--out-dir", str(tmp_path / "out")]) == 0
    out = tmp_path / "out"
    assert (out / "pendulum_tables.npz").stat().st_size > 0
    assert (out / "cells.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with (out / "transitions_report.csv").open() as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == ["cell", "p_image", "p_pct", "m_image", "m_pct"]
    assert "32/32 start→target pairs reachable" in capsys.readouterr().out


def test_compile_command_reports_config_errors(tmp_path, capsys):
    bad = _edited(tmp_path, lambda d: d["timing"].update(integration_step_s=0.003))
    assert compile_main(["--config", str(bad), "--out-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "0.05" in err and "0.003" in err
