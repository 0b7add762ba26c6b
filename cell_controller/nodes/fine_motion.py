"""fine_motion: the terminal controller that takes over in the target cell and holds.

Active from the first state (holding where the robot is) unless ``hold_on_start`` is false;
takes control on a handoff addressed to it, yields it on a release request (answering with a
handoff to cell_controller), so that exactly one controller commands the plant. Uses the
tables' model for gravity compensation (one dynamics implementation).
"""

from __future__ import annotations

from builtin_interfaces.msg import Time
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header, String

from cell_controller.ros import common as rc
from cell_controller.core.fine_motion import FineMotionController, FineMotionGains
from cell_controller.core.handoff import Arrival, OwnershipGate
from cell_controller.core.joint_io import StateError, state_from_named
from cell_tables.errors import DimensionError, TableFileError
from cell_tables.tablefile import load_tables


class FineMotionNode(Node):
    def __init__(self, **kwargs):
        super().__init__(rc.FINE_MOTION, **kwargs)
        tables_file = rc.declare(self, "tables_file", "", "table file (for the model)",
                                 read_only=True)
        if not tables_file:
            raise TableFileError("parameter tables_file is required")
        tables = load_tables(tables_file)
        model = tables.model
        n = model.n_joints
        self.joints = rc.declare(self, "joints", list(model.joint_names),
                                 "joint names, in the order of the effort command",
                                 read_only=True)
        tables.check_matches(joint_names=self.joints)
        kp = rc.declare(self, "kp", [60.0] * n, "proportional gains (N·m/rad)")
        kd = rc.declare(self, "kd", [12.0] * n, "derivative gains (N·m·s/rad)")
        if len(kp) != n or len(kd) != n:
            raise DimensionError(f"kp/kd: expected {n} values instead of {len(kp)}/{len(kd)}")
        gains = FineMotionGains(
            kp=tuple(kp), kd=tuple(kd),
            settle_position_tol_rad=rc.declare(self, "settle_position_tol_rad", 0.03,
                                               "settled within this position error (rad)",
                                               range_=(0.0, 10.0)),
            settle_velocity_tol_rads=rc.declare(self, "settle_velocity_tol_rads", 0.05,
                                                "and this velocity error (rad/s)",
                                                range_=(0.0, 100.0)))
        self.controller = FineMotionController(model, gains)
        hold = rc.declare(self, "hold_on_start", True,
                          "hold the first measured position until a target comes")
        self.gate = OwnershipGate(owner=hold)
        self.hold_pending = hold             # the hold target is the first state seen
        self.target = None
        self.yield_at_ns = None              # hand over at the first state from then on
        self.effort = [0.0] * n
        self._zero = [0.0] * n

        self.command_pub = self.create_publisher(Float64MultiArray, rc.EFFORT_COMMANDS,
                                                 rc.STREAM_QOS)
        self.status_pub = self.create_publisher(String, rc.FINE_STATUS, rc.EVENT_QOS)
        self.handoff_pub = self.create_publisher(JointState, rc.HANDOFF, rc.EVENT_QOS)
        self.create_subscription(JointState, rc.JOINT_STATES, self._on_state, rc.STREAM_QOS)
        self.create_subscription(JointState, rc.HANDOFF, self._on_handoff, rc.EVENT_QOS)
        self.create_subscription(Header, rc.RELEASE_REQUEST, self._on_release, rc.EVENT_QOS)

    @property
    def active(self) -> bool:
        return self.gate.owner

    def _on_handoff(self, msg: JointState):
        if msg.header.frame_id != rc.FINE_MOTION:
            return
        try:
            self.target = state_from_named(msg.name, msg.position, msg.velocity, self.joints)
            self.hold_pending = False
        except StateError as exc:
            self.get_logger().error(f"handoff with a bad target ({exc}): holding position")
            self.target, self.hold_pending = None, True
        self.yield_at_ns = None
        pending = self.gate.take(rc.stamp_to_ns(msg.header.stamp))
        if pending is not None:
            self._control(*pending)

    def _on_release(self, msg: Header):
        activation_ns = rc.stamp_to_ns(msg.stamp)
        if self.gate.owner and self.gate.last_commanded_ns < activation_ns:
            self.yield_at_ns = activation_ns      # hold until the target takes effect
        else:
            self._yield()                         # inactive, or the time has passed: now

    def _yield(self):
        # Every state not commanded here from now on is the gross controller's.
        was_active = self.gate.owner
        self.yield_at_ns = None
        handoff = JointState()
        handoff.header.stamp = rc.ns_to_stamp(self.gate.give_up(), Time)
        handoff.header.frame_id = rc.CELL_CONTROLLER
        self.hold_pending = False
        self.handoff_pub.publish(handoff)
        self._publish_status(None, released=was_active)

    def _on_state(self, msg: JointState):
        stamp_ns = rc.stamp_to_ns(msg.header.stamp)
        try:
            payload = state_from_named(msg.name, msg.position, msg.velocity, self.joints)
        except StateError as exc:
            payload = exc
        arrival = self.gate.arrive(stamp_ns, payload)
        if arrival is Arrival.NEW and self.yield_at_ns is not None \
                and stamp_ns >= self.yield_at_ns and self.gate.owner:
            self._yield()
            return
        if arrival is Arrival.RESEND and self.gate.owns(stamp_ns):
            self._command(self.effort, stamp_ns)       # the plant did not get it: again
        elif arrival is Arrival.NEW and self.gate.owns(stamp_ns):
            self._control(stamp_ns, payload)

    def _command(self, effort, stamp_ns):
        self.effort = list(effort)
        self.command_pub.publish(Float64MultiArray(data=self.effort))
        self.gate.commanded(stamp_ns)

    def _control(self, stamp_ns, state):
        if isinstance(state, StateError):
            self._command(self._zero, stamp_ns)
            self.get_logger().error(f"joint state rejected ({state}): zero effort",
                                    throttle_duration_sec=1.0)
            return
        if self.hold_pending or self.target is None:
            n = len(self.joints)
            self.target = tuple(state[:n]) + (0.0,) * n
            self.hold_pending = False
        effort = self.controller.effort(state, self.target)
        self._command(effort.tolist(), stamp_ns)
        self._publish_status(state, effort=effort)

    def _publish_status(self, state, effort=None, released=False):
        status = {"stamp_ns": self.gate.last_stamp_ns, "active": self.active,
                  "target": list(self.target or ()), "released": released}
        if state is not None:
            position_error, velocity_error = self.controller.errors(state, self.target)
            status.update(position_error=position_error, velocity_error=velocity_error,
                          settled=self.controller.settled(state, self.target),
                          effort=effort.tolist())
        self.status_pub.publish(rc.json_message(status))


def main(args=None):
    return rc.run_node(FineMotionNode, args, usage=rc.node_usage('fine_motion', FineMotionNode))


if __name__ == "__main__":
    raise SystemExit(main())
