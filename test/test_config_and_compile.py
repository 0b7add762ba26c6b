import csv
import shutil

import numpy as np
import pytest
import yaml
from conftest import DEFAULT_CONFIG

from cell_controller.offline.compile import main as one_command
from cell_tables import ConfigError, PlanStatus
from cell_tables.config import load_compile_config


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
    path = _edited(tmp_path, lambda d: d["swath"].update(velocity_level=3))
    with pytest.raises(ConfigError, match=r"velocity_level.*swath") as err:
        load_compile_config(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize("edit, match", [
    (lambda d: d.pop("timing"), "timing"),
    (lambda d: d["timing"].update(dt_cell_s="fast"), "dt_cell_s"),
    (lambda d: d["model"]["params"].update(mass=1.0), "mass"),
    (lambda d: d["schedules"].update(rest_targets="some"), "rest_targets"),
    (lambda d: d["swath"].update(position_spacing_rad=[0.02, 0.02]),
     r"position_spacing_rad.*1 finite"),
    (lambda d: d["swath"].update(min_position_spacing_rad=[0.03]), "must not exceed"),
    (lambda d: d["swath"].update(velocity_spacing_rads=[0]), "velocity_spacing_rads"),
    (lambda d: d.update(extra={}), "extra"),
    # A key of the dense pipeline's configuration (removed): an unknown section.
    (lambda d: d.update(cells={"kind": "rest_to_rest"}), "cells"),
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
    from cell_tables.pipeline.tablefile import FORMAT_NAME, open_tables, table_format

    config = tmp_path / "pendulum.yaml"
    shutil.copy(DEFAULT_CONFIG, config)
    assert compile_main(["--config", str(config), "--out-dir", str(tmp_path / "out")]) == 0
    out = tmp_path / "out"
    table = out / "pendulum_tables.npz"
    assert table_format(table) == FORMAT_NAME          # the one (sparse) table format
    assert 0 < table.stat().st_size <= 64 * 1024
    assert open_tables(table).n_targets > 100           # every position cell of the range
    assert (out / "cells.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with (out / "task_schedules.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 32 and all(r["status"] == "ok" for r in rows)
    assert not (out / "transitions_report.csv").exists()   # no transitions are kept
    assert "32/32 start→target pairs reachable" in capsys.readouterr().out


ONE_JOINT_TOUR = """\
move_range_rad: [0.1, 3.0]
configurations:
  low: [-1.05]
  middle: [0.17]
  high: [1.33]
moves:
  - [low, middle]
  - [middle, high]
  - [high, low]
"""


def test_the_one_joint_compile_takes_a_task_file_and_a_dask_scheduler(tmp_path, capsys):
    """`compile_tables --config pendulum.yaml --tasks FILE --scheduler ADDRESS`, as for an
    arm: the file's moves (one position per configuration, one of them beyond the configured
    range) are the compiled tasks, each reachable, each with its compiled move; the
    transitions run on a Dask cluster and give the same bytes as in this process."""
    distributed = pytest.importorskip("distributed")
    from cell_tables.pipeline.tablefile import load_sparse_tables

    tasks = tmp_path / "tour.yaml"
    tasks.write_text(ONE_JOINT_TOUR)
    local, remote = tmp_path / "local", tmp_path / "dask"
    assert compile_main(["--config", str(DEFAULT_CONFIG), "--tasks", str(tasks), "--no-plot",
                         "--out-dir", str(local)]) == 0
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        assert compile_main(["--config", str(DEFAULT_CONFIG), "--tasks", str(tasks),
                             "--scheduler", cluster.scheduler_address, "--no-plot",
                             "--out-dir", str(remote)]) == 0
    assert "3/3 start→target pairs reachable" in capsys.readouterr().out
    table = local / "pendulum_tables.npz"
    assert table.read_bytes() == (remote / "pendulum_tables.npz").read_bytes()
    tables = load_sparse_tables(table)
    moves = [(-1.05, 0.17), (0.17, 1.33), (1.33, -1.05)]
    assert [tuple(t) for t in tables.info["tasks"]] == moves
    assert sorted(tables.moves.names) == sorted(f"{a:+.4g}->{b:+.4g}" for a, b in moves)
    with (local / "task_schedules.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert [(float(r["start_rad"]), float(r["target_rad"])) for r in rows] == moves
    assert all(r["status"] == "ok" and float(r["continuous_optimum_s"]) > 0 for r in rows)
    for start, target in moves:   # 1.33 rad is beyond the configured range (±1.2 rad)
        slot = tables.slot_for_target((target, 0.0))
        assert tables.generalized.reachable(slot)[tables.grid.cell_of((start, 0.0))]


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("[0.17]", "[0.17, 0.5]"), "expected a list of 1 numbers"),
    (lambda t: t.replace("[1.33]", "[4.0]"), "outside its limits"),
    (None, "--tasks: no such file"),
], ids=["two_positions", "beyond_the_limits", "missing"])
def test_the_one_joint_compile_refuses_a_bad_task_file_naming_why(tmp_path, capsys, edit,
                                                                   message):
    tasks = tmp_path / "tour.yaml"
    if edit is not None:
        tasks.write_text(edit(ONE_JOINT_TOUR))
    assert compile_main(["--config", str(DEFAULT_CONFIG), "--tasks", str(tasks),
                         "--out-dir", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out" / "pendulum_tables.npz").exists()


def test_the_one_command_helps_without_a_config(capsys):
    assert one_command(["--help"]) == 0
    assert "for every robot" in capsys.readouterr().out


def test_compile_command_reports_config_errors(tmp_path, capsys):
    bad = _edited(tmp_path, lambda d: d["timing"].update(integration_step_s=0.003))
    assert compile_main(["--config", str(bad), "--out-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "0.01" in err and "0.003" in err


def test_unreachable_tasks_are_named_every_one(default_tables):
    """A policy that reaches nothing (every cell outside the sets unreachable): the check
    names every task, as the compile raises it (exit status 2 from the command)."""
    import dataclasses

    from cell_tables.compile import UnreachableTaskError, check_tasks_reachable, task_pairs
    from cell_tables.errors import CellMappingError
    from cell_tables.pipeline.schedules import UNREACHABLE

    tables, _, _ = default_tables
    table = tables.generalized
    nowhere = dataclasses.replace(table, best_input=np.full_like(table.best_input,
                                                                 UNREACHABLE))
    pairs = task_pairs(load_compile_config(DEFAULT_CONFIG))
    with pytest.raises(UnreachableTaskError) as err:
        check_tasks_reachable(dataclasses.replace(tables, generalized=nowhere), pairs)
    assert isinstance(err.value, CellMappingError)
    assert len(err.value.tasks) == 32
    assert "-1.2 → +0.3 rad (generalized)" in str(err.value)
    check_tasks_reachable(tables, pairs)                  # the compiled ones: all reachable


@pytest.mark.parametrize("spacing", [0.04, 0.015])
def test_refinement_keeps_every_task_reachable(tmp_path, spacing):
    """Finer or coarser position cells (and random targets between the configured ones):
    every task of the design stays reachable (compile_tables checks and raises otherwise),
    and a position centre lies on every target."""
    from cell_tables.compile import compile_tables, task_pairs
    from cell_tables.tasksets import random_tasks

    def edit(d):
        d["swath"].update(position_spacing_rad=[spacing],
                          min_position_spacing_rad=[min(spacing, 0.012)])
        d["schedules"].update(rest_targets="task", moves=False)
    config = load_compile_config(_edited(tmp_path, edit))
    tasks = task_pairs(config) + [(t.start_rad, t.target_rad) for t in random_tasks(12, 3)]
    tables, _ = compile_tables(config, tasks=tasks)
    for start, target in tasks:
        slot = tables.slot_for_target((target, 0.0))
        assert slot is not None
        assert tables.generalized.reachable(slot)[tables.grid.cell_of((start, 0.0))]
        centre = tables.grid.centres()[tables.grid.cell_of((target, 0.0))][0]
        assert abs(centre - target) <= 0.012


def test_min_position_spacing_keeps_a_centre_per_spacing():
    """With min = spacing, float rounding of the gaps merged neighbouring anchors (145 cells
    where 123 fit); below it every position centre of the range is its own cell, one
    spacing apart, and the swath's axis holds them all."""
    from cell_tables.compile import rest_positions
    from cell_tables.pipeline.design import axis_edges

    config = load_compile_config(DEFAULT_CONFIG)
    rest = rest_positions(config, sorted(set(config.targets_rad + config.starts_rad)),
                          config.resolved_position_range())
    assert len(rest) == 121 and np.allclose(np.diff(rest), 0.02)
    edges = axis_edges(np.array([[q, 0.0] for q in rest]), np.array(rest)[:, None],
                       config.spec)[0]
    mids = 0.5 * (edges[1:] + edges[:-1])
    assert all(np.min(np.abs(mids - q)) < 1e-9 for q in rest)   # a cell centred on each
