"""A restarted fine_motion does not act on the latched history meant for its predecessor, and
never commands alongside cell_controller for long (real rclpy, in-process).

The probe plays cell_controller: its latched status (``owner``), handoffs and release
requests are published before fine motion starts, as a running cell_controller's are when
fine motion is restarted mid-task."""

import pytest
from rclpy.parameter import Parameter

from cell_controller.nodes.fine_motion import FineMotionNode

pytestmark = pytest.mark.ros
JOINT = "pendulum_joint"


@pytest.fixture
def controller_side(harness):
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header, String

    rc = harness.rc
    harness.status_pub = harness.probe.create_publisher(String, rc.CONTROLLER_STATUS,
                                                        rc.EVENT_QOS)
    harness.handoff_pub = harness.probe.create_publisher(JointState, rc.HANDOFF, rc.EVENT_QOS)
    harness.release_pub = harness.probe.create_publisher(Header, rc.RELEASE_REQUEST,
                                                         rc.EVENT_QOS)
    return harness


def _status(h, stamp_ns, owner):
    h.status_pub.publish(h.rc.json_message({"stamp_ns": stamp_ns, "owner": owner,
                                            "phase": "moving" if owner else "arrived",
                                            "event": "on_plan" if owner else "arrived"}))


def _handoff(h, stamp_ns, q):
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState

    msg = JointState(name=[JOINT], position=[q], velocity=[0.0])
    msg.header.stamp = h.rc.ns_to_stamp(stamp_ns, Time)
    msg.header.frame_id = "fine_motion"
    h.handoff_pub.publish(msg)


def _release(h, activation_ns):
    from builtin_interfaces.msg import Time
    from std_msgs.msg import Header

    h.release_pub.publish(Header(frame_id="cell_controller",
                                 stamp=h.rc.ns_to_stamp(activation_ns, Time)))


def _start_fine(h, context, path):
    node = h.add(FineMotionNode(context=context, parameter_overrides=[
        Parameter("tables_file", value=str(path))]))
    h.spin_for(0.3)                               # the latched history arrives
    return node


def _first_state(h, node, stamp_ns=5_010_000_000, q=0.6):
    h.send_state(stamp_ns, [JOINT], [q], [0.0])
    assert h.spin_until(lambda: node.received["state"] >= 1)
    h.spin_for(0.05)


def test_controller_in_charge_keeps_a_restarted_fine_motion_passive(controller_side,
                                                                    ros_context,
                                                                    default_tables):
    h = controller_side
    _, path, _ = default_tables
    _handoff(h, 1_000_000_000, 0.9)               # an old handoff to the previous fine motion
    _status(h, 1_000_000_000, owner=False)
    _status(h, 5_000_000_000, owner=True)         # … since then cell_controller took over
    node = _start_fine(h, ros_context, path)
    _first_state(h, node)
    assert not node.active and h.commands == []   # nobody but cell_controller commands
    assert node.target is None                    # the old handoff was not taken up


def test_a_latched_release_is_answered_at_once(controller_side, ros_context, default_tables):
    h = controller_side
    _, path, _ = default_tables
    _status(h, 4_000_000_000, owner=False)
    _release(h, 4_500_000_000)                     # cell_controller waits for the handoff
    node = _start_fine(h, ros_context, path)
    _first_state(h, node)
    assert not node.active and h.commands == []
    assert h.spin_until(lambda: any(m.header.frame_id == "cell_controller" for m in h.handoffs))


def test_nobody_in_charge_the_restarted_fine_motion_holds(controller_side, ros_context,
                                                          default_tables):
    h = controller_side
    _, path, _ = default_tables
    _release(h, 1_000_000_000)
    _status(h, 2_000_000_000, owner=True)
    _handoff(h, 3_000_000_000, 0.9)                # the arm was handed over …
    _status(h, 3_000_000_000, owner=False)         # … and fine motion then died
    node = _start_fine(h, ros_context, path)
    _first_state(h, node, q=0.8)
    assert node.active and h.spin_until(lambda: len(h.commands) == 1)
    assert node.target == (0.8, 0.0)               # holds where the arm is, safely


def test_a_live_release_before_the_first_state_decides(controller_side, ros_context,
                                                       default_tables):
    """Seen in a multi-process run: a release that came before the first state was answered,
    and then fine motion held at the first state too — two controllers."""
    h = controller_side
    _, path, _ = default_tables
    node = _start_fine(h, ros_context, path)
    _release(h, 500_000_000)
    assert h.spin_until(lambda: node.received["release"] == 1)
    _first_state(h, node)
    assert not node.active and h.commands == []


