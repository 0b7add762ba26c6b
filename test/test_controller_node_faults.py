"""cell_controller and task_planner through real rclpy: each reproduction of issues 9 and 10.

In-process executors (discovery OFF, the network rule); the probe plays planner or plant where
a test needs exact control of the messages. No sleeps: every wait is a predicate.
"""

import math

import pytest
from conftest import Harness
from rclpy.parameter import Parameter

from cell_controller.core.limits import StateLimits
from cell_controller.core.supervisor import StatusEvent
from cell_controller.nodes.cell_controller import CellControllerNode
from cell_controller.nodes.fine_motion import FineMotionNode
from cell_controller.nodes.task_planner import TaskPlanner
from sim_plant.plant import SimPlant

pytestmark = pytest.mark.ros
#: Lockstep runs in a loaded test process: the wall-clock state watchdogs (0.5 s) would fire
#: when the process is starved and make the run depend on the machine's load.
_NO_WALL_WATCHDOGS = {"cell_controller": {"state_timeout_s": 30.0},
                      "fine_motion": {"state_timeout_s": 30.0}}
J = ["pendulum_joint"]


def _node(cls, context, namespace=None, **params):
    kwargs = {"namespace": namespace} if namespace else {}
    return cls(context=context, parameter_overrides=[Parameter(k, value=v)
                                                     for k, v in params.items()], **kwargs)


def _status(harness, target_id, event=None):
    found = [s for s in harness.statuses if s.get("target_id") == target_id
             and (event is None or s["event"] == event)]
    return found[-1] if found else None


def _take_over(harness, context, path, **controller_params):
    """Controller + fine motion with the probe as the plant, controller in charge."""
    # The probe sends states at its own pace: no wall-clock state watchdogs here.
    controller = harness.add(_node(CellControllerNode, context, tables_file=str(path),
                                   **{"state_timeout_s": 60.0, **controller_params}))
    harness.add(_node(FineMotionNode, context, tables_file=str(path), state_timeout_s=60.0))
    harness.spin_for(0.2)
    harness.send_state(10_000_000, J, [-0.6], [0.0])
    assert harness.spin_until(lambda: len(harness.commands) == 1)      # fine motion holds
    harness.send_target(J, [0.6], "t")
    assert harness.spin_until(lambda: controller.gate.owner)
    harness.send_state(20_000_000, J, [-0.6], [0.0])
    assert harness.spin_until(lambda: len(harness.commands) == 2)
    # Each node's command says which state it answers (a lockstep plant checks it).
    assert harness.answered == [10_000_000, 20_000_000]
    return controller


def _holds_inside(harness, limits):
    for h in harness.handoffs:
        if h.header.frame_id == "fine_motion":
            assert all(math.isfinite(q) for q in h.position)
            assert limits.position_lo[0] <= h.position[0] <= limits.position_hi[0]


# ----------------------------------------------------------------------------- issue 10
def test_a_warning_then_an_error_does_not_kill_the_node(harness, ros_context, default_tables):
    """Issue 10, 1: `Logger severity cannot be changed between calls` after an out-of-order
    state (warn) then a target outside the swath (error), from one logging call."""
    _, path, _ = default_tables
    controller = harness.add(_node(CellControllerNode, ros_context, tables_file=str(path)))
    harness.spin_for(0.2)
    for _ in range(2):
        harness.send_state(20_000_000, J, [-0.6], [0.0])
        harness.send_state(10_000_000, J, [-0.6], [0.0])               # older: warn
        assert harness.spin_until(lambda: "out_of_order" in harness.events())
        harness.send_target(J, [3.0], "far")                            # outside: error
        assert harness.spin_until(lambda: _status(harness, "far", "rejected"))
        harness.statuses.clear()
    harness.send_target(J, [0.6], "fine")                               # still alive
    assert harness.spin_until(lambda: _status(harness, "fine", "target_received"))
    assert controller.counts["faults"] == 0


