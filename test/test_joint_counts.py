"""Robots of one and two active joints through the arms' compile (OCPs, task files), from
data only.

- Two joints: the UR5's shoulder lift and elbow (the pan and the wrist locked), a
  vertical-plane arm whose gravity load depends on both joints. Its compile config, task
  file and node parameters are the shipped UR5's with every per-joint list cut to two
  entries (written here, nothing shipped); `compile_tables` compiles it (a 4-D state) and the
  real nodes run it. Oracles: T* from the CasADi OCP of the same model, the URDF's limits,
  and the loaders' refusals of a per-joint list or a configuration of the wrong length.
- One joint: the pendulum's URDF. Oracle: the OCP's T* against the closed-form one-switch
  optimum (:mod:`cell_tables.optimum`, a quadrature), two independent solutions.
"""

import numpy as np
import pytest
import yaml

from cell_tables.errors import ConfigError
from cell_tables.resources import config_dir

CONFIGURATIONS = {"folded": [-1.6, 1.3], "forward": [-1.1, 1.8], "low": [-0.6, 0.8]}
JOINTS = ["shoulder_lift_joint", "elbow_joint"]


def _two_joint_files(folder, per_joint=lambda values: values[1:]):
    """(compile config, task file, node parameters) of the two-joint UR5 in ``folder``;
    ``per_joint`` cuts each of the UR5's 3-entry per-joint lists."""
    shipped = config_dir()
    doc = yaml.safe_load((shipped / "ur5.yaml").read_text())
    params = doc["model"]["params"]
    params.update(urdf_file=str(shipped / params["urdf_file"]), active_joints=JOINTS,
                  locked_joints={"shoulder_pan_joint": 0.0, **params["locked_joints"]},
                  armature_kgm2=[0.0, 0.0])
    for section in ("cells", "schedules"):
        for key, value in doc[section].items():
            if isinstance(value, list):
                doc[section][key] = per_joint(value)
    doc["schedules"]["handover_fine_motion"] = "nodes.yaml"
    doc.update(tasks_file="tasks.yaml")
    doc["compute"]["workers"] = 0
    doc["output"]["table_file"] = "two_joint_tables.npz"
    (folder / "compile.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    tasks = {"move_range_rad": [0.3, 1.6], "configurations": CONFIGURATIONS,
             "moves": [["folded", "forward"], ["forward", "low"], ["low", "folded"]],
             "joints": JOINTS, "timeout_s": 3.0, "settle": True}
    (folder / "tasks.yaml").write_text(yaml.safe_dump(tasks, sort_keys=False))
    nodes = yaml.safe_load((shipped / "ur5_nodes.yaml").read_text())
    nodes["sim_plant"]["ros__parameters"].update(
        model_config=str(folder / "compile.yaml"),
        initial_position=CONFIGURATIONS["folded"], initial_velocity=[0.0, 0.0])
    fine = nodes["fine_motion"]["ros__parameters"]
    fine.update(kp=fine["kp"][:2], kd=fine["kd"][:2])
    (folder / "nodes.yaml").write_text(yaml.safe_dump(nodes, sort_keys=False))
    return folder / "compile.yaml", folder / "tasks.yaml", folder / "nodes.yaml"


@pytest.fixture(scope="module")
def two_joint_tables(tmp_path_factory):
    from cell_controller.offline.compile import main as compile_tables
    from cell_tables.pipeline.tablefile import open_tables

    folder = tmp_path_factory.mktemp("two_joint")
    config, tasks, nodes = _two_joint_files(folder)
    assert compile_tables(["--nice", "0", "--config", str(config), "--out-dir",
                           str(folder / "out"), "--no-progress"]) == 0
    path = folder / "out" / "two_joint_tables.npz"
    return path, open_tables(path), tasks, nodes


