"""sim_plant: integrates the plant model and publishes sensor_msgs/JointState.

The same :mod:`cell_tables.models` implementation as the compiler; a model mismatch is a
parameter (``model.mass_kg``, ``model.viscous_friction_nms``, …). Two time modes:

- real time (default): a timer every ``publish_period_s`` applies the latest command (zero
  once it is older than ``command_timeout_s``), integrates one period and publishes;
- lockstep (``lockstep: true``): simulated time, published on ``/clock``; after each state the
  plant waits for one command, then integrates one period and publishes the next state — runs
  are deterministic and as fast as the controllers answer. If no command comes within
  ``lockstep_timeout_s`` (wall time) the state is sent again, and after
  ``lockstep_max_retries`` the plant steps with zero effort (control lost). A command that says
  which state it answers (:func:`cell_controller.ros.common.effort_command`; this package's
  controllers all do) is taken only for the state awaited: a late answer, or a second answer to
  a state sent again, is dropped (``stale_commands``) rather than taken for the next state's,
  which would put every later command a period behind its state. A command that does not say
  (another controller) is taken for whichever state is awaited.

Loss-free to listeners in other processes (a recorder): the state and clock publishers keep a
deep history (``history_depth``), so a sample a slow reader missed can still be sent again,
and in lockstep (``wait_for_acks``) the plant never lets more than half of that history go
unacknowledged: it checks without blocking whether every matched reliable subscriber has
acknowledged everything, and blocks (up to ``ack_timeout_s``) only when half the history is
outstanding. (Waiting for every single state would cost a heartbeat period per step.)

The published ``effort`` is the effort applied over the step that led to the state (zero after
the command timeout). Parameters that set up the model, the time base or the initial state are
read-only; the others (timeouts, retries, noise, waiting) are honoured when set, validated.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from builtin_interfaces.msg import Time
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from cell_controller.ros import common as rc
from cell_tables.errors import ConfigError, DimensionError
from cell_tables.models import MODEL_KINDS, model_from_file
from cell_tables.timing import compute_n_steps


def _is_parameter_value(value) -> bool:
    """Whether ``value`` has a ROS 2 parameter type: a bool, int, float or str, or a non-empty
    tuple of one of them."""
    scalar = (bool, int, float, str)
    if isinstance(value, tuple):
        return bool(value) and all(isinstance(v, type(value[0])) for v in value) \
            and isinstance(value[0], scalar)
    return isinstance(value, scalar)


class SimPlant(Node):
    """Simulated plant node (see module docstring)."""

    def __init__(self, **kwargs):
        super().__init__("sim_plant", **kwargs)
        self.executor_kind = rc.declare_executor(self)
        kind = rc.declare(self, "model_kind", "pendulum",
                          f"plant model: one of {sorted(MODEL_KINDS)}", read_only=True)
        if kind not in MODEL_KINDS:
            raise ConfigError(f"model_kind: expected one of {sorted(MODEL_KINDS)} "
                              f"instead of {kind!r}")
        model_config = rc.declare(
            self, "model_config", "", "a YAML file whose model section is the plant model "
            "(relative to the package's config/), e.g. puma560.yaml; empty: model_kind's "
            "defaults (a serial_arm has none: it needs its URDF)", read_only=True)
        base = model_from_file(model_config) if model_config else MODEL_KINDS[kind]()
        if base.kind != kind:
            raise ConfigError(f"model_config {model_config}: expected a {kind!r} model "
                              f"instead of {base.kind!r}")
        overrides = {}
        for field in dataclasses.fields(base):
            default = getattr(base, field.name)
            if not _is_parameter_value(default):
                continue        # no ROS parameter type (a mapping, an empty list): the file's
            value = rc.declare(self, f"model.{field.name}",
                               list(default) if isinstance(default, tuple) else default,
                               f"model parameter {field.name} (a value other than the "
                               f"tables' is a model mismatch)", read_only=True)
            overrides[field.name] = tuple(value) if isinstance(default, tuple) else value
        self.model = base.with_params(**overrides)
        n = self.model.n_joints
        q0 = rc.declare(self, "initial_position", [0.0] * n, "initial joint positions (rad)",
                        read_only=True)
        qd0 = rc.declare(self, "initial_velocity", [0.0] * n, "initial joint velocities (rad/s)",
                         read_only=True)
        if len(q0) != n or len(qd0) != n:
            raise DimensionError(f"initial_position/initial_velocity: expected {n} values "
                                 f"instead of {len(q0)}/{len(qd0)}")
        self.integration_step_s = rc.declare(self, "integration_step_s", 0.001,
                                             "RK4 step (s); divides publish_period_s",
                                             read_only=True, range_=(1e-6, 1.0))
        self.publish_period_s = rc.declare(self, "publish_period_s", 0.01,
                                           "state period = controller period (s)",
                                           read_only=True, range_=(1e-4, 10.0))
        compute_n_steps(self.publish_period_s, self.integration_step_s,
                        what="publish_period_s / integration_step_s")
        self.period_ns = int(round(self.publish_period_s * 1e9))
        # One period per call on the model's fastest single-state evaluation (the arm's closed
        # form: one compiled RK4 call, ~100× its per-stage calls, which set the lockstep pace),
        # compiled here at start-up, not in the first command's callback.
        self._integrate_period = self.model.small_batch_model().period_integrator(
            self.publish_period_s, self.integration_step_s)
        self.lockstep = rc.declare(self, "lockstep", False,
                                   "simulated time on /clock, one step per command",
                                   read_only=True)
        self.lockstep_timeout_s = rc.declare(self, "lockstep_timeout_s", 1.0,
                                             "wall time to wait for a command (s)",
                                             range_=(0.001, 60.0))
        self.lockstep_max_retries = rc.declare(self, "lockstep_max_retries", 3,
                                               "resends of a state before stepping with zero "
                                               "effort", range_=(0, 1000))
        self.command_timeout_s = rc.declare(self, "command_timeout_s", 0.1,
                                            "real time: zero effort after this long without a "
                                            "command (s)", range_=(0.0, 60.0))
        self.wait_for_subscribers = rc.declare(self, "wait_for_subscribers", 1,
                                               "lockstep: start once this many subscribers "
                                               "listen on /joint_states", range_=(0, 100))
        self.noise_position_std = rc.declare(self, "noise_position_std_rad", 0.0,
                                             "measurement noise on q (rad)", range_=(0.0, 10.0))
        self.noise_velocity_std = rc.declare(self, "noise_velocity_std_rads", 0.0,
                                             "measurement noise on q̇ (rad/s)",
                                             range_=(0.0, 100.0))
        self._rng = np.random.default_rng(rc.declare(self, "noise_seed", 0,
                                                     "seed of the measurement noise (setting "
                                                     "it restarts the noise sequence)",
                                                     range_=(0, 2**62)))
        self.wait_for_acks = rc.declare(self, "wait_for_acks", True,
                                        "lockstep: before a new state, wait until every "
                                        "matched reliable subscriber acknowledged the last one")
        self.ack_timeout_s = rc.declare(self, "ack_timeout_s", 5.0,
                                        "the longest wait for acknowledgements (wall, s)",
                                        range_=(0.0, 60.0))
        self.history_depth = rc.declare(self, "history_depth", 1000,
                                        "history of the state and clock publishers "
                                        "(messages)", read_only=True, range_=(10, 100000))
        self.start_delay_s = rc.declare(self, "start_delay_s", 0.0,
                                        "lockstep: wait this long (wall, s) after the "
                                        "subscribers are there, so that the other nodes' "
                                        "discovery settles too", range_=(0.0, 60.0))
        self.state = np.array(list(q0) + list(qd0), dtype=float)
        if not np.all(np.isfinite(self.state)):
            raise ConfigError(f"initial_position/initial_velocity: expected finite values "
                              f"instead of {self.state.tolist()}")
        initial_time_s = rc.declare(self, "initial_time_s", 0.0,
                                    "lockstep: plant time of the first state (s); a plant "
                                    "restarted mid-run goes on from where it was",
                                    read_only=True, range_=(0.0, 1e9))
        self.effort = np.zeros(n)            # the latest accepted command, saturated
        self.applied = np.zeros(n)           # the effort applied over the last step
        self.time_ns = int(round(initial_time_s * 1e9)) if self.lockstep else 0
        self.steps = 0
        self.commands_received = 0
        self.commands_rejected = 0
        self.stale_commands = 0              # lockstep: answers to a state no longer awaited
        self.zero_effort_steps = 0
        self.states_published = 0
        self._last_command_wall = -math.inf
        self._awaiting = False
        self._retries = 0
        self._wait_since = 0.0
        self._started = False
        self._subscribers_since = None
        self.ack_timeouts = 0
        self.non_finite_steps = 0
        self.stopped = False

        # STREAM_QOS with a deep history: what a slow reader missed can be sent again.
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.history_depth,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
        self._unacked = 0                    # states published since all were acknowledged
        self.state_pub = self.create_publisher(JointState, rc.JOINT_STATES, deep)
        self.create_subscription(Float64MultiArray, rc.EFFORT_COMMANDS,
                                 self._guarded(self._on_command), rc.STREAM_QOS)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._watchdog_timer = None
        if self.lockstep:
            self.clock_pub = self.create_publisher(ClockMsg, rc.CLOCK, deep)
            self._watchdog_timer = self.create_timer(self._watchdog_period(),
                                                     self._guarded(self._lockstep_watchdog),
                                                     clock=steady)
        else:
            self.create_timer(self.publish_period_s, self._guarded(self._real_time_tick))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(
            f"{kind} plant {self.model.params()}, {'lockstep' if self.lockstep else 'real'} "
            f"time, period {self.publish_period_s} s, step {self.integration_step_s} s")

    # ----------------------------------------------------------------- parameters
    _HONOURED = {"lockstep_timeout_s": "lockstep_timeout_s",
                 "lockstep_max_retries": "lockstep_max_retries",
                 "command_timeout_s": "command_timeout_s",
                 "wait_for_subscribers": "wait_for_subscribers",
                 "noise_position_std_rad": "noise_position_std",
                 "noise_velocity_std_rads": "noise_velocity_std",
                 "wait_for_acks": "wait_for_acks", "ack_timeout_s": "ack_timeout_s",
                 "start_delay_s": "start_delay_s"}

    def _watchdog_period(self) -> float:
        return min(0.02, self.lockstep_timeout_s / 4)

    def _on_set_parameters(self, params) -> SetParametersResult:
        # Types and ranges are checked by rclpy from the descriptors; read-only ones refused.
        for param in params:
            if param.name in self._HONOURED:
                setattr(self, self._HONOURED[param.name], param.value)
            elif param.name == "noise_seed":
                self._rng = np.random.default_rng(param.value)
        if self._watchdog_timer is not None:
            self._watchdog_timer.timer_period_ns = int(self._watchdog_period() * 1e9)
        return SetParametersResult(successful=True)

    def _guarded(self, callback):
        """An error in a callback is logged and counted; the plant goes on (zero effort)."""
        def guarded(*args):
            try:
                callback(*args)
            except Exception as exc:  # noqa: BLE001 — the callback boundary
                self.effort = np.zeros_like(self.effort)
                self.get_logger().error(f"{callback.__name__}: {type(exc).__name__}: {exc}",
                                        throttle_duration_sec=1.0)
        guarded.__name__ = callback.__name__
        return guarded

    # ----------------------------------------------------------------- commands
    def _on_command(self, msg: Float64MultiArray):
        data = msg.data
        if len(data) != self.model.n_joints:
            self.commands_rejected += 1
            self.get_logger().error(f"command: expected {self.model.n_joints} efforts "
                                    f"instead of {len(data)}; ignored",
                                    throttle_duration_sec=1.0)
            return
        effort = np.asarray(data, dtype=float)
        if not np.all(np.isfinite(effort)):
            self.commands_rejected += 1
            self.get_logger().error("command with non-finite values dropped",
                                    throttle_duration_sec=1.0)
            return
        if self.lockstep and self._is_stale(rc.answered_stamp_ns(msg)):
            self.stale_commands += 1
            return
        self.commands_received += 1
        # Saturated here too: the plant never applies more than the actuator can.
        self.effort = self.model.saturate(effort)
        self._last_command_wall = time.monotonic()
        if self.lockstep and self._awaiting:
            self._step_and_publish()

    @property
    def commands_seen(self) -> int:
        """Every command message taken from the topic: applied, refused or stale."""
        return self.commands_received + self.commands_rejected + self.stale_commands

    def _is_stale(self, answered_ns) -> bool:
        """Lockstep: a command that answers a state other than the one awaited."""
        return answered_ns is not None and not (self._awaiting and answered_ns == self.time_ns)

    def stop(self) -> None:
        """Stop stepping and publishing (the end of a run); commands are still counted."""
        self.stopped = True

    def on_shutdown(self) -> None:
        """SIGINT or SIGTERM (``run_node`` takes them as a flag, between callbacks): stop
        stepping, so a signal never lands between counting a state and publishing it (the
        published count a listener is checked against stays exact)."""
        self.stop()

    # ----------------------------------------------------------------- stepping
    def _integrate(self, effort):
        state = self._integrate_period(self.state, effort)
        if np.all(np.isfinite(state)):
            self.state = state
        else:                      # never publish a non-finite state: stay where it was
            self.non_finite_steps += 1
            self.state[self.model.n_joints:] = 0.0
            self.get_logger().error(f"integration gave a non-finite state {state.tolist()}; "
                                    f"kept the last finite position at rest",
                                    throttle_duration_sec=1.0)
        self.applied = np.array(effort, dtype=float)
        self.time_ns += self.period_ns
        self.steps += 1

    def _await_acks(self):
        """Lockstep: at most half the history unacknowledged by any reliable reader."""
        if not (self.lockstep and self.wait_for_acks):
            return
        self._unacked += 1
        if self._unacked < self.history_depth // 4:
            return
        blocking = self._unacked >= self.history_depth // 2
        timeout = Duration(nanoseconds=int(self.ack_timeout_s * 1e9) if blocking else 0)
        if all(p.wait_for_all_acked(timeout) for p in (self.state_pub, self.clock_pub)):
            self._unacked = 0
        elif blocking:
            self.ack_timeouts += 1
            self._unacked = 0               # a dead reader must not stall every step
            self.get_logger().warning(f"states not acknowledged by every subscriber within "
                                      f"{self.ack_timeout_s} s: a listener may lose messages",
                                      throttle_duration_sec=1.0)

    def _step_and_publish(self):
        if self.stopped:
            return
        self._integrate(self.effort)
        self._publish_state()

    def _real_time_tick(self):
        if self.stopped:
            return
        fresh = time.monotonic() - self._last_command_wall <= self.command_timeout_s
        if not fresh:
            self.zero_effort_steps += 1
        self._integrate(self.effort if fresh else np.zeros_like(self.effort))
        self._publish_state()

    def _lockstep_watchdog(self):
        if self.stopped:
            return
        if not self._started:
            now = time.monotonic()
            if self.state_pub.get_subscription_count() < self.wait_for_subscribers:
                self._subscribers_since = None
            elif self._subscribers_since is None:
                self._subscribers_since = now
            if self._subscribers_since is not None and \
                    now - self._subscribers_since >= self.start_delay_s:
                self._started = True
                self._publish_state()
            return
        if self._awaiting and time.monotonic() - self._wait_since > self.lockstep_timeout_s:
            if self._retries < self.lockstep_max_retries:
                self._retries += 1
                self.get_logger().warning(f"no command for state at t = {self.time_ns * 1e-9:.3f}"
                                          f" s; sending it again ({self._retries})")
                self._publish_state(resend=True)
            else:
                self.get_logger().error("no command: stepping with zero effort (control lost)",
                                        throttle_duration_sec=1.0)
                self.zero_effort_steps += 1
                self._integrate(np.zeros_like(self.effort))
                self._publish_state()

    def _publish_state(self, resend=False):
        stamp = rc.ns_to_stamp(self.time_ns, Time) if self.lockstep else \
            self.get_clock().now().to_msg()
        n = self.model.n_joints
        measured = self.state.copy()
        if self.noise_position_std > 0 or self.noise_velocity_std > 0:
            measured[:n] += self._rng.normal(0.0, self.noise_position_std, n)
            measured[n:] += self._rng.normal(0.0, self.noise_velocity_std, n)
        msg = JointState(name=list(self.model.joint_names), position=measured[:n].tolist(),
                         velocity=measured[n:].tolist(), effort=self.applied.tolist())
        msg.header.stamp = stamp
        if not resend:
            self._retries = 0
        self._await_acks()
        if self.lockstep:
            self.clock_pub.publish(ClockMsg(clock=stamp))
        self._awaiting = True
        self._wait_since = time.monotonic()
        self.state_pub.publish(msg)
        self.states_published += 1

    def destroy_node(self):
        self.get_logger().info(
            f"published {self.states_published} states in {self.steps} steps; commands "
            f"{self.commands_received} accepted, {self.commands_rejected} dropped, "
            f"{self.stale_commands} answering a state no longer awaited; "
            f"{self.zero_effort_steps} zero-effort steps; {self.ack_timeouts} ack time-outs")
        return super().destroy_node()


def main(args=None):
    return rc.run_node(SimPlant, args, usage=rc.node_usage('sim_plant', SimPlant))


if __name__ == "__main__":
    raise SystemExit(main())