def test_an_absurd_state_is_never_held_or_driven_towards(harness, ros_context, default_tables):
    """Issue 10, 2: q = 1e20 made fine motion hold 1e20 rad at +τmax for good."""
    tables, path, _ = default_tables
    _take_over(harness, ros_context, path)
    harness.send_state(30_000_000, J, [1e20], [0.0])
    assert harness.spin_until(lambda: len(harness.commands) == 3)
    assert harness.commands[-1] == [0.0]
    assert harness.statuses[-1]["event"] == "bad_state"
    assert "implausible" in harness.statuses[-1]["message"]
    harness.send_state(40_000_000, J, [-0.59], [0.1])                  # and it carries on
    assert harness.spin_until(lambda: len(harness.commands) == 4)
    assert abs(harness.commands[-1][0]) == tables.model.effort_limits[0]
    _holds_inside(harness, StateLimits.from_tables(tables))


def test_one_invalid_task_then_two_valid_ones_succeed(ros_context, default_tables, tmp_path):
    """Issue 10, 4: an accepted target's status copied the previous one's phase (rejected),
    and the planner then failed every later task: 0 of 3."""
    from sim_plant.bringup import build_nodes, run_until_done

    _, path, _ = default_tables
    tasks = tmp_path / "tasks.yaml"
    tasks.write_text("joints: [pendulum_joint]\nsettle: true\ntasks:\n"
                     "  - {name: far, position: [3.0]}\n  - {name: a, position: [0.9]}\n"
                     "  - {name: b, position: [-0.3]}\n")
    statuses = []
    nodes = build_nodes(path, tasks, context=ros_context,
                        extra_overrides=_NO_WALL_WATCHDOGS)
    import json

    from std_msgs.msg import String

    from cell_controller.ros import common as rc
    nodes["task_planner"].create_subscription(
        String, rc.CONTROLLER_STATUS, lambda m: statuses.append(json.loads(m.data)),
        rc.EVENT_QOS)
    try:
        assert run_until_done(nodes, 120, context=ros_context)
        results = [r["status"] for r in nodes["task_planner"].results]
    finally:
        for node in nodes.values():
            node.destroy_node()
    assert results == ["rejected", "succeeded", "succeeded"]
    received = [s for s in statuses if s["event"] == "target_received"]
    assert {s["phase"] for s in received} == {"pending"} and len(received) == 2


def test_a_future_target_does_not_block_a_later_immediate_one(harness, ros_context,
                                                             default_tables):
    """Issue 10, 5: after a target stamped 2³¹−1 s the next stamp-0 target never ran while
    fine motion held, and the release request was never sent again."""
    _, path, _ = default_tables
    controller = harness.add(_node(CellControllerNode, ros_context, tables_file=str(path),
                                   release_retry_s=0.05, state_timeout_s=60.0))
    harness.spin_for(0.2)
    harness.send_state(10_000_000, J, [-0.6], [0.0])
    harness.send_target(J, [0.6], "far", stamp_ns=(2 ** 31 - 1) * 1_000_000_000)
    # Nobody answers (no fine motion yet): the request is sent again and again.
    assert harness.spin_until(lambda: len(harness.releases) >= 3)
    fine = harness.add(_node(FineMotionNode, ros_context, tables_file=str(path),
                             state_timeout_s=60.0))
    harness.send_state(20_000_000, J, [-0.6], [0.0])
    assert harness.spin_until(lambda: fine.active)
    harness.send_target(J, [0.3], "now")
    assert harness.spin_until(lambda: controller.gate.owner)
    assert _status(harness, "far")["phase"] == "superseded"
    harness.send_state(30_000_000, J, [-0.6], [0.0])
    assert harness.spin_until(lambda: _status(harness, "now", "planned"))
    assert harness.releases[-1].stamp.sec == 0


