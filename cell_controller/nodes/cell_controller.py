"""cell_controller: the discrete-event gross-motion controller as a ROS 2 node.

Thin adapter around :class:`cell_controller.core.controller.CellController`: JointState → state, one core
decision per Δt, bang-bang effort → ``/effort_controller/commands`` every controller period.

Targets: a one-point ``trajectory_msgs/JointTrajectory`` on ``/cell_controller/joint_trajectory``
whose ``header.stamp`` is, as for joint_trajectory_controller, the time (the plant's clock) at
which it takes effect — 0 for at once; ``header.frame_id`` is echoed as ``target_id``.

Handoff protocol (exactly one controller commands the plant at any time): a message on
``/cell_mapping/handoff`` (JointState) gives control to ``header.frame_id`` for every state
newer than ``header.stamp`` (the last state the old owner commanded), with the target in
name/position/velocity. For a new target while fine motion holds, the controller asks it to
yield on ``/fine_motion/release`` (``header.stamp``: the target's activation time); fine motion
hands over at the first state from then on. Activation times make lockstep runs with a
planner deterministic: every switch happens at a stated plant time, not when a message lands.
"""

from __future__ import annotations

import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header, String
from trajectory_msgs.msg import JointTrajectory

from cell_controller.ros import common as rc
from cell_controller.core.controller import CellController, Event, Phase, TargetStatus
from cell_controller.core.handoff import Arrival, OwnershipGate
from cell_controller.core.joint_io import StateError, state_from_named
from cell_tables.errors import TableFileError
from cell_tables.tablefile import load_tables

_LEVEL = {"ok": DiagnosticStatus.OK, "warn": DiagnosticStatus.WARN,
          "error": DiagnosticStatus.ERROR}


