"""sim_plant: integrates the plant model and publishes sensor_msgs/JointState.

The same :mod:`cell_tables.models` implementation as the compiler; a model mismatch is a
parameter (``model.mass_kg``, ``model.viscous_friction_nms``, …). Two time modes:

- real time (default): a timer every ``publish_period_s`` applies the latest command (zero
  once it is older than ``command_timeout_s``), integrates one period and publishes;
- lockstep (``lockstep: true``): simulated time, published on ``/clock``; after each state the
  plant waits for one command, then integrates one period and publishes the next state — runs
  are deterministic and as fast as the controllers answer. If no command comes within
  ``lockstep_timeout_s`` (wall time) the state is sent again, and after
  ``lockstep_max_retries`` the plant steps with zero effort (control lost).
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from cell_controller.ros import common as rc
from cell_tables.errors import ConfigError, DimensionError
from cell_tables.models import MODEL_KINDS, simulate
from cell_tables.timing import compute_n_steps


class SimPlant(Node):
    """Simulated plant node (see module docstring)."""

    def __init__(self, **kwargs):
        super().__init__("sim_plant", **kwargs)
        kind = rc.declare(self, "model_kind", "pendulum",
                          f"plant model: one of {sorted(MODEL_KINDS)}", read_only=True)
        if kind not in MODEL_KINDS:
            raise ConfigError(f"model_kind: expected one of {sorted(MODEL_KINDS)} "
                              f"instead of {kind!r}")
        base = MODEL_KINDS[kind]()
        overrides = {}
        for field in dataclasses.fields(base):
            default = getattr(base, field.name)
            value = rc.declare(self, f"model.{field.name}",
                               list(default) if isinstance(default, tuple) else default,
                               f"model parameter {field.name} (a value other than the "
                               f"tables' is a model mismatch)", read_only=True)
            overrides[field.name] = tuple(value) if isinstance(default, tuple) else value
        self.model = base.with_params(**overrides)
        n = self.model.n_joints
        q0 = rc.declare(self, "initial_position", [0.0] * n, "initial joint positions (rad)")
        qd0 = rc.declare(self, "initial_velocity", [0.0] * n, "initial joint velocities (rad/s)")
        if len(q0) != n or len(qd0) != n:
            raise DimensionError(f"initial_position/initial_velocity: expected {n} values "
                                 f"instead of {len(q0)}/{len(qd0)}")
        self.integration_step_s = rc.declare(self, "integration_step_s", 0.001,
                                             "RK4 step (s); divides publish_period_s",
                                             range_=(1e-6, 1.0))
        self.publish_period_s = rc.declare(self, "publish_period_s", 0.01,
                                           "state period = controller period (s)",
                                           range_=(1e-4, 10.0))
        compute_n_steps(self.publish_period_s, self.integration_step_s,
                        what="publish_period_s / integration_step_s")
        self.period_ns = int(round(self.publish_period_s * 1e9))
        self.lockstep = rc.declare(self, "lockstep", False,
                                   "simulated time on /clock, one step per command")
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
                                                     "seed of the measurement noise"))
        self.state = np.array(list(q0) + list(qd0), dtype=float)
        self.effort = np.zeros(n)
        self.time_ns = 0
        self.steps = 0
        self.commands_received = 0
        self.commands_rejected = 0
        self.zero_effort_steps = 0
        self.states_published = 0
        self._last_command_wall = -math.inf
        self._awaiting = False
        self._retries = 0
        self._wait_since = 0.0
        self._started = False
        self.stopped = False

        self.state_pub = self.create_publisher(JointState, rc.JOINT_STATES, rc.STREAM_QOS)
        self.create_subscription(Float64MultiArray, rc.EFFORT_COMMANDS, self._on_command,
                                 rc.STREAM_QOS)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.lockstep:
            self.clock_pub = self.create_publisher(ClockMsg, rc.CLOCK, rc.STREAM_QOS)
            self.create_timer(min(0.02, self.lockstep_timeout_s / 4), self._lockstep_watchdog,
                              clock=steady)
        else:
            self.create_timer(self.publish_period_s, self._real_time_tick)
        self.get_logger().info(
            f"{kind} plant {self.model.params()}, {'lockstep' if self.lockstep else 'real'} "
            f"time, period {self.publish_period_s} s, step {self.integration_step_s} s")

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
        self.commands_received += 1
        # Saturated here too: the plant never applies more than the actuator can.
        self.effort = self.model.saturate(effort)
        self._last_command_wall = time.monotonic()
        if self.lockstep and self._awaiting:
            self._step_and_publish()

    def stop(self) -> None:
        """Stop stepping and publishing (the end of a run); commands are still counted."""
        self.stopped = True

    # ----------------------------------------------------------------- stepping
    def _integrate(self, effort):
        self.state = simulate(self.model, self.state, effort, self.publish_period_s,
                              self.integration_step_s)
        self.time_ns += self.period_ns
        self.steps += 1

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
            if self.state_pub.get_subscription_count() >= self.wait_for_subscribers:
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
        if self.lockstep:
            self.clock_pub.publish(ClockMsg(clock=stamp))
        n = self.model.n_joints
        measured = self.state.copy()
        if self.noise_position_std > 0 or self.noise_velocity_std > 0:
            measured[:n] += self._rng.normal(0.0, self.noise_position_std, n)
            measured[n:] += self._rng.normal(0.0, self.noise_velocity_std, n)
        msg = JointState(name=list(self.model.joint_names), position=measured[:n].tolist(),
                         velocity=measured[n:].tolist(), effort=self.effort.tolist())
        msg.header.stamp = stamp
        if not resend:
            self._retries = 0
        self._awaiting = True
        self._wait_since = time.monotonic()
        self.state_pub.publish(msg)
        self.states_published += 1


def main(args=None):
    return rc.run_node(SimPlant, args, usage=rc.node_usage('sim_plant', SimPlant))


if __name__ == "__main__":
    raise SystemExit(main())