def test_tables_for_another_robot_refuse_its_states_loudly(harness, ros_context,
                                                          lattice_tables):
    """Issue 10, 6: double-integrator tables on the pendulum started silently."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    from cell_controller.ros import common as rc
    diagnostics = []
    harness.probe.create_subscription(DiagnosticArray, rc.DIAGNOSTICS, diagnostics.append,
                                      rc.STREAM_QOS)
    harness.add(_node(SimPlant, ros_context, lockstep=False, initial_position=[0.2]))
    harness.add(_node(CellControllerNode, ros_context, tables_file=str(lattice_tables)))
    assert harness.spin_until(lambda: "bad_state" in harness.events())
    bad = next(s for s in harness.statuses if s["event"] == "bad_state")
    assert bad["level"] == "error"
    assert "unknown joint" in bad["message"] and "['slider']" in bad["message"]
    assert harness.spin_until(lambda: any(d.status[0].level == DiagnosticStatus.ERROR
                                          and "bad_state" in d.status[0].message
                                          for d in diagnostics))
    assert sum(s["event"] == "bad_state" for s in harness.statuses) == 1    # not a flood
    harness.send_target(J, [0.3], "pendulum")
    assert harness.spin_until(lambda: _status(harness, "pendulum", "rejected"))


def test_pushed_out_of_the_swath_the_arm_comes_back_and_targets_work(harness, ros_context,
                                                                    default_tables):
    """Issue 10, 7: held outside the swath, every target was refused; no way back."""
    tables, path, _ = default_tables
    limits = StateLimits.from_tables(tables)
    outside = limits.position_hi[0] + 0.3
    plant = harness.add(_node(SimPlant, ros_context, lockstep=True, wait_for_subscribers=2,
                              initial_position=[outside]))
    harness.add(_node(CellControllerNode, ros_context, tables_file=str(path)))
    harness.add(_node(FineMotionNode, ros_context, tables_file=str(path)))
    harness.send_target(J, [0.9], "from_outside")            # decided while still outside
    assert harness.spin_until(lambda: _status(harness, "from_outside", "lost")
                              or _status(harness, "from_outside", "arrived"), 30)
    _holds_inside(harness, limits)
    # Held back inside: at rest in a swath cell, so that targets are accepted from there.
    assert harness.spin_until(lambda: tables.grid.cell_of((plant.state[0], 0.0)) != 0
                              and abs(plant.state[1]) < 0.05, 30)
    harness.send_target(J, [0.6], "normal", stamp_ns=plant.time_ns + 100_000_000)
    assert harness.spin_until(lambda: _status(harness, "normal", "arrived"), 30)
    assert harness.spin_until(lambda: abs(plant.state[0] - 0.6) < 0.03, 30)
    _holds_inside(harness, limits)


def test_a_restarted_controller_leaves_nothing_hanging(harness, ros_context, default_tables):
    """Stopped mid-task: fine motion holds inside the swath and the task is reported; the
    new controller takes the latched target up again and finishes it."""
    tables, path, _ = default_tables
    limits = StateLimits.from_tables(tables)
    plant = harness.add(_node(SimPlant, ros_context, lockstep=True, wait_for_subscribers=2,
                              initial_position=[-1.2]))
    controller = harness.add(_node(CellControllerNode, ros_context, tables_file=str(path)))
    fine = harness.add(_node(FineMotionNode, ros_context, tables_file=str(path)))
    harness.spin_until(lambda: plant.steps > 2)
    harness.send_target(J, [1.2], "task")
    assert harness.spin_until(lambda: sum(s["event"] in ("planned", "on_plan", "replanned")
                                          for s in harness.statuses) >= 5, 20)
    controller.on_shutdown()                                 # what SIGINT / SIGTERM runs
    harness.remove(controller)
    assert harness.spin_until(lambda: _status(harness, "task", "shutdown"))
    assert _status(harness, "task")["phase"] == "stopped"
    assert harness.spin_until(lambda: fine.active)
    _holds_inside(harness, limits)
    harness.statuses.clear()
    harness.add(_node(CellControllerNode, ros_context, tables_file=str(path)))
    assert harness.spin_until(lambda: _status(harness, "task", "arrived"), 30)
    assert harness.spin_until(lambda: abs(plant.state[0] - 1.2) < 0.05, 30)


# ----------------------------------------------------------------------------- issue 9
def test_targets_from_a_volatile_publisher_and_a_late_latched_one(harness, ros_context,
                                                                 default_tables):
    """Issue 9: `ros2 topic pub` (volatile) targets were dropped; a late-joining controller
    must still get a planner's latched target; each message is taken once."""
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from cell_controller.ros import common as rc
    _, path, _ = default_tables
    harness.send_target(J, [0.6], "latched")                 # before the controller exists
    harness.spin_for(0.1)
    controller = harness.add(_node(CellControllerNode, ros_context, tables_file=str(path)))
    assert harness.spin_until(lambda: _status(harness, "latched", "target_received"))
    volatile = harness.probe.create_publisher(JointTrajectory, rc.TARGET, 10)   # the default
    assert harness.spin_until(lambda: volatile.get_subscription_count() >= 1)
    msg = JointTrajectory(joint_names=J, points=[JointTrajectoryPoint(positions=[0.3])])
    msg.header.frame_id = "cli"
    volatile.publish(msg)
    assert harness.spin_until(lambda: _status(harness, "cli", "target_received"))
    harness.send_target(J, [0.9], "planner")
    assert harness.spin_until(lambda: _status(harness, "planner", "target_received"))
    harness.spin_for(0.2)
    assert controller.counts["targets"] == 3                 # the twins were dropped
    assert [s["target_id"] for s in harness.statuses if s["event"] == "target_received"] \
        == ["latched", "cli", "planner"]


