"""fine_motion: the terminal controller that takes over in the target cell and holds.

Active from the first state (holding where the robot is) unless ``hold_on_start`` is false;
takes control on a handoff addressed to it, yields it on a release request (answering with a
handoff to cell_controller), so that exactly one controller commands the plant. Its law
(parameter ``law``, read-only, :mod:`cell_controller.core.fine_motion_laws`) runs on the tables'
model (one dynamics implementation): ``auto`` gives PD plus gravity for one joint and saturated
computed torque for an arm (the model's inverse dynamics: the joints' coupling cancelled).

Safety (every command it publishes is finite and within the model's effort limits):

- a state that is malformed, non-finite or implausible (beyond the tables' plausible box,
  :class:`cell_controller.core.limits.StateLimits`) gets zero effort and a ``bad_state``
  status; it is never held or commanded towards;
- every hold position and handed-over target is clamped into the swath's position range
  (``target_clamped`` status when that changed it); an implausible or non-finite target is
  refused (``target_refused``) and the last safe hold stays in force;
- a stale state stream (no state for ``state_timeout_s``, wall clock) while in charge gives
  zero effort and a ``state_lost`` status; the next state gives ``state_restored`` and control
  resumes;
- while not in charge, it watches the effort commands answering the states: states that no
  command has answered for ``takeover_timeout_s`` (wall clock, once some command was seen),
  while they keep coming, mean the owner is gone (cell_controller killed or hung), and
  nobody would command the arm until a successor is up, or ever for a target that is not
  sent again. It then takes the arm and holds where it is (``took_over``); a successor asks
  for it back with a release request as after any hold.

Restarted mid-task, it does not trust the latched history it is sent on start-up (handoffs
and release requests addressed to the fine motion before it): at the first state it decides
from the newest of those and of cell_controller's latched status whether cell_controller is in
charge (then it stays passive), is waiting for a release (then it yields at once) or nobody is
(then it holds, as ``hold_on_start``). While in charge, a newer cell_controller status that
claims the plant too makes it give way (``yielded``): never two controllers for long.

Status (JSON on ``fine_motion/status``): ``stamp_ns``, ``active``, ``target``, ``released``,
``event`` (``control``, ``released``, ``bad_state``, ``target_clamped``, ``target_refused``,
``state_lost``, ``state_restored``, ``yielded``, ``took_over``, ``clock_restarted``,
``fault``), ``level``, ``message``; a ``control`` status also has ``position_error``,
``velocity_error``, ``settled`` and ``effort``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time

from builtin_interfaces.msg import Time
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header, String

from cell_controller.core.fine_motion import FineMotionController
from cell_controller.core.fine_motion_laws import (LAW_CHOICES, default_gains, handover_mismatch,
                                                   make_fine_motion, make_gains, reset_law,
                                                   resolve_law, with_period)
from cell_controller.core.handoff import (CLOCK_RESTART_STATES, AnswerWatch, Arrival,
                                          OwnershipGate)
from cell_controller.core.joint_io import StateError, state_from_named
from cell_controller.core.limits import StateLimits
from cell_controller.core.period_budget import PeriodBudget
from cell_controller.ros import common as rc
from cell_tables.errors import DimensionError, TableFileError
from cell_tables.pipeline.tablefile import open_tables

#: Parameters that are honoured when set at run time (the others are read-only).
_GAIN_PARAMETERS = ("kp", "kd", "settle_position_tol_rad", "settle_velocity_tol_rads")
#: The time-optimal servo's disturbance observer (read-only, declared for that law only).
_OBSERVER_PARAMETERS = ("observer_time_constant_s", "observer_zone_rad")


class FineMotionNode(Node):
    """See the module docstring. Under the events executor (parameter ``executor``) it
    subscribes without rclpy's message info, which rclpy.experimental's EventsExecutor cannot
    deliver; then every handoff and release counts as live, which is right when all nodes
    start together (bringup)."""

    def __init__(self, **kwargs):
        super().__init__(rc.FINE_MOTION, **kwargs)
        self.executor_kind = rc.declare_executor(self)
        self._with_info = self.executor_kind != "events"
        tables_file = rc.declare(self, "tables_file", "", "table file (for the model)",
                                 read_only=True)
        if not tables_file:
            raise TableFileError("parameter tables_file is required")
        tables = open_tables(tables_file)
        self.model = tables.model
        self.dt_cell_s = tables.dt_cell_s
        n = self.model.n_joints
        self.joints = rc.declare(self, "joints", list(self.model.joint_names),
                                 "joint names, in the order of the effort command",
                                 read_only=True)
        tables.check_matches(joint_names=self.joints)
        self.limits = StateLimits.from_tables(tables)
        self._effort_limits = [float(x) for x in self.model.effort_limits]
        self.law = resolve_law(self.model, rc.declare(
            self, "law", "auto", f"fine-motion law: one of {list(LAW_CHOICES)} (auto: PD plus "
            f"gravity for one joint, computed torque for an arm)", read_only=True))
        mismatch = handover_mismatch(tables.info, self.law)
        if mismatch:
            self.get_logger().warning(mismatch)
        defaults = default_gains(self.law)
        units = ("N·m/rad", "N·m·s/rad") if self.law == "pd_gravity" else ("1/s²", "1/s")
        values = {
            # Defaults: the law's (one value, every joint).
            "kp": rc.declare(self, "kp", [float(defaults.kp[0])] * n,
                             f"proportional gains ({units[0]}), ≥ 0"),
            "kd": rc.declare(self, "kd", [float(defaults.kd[0])] * n,
                             f"derivative gains ({units[1]}), ≥ 0"),
            "settle_position_tol_rad": rc.declare(self, "settle_position_tol_rad", 0.03,
                                                  "settled within this position error (rad)",
                                                  range_=(0.0, 10.0)),
            "settle_velocity_tol_rads": rc.declare(self, "settle_velocity_tol_rads", 0.05,
                                                   "and this velocity error (rad/s)",
                                                   range_=(0.0, 100.0))}
        if any(f.name == "observer_time_constant_s" for f in dataclasses.fields(defaults)):
            values["observer_time_constant_s"] = rc.declare(
                self, "observer_time_constant_s", float(defaults.observer_time_constant_s),
                "disturbance observer's low-pass time constant (s); negative: no observer "
                "(start-up only)", range_=(-1.0, 10.0), read_only=True)
            values["observer_zone_rad"] = rc.declare(
                self, "observer_zone_rad", float(defaults.observer_zone_rad),
                "the observer's estimate is compensated on joints within this error of the "
                "target (rad; inf: all; start-up only)", read_only=True)
        self.controller = self._make_controller(values)      # raises on bad start-up values
        hold = rc.declare(self, "hold_on_start", True,
                          "hold the first measured position until a target comes (start-up "
                          "only)", read_only=True)
        self.state_timeout_s = rc.declare(self, "state_timeout_s", 0.5,
                                          "no /joint_states for this long (wall, s) while in "
                                          "charge = state lost: zero effort",
                                          range_=(0.001, 60.0))
        self.hold_on_start = hold
        self.answers = AnswerWatch(rc.declare(
            self, "takeover_timeout_s", 1.0, "while not in charge: states that no effort "
            "command answered for this long (wall, s), while they keep coming, mean the "
            "owner is gone: take the arm and hold it (0: never)", range_=(0.0, 60.0)))
        # Until the first state, hold nothing: the start-up decision needs it (see docstring).
        self.gate = OwnershipGate(owner=False)
        self.hold_pending = False
        self._started_ns = time.time_ns()    # messages published before: latched history
        self._startup_decided = False
        self._replayed = {}                  # "handoff"/"release" → (source ns, message)
        self._controller = None              # newest cell_controller status: (source ns, dict)
        self._owner_since_ns = 0             # wall ns (source) of what made this side owner
        self.target = None
        self.yield_at_ns = None              # hand over at the first state from then on
        self._zero = [0.0] * n
        self.effort = list(self._zero)
        self.state_lost = False
        self._last_state_wall = time.monotonic()
        self.counts = {"bad_state": 0, "target_refused": 0, "target_clamped": 0,
                       "state_lost": 0, "unsafe_effort": 0, "took_over": 0}
        self.received = {"state": 0, "handoff": 0, "release": 0}
        self.budget = PeriodBudget(self.dt_cell_s)
        self._period_ns = int(round(self.dt_cell_s * 1e9))
        self._law_stamp_ns = -(1 << 62)      # the last state the law commanded (none yet)

        # Both per-period streams with a deep history: see rc.deep_history.
        self.command_pub = self.create_publisher(Float64MultiArray, rc.EFFORT_COMMANDS,
                                                 rc.deep_history(rc.STREAM_QOS))
        self.status_pub = self.create_publisher(String, rc.FINE_STATUS,
                                                rc.deep_history(rc.EVENT_QOS))
        self.handoff_pub = self.create_publisher(JointState, rc.HANDOFF, rc.EVENT_QOS)
        subscribed = self._subscription_callback
        self.create_subscription(JointState, rc.JOINT_STATES, subscribed(self._on_state),
                                 rc.STREAM_QOS)
        self.create_subscription(JointState, rc.HANDOFF, subscribed(self._on_handoff),
                                 rc.EVENT_QOS)
        self.create_subscription(Header, rc.RELEASE_REQUEST, subscribed(self._on_release),
                                 rc.EVENT_QOS)
        self.create_subscription(String, rc.CONTROLLER_STATUS,
                                 subscribed(self._on_controller_status), rc.EVENT_QOS)
        # Every controller's commands, its own included: the takeover watch (AnswerWatch).
        self.create_subscription(Float64MultiArray, rc.EFFORT_COMMANDS,
                                 subscribed(self._on_command), rc.STREAM_QOS)
        watchdog = self._guarded(self._watchdog)
        self._watchdog_timer = self.create_timer(
            self._watchdog_period(), lambda: watchdog(None, None),
            clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        # Also the process's first log call, if it is: rclpy looks up every logging call's
        # caller through inspect, ~0.15 s the first time (in a callback: a missed period).
        self.get_logger().info(f"law {self.law}, joints {self.joints}, Δt {self.dt_cell_s} s, "
                               f"hold on start {self.hold_on_start}, takeover after "
                               f"{self.answers.timeout_s} s unanswered")

    # ----------------------------------------------------------------- parameters
    def _make_controller(self, values) -> FineMotionController:
        n = self.model.n_joints
        kp, kd = list(values["kp"]), list(values["kd"])
        if len(kp) != n or len(kd) != n:
            raise DimensionError(f"kp/kd: expected {n} values instead of {len(kp)}/{len(kd)}")
        if not all(math.isfinite(x) and x >= 0.0 for x in kp + kd):
            raise DimensionError(f"kp/kd: expected finite gains ≥ 0 instead of {kp}/{kd}")
        gains = make_gains(
            self.law, kp=kp, kd=kd,
            settle_position_tol_rad=float(values["settle_position_tol_rad"]),
            settle_velocity_tol_rads=float(values["settle_velocity_tol_rads"]),
            **{k: float(v) for k, v in values.items() if k in _OBSERVER_PARAMETERS})
        # The controller period is the tables' Δt (the timing contract cell_controller checks).
        return make_fine_motion(self.model, with_period(gains, self.dt_cell_s))

    def _watchdog_period(self) -> float:
        return min(0.05, self.state_timeout_s / 4)

    def _on_set_parameters(self, params) -> SetParametersResult:
        # Validated first, applied all together: a refused set changes nothing.
        values = {name: self.get_parameter(name).value for name in _GAIN_PARAMETERS}
        for name in _OBSERVER_PARAMETERS:                       # read-only: kept as they are
            if self.has_parameter(name):
                values[name] = self.get_parameter(name).value
        timeout = self.state_timeout_s
        takeover_s = self.answers.timeout_s
        for param in params:
            if param.name in _GAIN_PARAMETERS:
                values[param.name] = param.value
            elif param.name == "state_timeout_s":
                timeout = float(param.value)
            elif param.name == "takeover_timeout_s":
                takeover_s = float(param.value)
        try:
            controller = self._make_controller(values)
        except (DimensionError, TypeError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.controller = controller
        self.answers.timeout_s = takeover_s
        if timeout != self.state_timeout_s:
            self.state_timeout_s = timeout
            self._watchdog_timer.timer_period_ns = int(self._watchdog_period() * 1e9)
        return SetParametersResult(successful=True)

    # ----------------------------------------------------------------- safety
    def _guarded(self, callback):
        """Errors at the callback boundary end in zero effort and a status, never an exit.

        The callbacks take (message, message info); rclpy passes the info to a callback with
        two required arguments, so without ``message_info`` the wrapper takes one."""
        def guarded(msg, info):
            try:
                callback(msg, info)
            except Exception as exc:  # noqa: BLE001 — the boundary: log, go safe, live on
                self.get_logger().error(f"{callback.__name__}: {type(exc).__name__}: {exc}; "
                                        f"zero effort", throttle_duration_sec=1.0)
                try:
                    if self.gate.owner:
                        self._command(self._zero, self.gate.last_stamp_ns)
                    self._publish_event("fault", "error",
                                        f"{type(exc).__name__} in {callback.__name__}: zero "
                                        f"effort")
                except Exception:  # noqa: BLE001 — nothing more can be done safely
                    pass
        guarded.__name__ = callback.__name__
        return guarded

    def _subscription_callback(self, callback):
        """``callback`` guarded, taking the message info if this node asks rclpy for it."""
        guarded = self._guarded(callback)
        return guarded if self._with_info else (lambda msg: guarded(msg, None))

    def _safe_target(self, target):
        """(target clamped into the swath, reason it was changed or None); raises StateError
        on an implausible target (never held or commanded towards)."""
        reason = self.limits.implausible(target)
        if reason is not None:
            raise StateError(f"implausible target {list(target)}: {reason}")
        n = len(self.joints)
        q = self.limits.hold_position(target[:n])
        qd = tuple(min(max(v, -vmax), vmax)
                   for v, vmax in zip(target[n:], self.limits.velocity_abs))
        safe = tuple(q) + qd
        return safe, (None if safe == tuple(target) else
                      f"target {list(target)} clamped into the swath: {list(safe)}")

    def _hold_here(self, state):
        n = len(self.joints)
        self.target = tuple(self.limits.hold_position(state[:n])) + (0.0,) * n
        self.hold_pending = False

    # ----------------------------------------------------------------- callbacks
    @property
    def active(self) -> bool:
        return self.gate.owner

    def _replayed_history(self, kind, msg, info) -> bool:
        """Before the start-up decision, keep a message published before this node started
        (latched history) aside instead of acting on it; True if kept aside."""
        source_ns = (info or {}).get("source_timestamp", self._started_ns)
        if self._startup_decided:
            return False
        if source_ns >= self._started_ns:
            # Live, and before any state: it decides who is in charge (no start-up hold).
            self._startup_decided = True
            return False
        if kind not in self._replayed or source_ns >= self._replayed[kind][0]:
            self._replayed[kind] = (source_ns, msg)
        return True

    def _on_controller_status(self, msg: String, info=None):
        source_ns = (info or {}).get("source_timestamp", time.time_ns())
        if self._controller is None or source_ns >= self._controller[0]:
            self._controller = (source_ns, json.loads(msg.data))

    def _decide_startup(self):
        """At the first state: who is in charge? (see the module docstring)"""
        self._startup_decided = True
        newest = {kind: source_ns for kind, (source_ns, _) in self._replayed.items()}
        if self._controller is not None:
            newest["status"] = self._controller[0]
        latest = max(newest, key=newest.get) if newest else None
        if self._controller is not None and self._controller[1].get("owner"):
            return                                     # cell_controller commands: passive
        if latest == "release":
            self._yield()                              # it waits for us to let go
            return
        if self.hold_on_start:
            self.gate.take(-1)
            self._owner_since_ns = time.time_ns()
            self.hold_pending = True

    def _give_way_if_claimed(self):
        """While in charge: a newer cell_controller status claiming the plant wins."""
        if not self.gate.owner or self._controller is None:
            return
        status = self._controller[1]
        # Only a status sent after this side became owner: one sent just before the handoff
        # that gave control here (it may arrive after it, on its own topic) is history.
        if self._controller[0] > self._owner_since_ns and status.get("owner") \
                and status.get("stamp_ns", -1) > self.gate.after_ns:
            self.gate.give_up()
            self.yield_at_ns = None
            self.answers.restart(time.monotonic())     # the claimant's commands come next
            self._publish_event("yielded", "warn",
                                f"cell_controller commands state {status.get('stamp_ns')} "
                                f"too: giving way")

    def _on_handoff(self, msg: JointState, info=None):
        self.received["handoff"] += 1
        if msg.header.frame_id != rc.FINE_MOTION or \
                self._replayed_history("handoff", msg, info):
            return
        try:
            target = state_from_named(msg.name, msg.position, msg.velocity, self.joints)
            self.target, clamped = self._safe_target(target)
            self.hold_pending = False
            if clamped:
                self.counts["target_clamped"] += 1
                self._publish_event("target_clamped", "warn", clamped)
        except StateError as exc:
            # Keep the last safe hold; without one, hold the next good state's position.
            self.counts["target_refused"] += 1
            if self.target is None:
                self.hold_pending = True
            self._publish_event("target_refused", "error",
                                f"handoff with a bad target ({exc}): "
                                + ("holding the next measured position" if self.target is None
                                   else f"holding {list(self.target)}"))
        self.yield_at_ns = None
        self._owner_since_ns = (info or {}).get("source_timestamp", time.time_ns())
        reset_law(self.controller)              # the last period was another controller's
        pending = self.gate.take(rc.stamp_to_ns(msg.header.stamp))
        if pending is not None:
            self._control(*pending)

    def _on_release(self, msg: Header, info=None):
        self.received["release"] += 1
        if self._replayed_history("release", msg, info):
            return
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
        self.answers.restart(time.monotonic())         # cell_controller's answers come next
        self.hold_pending = False
        self.handoff_pub.publish(handoff)
        self._publish_status(None, released=was_active)

    def _on_state(self, msg: JointState, info=None):
        started = time.perf_counter()
        try:
            self._handle_state(msg)
        finally:
            rc.record_period(self, self.budget, time.perf_counter() - started)

    def _handle_state(self, msg: JointState):
        self.received["state"] += 1
        if not self._startup_decided:
            self._decide_startup()
        self._give_way_if_claimed()
        stamp_ns = rc.stamp_to_ns(msg.header.stamp)
        self._last_state_wall = time.monotonic()
        try:
            payload = state_from_named(msg.name, msg.position, msg.velocity, self.joints)
            reason = self.limits.implausible(payload)
            if reason is not None:
                payload = StateError(f"implausible state: {reason}")
        except StateError as exc:
            payload = exc
        arrival = self.gate.arrive(stamp_ns, payload,
                                   readable=not isinstance(payload, StateError))
        if arrival is Arrival.OUT_OF_ORDER:
            return                                      # a stray old state: dropped
        if self.gate.restarted_from_ns is not None:
            self.answers.restart()
            # As cell_controller's supervisor: the stream's clock went back (a restarted
            # plant). Followed from this state on.
            self._publish_event("clock_restarted", "warn",
                                f"{CLOCK_RESTART_STATES} states in a row older than "
                                f"{self.gate.restarted_from_ns} ns: the state clock restarted "
                                f"at {stamp_ns} ns")
        self.answers.state(stamp_ns, self._last_state_wall)
        if self.state_lost:
            self.state_lost = False
            self._publish_event("state_restored", "ok", "joint states are back")
        if arrival is Arrival.NEW and self.yield_at_ns is not None \
                and stamp_ns >= self.yield_at_ns and self.gate.owner:
            self._yield()
            return
        if arrival is Arrival.RESEND and self.gate.owns(stamp_ns):
            self._command(self.effort, stamp_ns)       # the plant did not get it: again
        elif arrival is Arrival.NEW and self.gate.owns(stamp_ns):
            self._control(stamp_ns, payload)

    def _on_command(self, msg: Float64MultiArray, info=None):
        # Only what the plant would apply answers a state (it drops the wrong size and the
        # non-finite). A stamp beyond the newest state seen here (a bogus one, or a command
        # that overtook its state) answers that newest state only: one bad stamp must not
        # blind the watch.
        if len(msg.data) != len(self._zero) or not all(map(math.isfinite, msg.data)):
            return
        answers_ns = rc.answered_stamp_ns(msg)
        self.answers.command(None if answers_ns is None
                             else min(answers_ns, self.answers.newest_state_ns))

    def _take_over_if_unanswered(self):
        """Not in charge: take the arm if nobody has answered the states for
        ``takeover_timeout_s`` while they keep coming (see the module docstring)."""
        now_s = time.monotonic()
        if not self._startup_decided or now_s - self._last_state_wall > self.state_timeout_s:
            return                            # no states coming: nothing to command
        waited_s = self.answers.silent_for_s(now_s)
        if waited_s is None:
            return
        self.counts["took_over"] += 1
        self.yield_at_ns = None
        self.hold_pending = True              # where the arm is now, not an old target
        self._owner_since_ns = time.time_ns()
        reset_law(self.controller)
        self.answers.restart(now_s)
        self._publish_event("took_over", "error",
                            f"no effort command answered the states for {waited_s:.2f} s "
                            f"(newest state {self.answers.newest_state_ns} ns, newest "
                            f"answered {self.answers.newest_answer_ns} ns): the owner is "
                            f"gone, holding the arm")
        pending = self.gate.take(self.answers.newest_answer_ns)
        if pending is not None:
            self._control(*pending)

    def _watchdog(self, _msg=None, _info=None):
        if not self.gate.owner:
            self._take_over_if_unanswered()
            return
        if self.state_lost:
            return
        if time.monotonic() - self._last_state_wall > self.state_timeout_s:
            self.state_lost = True
            self.counts["state_lost"] += 1
            self._command(self._zero, self.gate.last_commanded_ns)
            self._publish_event("state_lost", "error",
                                f"no /joint_states for {self.state_timeout_s} s: zero effort")

    # ----------------------------------------------------------------- commands
    def _command(self, effort, stamp_ns):
        effort = [float(x) for x in effort]
        if len(effort) != len(self._zero) or not all(
                math.isfinite(x) and abs(x) <= limit
                for x, limit in zip(effort, self._effort_limits)):
            # Defence in depth: the law saturates, but nothing unsafe ever leaves this node.
            self.counts["unsafe_effort"] += 1
            self.get_logger().error(f"effort {effort} not finite or beyond the limits "
                                    f"{self._effort_limits}: zero effort instead",
                                    throttle_duration_sec=1.0)
            effort = list(self._zero)
        self.effort = effort
        self.command_pub.publish(rc.effort_command(self.effort, stamp_ns))
        self.gate.commanded(stamp_ns)

    def _control(self, stamp_ns, state):
        if isinstance(state, StateError):
            reset_law(self.controller)          # a period the law does not command
            self._command(self._zero, stamp_ns)
            self.counts["bad_state"] += 1
            self._publish_event("bad_state", "error", f"joint state rejected ({state}): zero "
                                                      f"effort")
            return
        if self.hold_pending or self.target is None:
            self._hold_here(state)
        if stamp_ns - self._law_stamp_ns != self._period_ns:
            reset_law(self.controller)          # a missed state: not one period apart
        self._law_stamp_ns = stamp_ns
        effort = self.controller.effort(state, self.target)
        self._command(effort.tolist(), stamp_ns)
        self._publish_status(state, effort=self.effort)

    # ----------------------------------------------------------------- status
    def _status(self, event, level="ok", message="", released=False):
        return {"stamp_ns": self.gate.last_stamp_ns, "active": self.active,
                "target": list(self.target or ()), "released": released, "event": event,
                "level": level, "message": message,
                "period_overruns": self.budget.overruns}

    def _publish_event(self, event, level, message):
        # One call site per severity: rclpy refuses a severity change at one call site.
        if level == "warn":
            self.get_logger().warning(message, throttle_duration_sec=1.0)
        elif level != "ok":
            self.get_logger().error(message, throttle_duration_sec=1.0)
        self.status_pub.publish(rc.json_message(self._status(event, level, message)))

    def _publish_status(self, state, effort=None, released=False):
        status = self._status("control" if state is not None else "released",
                              released=released)
        if state is not None:
            position_error, velocity_error = self.controller.errors(state, self.target)
            status.update(position_error=position_error, velocity_error=velocity_error,
                          settled=self.controller.settled(state, self.target),
                          effort=list(effort))
        self.status_pub.publish(rc.json_message(status))


def main(args=None):
    return rc.run_node(FineMotionNode, args, usage=rc.node_usage('fine_motion', FineMotionNode))


if __name__ == "__main__":
    raise SystemExit(main())
