"""Through the nodes = through the core (issues 7 and 9): four tasks, mixed directions, run by
the real nodes in lockstep (``sim_plant.bringup.build_nodes``, recorded to MCAP) and by the
benchmark's closed loop (``cell_controller.offline.closed_loop``: the same Supervisor and
fine-motion law, the same tables, plant and gains) give every task the same arrival and
settled time, to the nanosecond of plant time, and the same trajectory bit for bit.

Lockstep makes this exact: the plant steps once per command, the planner states each
target's activation time in plant time. Wall-clock watchdogs (state time-outs, release retries,
the plant's resend) are set beyond the run's length so that a loaded machine cannot put a
wall-time event into the lockstep sequence.
"""

import types

import numpy as np
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]

START_RAD = -1.2                    # config/nodes.yaml: sim_plant's initial position
#: Up and down, long and short, the last from a hold near the top of the swath.
TASKS = [("up_a", 0.3), ("down_a", -0.9), ("up_b", 1.2), ("down_b", 0.6)]
WALL_S = 60.0                       # the parameters' upper bound: no wall event in a run


def _ns(seconds):
    return None if seconds is None else int(round(seconds * 1e9))


@pytest.fixture
def node_run(ros_context, default_tables, tmp_path):
    from cell_controller.offline.analysis import load_run
    from sim_plant.bringup import build_nodes, run_until_done

    _, path, _ = default_tables
    tasks = tmp_path / "tasks.yaml"
    tasks.write_text("joints: [pendulum_joint]\ntimeout_s: 4.0\nsettle: true\ntasks:\n" + "".join(
        f"  - {{name: {name}, position: [{q}]}}\n" for name, q in TASKS))
    recording = tmp_path / "run.mcap"
    nodes = build_nodes(path, tasks, context=ros_context, record=recording, extra_overrides={
        "cell_controller": {"state_timeout_s": WALL_S, "release_retry_s": WALL_S},
        "fine_motion": {"state_timeout_s": WALL_S},
        "sim_plant": {"lockstep_timeout_s": WALL_S}})
    try:
        assert run_until_done(nodes, 120, context=ros_context)
        plant = nodes["sim_plant"]
        results = list(nodes["task_planner"].results)
        one_command_per_step = plant.commands_received - plant.steps in (0, 1)
    finally:
        for node in reversed(list(nodes.values())):
            node.destroy_node()           # the recorder finalises the file here
    assert [r["status"] for r in results] == ["succeeded"] * len(TASKS), results
    assert one_command_per_step
    return load_run(recording), results


def test_nodes_give_the_core_times(node_run, default_tables):
    from cell_controller.offline.analysis import RunData, analyse
    from cell_controller.offline.closed_loop import (LoopSettings, PlannerSettings,
                                                     cell_mapping_factory,
                                                     fine_motion_gains_from_nodes_config,
                                                     run_sequence, run_tasks)

    tables, _, _ = default_tables
    recorded, planner_results = node_run
    gains = fine_motion_gains_from_nodes_config()          # what build_nodes gives fine_motion
    limits = tables.model.effort_limits
    nodes_report = analyse(recorded, limits, model=tables.model)

    # 1. The whole task list in process: planner rule, Supervisor, fine motion, plant.
    sequence = run_sequence(tables, tables.model, (START_RAD, 0.0),
                            [(name, (q, 0.0)) for name, q in TASKS], gains=gains,
                            planner=PlannerSettings(timeout_s=4.0),
                            end_ns=_ns(recorded.time_s[-1]))
    assert [t.status for t in sequence.tasks] == ["succeeded"] * len(TASKS)
    core = RunData.of_sequence(sequence)
    # The planner's stated activation times are the same plant times ...
    assert [_ns(a) for a in recorded.target_activation_s] == \
        [t.activation_ns for t in sequence.tasks]
    # ... and so is every state, bit for bit (the same RK4, efforts and stamps).
    assert np.array_equal(recorded.time_s, core.time_s)
    assert np.array_equal(recorded.position, core.position)
    assert np.array_equal(recorded.velocity, core.velocity)
    assert np.array_equal(recorded.applied_effort, core.applied_effort)
    core_report = analyse(core, limits, model=tables.model)
    for nodes_task, core_task in zip(nodes_report.tasks, core_report.tasks, strict=True):
        assert nodes_task.outcome == core_task.outcome == "arrived"
        assert (nodes_task.target_id, _ns(nodes_task.start_s), _ns(nodes_task.arrival_time_s),
                _ns(nodes_task.settle_time_s), nodes_task.replans) == \
            (core_task.target_id, _ns(core_task.start_s), _ns(core_task.arrival_time_s),
             _ns(core_task.settle_time_s), core_task.replans)
    # The planner's own arrival times (its results) are these too.
    for result, task in zip(planner_results, nodes_report.tasks, strict=True):
        assert _ns(result["arrival_time_s"]) == _ns(task.arrival_time_s)

    # 2. Each task alone through the benchmark's harness (run_tasks + CellMappingLoop), from
    #    the state the nodes had when its target took effect, over the same window.
    period_s = 0.01
    ends = [t.start_s for t in nodes_report.tasks[1:]] + [recorded.time_s[-1] + period_s]
    for task, end_s in zip(nodes_report.tasks, ends):
        trip = types.SimpleNamespace(start_state=tuple(task.start_state),
                                     target_state=tuple(task.target) + (0.0,))
        # The analysis window is [start, end): the state at `end` is the next task's first.
        # The harness runs one period past it, as it decides at a state only by stepping
        # past it (a compiled move arrives, at rest, on the window's last state); that last
        # step is the harness's own and is not compared.
        window_s = round(end_s - task.start_s, 9)
        [outcome] = run_tasks(cell_mapping_factory(tables, "generalized", gains),
                              tables.model, [trip], LoopSettings(window_s=window_s))
        k0 = int(np.searchsorted(recorded.time_s, task.start_s - 1e-9))
        k1 = k0 + len(outcome.times_s) - 1
        assert np.array_equal(outcome.states[:-1, 0], recorded.position[k0:k1, 0])
        assert np.array_equal(outcome.states[:-1, 1], recorded.velocity[k0:k1, 0])
        assert (_ns(outcome.arrival_time_s), _ns(outcome.settled_time_s)) == \
            (_ns(task.arrival_time_s), _ns(task.settle_time_s)), task.target_id
