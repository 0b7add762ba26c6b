"""sim_plant through real rclpy (in-process, discovery OFF): the effort it reports is the one
it applies, its parameters are honoured or read-only, and fuzzed commands (wrong sizes, NaN,
huge) never break it or its state."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st
from rclpy.parameter import Parameter

from sim_plant.plant import SimPlant

pytestmark = pytest.mark.ros
LIMIT = 15.0


def _plant(harness, context, **params):
    return harness.add(SimPlant(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()]))


def _states(harness):
    from sensor_msgs.msg import JointState

    seen = []
    harness.probe.create_subscription(JointState, harness.rc.JOINT_STATES, seen.append,
                                      harness.rc.STREAM_QOS)
    return seen


def _command_pub(harness):
    from std_msgs.msg import Float64MultiArray

    return harness.probe.create_publisher(Float64MultiArray, harness.rc.EFFORT_COMMANDS,
                                          harness.rc.STREAM_QOS)


def test_published_effort_is_the_applied_zero_after_the_command_timeout(harness,
                                                                          ros_context):
    """Issue 10.10: after the command timeout the plant applied zero but published the last
    command as the state's effort."""
    from std_msgs.msg import Float64MultiArray

    seen = _states(harness)
    plant = _plant(harness, ros_context, lockstep=False, command_timeout_s=0.05,
                   initial_position=[0.2])
    pub = _command_pub(harness)
    assert harness.spin_until(lambda: pub.get_subscription_count() >= 2)
    pub.publish(Float64MultiArray(data=[5.0]))
    assert harness.spin_until(lambda: any(m.effort[0] == 5.0 for m in seen), 5)
    assert harness.spin_until(lambda: plant.zero_effort_steps > 10, 5)
    assert plant.effort.tolist() == [5.0]                 # the last command is remembered
    assert seen[-1].effort.tolist() == [0.0]              # but zero is applied and reported
    first_five = next(i for i, m in enumerate(seen) if m.effort[0] == 5.0)
    efforts = [m.effort[0] for m in seen[first_five:]]
    assert efforts == sorted(efforts, reverse=True)       # 5 while fresh, then only 0