def test_two_joints_compile_into_a_4d_swath_with_every_move(two_joint_tables):
    _, tables, _, _ = two_joint_tables
    model = tables.model
    assert model.n_joints == 2 and list(model.joint_names) == JOINTS
    assert tables.grid.n_cells > 100 and tables.grid.centres().shape[1] == 4
    assert tables.moves is not None and tables.moves.n_moves == 3
    assert tables.moves.effort_ticks.shape[1] == 2
    for q in CONFIGURATIONS.values():
        assert tables.slot_for_target(tuple(q) + (0.0, 0.0)) is not None


@pytest.mark.slow
def test_two_joints_settle_near_the_ocp_optimum_in_the_core_loop(two_joint_tables):
    """Against an independent reference: T* of each move from the CasADi OCP (velocity
    limits included), the closed loop on the model (RK4, 10 ms hold)."""
    from cell_controller.offline.analysis import continuous_optima
    from cell_controller.offline.closed_loop import LoopSettings
    from cell_controller.offline.puma_benchmark import (moves_of, optimal_times,
                                                         puma_peer_runs)
    from cell_tables.arm import load_arm_tasks

    _, tables, tasks, nodes = two_joint_tables
    model = tables.model
    moves = moves_of(load_arm_tasks(tasks, model.position_limits_rad))
    solved = optimal_times(model, moves, with_switches=True)     # on a process pool
    assert all(t is not None for t, _ in solved)
    # The pool's answers are the in-process ones, in the moves' order.
    alone = continuous_optima(model, [(m.start_state[:2], m.target_state[:2]) for m in moves],
                              with_switches=True, workers=0)
    assert [t for t, _ in alone] == [t for t, _ in solved]
    assert [w.tolist() for _, w in alone] == [w.tolist() for _, w in solved]
    run, = puma_peer_runs(tables, moves, [t for t, _ in solved], [w for _, w in solved],
                          {"model": model}, LoopSettings(window_s=1.5), peers=(),
                          nodes_file=nodes)[:1]
    assert run.settled.count == run.settled.n_tasks == 3
    assert run.arrived_through_cells == 3
    assert run.settled.median <= 1.10 and run.settled.worst <= 1.20, run.settled
    assert run.peak_effort_fraction <= 1.0 + 1e-9


@pytest.mark.slow
def test_two_joints_through_the_nodes_within_every_limit(ros_context, two_joint_tables,
                                                         tmp_path):
    from cell_controller.offline.analysis import analyse_file, load_run
    from sim_plant.bringup import build_nodes, run_until_done

    path, tables, tasks, nodes_file = two_joint_tables
    recording = tmp_path / "two_joint.mcap"
    nodes = build_nodes(path, tasks, params_file=nodes_file, record=recording,
                        context=ros_context)
    assert nodes["sim_plant"].model.params() == tables.model.params()
    timings = {}
    assert run_until_done(nodes, 60, context=ros_context, timings=timings)
    # bringup's loop rate leaves out the drain, which waits for 0.3 s of quiet.
    assert timings["loop_s"] > 0.0 and timings["drain_s"] >= 0.3, timings
    results = nodes["task_planner"].results
    for node in nodes.values():
        node.destroy_node()
    assert [r["status"] for r in results] == ["succeeded"] * 3, results
    assert all(r["arrival_time_s"] is not None for r in results), results  # through the cells
    run = load_run(recording)
    assert run.joint_names == JOINTS
    model = tables.model
    assert np.all(np.isfinite(run.commands))
    assert np.all(np.abs(run.commands) <= model.effort_limits + 1e-9)
    assert np.all(np.abs(run.velocity) <= np.asarray(model.velocity_limits) * 1.01)
    assert analyse_file(recording, tables_path=path).limit_violations == 0


@pytest.mark.parametrize("cut, message", [
    (lambda values: values, "expected 2 numbers, one per active joint"),
    (lambda values: values[:1], "expected 2 numbers, one per active joint"),
], ids=["three_for_two", "one_for_two"])
def test_a_per_joint_list_of_the_wrong_length_is_refused_by_name(tmp_path, cut, message):
    from cell_tables.arm.compile import load_arm_compile_config

    config, _, _ = _two_joint_files(tmp_path, per_joint=cut)
    with pytest.raises(ConfigError, match=message) as error:
        load_arm_compile_config(config)
    assert "cells.position_spacing_rad" in str(error.value)


