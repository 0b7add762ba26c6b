"""fine_motion through real rclpy (in-process, discovery OFF), the probe playing plant and
cell_controller: finite, limited effort on every message; implausible states and targets
refused; holds clamped into the swath; a state watchdog; parameters honoured or read-only."""

import math

import pytest
from rclpy.parameter import Parameter

from cell_controller.nodes.fine_motion import FineMotionNode

pytestmark = pytest.mark.ros
JOINT = "pendulum_joint"
LIMIT = 15.0


def _fine(harness, context, path, **params):
    node = harness.add(FineMotionNode(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in {"tables_file": str(path), **params}.items()]))
    harness.spin_for(0.1)
    return node


def _state(harness, node, stamp_ns, q, qd, names=(JOINT,)):
    """Send one state and spin until fine motion has taken it."""
    before = node.received["state"]
    harness.send_state(stamp_ns, list(names), list(q), list(qd))
    assert harness.spin_until(lambda: node.received["state"] > before, 5)
    harness.spin_for(0.01)


def _handoff(harness, node, stamp_ns, q, qd=(0.0,), owner="fine_motion"):
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState

    rc = harness.rc
    if not hasattr(harness, "handoff_pub"):
        harness.handoff_pub = harness.probe.create_publisher(JointState, rc.HANDOFF,
                                                             rc.EVENT_QOS)
    msg = JointState(name=[JOINT], position=list(q), velocity=list(qd))
    msg.header.stamp = rc.ns_to_stamp(stamp_ns, Time)
    msg.header.frame_id = owner
    before = node.received["handoff"]
    harness.handoff_pub.publish(msg)
    assert harness.spin_until(lambda: node.received["handoff"] > before, 5)
    harness.spin_for(0.01)


def _safe_hold(tables, q):
    """Where StateLimits puts a hold at ``q`` (inside the swath's position range)."""
    from cell_controller.core.limits import StateLimits
    held = StateLimits.from_tables(tables).hold_position((q,))[0]
    assert held <= StateLimits.from_tables(tables).position_hi[0] < q
    return held


def _all_safe(commands):
    return all(len(c) == 1 and math.isfinite(c[0]) and abs(c[0]) <= LIMIT for c in commands)


def test_inf_minus_inf_state_gives_zero_effort_not_nan(harness, ros_context, default_tables):
    """Issue 10.3: holding at −0.6, a state q = 1e308, q̇ = −1e308 made kp·(q*−q) = −inf
    and kd·(0−q̇) = +inf, so the published effort was NaN."""
    _, path, _ = default_tables
    node = _fine(harness, ros_context, path)
    _state(harness, node, 10_000_000, [-0.6], [0.0])
    assert harness.spin_until(lambda: len(harness.commands) == 1)
    _state(harness, node, 20_000_000, [1e308], [-1e308])
    assert harness.spin_until(lambda: len(harness.commands) == 2)
    assert harness.commands[-1] == [0.0]
    assert harness.spin_until(lambda: any(s.get("event") == "bad_state" for s in harness.fine))
    bad = [s for s in harness.fine if s.get("event") == "bad_state"][-1]
    assert bad["level"] == "error" and "implausible" in bad["message"]
    assert node.target == (-0.6, 0.0)            # the hold is untouched
    _state(harness, node, 30_000_000, [-0.5], [0.0])
    assert harness.spin_until(lambda: len(harness.commands) == 3)
    assert harness.commands[-1][0] < 0            # back to holding −0.6
    assert _all_safe(harness.commands) and node.counts["unsafe_effort"] == 0


def test_implausible_first_state_is_never_held(harness, ros_context, default_tables):
    """Issue 10.2 at fine motion: a first state at 1e20 rad must not become the hold."""
    tables, path, _ = default_tables
    node = _fine(harness, ros_context, path)
    _state(harness, node, 10_000_000, [1e20], [0.0])
    assert harness.spin_until(lambda: len(harness.commands) == 1)
    assert harness.commands[-1] == [0.0] and node.target is None
    _state(harness, node, 20_000_000, [2.0], [0.0])      # plausible, outside the swath
    assert harness.spin_until(lambda: len(harness.commands) == 2)
    assert node.target == (_safe_hold(tables, 2.0), 0.0)  # clamped into the swath
    assert _all_safe(harness.commands)


