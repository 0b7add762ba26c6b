"""The PUMA 560 task set of config/puma560_tasks.yaml and its loader's checks."""

from pathlib import Path

import numpy as np
import pytest
from conftest import puma_model

from cell_tables.arm import load_arm_tasks
from cell_tables.arm.tasks import default_tasks_file
from cell_tables.errors import ConfigError

GOOD = """\
move_range_rad: [0.3, 1.5]
configurations:
  a: [0.0, 0.5, -1.0]
  b: [0.5, 1.0, -0.5]
moves:
  - [a, b]
  - [b, a]
"""


def write(tmp_path, text):
    path = tmp_path / "tasks.yaml"
    path.write_text(text)
    return path


SECOND = Path(__file__).parents[1] / "config" / "puma560_tasks_second.yaml"


@pytest.mark.parametrize("path", [None, SECOND], ids=["shipped", "second"])
def test_default_task_set_is_documented_size_and_within_limits(path):
    tasks = load_arm_tasks(path)
    assert len(tasks.configurations) >= 4 and len(tasks.tasks) >= 12
    assert tasks.is_tour
    lo, hi = puma_model().position_limits_rad
    for _, position in tasks.configurations:
        assert np.all(np.array(lo) <= position) and np.all(np.array(position) <= hi)
    for task in tasks.tasks:
        travel = np.abs(task.displacement_rad)
        assert np.all(travel >= 0.3) and np.all(travel <= 1.5), task.name
        assert task.name == f"{task.start_name}_to_{task.target_name}"
        assert tasks.configuration(task.start_name) == task.start_rad
    assert len({t.name for t in tasks.tasks}) == len(tasks.tasks)
    assert tasks.task(tasks.tasks[3].name) is tasks.tasks[3]
    assert default_tasks_file().name == "puma560_tasks.yaml"


def test_the_second_set_shares_no_configuration_with_the_shipped_one():
    shipped = {tuple(q) for _, q in load_arm_tasks().configurations}
    assert not shipped & {tuple(q) for _, q in load_arm_tasks(SECOND).configurations}


def test_tables_for_other_tasks_are_refused_by_name(small_puma_tables, tmp_path, capsys):
    """The benchmark refuses tables without a compiled target for a task of the file, and the
    compile a task file that is not there, both before any OCP."""
    from cell_controller.offline.benchmark import main as benchmark
    from cell_controller.offline.compile import main as compile_tables

    path, _ = small_puma_tables
    assert benchmark(["--only", "puma", "--puma-tables", str(path),
                      "--puma-tasks", str(SECOND)]) == 2
    assert "no compiled target for the moves" in capsys.readouterr().err
    config = Path(__file__).parents[1] / "config" / "puma560.yaml"
    assert compile_tables(["--nice", "0", "--config", str(config), "--tasks",
                           str(tmp_path / "none.yaml"), "--out-dir", str(tmp_path)]) == 2
    assert "--tasks: no such file" in capsys.readouterr().err


def test_small_file_loads(tmp_path):
    tasks = load_arm_tasks(write(tmp_path, GOOD))
    assert [t.name for t in tasks.tasks] == ["a_to_b", "b_to_a"]
    assert tasks.tasks[0].displacement_rad == (0.5, 0.5, 0.5)
    with pytest.raises(ConfigError, match="no task"):
        tasks.task("c_to_a")


@pytest.mark.parametrize("change, message", [
    (("move_range_rad: [0.3, 1.5]", "move_range_rad: [0.3, 1.5]\nspeed: 1"), "unknown key"),
    (("moves:\n  - [a, b]\n  - [b, a]\n", ""), "missing key"),
    (("a: [0.0, 0.5, -1.0]", "a: [0.0, 4.5, -1.0]"), "joint 2 at 4.5 rad is outside"),
    (("a: [0.0, 0.5, -1.0]", "a: [0.0, 0.5]"), "list of 3 numbers"),
    (("a: [0.0, 0.5, -1.0]", "a: [0.0, .nan, -1.0]"), "finite"),
    (("- [b, a]", "- [b, c]"), "unknown configuration 'c'"),
    (("- [b, a]", "- [b, b]"), "both 'b'"),
    (("- [b, a]", "- [a, b]"), "duplicate move"),
    (("- [b, a]", "- [b]"), r"\[from, to\]"),
    (("move_range_rad: [0.3, 1.5]", "move_range_rad: [0.6, 1.5]"), "joint 1 travels 0.5"),
    (("move_range_rad: [0.3, 1.5]", "move_range_rad: [1.5, 0.3]"), "0 ≤ min ≤ max"),
])
def test_loader_rejects(tmp_path, change, message):
    old, new = change
    assert old in GOOD
    with pytest.raises(ConfigError, match=message) as caught:
        load_arm_tasks(write(tmp_path, GOOD.replace(old, new)))
    assert "tasks.yaml" in str(caught.value)


def test_limits_come_from_the_model(tmp_path):
    tight = puma_model(position_hi_rad=(0.4, 3.0, 0.0))
    with pytest.raises(ConfigError, match="joint 1 at 0.5 rad"):
        load_arm_tasks(write(tmp_path, GOOD), position_limits_rad=tight.position_limits_rad)


LONG = Path(__file__).parents[1] / "config" / "puma560_tasks_long.yaml"


def test_the_long_set_loads_as_a_tour_of_every_ordered_pair():
    tasks = load_arm_tasks(LONG)
    assert len(tasks.configurations) == 4 and len(tasks.tasks) == 12
    assert tasks.is_tour and tasks.tasks[-1].target_name == tasks.tasks[0].start_name
    names = [name for name, _ in tasks.configurations]
    assert {(t.start_name, t.target_name) for t in tasks.tasks} == \
        {(a, b) for a in names for b in names if a != b}
    for task in tasks.tasks:
        assert task.name == f"{task.start_name}_to_{task.target_name}"


def test_the_long_set_shares_no_configuration_with_the_shipped_sets():
    long = {tuple(q) for _, q in load_arm_tasks(LONG).configurations}
    for path in (None, SECOND):
        assert not long & {tuple(q) for _, q in load_arm_tasks(path).configurations}


def test_every_long_move_has_a_joint_travelling_at_least_1_5_rad():
    for task in load_arm_tasks(LONG).tasks:
        assert np.abs(task.displacement_rad).max() >= 1.5, task.name


def test_the_long_set_stays_a_quarter_radian_inside_the_limits():
    lo, hi = (np.array(v) for v in puma_model().position_limits_rad)
    for name, position in load_arm_tasks(LONG).configurations:
        assert np.all(np.array(position) >= lo + 0.25), name
        assert np.all(np.array(position) <= hi - 0.25), name