def test_a_late_controller_gets_the_planners_target_beside_another_latched_publisher(
        harness, ros_context, default_tables):
    """A controller restarted after a SIGKILL mid-move came up idle: its target reader kept one
    sample, and the last one of a second latched publisher on the topic (the soak's fuzzer;
    any other planner) took the planner's place in it before the first was taken. Nobody was
    in charge for a minute. Each latched publisher's last target now reaches a late joiner;
    the bad one is refused and the planner's is taken."""
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    rc = harness.rc
    _, path, _ = default_tables
    other = harness.probe.create_publisher(JointTrajectory, rc.TARGET, rc.LATCHED_QOS)
    harness.send_target(J, [0.6], "planner")                 # before the controller exists
    bad = JointTrajectory(joint_names=["not_a_joint"],
                          points=[JointTrajectoryPoint(positions=[0.0])])
    bad.header.frame_id = "other"
    other.publish(bad)                                       # after the planner's
    harness.spin_for(0.1)
    harness.add(_node(CellControllerNode, ros_context, tables_file=str(path)))
    assert harness.spin_until(lambda: _status(harness, "planner", "target_received")
                              and _status(harness, "other", "rejected"))


def test_parameters_are_honoured_or_refused_with_a_reason(ros_context, lattice_tables,
                                                         tmp_path):
    controller = _node(CellControllerNode, ros_context, tables_file=str(lattice_tables),
                       controller_period_s=0.05)
    ok = controller.set_parameters([Parameter("state_timeout_s", value=0.2),
                                    Parameter("release_retry_s", value=0.1),
                                    Parameter("policy", value="nominal"),
                                    Parameter("on_lost", value="target"),
                                    Parameter("return_wait_s", value=2.5)])
    assert all(r.successful for r in ok)
    assert controller.supervisor.on_lost == "target"
    assert controller.supervisor.return_wait_s == 2.5
    assert controller.supervisor.state_timeout_s == 0.2
    assert controller.supervisor.release_retry_s == 0.1
    assert controller.supervisor.policy == "nominal"
    for name, value, reason in (("policy", "fastest", "expected one of"),
                                ("on_lost", "panic", "expected one of"),
                                ("tables_file", "other.npz", "read-only"),
                                ("joints", ["elbow"], "read-only"),
                                ("controller_period_s", 0.02, "read-only"),
                                ("executor", "events", "read-only"),
                                ("move_deviation", "fine_motion", "read-only")):
        result = controller.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and reason in result.reason, (name, result.reason)
    controller.supervisor.on_target(0, (0.0, 0.0), "pending", 0.0)
    result = controller.set_parameters([Parameter("policy", value="generalized")])[0]
    assert not result.successful and "between targets" in result.reason
    # A deviation handed to fine motion needs on_lost: target, which then stays.
    handing = _node(CellControllerNode, ros_context, tables_file=str(lattice_tables),
                    controller_period_s=0.05, on_lost="target", move_deviation="fine_motion")
    assert handing.supervisor.core.move_deviation == "fine_motion"
    result = handing.set_parameters([Parameter("on_lost", value="hold")])[0]
    assert not result.successful and "move_deviation" in result.reason
    assert handing.supervisor.on_lost == "target"
    handing.destroy_node()
    tasks = tmp_path / "tasks.yaml"
    tasks.write_text("joints: [pendulum_joint]\ntasks:\n  - {name: a, position: [0.9]}\n")
    planner = _node(TaskPlanner, ros_context, tasks_file=str(tasks))
    assert planner.set_parameters([Parameter("activation_lead_s", value=0.3)])[0].successful
    assert planner.activation_lead_s == 0.3
    assert not planner.set_parameters([Parameter("tasks_file", value="x")])[0].successful
    # Every parameter is either read-only or has an applier.
    for node in (controller, planner):
        for name, param in node._parameters.items():
            if name == "use_sim_time":
                continue
            read_only = node.describe_parameter(name).read_only
            assert read_only or name in node.honoured_parameters, (node.get_name(), name)
        node.destroy_node()