def test_a_configuration_of_the_wrong_length_is_refused_by_name(tmp_path):
    from cell_tables.arm import load_arm_tasks
    from cell_tables.arm.compile import load_arm_compile_config

    config, tasks, _ = _two_joint_files(tmp_path)
    model = load_arm_compile_config(config).model
    assert len(load_arm_tasks(tasks, model.position_limits_rad).tasks) == 3
    doc = yaml.safe_load(tasks.read_text())
    doc["configurations"]["low"] = [-0.6, 0.8, 0.0]
    tasks.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match=r"configurations\.low: expected a list of 2"):
        load_arm_tasks(tasks, model.position_limits_rad)


@pytest.mark.parametrize("start, target", [(-1.2, 0.3), (0.3, 1.2), (1.2, -0.6), (-0.6, -1.2)])
def test_the_ocp_of_one_joint_is_the_closed_form_optimum(start, target):
    from cell_tables.arm.ocp import solve_min_time
    from cell_tables.models import model_from_file
    from cell_tables.optimum import OneJointDynamics, rest_to_rest_optimum

    model = model_from_file("pendulum.yaml")
    exact = rest_to_rest_optimum(OneJointDynamics.from_model(model), start, target)
    solution = solve_min_time(model, [start], [target], n_starts=2)
    assert solution.success and solution.states.shape == (41, 2)
    # Piecewise-constant efforts on 40 intervals can only be slower than the one-switch law,
    # by at most the switch's interval standing in for an instant.
    assert exact.total_time_s * (1 - 1e-6) <= solution.final_time_s \
        <= exact.total_time_s * 1.002
    assert solution.resim_final_error < 1e-6


def test_the_pendulum_compiles_through_the_arms_compile_too(tmp_path):
    """The pendulum's URDF with a task file of one-position configurations: the arms'
    compile (OCPs, a swath around them, their moves) serves it as it serves the PUMA."""
    from cell_controller.offline.compile import main as compile_tables
    from cell_tables.pipeline.tablefile import open_tables

    shipped = config_dir()
    doc = yaml.safe_load((shipped / "puma560.yaml").read_text())
    doc["model"] = yaml.safe_load((shipped / "pendulum.yaml").read_text())["model"]
    doc["model"]["params"]["urdf_file"] = str(shipped / "robots" / "pendulum.urdf")
    pendulum_cells = yaml.safe_load((shipped / "pendulum.yaml").read_text())["swath"]
    doc["cells"] = {key: pendulum_cells[key] for key in doc["cells"] if key in pendulum_cells}
    doc["schedules"].update(target_position_radius_rad=[0.02], target_velocity_radius_rads=[0.0],
                            exit_accel_rad_s2=[5.0], target_braking_accel_rad_s2=None,
                            handover_fine_motion=None)
    doc["refinement"]["passes"] = 0
    doc["timing"]["integration_step_s"] = 0.001
    doc["compute"]["workers"] = 0
    doc.update(tasks_file="tasks.yaml")
    doc["output"]["table_file"] = "pendulum_arm.npz"
    (tmp_path / "compile.yaml").write_text(yaml.safe_dump(doc))
    (tmp_path / "tasks.yaml").write_text(yaml.safe_dump({
        "move_range_rad": [0.1, 3.0], "configurations": {"a": [-1.2], "b": [0.3], "c": [1.2]},
        "moves": [["a", "b"], ["b", "c"], ["c", "a"]]}))
    assert compile_tables(["--nice", "0", "--config", str(tmp_path / "compile.yaml"),
                           "--out-dir", str(tmp_path), "--no-progress"]) == 0
    tables = open_tables(tmp_path / "pendulum_arm.npz")
    assert tables.model.n_joints == 1 and tables.moves.n_moves == 3
    for start, target in ((-1.2, 0.3), (0.3, 1.2), (1.2, -1.2)):
        slot = tables.slot_for_target((target, 0.0))
        assert tables.generalized.reachable(slot)[tables.grid.cell_of((start, 0.0))]