def test_a_controller_claiming_the_plant_makes_fine_motion_give_way(controller_side,
                                                                    ros_context,
                                                                    default_tables):
    h = controller_side
    _, path, _ = default_tables
    node = _start_fine(h, ros_context, path)
    _first_state(h, node, stamp_ns=10_000_000)
    assert node.active
    _status(h, 20_000_000, owner=True)             # cell_controller commands state 20 ms
    h.spin_for(0.1)
    h.send_state(20_000_000, [JOINT], [0.6], [0.0])
    assert h.spin_until(lambda: not node.active)
    assert h.spin_until(lambda: any(s.get("event") == "yielded" for s in h.fine))
    assert len(h.commands) == 1                    # it did not command the claimed state


def _holding_five_states(h, ros_context, default_tables):
    """Fine motion started and holding, commanded once for each of five states stamped
    5.01–5.05 s."""
    _, path, _ = default_tables
    node = _start_fine(h, ros_context, path)
    for k in range(1, 6):
        h.send_state(5_000_000_000 + k * 10_000_000, [JOINT], [0.6], [0.0])
        assert h.spin_until(lambda: len(h.commands) == k)
    return node


def test_a_restarted_state_clock_is_followed(controller_side, ros_context, default_tables):
    """A plant restarted from t = 0 while fine motion holds: its states were all dropped as
    out of order, so nobody commanded the arm. Ten older states in a row (as cell_controller's
    supervisor counts them) mean the clock restarted: fine motion follows it."""
    from cell_controller.core.supervisor import CLOCK_RESTART_STATES

    h = controller_side
    node = _holding_five_states(h, ros_context, default_tables)
    for k in range(CLOCK_RESTART_STATES):
        h.send_state(k * 10_000_000, [JOINT], [0.6], [0.0])
        assert h.spin_until(lambda: node.received["state"] == 6 + k)
        h.spin_for(0.02)
        assert len(h.commands) == (5 if k < CLOCK_RESTART_STATES - 1 else 6)
    assert any(s.get("event") == "clock_restarted" for s in h.fine) or h.spin_until(
        lambda: any(s.get("event") == "clock_restarted" for s in h.fine))
    h.send_state(CLOCK_RESTART_STATES * 10_000_000, [JOINT], [0.6], [0.0])
    assert h.spin_until(lambda: len(h.commands) == 7) and node.active


def test_bad_old_states_do_not_restart_the_clock(controller_side, ros_context,
                                                default_tables):
    """Seen in the PUMA soak: ten fuzzed states stamped in the past restarted fine motion's
    clock, and the zero efforts answering the stale ones that followed each took a lockstep
    plant step: the hold went unstable. Unreadable or implausible old states are dropped and
    do not count; the held arm gets one command per real state."""
    from cell_controller.core.supervisor import CLOCK_RESTART_STATES

    h = controller_side
    node = _holding_five_states(h, ros_context, default_tables)
    for k in range(3 * CLOCK_RESTART_STATES):
        bad = ([JOINT], [1e308], [0.0]) if k % 2 else (["not_a_joint"], [0.6], [0.0])
        h.send_state(4_000_000_000 + k * 10_000_000, *bad)
        assert h.spin_until(lambda: node.received["state"] == 6 + k)
    h.spin_for(0.05)
    assert len(h.commands) == 5
    assert not any(s.get("event") == "clock_restarted" for s in h.fine)
    h.send_state(5_060_000_000, [JOINT], [0.6], [0.0])             # the next real state
    assert h.spin_until(lambda: len(h.commands) == 6) and node.active


def test_a_status_sent_before_the_handoff_does_not_take_control_back(controller_side,
                                                                     ros_context,
                                                                     default_tables):
    """Seen in the soak: cell_controller's status for the state at which it handed over
    (owner still true) arrived after the handoff, and fine motion gave way: nobody commanded."""
    h = controller_side
    _, path, _ = default_tables
    node = _start_fine(h, ros_context, path)
    _release(h, 0)                                   # cell_controller in charge …
    assert h.spin_until(lambda: node.received["release"] == 1)
    _first_state(h, node, stamp_ns=10_000_000)
    assert not node.active
    _status(h, 30_000_000, owner=True)               # … its status for 30 ms, sent first,
    h.spin_for(0.05)
    _handoff(h, 20_000_000, 0.6)                     # then the handoff (last commanded 20 ms)
    assert h.spin_until(lambda: node.active)
    h.send_state(30_000_000, [JOINT], [0.6], [0.0])
    assert h.spin_until(lambda: len(h.commands) >= 1)
    h.spin_for(0.1)
    assert node.active and not any(s.get("event") == "yielded" for s in h.fine)


def _answer(h, stamp_ns):
    """The probe, as cell_controller, commands the state stamped ``stamp_ns``."""
    h.command_pub.publish(h.rc.effort_command([0.5], stamp_ns))