@pytest.mark.parametrize("target, expected_hold, event", [
    ([1e20], (-0.6, 0.0), "target_refused"),              # implausible: last safe hold stays
    ([2.5], ("clamped", 0.0), "target_clamped"),          # beyond the swath: clamped
])
def test_handed_targets_are_refused_or_clamped(harness, ros_context, default_tables, target,
                                               expected_hold, event):
    tables, path, _ = default_tables
    if expected_hold[0] == "clamped":
        expected_hold = (_safe_hold(tables, target[0]), 0.0)
    node = _fine(harness, ros_context, path)
    _state(harness, node, 10_000_000, [-0.6], [0.0])
    _handoff(harness, node, 10_000_000, target)
    assert node.target == expected_hold
    assert harness.spin_until(lambda: any(s.get("event") == event for s in harness.fine))
    _state(harness, node, 20_000_000, [-0.6], [0.0])
    assert harness.spin_until(lambda: len(harness.commands) == 2)
    assert _all_safe(harness.commands)


def test_stale_state_stream_gives_zero_effort_then_recovers(harness, ros_context,
                                                            default_tables):
    """Issue 10.8: states stopped while holding, and the last effort stayed in force."""
    _, path, _ = default_tables
    node = _fine(harness, ros_context, path, state_timeout_s=0.2)
    _state(harness, node, 10_000_000, [0.9], [0.0])
    _state(harness, node, 20_000_000, [0.8], [0.0])        # pulls back up: effort ≠ 0
    assert harness.spin_until(lambda: len(harness.commands) == 2)
    assert harness.commands[-1] != [0.0]
    assert harness.spin_until(lambda: any(s.get("event") == "state_lost"
                                          for s in harness.fine), 3)
    assert harness.spin_until(lambda: len(harness.commands) == 3)
    assert harness.commands[-1] == [0.0]
    harness.spin_for(0.5)
    assert len(harness.commands) == 3                       # said once, not repeated
    _state(harness, node, 30_000_000, [0.8], [0.0])
    assert harness.spin_until(lambda: any(s.get("event") == "state_restored"
                                          for s in harness.fine))
    assert harness.spin_until(lambda: len(harness.commands) == 4)
    assert harness.commands[-1] == harness.commands[1]     # holding 0.9 again


def test_parameters_are_honoured_or_refused_with_a_reason(harness, ros_context,
                                                          default_tables):
    _, path, _ = default_tables
    node = _fine(harness, ros_context, path)
    _state(harness, node, 10_000_000, [0.5], [0.0])
    _state(harness, node, 20_000_000, [0.4], [0.0])
    # Taken is not yet answered: under load the command to 0.4 can lag the state's receipt.
    assert harness.spin_until(lambda: len(harness.commands) == 2)
    before = harness.commands[-1][0]
    kp_default = node.get_parameter("kp").value[0]
    assert node.set_parameters([Parameter("kp", value=[10.0])])[0].successful
    _state(harness, node, 30_000_000, [0.4], [0.0])
    assert harness.spin_until(lambda: len(harness.commands) == 3)
    gravity = 9.81 * math.sin(0.4)
    assert before == pytest.approx(gravity + kp_default * 0.1)
    assert harness.commands[-1][0] == pytest.approx(gravity + 10.0 * 0.1)
    for name, value, reason in [("kp", [1.0, 2.0], "expected 1"), ("kd", [-1.0], "≥ 0"),
                                ("kp", [math.nan], "finite")]:
        result = node.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and reason in result.reason
    assert list(node.get_parameter("kp").value) == [10.0]
    assert node.set_parameters([Parameter("state_timeout_s", value=0.3)])[0].successful
    assert node.state_timeout_s == 0.3
    assert node.set_parameters([Parameter("settle_position_tol_rad", value=0.2)])[0].successful
    assert node.controller.gains.settle_position_tol_rad == 0.2
    for name, value in [("tables_file", "x.npz"), ("joints", ["a"]), ("hold_on_start", False)]:
        result = node.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and "read-only" in result.reason


def test_every_parameter_is_honoured_or_read_only(harness, ros_context, default_tables):
    from cell_controller.nodes.fine_motion import _GAIN_PARAMETERS

    _, path, _ = default_tables
    node = _fine(harness, ros_context, path)
    honoured = set(_GAIN_PARAMETERS) | {"state_timeout_s", "takeover_timeout_s"}
    for name in node._parameters:
        if name == "use_sim_time":
            continue
        assert node.describe_parameter(name).read_only or name in honoured, name
    assert node.set_parameters([Parameter("takeover_timeout_s", value=2.5)])[0].successful
    assert node.answers.timeout_s == 2.5
    assert not node.set_parameters([Parameter("takeover_timeout_s", value=-1.0)])[0].successful
    assert node.answers.timeout_s == 2.5
