"""Property-based fuzzing of fine_motion through real rclpy (seeded hypothesis): states,
handoffs and release requests, valid and hostile, interleaved. Invariants: the node never
raises, every effort it publishes is finite and within the limits, and it never holds a
target outside the swath."""

import math

import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st
from rclpy.parameter import Parameter

from cell_controller.nodes.fine_motion import FineMotionNode

pytestmark = pytest.mark.ros
JOINT = "pendulum_joint"
LIMIT = 15.0

_values = st.one_of(st.floats(-2.0, 2.0), st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from([1e308, -1e308, 1e20, math.nan, math.inf, -math.inf, 0.0]))
_names = st.one_of(st.just([JOINT]), st.sampled_from([[], ["elbow"], [JOINT, JOINT],
                                                      [JOINT, "elbow"]]))
_stamps = st.one_of(st.integers(0, 10**10), st.sampled_from([0, 2**31 - 1, 2**63 - 1]))
_message = st.one_of(
    st.tuples(st.just("state"), _names, st.lists(_values, max_size=3),
              st.lists(_values, max_size=3)),
    st.tuples(st.just("handoff"), st.sampled_from(["fine_motion", "cell_controller", ""]),
              _stamps, st.lists(_values, max_size=2), st.lists(_values, max_size=2)),
    st.tuples(st.just("release"), _stamps))


@pytest.fixture
def fuzz_rig(harness, ros_context, default_tables):
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header

    _, path, _ = default_tables
    node = harness.add(FineMotionNode(context=ros_context, parameter_overrides=[
        Parameter("tables_file", value=str(path))]))
    rc = harness.rc
    pubs = {"handoff": harness.probe.create_publisher(JointState, rc.HANDOFF, rc.EVENT_QOS),
            "release": harness.probe.create_publisher(Header, rc.RELEASE_REQUEST,
                                                      rc.EVENT_QOS)}
    harness.spin_for(0.1)
    return harness, node, pubs


def _send(harness, node, pubs, message, clock):
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header

    rc = harness.rc
    kind = message[0]
    before = node.received[kind]
    if kind == "state":
        _, names, q, qd = message
        clock[0] += 10_000_000                  # mostly in order, as a plant sends them
        harness.send_state(clock[0], names, q, qd)
    elif kind == "handoff":
        _, owner, stamp, q, qd = message
        msg = JointState(name=[JOINT] * len(q), position=q, velocity=qd)
        msg.header.frame_id, msg.header.stamp = owner, rc.ns_to_stamp(stamp, Time)
        pubs["handoff"].publish(msg)
    else:
        pubs["release"].publish(Header(stamp=rc.ns_to_stamp(message[1], Time)))
    assert harness.spin_until(lambda: node.received[kind] > before, 5), message


@seed(20261214)
@settings(max_examples=40, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture,
                                 HealthCheck.too_slow])
@given(messages=st.lists(_message, min_size=5, max_size=25))
def test_fuzzed_states_handoffs_and_releases_keep_effort_safe(fuzz_rig, messages):
    harness, node, pubs = fuzz_rig
    clock = [node.gate.last_stamp_ns if node.gate.last_stamp_ns > 0 else 0]
    for message in messages:
        _send(harness, node, pubs, message, clock)
        # A good state after each message: whatever came before, the answer is safe.
        _send(harness, node, pubs, ("state", [JOINT], [0.3], [0.0]), clock)
    harness.spin_for(0.02)
    for command in harness.commands:
        assert len(command) == 1 and math.isfinite(command[0]) and abs(command[0]) <= LIMIT
    if node.target is not None:
        q, qd = node.target
        assert node.limits.position_lo[0] <= q <= node.limits.position_hi[0]
        assert abs(qd) <= node.limits.velocity_abs[0]
    assert node.counts["unsafe_effort"] == 0
