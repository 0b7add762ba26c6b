"""One package, two robots: table files by format, fine-motion laws by model, tasks as tours.

Oracles: the law a model gets, the gains a params file gives, the class a table file loads
into, the tasks a tour file lists (against the PUMA task set's own loader).
"""

import json
import zipfile

import numpy as np
import pytest
from conftest import puma_model

from cell_controller.core.computed_torque import ComputedTorqueController, ComputedTorqueGains
from cell_controller.core.fine_motion import FineMotionController, FineMotionGains
from cell_controller.core.fine_motion_laws import law_of, make_fine_motion, make_gains, resolve_law
from cell_controller.nodes.task_planner import load_tasks
from cell_controller.offline.closed_loop import fine_motion_gains_from_nodes_config
from cell_tables.arm import load_arm_tasks
from cell_tables.errors import ConfigError, TableFileError
from cell_tables.models import DoubleIntegrator, Pendulum
from cell_tables.pipeline.cells import SparseCellGrid
from cell_tables.pipeline.tablefile import open_tables, table_format
from cell_tables.resources import config_dir, nodes_params_file, robot_name, tasks_file


@pytest.mark.parametrize("model, law", [(Pendulum(), "pd_gravity"),
                                        (DoubleIntegrator(), "pd_gravity"),
                                        (puma_model(), "computed_torque")])
def test_auto_law_is_computed_torque_for_an_arm_only(model, law):
    assert resolve_law(model, "auto") == law
    assert resolve_law(model, "pd_gravity") == "pd_gravity"        # a named law is kept
    controller = make_fine_motion(model, make_gains(law))
    assert type(controller) is {"pd_gravity": FineMotionController,
                                "computed_torque": ComputedTorqueController}[law]


@pytest.mark.parametrize("law", ["pd_gravity", "computed_torque", "time_optimal_servo",
                                 "rollout_servo"])
def test_a_law_is_built_whole_before_its_first_period_and_the_warm_up_leaves_no_trace(
        law, monkeypatch):
    """Every demo's fine motion overran its first period (16-37 ms, 2026-12-25): the law's
    first call generated the model's closed form. make_fine_motion calls it once and
    resets it: then a period builds nothing on the model, and the efforts are a fresh law's."""
    from cell_controller.core.fine_motion_laws import LAWS, with_period
    from cell_tables.serial_arm import SerialArm

    gains = with_period(make_gains(law), 0.01)
    target = np.array([-0.2, 1.0, -1.2, 0.0, 0.0, 0.0])
    states = [target + np.array([0.3, -0.2, 0.25, 1.0, -2.0, 0.5]) * (1.0 - k / 5)
              for k in range(6)]
    warmed = make_fine_motion(puma_model(), gains)
    built, original = [], SerialArm._cached
    monkeypatch.setattr(SerialArm, "_cached", lambda self, key, build: original(
        self, key, lambda: built.append(key) or build()))
    efforts = [warmed.effort(state, target) for state in states]
    assert built == []
    monkeypatch.undo()
    fresh = LAWS[law][0](puma_model(), gains)            # built lazily, never called before
    np.testing.assert_array_equal(efforts, [fresh.effort(state, target) for state in states])


def test_law_names_and_gain_fields_are_checked():
    with pytest.raises(ConfigError, match="expected one of"):
        resolve_law(Pendulum(), "lqr")
    with pytest.raises(ConfigError, match="unknown field"):
        make_gains("pd_gravity", kq=(1.0,))
    assert make_gains("computed_torque", kp=[1, 2, 3]).kp == (1.0, 2.0, 3.0)
    assert law_of(FineMotionGains()) == "pd_gravity"
    assert law_of(ComputedTorqueGains()) == "computed_torque"
    with pytest.raises(ConfigError):
        law_of(object())