def test_lockstep_never_takes_a_late_answer_for_the_next_state(harness, ros_context):
    """A controller slower than ``lockstep_timeout_s`` (a starved process; the CI's soak): the
    plant sends the state again, and the controller answers both copies, the second as a
    resend (as this package's controllers do: the first answer may have been lost). Taken
    for the next state's, that second answer put every later command a period behind its
    state for good. Each state's applied effort must be the answer to the state before it."""
    from sensor_msgs.msg import JointState

    period_ns = 10_000_000
    plant = _plant(harness, ros_context, lockstep=True, wait_for_subscribers=1,
                   start_delay_s=0.0, lockstep_timeout_s=0.04, lockstep_max_retries=1000,
                   initial_position=[0.3])
    pub = _command_pub(harness)
    seen = []

    def answer_for(stamp_ns):                   # a distinct effort per state, within limits
        return float((stamp_ns // period_ns) % 7 - 3)

    def answer_late(msg):
        seen.append(msg)
        stamp_ns = harness.rc.stamp_to_ns(msg.header.stamp)
        timer = None

        def fire():
            timer.cancel()
            pub.publish(harness.rc.effort_command([answer_for(stamp_ns)], stamp_ns))
        timer = harness.probe.create_timer(0.1, fire)   # after the plant has sent it again

    harness.probe.create_subscription(JointState, harness.rc.JOINT_STATES, answer_late,
                                      harness.rc.STREAM_QOS)
    assert harness.spin_until(lambda: plant.steps >= 8, 30)
    assert plant.stale_commands >= 4            # not vacuous: states were sent again
    first_copy = {}
    for msg in seen:
        first_copy.setdefault(harness.rc.stamp_to_ns(msg.header.stamp), msg)
    stamps = sorted(first_copy)
    assert len(stamps) >= 8 and all(b - a == period_ns for a, b in zip(stamps, stamps[1:]))
    applied = [first_copy[s].effort[0] for s in stamps[1:]]
    assert applied == [answer_for(s) for s in stamps[:-1]]
    assert plant.zero_effort_steps == 0 and plant.steps == plant.commands_received


def test_parameters_are_honoured_or_refused_with_a_reason(harness, ros_context):
    plant = _plant(harness, ros_context, lockstep=True, wait_for_subscribers=5)
    for name, value, attribute in [("command_timeout_s", 0.3, "command_timeout_s"),
                                   ("lockstep_timeout_s", 0.04, "lockstep_timeout_s"),
                                   ("lockstep_max_retries", 7, "lockstep_max_retries"),
                                   ("noise_position_std_rad", 0.01, "noise_position_std"),
                                   ("noise_velocity_std_rads", 0.02, "noise_velocity_std"),
                                   ("wait_for_subscribers", 0, "wait_for_subscribers"),
                                   ("wait_for_acks", False, "wait_for_acks"),
                                   ("ack_timeout_s", 0.5, "ack_timeout_s"),
                                   ("start_delay_s", 0.0, "start_delay_s")]:
        assert plant.set_parameters([Parameter(name, value=value)])[0].successful, name
        assert getattr(plant, attribute) == value, name
    assert plant._watchdog_timer.timer_period_ns == 10_000_000   # follows the timeout
    # wait_for_subscribers is honoured: 0 subscribers needed now, so the plant starts.
    assert harness.spin_until(lambda: plant.states_published >= 1)
    assert plant.set_parameters([Parameter("noise_seed", value=3)])[0].successful
    a = plant._rng.normal()
    plant.set_parameters([Parameter("noise_seed", value=3)])
    assert plant._rng.normal() == a                        # the seed restarts the sequence
    result = plant.set_parameters([Parameter("command_timeout_s", value=-1.0)])[0]
    assert not result.successful and plant.command_timeout_s == 0.3   # range checked
    for name, value in [("model_kind", "double_integrator"), ("model.mass_kg", 2.0),
                        ("lockstep", False), ("publish_period_s", 0.02),
                        ("integration_step_s", 0.002), ("initial_position", [1.0]),
                        ("initial_velocity", [1.0]), ("initial_time_s", 5.0),
                        ("history_depth", 50)]:
        result = plant.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and "read-only" in result.reason, name


_effort = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from([1e308, -1e308, 1e6, -1e6, math.nan, math.inf]))


@seed(20261214)
@settings(max_examples=60, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(commands=st.lists(st.lists(_effort, max_size=4), min_size=3, max_size=10))
def test_fuzzed_commands_never_break_the_plant(harness, ros_context, commands):
    from std_msgs.msg import Float64MultiArray

    if not hasattr(harness, "fuzz_plant"):
        harness.fuzz_seen = _states(harness)
        harness.fuzz_plant = _plant(harness, ros_context, lockstep=True,
                                    wait_for_subscribers=0, initial_position=[0.5])
        harness.fuzz_pub = _command_pub(harness)
        assert harness.spin_until(lambda: harness.fuzz_pub.get_subscription_count() >= 2)
    plant, pub, seen = harness.fuzz_plant, harness.fuzz_pub, harness.fuzz_seen
    for data in commands:
        before = plant.commands_received + plant.commands_rejected
        pub.publish(Float64MultiArray(data=data))
        assert harness.spin_until(
            lambda: plant.commands_received + plant.commands_rejected > before, 5)
        accepted = len(data) == 1 and math.isfinite(data[0])
        assert plant.commands_received + plant.commands_rejected == before + 1
        if not accepted:
            assert plant.commands_rejected >= 1
    harness.spin_for(0.01)
    assert np.all(np.isfinite(plant.state)) and plant.non_finite_steps == 0
    for msg in seen:
        assert all(math.isfinite(x) for x in list(msg.position) + list(msg.velocity))
        assert len(msg.effort) == 1 and abs(msg.effort[0]) <= LIMIT
    assert plant.steps == plant.commands_received


def test_every_parameter_is_honoured_or_read_only(harness, ros_context):
    plant = _plant(harness, ros_context, lockstep=True, wait_for_subscribers=5)
    honoured = set(SimPlant._HONOURED) | {"noise_seed"}
    for name in plant._parameters:
        if name == "use_sim_time":                     # rclpy's own, honoured by rclpy
            continue
        assert plant.describe_parameter(name).read_only or name in honoured, name
