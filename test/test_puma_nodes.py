"""The PUMA 560 through the real nodes (rclpy, one process, discovery OFF), on a small swath.

sim_plant runs the PUMA (a ``serial_arm`` from its URDF), fine motion runs its params file's law (the
time-optimal servo, computed torque near the target), and the task planner runs a tour
file. Oracles: with the model exact, fine motion holds the arm where it starts against
gravity (to integration error); a move to where the arm already rests arrives and settles at
once; a move lost from the small tube goes on under fine motion (``on_lost: target``) and
settles, reported as recovered; and no effort ever exceeds the limits (checked on every
recorded command).
"""

import numpy as np
import pytest

from conftest import PUMA_NEAR as NEAR, puma_model
from conftest import PUMA_START as START


def _tour(path, moves):
    path.write_text(
        "joints: [puma_joint_1, puma_joint_2, puma_joint_3]\ntimeout_s: 2.0\nsettle: true\n"
        f"configurations: {{start: {list(START)}, near: {list(NEAR)}}}\n"
        "moves:\n" + "".join(f"  - [{a}, {b}]\n" for a, b in moves))
    return path


@pytest.mark.slow
def test_puma_through_the_nodes_holds_moves_and_stays_within_limits(ros_context,
                                                                    small_puma_tables,
                                                                    tmp_path):
    from cell_controller.offline.analysis import analyse_file, load_run
    from sim_plant.bringup import build_nodes, run_until_done

    path, _ = small_puma_tables
    # The plant starts at START (config/puma560_nodes.yaml starts it at ready_centre, the
    # same configuration); the first move is to START itself, the second to NEAR and back.
    tasks = _tour(tmp_path / "tour.yaml", [("near", "start"), ("start", "near"),
                                           ("near", "start")])
    recording = tmp_path / "puma.mcap"
    nodes = build_nodes(path, tasks, record=recording, context=ros_context)
    fine = nodes["fine_motion"]
    assert fine.law == "time_optimal_servo"       # config/puma560_nodes.yaml
    assert nodes["sim_plant"].model.params() == puma_model().params()
    assert run_until_done(nodes, 240, context=ros_context)
    results = nodes["task_planner"].results
    for node in nodes.values():
        node.destroy_node()

    assert [r["name"] for r in results] == ["near_to_start", "start_to_near", "near_to_start"]
    assert results[0]["status"] == "succeeded", results[0]
    for result in results:                  # never silent: an outcome and, if not, why
        assert result["status"] in ("succeeded", "failed", "timeout"), result
        assert result["status"] == "succeeded" or result.get("reason"), result
    # config/puma560_nodes.yaml has on_lost: target: a move lost from the thin tube goes on
    # under fine motion, and the task succeeds when it settles, marked as recovered.
    for result in results:
        assert result["status"] == "succeeded", result
        assert (result.get("recovered") is True) == (result["arrival_time_s"] is None), result

    run = load_run(recording)
    assert run.joint_names == list(puma_model().joint_names)
    # Held against gravity before the first target takes effect (planner: 0.5 s).
    before = run.time_s < 0.45
    assert before.sum() >= 40
    assert np.max(np.abs(run.position[before] - np.array(START))) < 1e-3
    limits = puma_model().effort_limits
    assert np.all(np.isfinite(run.commands))
    assert np.all(np.abs(run.commands) <= limits + 1e-9)
    report = analyse_file(recording, tables_path=path)
    assert report.limit_violations == 0
    assert report.tasks[0].outcome == "arrived"
    for task, result in zip(report.tasks, results):
        assert task.outcome == ("recovered" if result.get("recovered") else "arrived")
        assert task.settle_time_s is not None