def test_the_puma_params_file_gives_the_time_optimal_servo_with_its_gains():
    from cell_controller.core.time_optimal_servo import TimeOptimalServoGains
    from cell_controller.offline.closed_loop import (move_deviation_from_nodes_config,
                                                     on_lost_from_nodes_config)

    gains = fine_motion_gains_from_nodes_config(model=puma_model())
    assert type(gains) is TimeOptimalServoGains and law_of(gains) == "time_optimal_servo"
    # A deviation from a compiled move is handed to fine motion, which needs on_lost: target.
    assert move_deviation_from_nodes_config(model=puma_model()) == "fine_motion"
    assert on_lost_from_nodes_config(model=puma_model()) == "target"
    assert move_deviation_from_nodes_config(model=Pendulum()) == "cells"
    assert gains.kp == (6400.0,) * 3 and gains.kd == (120.0,) * 3
    assert gains.settle_position_tol_rad == 0.03 and gains.settle_velocity_tol_rads == 0.05
    assert nodes_params_file("puma560").name == "puma560_nodes.yaml"
    # The pendulum's file, for the pendulum (and for a model kind without a file of its own).
    assert isinstance(fine_motion_gains_from_nodes_config(model=Pendulum()), FineMotionGains)
    assert nodes_params_file("double_integrator").name == "nodes.yaml"


def test_the_pumas_law_holds_it_at_rest_with_gravity_only():
    """At the target at rest the law's effort is the gravity torque (oracle: the model's)."""
    model = puma_model()
    law = make_fine_motion(model, fine_motion_gains_from_nodes_config(model=model))
    q = np.array([-0.2, 1.0, -1.2])
    state = np.concatenate([q, np.zeros(3)])
    np.testing.assert_allclose(law.effort(state, state), model.gravity_effort(q), atol=1e-9)


def test_the_puma_tour_file_is_the_task_sets_moves():
    joints, settle, tasks = load_tasks(tasks_file("puma560"))
    task_set = load_arm_tasks(tasks_file("puma560"))
    assert joints == list(puma_model().joint_names) and settle
    assert [t["name"] for t in tasks] == [t.name for t in task_set.tasks]
    for task, move in zip(tasks, task_set.tasks):
        assert task["position"] == list(move.target_rad)
        assert task["velocity"] == [0.0] * 3


def test_a_tour_that_jumps_is_refused(tmp_path):
    path = tmp_path / "tour.yaml"
    path.write_text("joints: [a]\nconfigurations: {x: [0.0], y: [1.0], z: [2.0]}\n"
                    "moves: [[x, y], [z, x]]\n")
    with pytest.raises(ConfigError, match="starts at 'z'"):
        load_tasks(path)
    path.write_text("joints: [a]\nconfigurations: {x: [0.0]}\nmoves: [[x, w]]\n")
    with pytest.raises(ConfigError, match="moves\\[0\\]"):
        load_tasks(path)


def test_open_tables_reads_every_robots_tables_in_the_one_format(default_tables,
                                                                 small_puma_tables):
    tables, path, _ = default_tables
    assert table_format(path) == "cell_mapping_sparse_tables"
    pendulum = open_tables(path)
    assert isinstance(pendulum.grid, SparseCellGrid)
    assert pendulum.grid.n_cells == tables.grid.n_cells and pendulum.model == tables.model
    sparse_path, sparse_tables = small_puma_tables
    assert table_format(sparse_path) == "cell_mapping_sparse_tables"
    loaded = open_tables(sparse_path)
    assert isinstance(loaded.grid, SparseCellGrid)
    assert loaded.grid.n_cells == sparse_tables.grid.n_cells
    assert robot_name(loaded.model.kind, loaded.model.params()) == "puma560"


def test_open_tables_refuses_what_it_cannot_read(tmp_path):
    missing = tmp_path / "none.npz"
    with pytest.raises(TableFileError, match="no such table file"):
        open_tables(missing)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(TableFileError, match="not a readable table file"):
        open_tables(junk)
    other = tmp_path / "other.npz"
    np.savez(other, meta=np.frombuffer(json.dumps({"format": "someone_else"}).encode(),
                                       np.uint8))
    with pytest.raises(TableFileError, match="expected format 'cell_mapping_sparse_tables' "
                                             "instead of 'someone_else'"):
        open_tables(other)
    assert zipfile.is_zipfile(other)


