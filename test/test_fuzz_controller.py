"""Fuzzing cell_controller through real rclpy (hypothesis, seeded).

A few hundred messages per topic — joint states (NaN, inf, huge, wrong lengths and names, odd
stamps), targets (the same, plus outside the swath and stamped in the future), handoff and
release messages — go into one in-process cell_controller per example, driven by an executor
(every wait a predicate on the node's message counters, no sleeps). Invariants: the node never
exits and catches no domain error it should not meet; every effort it publishes is finite and
within the limits; every hold it hands to fine motion is finite and inside the swath.
"""

import math

import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st
from rclpy.parameter import Parameter

from cell_controller.core.limits import StateLimits
from cell_controller.nodes.cell_controller import CellControllerNode

pytestmark = [pytest.mark.ros, pytest.mark.slow]

EXAMPLES = 45
MESSAGES = (25, 45)            # per example: about 1400 in all, a few hundred per topic

_values = st.one_of(
    st.floats(-1.5, 1.5),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e20, -1e20, 1e308, -1e308, 3.0]))
_names = st.one_of(st.just(["pendulum_joint"]),
                   st.lists(st.sampled_from(["pendulum_joint", "elbow", ""]), max_size=3))
_lists = st.lists(_values, max_size=3)
_next = st.tuples(st.just("next"), st.integers(1, 3))
_stamp = st.one_of(
    _next, _next, _next, _next, _next, _next,             # the usual: a newer state
    st.tuples(st.just("same"), st.just(0)),
    st.tuples(st.just("older"), st.integers(1, 5)),
    st.tuples(st.just("absolute"), st.integers(0, 3)))
_state = st.tuples(st.just("state"), _stamp, st.one_of(
    st.tuples(st.just(["pendulum_joint"]), st.lists(st.floats(-1.5, 1.5), min_size=1,
                                                    max_size=1),
              st.lists(st.floats(-8.0, 8.0), min_size=1, max_size=1)),
    st.tuples(_names, _lists, _lists)))
_target = st.tuples(st.just("target"), st.sampled_from([0, 0, 1, 3, 2 ** 31 - 1]), st.one_of(
    st.tuples(st.just(["pendulum_joint"]),          # targets the tables have schedules for
              st.lists(st.sampled_from([-1.2, -0.9, -0.6, -0.3, 0.3, 0.6, 0.9, 1.2]),
                       min_size=1, max_size=1), st.just([]),
              st.sampled_from(["", "a", "b"]), st.booleans()),
    st.tuples(_names, _lists, _lists, st.sampled_from(["", "a", "b"]), st.booleans())))
_handoff = st.tuples(st.just("handoff"), _stamp, st.sampled_from(
    ["cell_controller", "cell_controller", "fine_motion", "", "other"]))
_release = st.tuples(st.just("release"), st.integers(0, 2 ** 31 - 1), st.sampled_from(
    ["cell_controller", "fine_motion", ""]))
_far = st.tuples(st.just("absolute"), st.integers(4, 2 ** 31 - 1))
_far_state = st.tuples(st.just("state"), _far, st.tuples(_names, _lists, _lists))
_messages = st.lists(st.one_of(_state, _state, _state, _state, _target, _target, _handoff,
                               _handoff, _release, _release, _far_state),
                     min_size=MESSAGES[0], max_size=MESSAGES[1])


def test_fuzzed_messages_never_kill_the_controller_or_break_the_invariants(
        harness, ros_context, default_tables):
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    rc = harness.rc
    tables, path, _ = default_tables
    limits = StateLimits.from_tables(tables)
    limit = tables.model.effort_limits[0]
    handoff_pub = harness.probe.create_publisher(JointState, rc.HANDOFF, rc.EVENT_QOS)
    release_pub = harness.probe.create_publisher(Header, rc.RELEASE_REQUEST, rc.EVENT_QOS)
    volatile_target_pub = harness.probe.create_publisher(JointTrajectory, rc.TARGET,
                                                         rc.TARGET_VOLATILE_QOS)
    totals = {"state": 0, "target": 0, "handoff": 0, "release": 0}
    published = {"commands": 0, "holds": 0}

    @seed(20261214)
    @settings(max_examples=EXAMPLES, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(_messages)
    def run(messages):
        harness.commands.clear()
        harness.handoffs.clear()
        node = harness.add(CellControllerNode(context=ros_context, parameter_overrides=[
            Parameter("tables_file", value=str(path)),
            Parameter("release_retry_s", value=0.05)]))
        try:
            assert harness.spin_until(lambda: volatile_target_pub.get_subscription_count() >= 1
                                      and harness.state_pub.get_subscription_count() >= 1)
            stamp_ns = 1_000_000_000
            for kind, when, body in messages:
                totals[kind] += 1
                if kind in ("state", "handoff"):
                    how, k = when
                    stamp_ns = {"next": stamp_ns + k * 10_000_000, "same": stamp_ns,
                                "older": stamp_ns - k * 10_000_000,
                                "absolute": k * 1_000_000_000}[how]
                if kind == "state":
                    names, q, qd = body
                    before = node.counts["states"]
                    harness.send_state(stamp_ns, names, q, qd)
                    assert harness.spin_until(lambda: node.counts["states"] > before)
                elif kind == "target":
                    names, q, qd, target_id, latched = body
                    before = node.counts["targets"]
                    msg = JointTrajectory(joint_names=names, points=[JointTrajectoryPoint(
                        positions=q, velocities=qd)])
                    msg.header.frame_id = f"{target_id}{totals['target']}"
                    msg.header.stamp = rc.ns_to_stamp(when * 1_000_000_000, Time)
                    (harness.target_pub if latched else volatile_target_pub).publish(msg)
                    assert harness.spin_until(lambda: node.counts["targets"] > before)
                elif kind == "handoff":
                    before = node.counts["handoffs"]
                    msg = JointState(name=["fuzz"])      # tagged: the probe hears it too
                    msg.header.frame_id = body
                    msg.header.stamp = rc.ns_to_stamp(stamp_ns - 10_000_000, Time)
                    handoff_pub.publish(msg)
                    assert harness.spin_until(lambda: node.counts["handoffs"] > before)
                else:
                    release_pub.publish(Header(frame_id=body, stamp=rc.ns_to_stamp(
                        when * 1_000_000_000, Time)))
                    harness.executor.spin_once(timeout_sec=0.0)
            node.on_shutdown()                 # a stop mid-run hands over a hold, too
            harness.spin_for(0.05)
            assert node.counts["faults"] == 0
            for effort in harness.commands:
                assert len(effort) == 1 and math.isfinite(effort[0])
                assert abs(effort[0]) <= limit
            published["commands"] += len(harness.commands)
            for handoff in harness.handoffs:
                if handoff.header.frame_id != "fine_motion" or list(handoff.name) == ["fuzz"]:
                    continue
                published["holds"] += 1
                assert all(math.isfinite(x) for x in list(handoff.position)
                           + list(handoff.velocity))
                assert limits.position_lo[0] <= handoff.position[0] <= limits.position_hi[0]
        finally:
            harness.statuses.clear()
            harness.remove(node)

    run()
    # A few hundred messages per topic went in.
    assert min(totals.values()) >= 120, totals
    # ... and the controller was in charge often enough to command and to hand over.
    assert published["commands"] >= 50 and published["holds"] >= 5, published
    print(totals, published)