def test_status_and_diagnostics_carry_the_same_closed_set_of_events(harness, ros_context,
                                                                   default_tables):
    from diagnostic_msgs.msg import DiagnosticArray

    from cell_controller.core.supervisor import STATUS_KEYS
    from cell_controller.ros import common as rc
    _, path, _ = default_tables
    diagnostics = []
    harness.probe.create_subscription(DiagnosticArray, rc.DIAGNOSTICS, diagnostics.append,
                                      rc.STREAM_QOS)
    _take_over(harness, ros_context, path)
    # Twenty decisions as fast as the probe can send states: a status each, and diagnostics
    # as diagnostic_updater sends them, at 1 Hz and on a change of level, not one per status.
    for k in range(20):
        sent = len(harness.statuses)
        harness.send_state(30_000_000 + 10_000_000 * k, J, [-0.59 + 0.002 * k], [0.1])
        assert harness.spin_until(lambda: len(harness.statuses) > sent)
    assert all(s["level"] == "ok" for s in harness.statuses)
    assert 1 <= len(diagnostics) < len(harness.statuses) - 10, (len(diagnostics),
                                                               len(harness.statuses))
    # The next once-a-second array carries the latest status.
    seen = len(diagnostics)
    assert harness.spin_until(lambda: len(diagnostics) > seen, timeout_s=3.0)
    events = {e.value for e in StatusEvent}
    assert {s["event"] for s in harness.statuses} <= events
    last = diagnostics[-1].status[0]
    values = {kv.key: kv.value for kv in last.values}
    assert tuple(values) == STATUS_KEYS                       # every key, every time
    assert values["event"] in events and last.message.startswith(values["phase"] + "/")
    assert values["event"] == harness.statuses[-1]["event"]   # in step with the JSON form
    # The period budget beside it: every state callback counted, overruns reported.
    period = diagnostics[-1].status[1]
    counts = {kv.key: kv.value for kv in period.values}
    assert period.name.endswith("/period") and int(counts["state_callbacks"]) >= 1
    assert int(counts["period_overruns"]) <= int(counts["state_callbacks"])
    assert float(counts["period_ms"]) > 0