def test_shipped_files_exist_for_every_robot():
    for kind in ("pendulum", "puma560"):
        assert nodes_params_file(kind).is_file() and tasks_file(kind).is_file()
    assert nodes_params_file("pendulum").parent == config_dir()
    assert (nodes_params_file("puma560").name, tasks_file("puma560").name) == (
        "puma560_nodes.yaml", "puma560_tasks.yaml")
    assert (nodes_params_file("pendulum").name, tasks_file("pendulum").name) == (
        "nodes.yaml", "tasks.yaml")


def test_a_robots_files_are_found_by_its_name(tmp_path, monkeypatch):
    """No list of robots: a new robot's ``<robot>_nodes.yaml``, ``<robot>_tasks.yaml`` and
    ``robots/<robot>_mismatch.yaml`` in the config folder are its own; without them, the
    generic files and no mismatch."""
    import cell_tables.resources as resources
    from cell_tables.resources import benchmark_mismatch
    (tmp_path / "robots").mkdir()
    for name in ("nodes.yaml", "tasks.yaml", "my_arm_nodes.yaml", "my_arm_tasks.yaml"):
        (tmp_path / name).write_text("{}\n")
    (tmp_path / "robots" / "my_arm_friction.yaml").write_text(
        "viscous_friction_nms: [1.0, 2.0]\ncoulomb_friction_pos_nm: [0.5, 0.5]\n")
    (tmp_path / "robots" / "my_arm_mismatch.yaml").write_text(
        "payload_kg: 1.5\nfriction_file: my_arm_friction.yaml\n")
    monkeypatch.setattr(resources, "config_dir", lambda: tmp_path)
    assert nodes_params_file("my_arm") == tmp_path / "my_arm_nodes.yaml"
    assert tasks_file("my_arm") == tmp_path / "my_arm_tasks.yaml"
    assert benchmark_mismatch("my_arm") == {"payload_kg": 1.5, "viscous_friction_nms": (1.0, 2.0),
                                            "coulomb_friction_pos_nm": (0.5, 0.5)}
    assert benchmark_mismatch("my_arm", with_description=True)[1] == (
        "my_arm_mismatch.yaml, unmodelled")                    # no description: its file
    assert nodes_params_file("other_arm") == tmp_path / "nodes.yaml"
    assert tasks_file("other_arm") == tmp_path / "tasks.yaml"
    assert benchmark_mismatch("other_arm") == {}


def test_a_users_mismatch_beside_their_compile_config_comes_first(tmp_path):
    """A mismatch file in the folder of a user's compile config (``robots/`` there) is found
    before the package's, with its description; the shipped PUMA's is found without one."""
    from cell_tables.resources import benchmark_mismatch
    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "puma560_mismatch.yaml").write_text(
        "description: a 5 kg tool\npayload_kg: 5.0\n")
    assert benchmark_mismatch("puma560", tmp_path, with_description=True) == (
        {"payload_kg": 5.0}, "a 5 kg tool")
    shipped, description = benchmark_mismatch("puma560", with_description=True)
    assert shipped["payload_kg"] == 2.0 and "coulomb_friction_pos_nm" in shipped
    assert description == "2 kg payload + published friction, unmodelled"
    assert benchmark_mismatch("my_arm", tmp_path, with_description=True) == ({}, "")


def test_puma_benchmark_times_loads_and_decisions_of_a_table_file(small_puma_tables):
    """benchmark --only puma's load and decision rows: every load validates the file, every
    sampled state is decided for a compiled target (numbers finite; no timing asserted)."""
    from cell_controller.offline.puma_benchmark import table_timings

    path, tables = small_puma_tables
    timings = table_timings(path, tables, n_loads=2, n_states=200, seed=3)
    assert timings["decide_states"] == 200
    for key in ("load_best_s", "load_median_s", "decide_median_us", "decide_p90_us"):
        assert np.isfinite(timings[key]) and timings[key] > 0, key
    assert timings["load_best_s"] <= timings["load_median_s"]