class CellControllerNode(Node):
    """See the module docstring; parameters are declared with descriptions in __init__."""

    def __init__(self, **kwargs):
        super().__init__(rc.CELL_CONTROLLER, **kwargs)
        tables_file = rc.declare(self, "tables_file", "", "compiled table file (.npz)",
                                 read_only=True)
        if not tables_file:
            raise TableFileError("parameter tables_file is required")
        self.tables = load_tables(tables_file)          # once, at start-up
        self.joints = rc.declare(self, "joints", list(self.tables.joint_names),
                                 "joint names, in the order of the effort command",
                                 read_only=True)
        self.controller_period_s = rc.declare(self, "controller_period_s", 0.01,
                                              "period of /joint_states and of the commands "
                                              "(s); divides the tables' Δt",
                                              read_only=True, range_=(1e-4, 10.0))
        self.periods_per_cell_step = self.tables.check_matches(
            joint_names=self.joints, controller_period_s=self.controller_period_s)
        policy = rc.declare(self, "policy", "generalized",
                            "schedules: generalized (robust, default) or nominal (the paper's "
                            "simple cell mapping)", read_only=True)
        self.state_timeout_s = rc.declare(self, "state_timeout_s", 0.5,
                                          "no /joint_states for this long (wall) = state lost",
                                          range_=(0.001, 60.0))
        self.core = CellController(self.tables, policy)
        self.dt_cell_ns = int(round(self.tables.dt_cell_s * 1e9))
        self.period_ns = int(round(self.controller_period_s * 1e9))
        self._zero = [0.0] * len(self.joints)

        self.gate = OwnershipGate(owner=False)   # fine motion holds at start
        self.awaiting_release = False
        self.pending = None                      # (activation_ns, target state, target id)
        self.last_decision_ns = None
        self.effort = self._zero
        self.target_id = ""
        self.target_started_ns = None
        self.state_lost = False
        self._last_state_wall = time.monotonic()
        self.status = {}

        self.command_pub = self.create_publisher(Float64MultiArray, rc.EFFORT_COMMANDS,
                                                 rc.STREAM_QOS)
        self.status_pub = self.create_publisher(String, rc.CONTROLLER_STATUS, rc.EVENT_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, rc.DIAGNOSTICS, rc.STREAM_QOS)
        self.handoff_pub = self.create_publisher(JointState, rc.HANDOFF, rc.EVENT_QOS)
        self.release_pub = self.create_publisher(Header, rc.RELEASE_REQUEST, rc.EVENT_QOS)
        self.create_subscription(JointState, rc.JOINT_STATES, self._on_state, rc.STREAM_QOS)
        self.create_subscription(JointTrajectory, rc.TARGET, self._on_target, rc.LATCHED_QOS)
        self.create_subscription(JointState, rc.HANDOFF, self._on_handoff, rc.EVENT_QOS)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.05, self._watchdog, clock=steady)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        self.get_logger().info(
            f"{self.tables.grid.n_cells} cells, Δt {self.tables.dt_cell_s} s = "
            f"{self.periods_per_cell_step} × {self.controller_period_s} s, policy {policy}")
        self._report("idle", Event.NONE.value, "ok", "waiting for a target")

    # ----------------------------------------------------------------- status
    def _report(self, phase, event, level, message, decision=None, stamp_ns=None,
                target_id=None):
        # Fields about the active target only when the status is about it (not about a
        # target just received or rejected).
        active = target_id in (None, self.target_id)
        status = {"stamp_ns": self.gate.last_stamp_ns if stamp_ns is None else stamp_ns,
                  "phase": phase, "event": event, "level": level, "message": message,
                  "target_id": self.target_id if target_id is None else target_id,
                  "owner": self.gate.owner,
                  "target": list(self.core.target_state or ()) if active else [],
                  "target_cell": self.core.target_cell if active else 0,
                  "replans": self.core.replans if active else 0,
                  "target_started_ns": self.target_started_ns if active else None}
        if decision is not None:
            status.update(current_cell=decision.current_cell,
                          anticipated_cell=decision.anticipated_cell,
                          steps_to_go=decision.steps_to_go, input_index=decision.input_index,
                          effort=list(self.effort))
            if decision.nominal_cells:
                status["nominal_cells"] = list(decision.nominal_cells)
        changed = (status["phase"], status["event"]) != (self.status.get("phase"),
                                                         self.status.get("event"))
        self.status = status
        self.status_pub.publish(rc.json_message(status))
        if changed or level != "ok":
            self._publish_diagnostics()
        if level != "ok":
            log = self.get_logger().warning if level == "warn" else self.get_logger().error
            log(message, throttle_duration_sec=1.0)

    def _publish_diagnostics(self):
        s = self.status
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [DiagnosticStatus(
            level=_LEVEL[s.get("level", "ok")], name="cell_controller",
            message=f"{s.get('phase')}: {s.get('message')}", hardware_id="cell_mapping_control",
            values=[KeyValue(key=k, value=str(v)) for k, v in s.items()])]
        self.diag_pub.publish(msg)

    # ----------------------------------------------------------------- commands
    def _command(self, effort, stamp_ns):
        self.effort = list(effort)
        self.command_pub.publish(Float64MultiArray(data=self.effort))
        self.gate.commanded(stamp_ns)

    def _hand_to_fine_motion(self, stamp_ns, target_state):
        msg = JointState(name=list(self.joints),
                         position=list(target_state[:len(self.joints)]),
                         velocity=list(target_state[len(self.joints):]))
        msg.header.stamp = rc.ns_to_stamp(self.gate.give_up(), Time)
        msg.header.frame_id = rc.FINE_MOTION
        self.handoff_pub.publish(msg)

    # ----------------------------------------------------------------- callbacks
    def _on_target(self, msg: JointTrajectory):
        target_id = msg.header.frame_id or str(rc.stamp_to_ns(msg.header.stamp))
        try:
            if not msg.points:
                raise StateError("trajectory has no points")
            point = msg.points[-1]   # the goal: a one-point trajectory, or its last point
            target = state_from_named(msg.joint_names, point.positions, point.velocities,
                                      self.joints)
        except StateError as exc:
            self._report("rejected", "rejected", "error", f"target {target_id}: {exc}",
                         target_id=target_id)
            return
        result = self.core.check_target(target)
        if result is not TargetStatus.ACCEPTED:
            # The previous target, if any, stays in force; nothing is handed over.
            self._report("rejected", result.value, "error",
                         f"target {target_id} {list(target)} rejected: {result.value}",
                         target_id=target_id)
            return
        activation_ns = rc.stamp_to_ns(msg.header.stamp)
        self.pending = (activation_ns, target, target_id)
        self._report(self.status.get("phase", "idle"), "target_received", "ok",
                     f"target {target_id} {list(target)} takes effect at "
                     f"{activation_ns * 1e-9:.3f} s", target_id=target_id)
        if not self.gate.owner and not self.awaiting_release:
            self.awaiting_release = True
            self.release_pub.publish(Header(frame_id=rc.CELL_CONTROLLER,
                                            stamp=rc.ns_to_stamp(activation_ns, Time)))
        # As owner, the target takes effect at the first state from activation_ns (_control).

    def _activate_pending(self):
        activation_ns, target, target_id = self.pending
        self.pending = None
        moving = self.core.phase is Phase.MOVING
        self.core.set_target(target)
        self.target_id = target_id
        self.target_started_ns = None
        self.last_decision_ns = None
        if moving:
            self._report("moving", "preempted", "ok", f"new target {target_id}: replanning")

    def _on_handoff(self, msg: JointState):
        if msg.header.frame_id != rc.CELL_CONTROLLER or not self.awaiting_release:
            return
        self.awaiting_release = False
        latest = self.gate.take(rc.stamp_to_ns(msg.header.stamp))
        if latest is not None:
            self._control(*latest)

    def _on_state(self, msg: JointState):
        stamp_ns = rc.stamp_to_ns(msg.header.stamp)
        self._last_state_wall = time.monotonic()
        try:
            payload = state_from_named(msg.name, msg.position, msg.velocity, self.joints)
        except StateError as exc:
            payload = exc
        arrival = self.gate.arrive(stamp_ns, payload)
        if arrival is Arrival.OUT_OF_ORDER:
            self._report(self.status.get("phase", "idle"), "out_of_order", "warn",
                         f"state stamp {stamp_ns} ns older than {self.gate.last_stamp_ns} ns: "
                         f"dropped")
            return
        if arrival is Arrival.RESEND:
            if self.gate.owns(stamp_ns):
                self._command(self.effort, stamp_ns)   # the plant did not get it: again
            return
        if self.state_lost:
            self.state_lost = False
            self.last_decision_ns = None      # replan from wherever it is now
            self._report(self.status.get("phase", "idle"), "state_restored", "ok",
                         "joint states are back")
        if self.gate.owns(stamp_ns):
            self._control(stamp_ns, payload)

    def _control(self, stamp_ns, state):
        if self.pending is not None and stamp_ns >= self.pending[0]:
            self._activate_pending()
        if isinstance(state, StateError):
            self._command(self._zero, stamp_ns)   # the state is unusable: no drive
            self.last_decision_ns = None          # decide afresh at the next good state
            self._report("fault", "bad_state", "error", f"joint state rejected: {state}")
            return
        if self.core.phase is not Phase.MOVING:
            # In charge, but no target in effect yet (it waits for its activation time).
            self._command(self._zero, stamp_ns)
            return
        due = (self.last_decision_ns is None
               or stamp_ns - self.last_decision_ns >= self.dt_cell_ns - self.period_ns // 2)
        if not due:
            self._command(self.effort, stamp_ns)      # hold the input for the rest of Δt
            return
        self.last_decision_ns = stamp_ns
        if self.target_started_ns is None:
            self.target_started_ns = stamp_ns
        decision = self.core.decide(state)
        if decision.input_index is None and self.pending is not None:
            # Done with this target while the next one waits: take it up now rather than
            # hand over and back (which could cross the release request in flight).
            self._activate_pending()
            self._control(stamp_ns, state)
            return
        if decision.event is Event.ARRIVED:
            self._hand_to_fine_motion(stamp_ns, self.core.target_state)
            self._report(Phase.ARRIVED.value, Event.ARRIVED.value, "ok",
                         f"in target cell {decision.current_cell}: handed to fine motion",
                         decision, stamp_ns)
            return
        if decision.input_index is None:
            # Unreachable or outside the swath: fine motion holds the current position.
            n = len(self.joints)
            hold = tuple(state[:n]) + (0.0,) * n
            self._hand_to_fine_motion(stamp_ns, hold)
            self._report(decision.phase.value, Event.LOST.value, "error",
                         f"{decision.phase.value} from cell {decision.current_cell}: holding",
                         decision, stamp_ns)
            return
        self._command(self.core.effort_of(decision.input_index), stamp_ns)
        self._report(Phase.MOVING.value, decision.event.value, "ok",
                     f"cell {decision.current_cell} → {decision.anticipated_cell}, "
                     f"{decision.steps_to_go} Δt to go", decision, stamp_ns)

    def _watchdog(self):
        if self.state_lost or not self.gate.owner:
            return
        if time.monotonic() - self._last_state_wall > self.state_timeout_s:
            self.state_lost = True
            self._command(self._zero, self.gate.last_commanded_ns)
            self._report("fault", "state_lost", "error",
                         f"no /joint_states for {self.state_timeout_s} s: zero effort")


def main(args=None):
    return rc.run_node(CellControllerNode, args, usage=rc.node_usage('cell_controller', CellControllerNode))


if __name__ == "__main__":
    raise SystemExit(main())