@pytest.fixture
def owner_side(controller_side, ros_context, default_tables):
    """Fine motion passive beside an owner (the probe) that has answered states 10–100 ms;
    takeover_timeout_s 0.3 s."""
    from std_msgs.msg import Float64MultiArray

    h = controller_side
    rc = h.rc
    h.command_pub = h.probe.create_publisher(Float64MultiArray, rc.EFFORT_COMMANDS,
                                             rc.STREAM_QOS)
    _, path, _ = default_tables
    _status(h, 0, owner=True)
    node = h.add(FineMotionNode(context=ros_context, parameter_overrides=[
        Parameter("tables_file", value=str(path)),
        Parameter("takeover_timeout_s", value=0.3)]))
    h.spin_for(0.3)
    for k in range(1, 11):
        h.send_state(k * 10_000_000, [JOINT], [0.6], [0.0])
        h.spin_for(0.03)
        _answer(h, k * 10_000_000)
        h.spin_for(0.03)
    return h, node


def _events(h, event):
    return [s for s in h.fine if s.get("event") == event]


@pytest.mark.parametrize("stream", ["advancing", "resent", "answered_with_nan"])
def test_an_owner_gone_silent_fine_motion_takes_the_arm(owner_side, stream):
    """A SIGKILLed cell_controller left nobody commanding the arm until its successor was up
    (seconds), and, for a target that is not sent again, for good. While states keep coming
    (a real-time plant's new ones, or a lockstep plant's resend) and no command answers them
    for takeover_timeout_s, fine motion takes the arm, holds where it is, and gives it back
    on a release request as after any hold. A command the plant drops (non-finite) is no
    answer."""
    import math
    import time

    h, node = owner_side
    assert not node.active and not _events(h, "took_over")       # answered: passive
    assert len(h.commands) == 10                                 # the owner's only
    silent_from = time.monotonic()
    k = 11
    while not node.active and time.monotonic() - silent_from < 3.0:
        stamp_ns = (11 if stream == "resent" else k) * 10_000_000
        h.send_state(stamp_ns, [JOINT], [0.7], [0.0])
        if stream == "answered_with_nan":
            h.command_pub.publish(h.rc.effort_command([math.nan], stamp_ns))
        h.spin_for(0.05)
        k += 1
    took_after_s = time.monotonic() - silent_from
    assert node.active and 0.3 <= took_after_s < 1.5, took_after_s
    assert h.spin_until(lambda: len(_events(h, "took_over")) == 1)

    def fine_answers():
        return [stamp for stamp, effort in zip(h.answered, h.commands)
                if math.isfinite(effort[0])][10:]
    assert h.spin_until(lambda: len(fine_answers()) >= 1)
    newest_ns = (11 if stream == "resent" else k - 1) * 10_000_000
    # The newest state it has, at once: the newest sent, or (a loaded machine: the state
    # before it was still queued when the probe sent it, CI 2026-12-24) the one before, and
    # the newest then too. Never an older state of the silence.
    assert fine_answers()[0] >= newest_ns - 10_000_000, (fine_answers(), newest_ns)
    assert h.spin_until(lambda: newest_ns in fine_answers()), (fine_answers(), newest_ns)
    assert node.target == (0.7, 0.0)                     # held where the arm is
    _release(h, newest_ns)                               # a successor asks for it back
    assert h.spin_until(lambda: any(m.header.frame_id == "cell_controller"
                                    for m in h.handoffs))
    assert not node.active


def test_answered_states_and_a_plant_never_commanded_keep_fine_motion_passive(
        owner_side, ros_context, default_tables):
    """No takeover while every state is answered, however long the run, nor for a plant that
    no controller has commanded yet (fine motion started with hold_on_start false)."""
    h, node = owner_side
    for k in range(11, 41):                                      # 1.2 s, 4 × the time-out
        h.send_state(k * 10_000_000, [JOINT], [0.6], [0.0])
        h.spin_for(0.02)
        _answer(h, k * 10_000_000)
        h.spin_for(0.02)
    assert not node.active and not _events(h, "took_over")
    h.remove(node)
    _, path, _ = default_tables
    idle = h.add(FineMotionNode(context=ros_context, parameter_overrides=[
        Parameter("tables_file", value=str(path)), Parameter("hold_on_start", value=False),
        Parameter("takeover_timeout_s", value=0.3)]))
    h.spin_for(0.3)
    for k in range(41, 61):                                      # 1 s of unanswered states
        h.send_state(k * 10_000_000, [JOINT], [0.6], [0.0])
        h.spin_for(0.05)
    assert not idle.active and not idle.counts["took_over"]
