"""cell_controller as its own process (run_node, loopback discovery, a unique domain).

A volatile target from another process (what ``ros2 topic pub`` sends) is taken, and SIGTERM
mid-task leaves fine motion a hold and every target a final status, under the EventsExecutor;
after a SIGKILL mid-move fine motion takes the arm.
"""

import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from conftest import REPO, ros_process_env

pytestmark = pytest.mark.ros


@pytest.fixture
def loopback_context():
    """An rclpy context on loopback discovery, in the domain of the child it will talk to."""
    env = ros_process_env()
    saved = {k: os.environ.get(k) for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID")}
    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                      ROS_DOMAIN_ID=env["ROS_DOMAIN_ID"])
    import rclpy
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context, env
    rclpy.try_shutdown(context=context)
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


def _reap(child, spinner, nodes) -> str:
    """Kill the child if it still runs, stop spinning, destroy ``nodes``; the child's output."""
    if child.poll() is None:
        child.kill()
        child.wait()
    output = child.stdout.read()
    spinner.shutdown()
    for node in nodes:
        node.destroy_node()
    return output


@pytest.mark.parametrize("executor", ["events", "single_threaded"])
def test_sigterm_mid_task_hands_fine_motion_a_hold_and_ends_every_status(
        loopback_context, default_tables, executor):
    from builtin_interfaces.msg import Time
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header, String
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from cell_controller.ros import common as rc
    context, env = loopback_context
    _, path, _ = default_tables
    child = subprocess.Popen(
        [sys.executable, "-m", "cell_controller.nodes.cell_controller", "--ros-args", "-p",
         f"tables_file:={path}", "-p", f"executor:={executor}"],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    probe = Node("probe", context=context)
    spinner = SingleThreadedExecutor(context=context)
    spinner.add_node(probe)
    statuses, handoffs, releases = [], [], []
    probe.create_subscription(String, rc.CONTROLLER_STATUS,
                              lambda m: statuses.append(json.loads(m.data)), rc.EVENT_QOS)
    probe.create_subscription(JointState, rc.HANDOFF, handoffs.append, rc.EVENT_QOS)
    probe.create_subscription(Header, rc.RELEASE_REQUEST, releases.append, rc.EVENT_QOS)
    state_pub = probe.create_publisher(JointState, rc.JOINT_STATES, rc.STREAM_QOS)
    target_pub = probe.create_publisher(JointTrajectory, rc.TARGET, 10)     # volatile

    def spin_until(predicate, timeout_s=30.0, after_exit_s=2.0, resend=None):
        deadline = time.monotonic() + timeout_s
        exited_at, sent_at = None, time.monotonic()
        while not predicate() and time.monotonic() < deadline:
            if child.poll() is not None:
                # What it sent before it went may still wait in our readers' queues.
                exited_at = exited_at or time.monotonic()
                if time.monotonic() - exited_at > after_exit_s:
                    break
            if resend is not None and time.monotonic() - sent_at > 1.0:
                resend()
                sent_at = time.monotonic()
            spinner.spin_once(timeout_sec=0.05)
        return predicate()

    try:
        assert spin_until(lambda: any(s["event"] == "none" for s in statuses)
                          and target_pub.get_subscription_count() >= 1
                          and state_pub.get_subscription_count() >= 1)
        state = JointState(name=["pendulum_joint"], position=[-0.6], velocity=[0.0])
        state.header.stamp = rc.ns_to_stamp(10_000_000, Time)
        target = JointTrajectory(joint_names=["pendulum_joint"],
                                 points=[JointTrajectoryPoint(positions=[0.6])])
        target.header.frame_id = "cli"

        def send():
            # Again each second until answered, as `ros2 topic pub` does: our writers may be
            # matched before the child's readers have matched them, and a volatile reader
            # takes nothing sent before that (CI, 2026-12-25: no release in 30 s). The
            # state's resend has the same stamp; the target goes until a status names it.
            state_pub.publish(state)
            if not any(s["target_id"] == "cli" for s in statuses):
                target_pub.publish(target)

        send()
        assert spin_until(lambda: releases, resend=send)   # it asks fine motion (absent) to yield
        child.send_signal(signal.SIGTERM)
        assert spin_until(lambda: any(s["event"] == "shutdown" for s in statuses)
                          and handoffs, 20)
        assert child.wait(timeout=20) == 0
    finally:
        output = _reap(child, spinner, [probe])
        print(output, file=sys.stderr)                 # shown when an assertion above fails
    final = [s for s in statuses if s["target_id"] == "cli"][-1]
    assert final["event"] == "shutdown" and final["phase"] == "stopped", output
    hold = [h for h in handoffs if h.header.frame_id == "fine_motion"][-1]
    assert list(hold.position) == [-0.6] and list(hold.velocity) == [0.0]
    assert "Traceback" not in output, output


def test_a_sigkilled_owner_leaves_the_arm_to_fine_motion(loopback_context, default_tables):
    """Known limit until 2026-12-24: a SIGKILLed cell_controller left nobody commanding the
    arm, and for a target from a volatile publisher, which is not sent again, for good. Here
    the plant runs in real time beside fine motion, the controller in its own process is
    killed mid-move, and fine motion takes the arm after takeover_timeout_s of unanswered
    states and commands every state from then on, within the limits."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from std_msgs.msg import Float64MultiArray, String
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from cell_controller.nodes.fine_motion import FineMotionNode
    from cell_controller.ros import common as rc
    from sim_plant.plant import SimPlant

    context, env = loopback_context
    _, path, _ = default_tables
    child = subprocess.Popen(
        [sys.executable, "-m", "cell_controller.nodes.cell_controller", "--ros-args", "-p",
         f"tables_file:={path}"],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    spinner = SingleThreadedExecutor(context=context)
    plant = SimPlant(context=context, parameter_overrides=[
        Parameter("lockstep", value=False), Parameter("initial_position", value=[-1.2])])
    fine = FineMotionNode(context=context, parameter_overrides=[
        Parameter("tables_file", value=str(path)), Parameter("takeover_timeout_s", value=0.3)])
    probe = Node("probe", context=context)
    statuses, fine_statuses, commands = [], [], []
    probe.create_subscription(String, rc.CONTROLLER_STATUS,
                              lambda m: statuses.append(json.loads(m.data)), rc.EVENT_QOS)
    probe.create_subscription(String, rc.FINE_STATUS,
                              lambda m: fine_statuses.append(json.loads(m.data)), rc.EVENT_QOS)
    probe.create_subscription(
        Float64MultiArray, rc.EFFORT_COMMANDS,
        lambda m: commands.append((time.monotonic(), list(m.data))), rc.STREAM_QOS)
    target_pub = probe.create_publisher(JointTrajectory, rc.TARGET, 10)     # volatile
    for node in (plant, fine, probe):
        spinner.add_node(node)

    def spin_until(predicate, timeout_s=30.0):
        deadline = time.monotonic() + timeout_s
        while not predicate() and time.monotonic() < deadline:
            spinner.spin_once(timeout_sec=0.01)
        return predicate()

    try:
        assert spin_until(lambda: any(s["event"] == "none" for s in statuses)
                          and target_pub.get_subscription_count() >= 1)
        target = JointTrajectory(joint_names=["pendulum_joint"],
                                 points=[JointTrajectoryPoint(positions=[1.2])])
        target.header.frame_id = "cli"
        target_pub.publish(target)
        assert spin_until(lambda: any(s.get("owner") and s["phase"] == "moving"
                                      for s in statuses), 20)
        child.kill()                                    # mid-move, holding the arm
        killed_at = time.monotonic()
        child.wait(timeout=10)
        assert not fine.active
        assert spin_until(lambda: fine.active, 10)
        took_after_s = time.monotonic() - killed_at
        states_at_take = plant.states_published
        spin_until(lambda: False, 1.0)                  # a second of holding
        states_held = plant.states_published - states_at_take
    finally:
        output = _reap(child, spinner, [plant, fine, probe])
    assert statuses[-1]["phase"] == "moving", output    # it died with the arm
    took = [s for s in fine_statuses if s["event"] == "took_over"]
    assert len(took) == 1 and took_after_s < 3.0, (took, took_after_s)
    # Counted from the first state left unanswered (it may have come just before the kill).
    waited_s = float(re.search(r"for ([0-9.]+) s", took[0]["message"]).group(1))
    assert waited_s >= 0.3, took
    holding = [effort for t, effort in commands if t > killed_at + took_after_s]
    # Every state of that second answered (one may be in flight at either end). Counted
    # against the states the plant published, not the clock: under load (the suite's other
    # worker busy) one executor spinning plant, fine motion and probe publishes fewer.
    assert states_held >= 10 and len(holding) >= states_held - 2, (len(holding), states_held)
    assert all(abs(e) <= 15.0 for effort in holding for e in effort)
