"""bringup's executors: the EventsExecutor (rclpy.experimental) runs the lockstep loop to the
same task results, bit for bit, as the SingleThreadedExecutor, and records every state. (Where
the run stops after the last task depends on wall time, so the final step count may differ.)"""

import pytest

pytestmark = pytest.mark.ros


def _run(ros_context, path, tasks, executor, recording):
    from sim_plant.bringup import build_nodes, run_until_done

    nodes = build_nodes(path, tasks, context=ros_context, executor=executor, record=recording)
    assert run_until_done(nodes, 120, context=ros_context, executor=executor)
    plant, recorder = nodes["sim_plant"], nodes["recorder"]
    outcome = {"results": [(r["status"], r["arrival_time_s"], r["settle_time_s"],
                            r["position_error"], r["replans"])
                           for r in nodes["task_planner"].results],
               # The last command may land after the plant stopped (the run ended).
               "one_command_per_step": plant.commands_received - plant.steps in (0, 1),
               "zero_effort_steps": plant.zero_effort_steps,
               "everything_recorded": recorder.counts["/joint_states"]
               == plant.states_published}
    for node in nodes.values():
        node.destroy_node()
    return outcome


def test_events_executor_gives_the_same_run(ros_context, default_tables, tmp_path):
    _, path, _ = default_tables
    tasks = tmp_path / "tasks.yaml"
    tasks.write_text("joints: [pendulum_joint]\nsettle: true\ntasks:\n"
                     "  - {name: a, position: [0.9]}\n  - {name: b, position: [-0.3]}\n")
    single = _run(ros_context, path, tasks, "single", tmp_path / "single.mcap")
    events = _run(ros_context, path, tasks, "events", tmp_path / "events.mcap")
    assert [r[0] for r in events["results"]] == ["succeeded", "succeeded"]
    assert events == single                 # the same numbers, bit for bit
    assert events["one_command_per_step"] and events["everything_recorded"]
    assert events["zero_effort_steps"] == 0


def test_unknown_executor_is_refused():
    from cell_tables.errors import ConfigError
    from sim_plant.bringup import make_executor

    with pytest.raises(ConfigError, match="single"):
        make_executor("threads")
