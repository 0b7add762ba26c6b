import csv
import shutil

import numpy as np

import pytest
import yaml

from cell_controller.offline.compile import main as one_command
from cell_tables import ConfigError, PlanStatus
from cell_tables.config import load_compile_config
from conftest import DEFAULT_CONFIG


def compile_main(argv):
    """The one compile command, at this process's priority (it renices itself by default)."""
    return one_command(["--nice", "0", *argv])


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


def test_default_task_is_reachable_and_near_continuous_optimum():
    from cell_tables.compile import compile_tables, task_schedule_rows

    # In memory: the expected times are kept by the compile (table files do not store them).
    tables, trajectories = compile_tables(load_compile_config(DEFAULT_CONFIG))
    rows = task_schedule_rows(tables, trajectories)
    assert len(rows) == 32 and all(r["status"] == PlanStatus.OK.value for r in rows)
    for r in rows:
        # Expected time into the target set (±0.03 rad of the target: it may be a little
        # early) against T* from cell_tables.optimum (quadrature).
        assert 0.9 * r["continuous_optimum_s"] <= r["time_s"] <= 1.15 * r["continuous_optimum_s"]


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


def test_the_dense_pipeline_refuses_the_arm_options_naming_why(tmp_path, capsys):
    for option in ("--tasks", "--scheduler"):
        with pytest.raises(SystemExit) as exit_info:
            compile_main(["--config", str(DEFAULT_CONFIG), "--out-dir", str(tmp_path),
                          option, "x"])
        assert exit_info.value.code == 2
        assert f"{option}: " in capsys.readouterr().err
    assert one_command(["--help"]) == 0
    assert "for every robot" in capsys.readouterr().out


def test_compile_command_reports_config_errors(tmp_path, capsys):
    bad = _edited(tmp_path, lambda d: d["timing"].update(integration_step_s=0.003))
    assert compile_main(["--config", str(bad), "--out-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "0.01" in err and "0.003" in err


def _old_cells(d, dt_cell_s):
    """The first design (coarse quantile cells, nominal + discounted schedules) at Δt."""
    d["timing"].update(dt_cell_s=dt_cell_s, integration_step_s=0.005)
    d["cells"] = {"kind": "trajectory_quantiles", "position_spacing_rad": 0.08,
                  "velocity_levels": 5, "swath_margin_cells": 2}
    d["transitions"].update(mapping="samples")
    d["schedules"].update(nominal=True, generalized_objective="discounted_arrival",
                          generalized_discount=0.8)


def test_old_cells_still_compile_at_their_dt(tmp_path):
    from cell_tables.compile import compile_tables
    tables, _ = compile_tables(load_compile_config(_edited(tmp_path,
                                                           lambda d: _old_cells(d, 0.05))))
    assert tables.schedules is not None and tables.generalized.discount == 0.8


def test_unreachable_design_fails_naming_the_tasks(tmp_path, capsys):
    from cell_tables.compile import UnreachableTaskError, compile_tables
    from cell_tables.errors import CellMappingError
    # Δt = 0.02 s is too short for the old cells' simple cell mapping: centres map into
    # their own cells, so no nominal schedule leaves the start (this crashed before).
    path = _edited(tmp_path, lambda d: _old_cells(d, 0.02))
    with pytest.raises(UnreachableTaskError) as err:
        compile_tables(load_compile_config(path))
    assert isinstance(err.value, CellMappingError)
    assert len(err.value.tasks) == 32
    assert "-1.2 → +0.3 rad (nominal)" in str(err.value) and "Δt = 0.02 s" in str(err.value)
    assert compile_main(["--config", str(path), "--out-dir", str(tmp_path / "o")]) == 2
    assert "unreachable" in capsys.readouterr().err


def test_forbidden_cells_that_cut_a_task_off_fail_the_compile(tmp_path):
    from cell_tables.compile import UnreachableTaskError, compile_tables, rest_cell
    from cell_tables.design import design_rest_cells
    config = load_compile_config(DEFAULT_CONFIG)
    grid, _ = design_rest_cells(config.model, config.resolved_position_range(),
                                sorted(set(config.targets_rad + config.starts_rad)),
                                **config.cells)
    blocked = rest_cell(grid, -1.2)
    path = _edited(tmp_path, lambda d: d["schedules"].update(forbidden_cells=[blocked]))
    with pytest.raises(UnreachableTaskError, match=r"-1\.2 →"):
        compile_tables(load_compile_config(path))


@pytest.mark.parametrize("spacing", [0.04, 0.02, 0.015])
def test_refinement_keeps_every_task_reachable(tmp_path, spacing):
    """Finer position cells (and random targets between the configured ones): every task of
    the design stays reachable (compile_tables checks and raises otherwise)."""
    from cell_tables.compile import compile_tables, task_pairs
    from cell_tables.tasksets import random_tasks
    config = load_compile_config(_edited(tmp_path, lambda d: d["cells"].update(
        position_spacing_rad=spacing, min_position_spacing_rad=min(spacing, 0.012))))
    tasks = task_pairs(config) + [(t.start_rad, t.target_rad) for t in random_tasks(12, 3)]
    tables, _ = compile_tables(config, tasks=tasks)
    for start, target in tasks:
        slot = tables.slot_for_target((target, 0.0))
        assert slot is not None
        assert tables.generalized.reachable(slot)[tables.grid.cell_of((start, 0.0))]
        # A position centre on every target: the target set is centred on it.
        centre = tables.grid.centres()[tables.grid.cell_of((target, 0.0))][0]
        assert abs(centre - target) <= 0.012


def test_every_cell_as_a_target_and_the_samples_mapping_stay_available(tmp_path):
    from cell_tables.compile import compile_tables
    from cell_tables.tablefile import load_tables, save_tables

    def edit(d):
        _old_cells(d, 0.05)
        d["schedules"].update(nominal=False, generalized_objective="expected_time",
                              target_cells="all")
    tables, _ = compile_tables(load_compile_config(_edited(tmp_path, edit)))
    assert tables.n_targets == tables.grid.n_cells
    again = load_tables(save_tables(tables, tmp_path / "all.npz"))
    cell = again.grid.cell_of((0.3, 0.0))
    assert again.slot_for_target(again.grid.centres()[cell]) == cell - 1
    assert np.array_equal(again.generalized.best_input, tables.generalized.best_input)
