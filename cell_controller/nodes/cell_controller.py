"""cell_controller: the discrete-event gross-motion controller as a ROS 2 node.

Thin adapter: messages → plain values → one :class:`cell_controller.core.supervisor.Supervisor`
call → messages. The supervisor (ROS-free) holds activation times, the Δt cadence,
pre-emption, ownership and holding on loss; :class:`CellController` takes the Δt decisions.

Targets: a one-point ``trajectory_msgs/JointTrajectory`` on ``cell_controller/joint_trajectory``
whose ``header.stamp`` is, as for joint_trajectory_controller, the time (the plant's clock) at
which it takes effect — 0 for at once; ``header.frame_id`` is echoed as ``target_id``. Both a
volatile publisher (``ros2 topic pub``) and a latched (transient local) one, such as
task_planner, are heard: two subscriptions, deduplicated.

Handoff protocol (exactly one controller commands the plant at any time): a message on
``cell_mapping/handoff`` (JointState) gives control to ``header.frame_id`` for every state
newer than ``header.stamp`` (the last state the old owner commanded), with the target in
name/position/velocity. For a new target while fine motion holds, the controller asks it to
yield on ``fine_motion/release`` (``header.stamp``: the target's activation time), again for
every newer target and every ``release_retry_s`` until fine motion answers; fine motion hands
over at the first state from then on. Every hold handed to fine motion lies in the swath.

Status: JSON on ``cell_controller/status``, one per decision and event (the closed set
:class:`~cell_controller.core.supervisor.StatusEvent`), and the latest one's fields as
``diagnostic_msgs`` key-values on ``diagnostics`` for ``ros2 topic echo`` and standard tools,
as ``diagnostic_updater`` sends them: once a second, and at once when the level changes (an
error, a warning, the return to OK).
"""

from __future__ import annotations

import collections
import json
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header, String
from trajectory_msgs.msg import JointTrajectory

from cell_controller.c_runtime.binding import controller_for_backend
from cell_controller.core.joint_io import StateError, state_from_named
from cell_controller.core.limits import StateLimits
from cell_controller.core.move_tracking import (MOVE_TRACKING_PARAMETERS,
                                               move_tracking_from_parameters)
from cell_controller.core.period_budget import PeriodBudget, freeze_heap
from cell_controller.core.supervisor import (STATUS_KEYS, Command, Handoff, ReleaseRequest, Status,
                                             Supervisor)
from cell_controller.ros import common as rc
from cell_tables.errors import CellMappingError, ConfigError, TableFileError
from cell_tables.pipeline.tablefile import open_tables

_LEVEL = {"ok": DiagnosticStatus.OK, "warn": DiagnosticStatus.WARN,
          "error": DiagnosticStatus.ERROR}
_SEEN_TARGETS = 64          # deduplication window of the two target subscriptions
_VOLATILE, _LATCHED = 0, 1


def _text(value) -> str:
    # Every key on every diagnostics message (empty where it does not apply), plain text.
    if value is None:
        return ""
    return value if isinstance(value, str) else json.dumps(value)