def test_two_namespaced_robots_do_not_see_each_other(harness, ros_context, default_tables):
    """Issue 9: two plants + controllers + fine motion in one graph, under /arm1 and /arm2."""
    import json

    from std_msgs.msg import String
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from cell_controller.ros import common as rc
    _, path, _ = default_tables
    arms, seen = {}, {"arm1": [], "arm2": []}
    for ns, q0 in (("arm1", -0.6), ("arm2", 0.3)):
        arms[ns] = {
            "plant": harness.add(_node(SimPlant, ros_context, ns, lockstep=False,
                                       initial_position=[q0])),
            "controller": harness.add(_node(CellControllerNode, ros_context, ns,
                                            tables_file=str(path))),
            "fine": harness.add(_node(FineMotionNode, ros_context, ns, tables_file=str(path))),
        }
        harness.probe.create_subscription(
            String, f"/{ns}/{rc.CONTROLLER_STATUS}",
            lambda m, ns=ns: seen[ns].append(json.loads(m.data)), rc.EVENT_QOS)
    pub = harness.probe.create_publisher(JointTrajectory, f"/arm1/{rc.TARGET}",
                                         rc.LATCHED_QOS)
    assert harness.spin_until(lambda: arms["arm1"]["plant"].steps > 5
                              and arms["arm2"]["plant"].steps > 5)
    msg = JointTrajectory(joint_names=J, points=[JointTrajectoryPoint(positions=[0.6])])
    msg.header.frame_id = "only_arm1"
    pub.publish(msg)
    assert harness.spin_until(lambda: any(s["event"] == "arrived" for s in seen["arm1"]), 30)
    assert all(s["target_id"] != "only_arm1" for s in seen["arm2"])
    assert {s["event"] for s in seen["arm2"]} == {"none"}
    # Each plant's state stream has exactly its own two controllers listening.
    for ns in arms:
        assert arms[ns]["plant"].state_pub.get_subscription_count() == 2
    assert harness.spin_until(lambda: abs(arms["arm1"]["plant"].state[0] - 0.6) < 0.05, 30)
    assert abs(arms["arm2"]["plant"].state[0] - 0.3) < 0.05    # held where it started


def test_the_loop_runs_under_the_events_executor(ros_context, default_tables):
    """Issue 9: plant, cell_controller and the probe spin in rclpy.experimental's
    EventsExecutor. Fine motion spins beside it in a single-threaded executor: its
    (message, info) callbacks are not supported by the EventsExecutor of this rclpy."""
    from rclpy.executors import SingleThreadedExecutor

    _, path, _ = default_tables
    harness = Harness(ros_context, executor_kind="events")
    other = SingleThreadedExecutor(context=ros_context)
    fine = _node(FineMotionNode, ros_context, tables_file=str(path))
    other.add_node(fine)

    def spin_until(predicate, timeout_s):
        import time
        deadline = time.monotonic() + timeout_s
        while not predicate() and time.monotonic() < deadline:
            harness.executor.spin_once(timeout_sec=0.005)
            other.spin_once(timeout_sec=0.005)
        return predicate()

    try:
        plant = harness.add(_node(SimPlant, ros_context, lockstep=True, wait_for_subscribers=2,
                                  initial_position=[-0.6]))
        controller = harness.add(_node(CellControllerNode, ros_context, tables_file=str(path),
                                       executor="events"))
        assert controller.executor_kind == "events"
        assert spin_until(lambda: plant.steps > 2, 20)
        harness.send_target(J, [0.6], "events")
        assert spin_until(lambda: _status(harness, "events", "arrived"), 30)
        assert spin_until(lambda: abs(plant.state[0] - 0.6) < 0.03, 30)
        assert plant.commands_received == plant.steps      # one command per lockstep step
    finally:
        other.remove_node(fine)
        fine.destroy_node()
        other.shutdown()
        harness.close()


def test_ros2_param_set_through_the_parameter_service(harness, ros_context, default_tables):
    """What `ros2 param set` does: the SetParameters service, answered with a reason."""
    from rclpy.parameter_client import AsyncParameterClient

    _, path, _ = default_tables
    controller = harness.add(_node(CellControllerNode, ros_context, tables_file=str(path)))
    client = AsyncParameterClient(harness.probe, "cell_controller")
    assert harness.spin_until(lambda: client.services_are_ready())
    future = client.set_parameters([Parameter("state_timeout_s", value=0.3),
                                    Parameter("tables_file", value="other.npz")])
    assert harness.spin_until(future.done)
    honoured, refused = future.result().results
    assert honoured.successful and controller.supervisor.state_timeout_s == 0.3
    assert not refused.successful and "read-only" in refused.reason