class CellControllerNode(Node):
    """See the module docstring; parameters are declared with descriptions in __init__."""

    def __init__(self, **kwargs):
        super().__init__(rc.CELL_CONTROLLER, **kwargs)
        tables_file = rc.declare(self, "tables_file", "", "compiled table file (.npz)",
                                 read_only=True)
        if not tables_file:
            raise TableFileError("parameter tables_file is required")
        self.tables = open_tables(tables_file)          # once, at start-up
        self.joints = rc.declare(self, "joints", list(self.tables.joint_names),
                                 "joint names, in the order of the effort command; must be "
                                 "the tables' and those of /joint_states", read_only=True)
        self.controller_period_s = rc.declare(self, "controller_period_s", 0.01,
                                              "period of /joint_states and of the commands "
                                              "(s); divides the tables' Δt",
                                              read_only=True, range_=(1e-4, 10.0))
        self.periods_per_cell_step = self.tables.check_matches(
            joint_names=self.joints, controller_period_s=self.controller_period_s)
        policy = rc.declare(self, "policy", "generalized",
                            "schedules: generalized (robust, default) or nominal (the paper's "
                            "simple cell mapping); can be set between targets")
        state_timeout_s = rc.declare(self, "state_timeout_s", 0.5,
                                     "no /joint_states for this long (wall) while in charge = "
                                     "state lost: zero effort", range_=(0.001, 60.0))
        release_retry_s = rc.declare(self, "release_retry_s", 0.5,
                                     "resend an unanswered release request to fine motion "
                                     "after this long (wall, s)", range_=(0.01, 60.0))
        on_lost = rc.declare(self, "on_lost", "hold",
                             "a lost move (unreachable, outside the swath): fine motion "
                             "holds the position back inside the swath (hold) or takes the "
                             "arm to the target (target: for a law that reaches it, such as "
                             "computed torque on an arm)")
        return_wait_s = rc.declare(self, "return_wait_s", 1.0,
                                   "a target received while fine motion has the arm where no "
                                   "move to it can start (outside the swath, or in a cell "
                                   "with no schedule to it) is deferred: it asks for control "
                                   "once the arm is where it can start, or after this long "
                                   "(plant time, s)", range_=(0.0, 60.0))
        move_deviation = rc.declare(self, "move_deviation", "cells",
                                    "a deviation from a compiled move (the measured cell not "
                                    "the anticipated one): replan through the cell schedules "
                                    "(cells) or hand fine motion the target (fine_motion; "
                                    "needs on_lost: target)", read_only=True)
        self.backend = rc.declare(self, "backend", "python",
                                  "who takes the decisions: the Python core (python) or the C "
                                  "runtime (c: export_c's tables and cmc_runtime, compiled "
                                  "with the system gcc at start-up into a cache folder, "
                                  "$XDG_CACHE_HOME/cell_mapping_control)", read_only=True)
        tracking = move_tracking_from_parameters({
            name: rc.declare(self, name, default, description, read_only=True)
            for name, default, description in MOVE_TRACKING_PARAMETERS})
        self.executor_kind = rc.declare_executor(self)
        self.supervisor = Supervisor(controller_for_backend(self.backend, self.tables,
                                                            tables_file, policy,
                                                            move_tracking=tracking),
                                     StateLimits.from_tables(self.tables),
                                     self.controller_period_s, state_timeout_s=state_timeout_s,
                                     release_retry_s=release_retry_s, on_lost=on_lost,
                                     return_wait_s=return_wait_s,
                                     move_deviation=move_deviation)
        rc.honour_parameters(self, {"policy": self._set_policy,
                                    "state_timeout_s": self._set_state_timeout,
                                    "release_retry_s": self._set_release_retry,
                                    "on_lost": self._set_on_lost,
                                    "return_wait_s": self._set_return_wait})
        self.counts = collections.Counter()       # messages handled, per input (tests, fuzz)
        self.budget = PeriodBudget(self.controller_period_s)
        self._seen_targets = collections.OrderedDict()

        # A per-period stream: a deep history (see rc.deep_history).
        self.command_pub = self.create_publisher(Float64MultiArray, rc.EFFORT_COMMANDS,
                                                 rc.deep_history(rc.STREAM_QOS))
        self.status_pub = self.create_publisher(String, rc.CONTROLLER_STATUS, rc.EVENT_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, rc.DIAGNOSTICS,
                                              rc.deep_history(rc.STREAM_QOS))
        self._diagnosed_level = None          # the level of the last diagnostics sent
        self.handoff_pub = self.create_publisher(JointState, rc.HANDOFF, rc.EVENT_QOS)
        self.release_pub = self.create_publisher(Header, rc.RELEASE_REQUEST, rc.EVENT_QOS)
        self.create_subscription(JointState, rc.JOINT_STATES, self._on_state, rc.STREAM_QOS)
        # Targets from a volatile publisher (ros2 topic pub, as joint_trajectory_controller
        # takes them) and the latched ones of a planner, also for a late-joining controller.
        # A transient-local publisher reaches both subscriptions: deduplicated in _on_target.
        # The latched one cannot match a volatile publisher; that is expected, not a warning.
        self.create_subscription(JointTrajectory, rc.TARGET,
                                 lambda msg: self._on_target(msg, _VOLATILE),
                                 rc.TARGET_VOLATILE_QOS)
        self.create_subscription(JointTrajectory, rc.TARGET,
                                 lambda msg: self._on_target(msg, _LATCHED),
                                 rc.LATCHED_READER_QOS,
                                 event_callbacks=SubscriptionEventCallbacks(
                                     incompatible_qos=self._on_incompatible_target_qos))
        # Volatile: a restarted controller must not act on fine motion's old handoffs. A
        # reply lost before the subscription matched is answered again (release retries).
        self.create_subscription(JointState, rc.HANDOFF, self._on_handoff,
                                 rc.TARGET_VOLATILE_QOS)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.05, self._on_tick, clock=steady)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        self.get_logger().info(
            f"{self.tables.grid.n_cells} cells, Δt {self.tables.dt_cell_s} s = "
            f"{self.periods_per_cell_step} × {self.controller_period_s} s, policy {policy}, "
            f"halo {self.supervisor.core.halo_cells:g} cells, joints {self.joints}, "
            f"backend {self.backend}")
        self._emit(self.supervisor.started())

    # ----------------------------------------------------------------- parameters
    def _set_policy(self, value):
        return self.supervisor.policy_change(value)

    def _set_on_lost(self, value):
        value = self.supervisor.check_on_lost(value)
        if self.supervisor.move_deviation == "fine_motion" and value != "target":
            raise ConfigError(f"on_lost: expected 'target' with move_deviation 'fine_motion' "
                              f"(fine motion is handed the target at a deviation) instead of "
                              f"{value!r}")
        return lambda: setattr(self.supervisor, "on_lost", value)

    def _set_return_wait(self, value):
        return lambda: setattr(self.supervisor, "return_wait_s", float(value))

    def _set_state_timeout(self, value):
        return lambda: setattr(self.supervisor, "state_timeout_s", float(value))

    def _set_release_retry(self, value):
        return lambda: setattr(self.supervisor, "release_retry_s", float(value))

    @property
    def gate(self):
        return self.supervisor.gate

    # ----------------------------------------------------------------- outputs
    def _emit(self, actions):
        for action in actions:
            if type(action) is Command:
                self.command_pub.publish(rc.effort_command(action.effort, action.stamp_ns))
            elif type(action) is Status:
                self._publish_status(action.payload)
            elif type(action) is Handoff:
                n = len(self.joints)
                msg = JointState(name=list(self.joints), position=list(action.target[:n]),
                                 velocity=list(action.target[n:]))
                msg.header.stamp = rc.ns_to_stamp(action.after_ns, Time)
                msg.header.frame_id = rc.FINE_MOTION
                self.handoff_pub.publish(msg)
            elif type(action) is ReleaseRequest:
                self.release_pub.publish(Header(frame_id=rc.CELL_CONTROLLER, stamp=rc.ns_to_stamp(
                    action.activation_ns, Time)))

    def _publish_status(self, payload):
        self.status_pub.publish(rc.json_message(payload))
        level = payload["level"]
        # Not at the controller's rate: an array of some thirty key-values per decision cost
        # about 15 % of the PUMA lockstep's CPU (2026-12-24), and /diagnostics is read at 1 Hz.
        if level != self._diagnosed_level:
            self._publish_diagnostics(payload)
        # One call site per severity: rclpy refuses a severity change at one call site.
        if level == "error":
            self.get_logger().error(payload["message"], throttle_duration_sec=1.0)
        elif level == "warn":
            self.get_logger().warning(payload["message"], throttle_duration_sec=1.0)

    def _publish_diagnostics(self, payload=None):
        s = payload if payload is not None else self.supervisor.last_status
        if not s:
            return
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [DiagnosticStatus(
            level=_LEVEL[s["level"]], name=self.get_fully_qualified_name().lstrip("/"),
            message=f"{s['phase']}/{s['event']}: {s['message']}",
            hardware_id="cell_mapping_control",
            values=[KeyValue(key=k, value=_text(s.get(k))) for k in STATUS_KEYS]),
            rc.period_diagnostics(self, self.budget)]
        self.diag_pub.publish(msg)
        self._diagnosed_level = s["level"]

    # ----------------------------------------------------------------- callbacks
    def _guarded(self, call, *args):
        """The callback boundary: a domain error ends in a safe state and a status."""
        try:
            actions = call(*args)
        except CellMappingError as exc:
            self.counts["faults"] += 1
            actions = self.supervisor.fault(f"{type(exc).__name__}: {exc}", time.monotonic())
        self._emit(actions)

    def _on_state(self, msg: JointState):
        started = time.perf_counter()
        self.counts["states"] += 1
        stamp_ns = rc.stamp_to_ns(msg.header.stamp)
        try:
            state, error = state_from_named(msg.name, msg.position, msg.velocity,
                                            self.joints), None
        except StateError as exc:
            state, error = None, str(exc)
        self._guarded(self.supervisor.on_state, stamp_ns, state, time.monotonic(), error)
        rc.record_period(self, self.budget, time.perf_counter() - started)

    def _on_target(self, msg: JointTrajectory, source: int):
        stamp_ns = rc.stamp_to_ns(msg.header.stamp)
        # A transient-local publisher reaches both subscriptions: the second copy of a
        # message is the twin of one the other subscription has already passed on.
        key = (msg.header.frame_id, stamp_ns, tuple(msg.joint_names),
               tuple((tuple(p.positions), tuple(p.velocities)) for p in msg.points))
        counts = self._seen_targets.setdefault(key, [0, 0])
        self._seen_targets.move_to_end(key)
        if len(self._seen_targets) > _SEEN_TARGETS:
            self._seen_targets.popitem(last=False)
        counts[source] += 1
        if counts[source] <= counts[1 - source]:
            return
        self.counts["targets"] += 1
        target_id = msg.header.frame_id or str(stamp_ns)
        try:
            if not msg.points:
                raise StateError("trajectory has no points")
            point = msg.points[-1]   # the goal: a one-point trajectory, or its last point
            target, error = state_from_named(msg.joint_names, point.positions,
                                             point.velocities, self.joints), None
        except StateError as exc:
            target, error = None, str(exc)
        self._guarded(self.supervisor.on_target, stamp_ns, target, target_id, time.monotonic(),
                      error)
        freeze_heap()          # the target's schedule rows, built just now (period_budget)

    def _on_incompatible_target_qos(self, _info):
        self.get_logger().debug("a volatile target publisher: heard on the volatile "
                                "subscription")

    def _on_handoff(self, msg: JointState):
        self.counts["handoffs"] += 1
        if msg.header.frame_id != rc.CELL_CONTROLLER:
            return
        self._guarded(self.supervisor.on_handoff, rc.stamp_to_ns(msg.header.stamp),
                      time.monotonic())

    def _on_tick(self):
        self._guarded(self.supervisor.tick, time.monotonic())

    def on_shutdown(self):
        """Before the node goes: fine motion holds a safe position, statuses end."""
        from rclpy.duration import Duration
        self._emit(self.supervisor.shutdown())
        # Delivered before the node goes: fine motion must get its hold. At most 2 s in all
        # (loopback needs ms; a loaded machine took over 0.5 s; a dead reader never acks).
        deadline = time.monotonic() + 2.0
        for pub in (self.handoff_pub, self.status_pub):
            left_s = max(0.0, deadline - time.monotonic())
            pub.wait_for_all_acked(Duration(nanoseconds=int(left_s * 1e9)))


def main(args=None):
    return rc.run_node(CellControllerNode, args,
                       usage=rc.node_usage("cell_controller", CellControllerNode))


if __name__ == "__main__":
    raise SystemExit(main())