def test_planner_first_target_waits_for_its_listeners(harness, ros_context, tmp_path):
    """A planner started after its listeners' processes (the soak's) sent targets that a
    recorder matched late never saw: with wait_for_subscribers = N the first target goes out
    only once N subscriptions listen on the target topic."""
    from std_msgs.msg import String
    from trajectory_msgs.msg import JointTrajectory

    rc = harness.rc
    tasks = tmp_path / "tasks.yaml"
    tasks.write_text("joints: [pendulum_joint]\ntasks:\n  - {name: a, position: [0.9]}\n")
    planner = harness.add(_node(TaskPlanner, ros_context, tasks_file=str(tasks),
                                wait_for_subscribers=2))
    status_pub = harness.probe.create_publisher(String, rc.CONTROLLER_STATUS, rc.EVENT_QOS)
    harness.spin_for(0.2)
    status_pub.publish(rc.json_message({"event": "idle", "phase": "idle", "stamp_ns": 0}))
    received = []
    # One listener: the controller is ready, but the planner holds its first target.
    harness.probe.create_subscription(JointTrajectory, rc.TARGET, received.append,
                                      rc.LATCHED_QOS)
    harness.spin_for(0.5)
    assert planner._controller_ready and planner.index == -1 and received == []
    harness.probe.create_subscription(JointTrajectory, rc.TARGET, received.append,
                                      rc.TARGET_VOLATILE_QOS)
    assert harness.spin_until(lambda: len(received) == 2)
    assert planner.index == 0 and received[0].header.frame_id == "0:a"
    assert planner.describe_parameter("wait_for_subscribers").read_only


def test_a_task_never_started_times_out_on_the_plant_clock(harness, ros_context, tmp_path):
    """A controller that heard no target (it died holding it, or its restart missed it) never
    reports a start: the planner waited on its 60 s wall guard alone, and a soak's task list
    stalled while the plant ran. Now the task times out ``timeout_s`` of plant time after its
    target took effect, on the clock of fine motion's statuses, and the next task goes out."""
    import json

    from std_msgs.msg import String
    from trajectory_msgs.msg import JointTrajectory

    rc = harness.rc
    tasks = tmp_path / "tasks.yaml"
    tasks.write_text("joints: [pendulum_joint]\ntimeout_s: 0.5\ntasks:\n"
                     "  - {name: a, position: [0.9]}\n  - {name: b, position: [-0.9]}\n")
    planner = harness.add(_node(TaskPlanner, ros_context, tasks_file=str(tasks),
                                first_activation_s=1.0))
    status_pub = harness.probe.create_publisher(String, rc.CONTROLLER_STATUS, rc.EVENT_QOS)
    fine_pub = harness.probe.create_publisher(String, rc.FINE_STATUS, rc.EVENT_QOS)
    targets, results = [], []
    harness.probe.create_subscription(JointTrajectory, rc.TARGET, targets.append,
                                      rc.LATCHED_QOS)
    harness.probe.create_subscription(String, rc.TASK_RESULT,
                                      lambda m: results.append(json.loads(m.data)), rc.EVENT_QOS)
    harness.spin_for(0.2)
    status_pub.publish(rc.json_message({"event": "idle", "phase": "idle", "stamp_ns": 0}))
    assert harness.spin_until(lambda: len(targets) == 1)
    activation_ns = rc.stamp_to_ns(targets[0].header.stamp)
    assert activation_ns == 1_000_000_000

    def hold(stamp_ns):
        fine_pub.publish(rc.json_message({"stamp_ns": stamp_ns, "active": True,
                                          "target": [-0.6, 0.0], "settled": True}))
        harness.spin_for(0.05)

    for stamp_ns in range(0, activation_ns + 500_000_000, 100_000_000):
        hold(stamp_ns)                     # up to 0.5 s after the activation: still waiting
    assert results == [] and planner.index == 0
    hold(activation_ns + 600_000_000)
    assert harness.spin_until(lambda: len(results) == 1 and len(targets) == 2)
    assert results[0]["status"] == "timeout" and "not started" in results[0]["reason"]
    assert targets[1].header.frame_id == "1:b"
