"""soak: a long lockstep run of the nodes as separate processes, fuzzed and restarted.

Usage::

    soak [--robot pendulum|puma560] [--plant-hours 1.0] [--tables T.npz] [--out-dir build/soak]
         [--seed 1] [--fuzz-fraction 0.1] [--restart-every-s 120] [--mismatch-share 0.5]
         [--no-record] [--json report.json]

sim_plant (lockstep, faster than real time), cell_controller, fine_motion, the recorder, the
task planner and an independent message counter run as separate processes on a domain of their
own (loopback-only discovery), each with the node parameters shipped for the tables' robot
(``config/nodes.yaml``, ``config/puma560_nodes.yaml``). The tasks are random rest-to-rest
moves: the pendulum's across the swath, an arm's drawn (seeded) from the tables' compiled rest
targets, each to another one. With ``--mismatch-share`` (the PUMA's default 0.5), the last
share of the plant time runs on a plant the tables do not model: the PUMA with a 2 kg payload
and the published friction (``cell_tables.resources.benchmark_mismatch``), switched on by a plant
restart. This process runs a monitor that

- fuzzes about ``--fuzz-fraction`` of all incoming messages: corrupted copies of the states
  (NaN, inf, 1e308, implausible values, wrong lengths and names; older stamps), commands of
  the wrong size or non-finite, invalid targets (NaN, outside the swath, unknown joints, no
  points), handoffs addressed to nobody. In lockstep every command is a plant step, so fuzz
  that the nodes rightly answer with a command (a bad state with a new stamp) or a finite
  hostile command would shift the loop by a step for good; those are covered by the nodes'
  fuzz tests instead;
- restarts a node every ``--restart-every-s`` of plant time (fine_motion, cell_controller,
  sim_plant, the recorder in turn; SIGINT and SIGKILL alternately). A restarted plant goes on
  from the last state it published (a driver restart: the arm is where it was);
- checks every effort command any node publishes and every state.

It reports node exits (must be 0), non-finite or over-limit efforts (must be 0), tasks
succeeded of those not hit by a restart (must be ≥ 99 %; the others are listed as failed or
succeeded, never dropped), the largest excursion outside the swath, every loss the controller
reported (event ``lost``: a move that left the tube, with its state, cell, step and the hold's
cell), the targets deferred while the arm was where no move could start, and the messages
recorded against those the independent counter received. Exit status 0 when every target
holds.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FUZZ_MARK = "fuzz"                    # frame_id of fuzzed states; dim label of fuzzed commands
#: The rest positions of the default task set: tasks alternate between the two sides.
LEFT, RIGHT = (-1.2, -0.9, -0.6, -0.3), (0.3, 0.6, 0.9, 1.2)


def mismatch_params(robot: str) -> dict:
    """The plant's ``model.<field>`` overrides of the soak's mismatch for ``robot`` (empty:
    none defined): the benchmark's mismatched plant
    (:func:`cell_tables.resources.benchmark_mismatch`; the PUMA with a 2 kg payload and the
    published friction)."""
    from cell_tables.resources import benchmark_mismatch
    return {f"model.{k}": [float(x) for x in v] if isinstance(v, tuple) else float(v)
            for k, v in benchmark_mismatch(robot).items()}


# ----------------------------------------------------------------------------- processes
def network_env(domain_id: int) -> dict:
    """Environment of a child node: loopback-only discovery on ``domain_id`` (the rule)."""
    env = dict(os.environ)
    env.pop("ROS_LOCALHOST_ONLY", None)
    prefix = sys.prefix
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain_id),
               PYTHONUNBUFFERED="1",
               PYTHONPATH=str(REPO) + (os.pathsep + env["PYTHONPATH"]
                                       if env.get("PYTHONPATH") else ""))
    if prefix not in env.get("AMENT_PREFIX_PATH", ""):
        env["AMENT_PREFIX_PATH"] = prefix + (os.pathsep + env["AMENT_PREFIX_PATH"]
                                             if env.get("AMENT_PREFIX_PATH") else "")
    return env


def _ros_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_ros_value(v) for v in value) + "]"
    return str(value)


class NodeProcess:
    """One node executable in a child process (``python -m module --ros-args -p ...``)."""

    def __init__(self, name, module, params, env, log_dir, args=(), params_file=None):
        self.name, self.module, self.params, self.env = name, module, dict(params), env
        self.args = list(args)
        self.params_file = params_file          # the robot's node parameters; -p wins
        self.log_dir = Path(log_dir)
        self.proc = None
        self.lives = 0
        self.exit_codes = []

    def start(self, **extra_params):
        params = {**self.params, **extra_params}
        cmd = [sys.executable, "-m", self.module, *self.args, "--ros-args"]
        if self.params_file is not None:
            cmd += ["--params-file", str(self.params_file)]
        for key, value in params.items():
            cmd += ["-p", f"{key}:={_ros_value(value)}"]
        log = (self.log_dir / f"{self.name}_{self.lives}.log").open("w")
        self.proc = subprocess.Popen(cmd, cwd=self.log_dir, env=self.env, stdout=log,
                                     stderr=subprocess.STDOUT)
        log.close()
        self.lives += 1

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, sig=signal.SIGINT, timeout_s=30.0):
        """Signal it and wait; returns the exit code (SIGKILL: −9)."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        code = self.proc.returncode
        self.exit_codes.append(code)
        self.proc = None
        return code


# ----------------------------------------------------------------------------- the counter
def _deep_qos(qos):
    from rclpy.qos import HistoryPolicy, QoSProfile

    # As the recorder: a reader history far deeper than any burst.
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=qos.reliability,
                      durability=qos.durability)


def run_counter(output: str, ros_args=(), times=False) -> int:
    """An independent subscriber: counts every message on the package's topics and writes
    the counts (JSON, resolved topic → count) to ``output`` when stopped; with ``times``,
    also each message's arrival (wall ns) to ``<output>.times.json``."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from cell_controller.ros import common as rc

    stop = []

    def interrupt(signum, frame):
        stop.append(signum)

    # The signal only ends the spin: what is already delivered is still taken (drained
    # below) before the counts are written, as the recorder does.
    signal.signal(signal.SIGINT, interrupt)
    signal.signal(signal.SIGTERM, interrupt)
    rclpy.init(args=["counter", "--ros-args", *ros_args],
               signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("message_counter")
    counts, arrivals = {}, {}
    for topic, (type_name, qos) in rc.TOPIC_TYPES.items():
        resolved = node.resolve_topic_name(topic)
        counts[resolved] = 0
        arrivals[resolved] = []

        def count(_data, t=resolved):
            counts[t] += 1
            if times:
                arrivals[t].append(time.time_ns())

        node.create_subscription(rc.message_class(type_name), topic, count, _deep_qos(qos),
                                 raw=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while rclpy.ok() and not stop:
            executor.spin_once(timeout_sec=0.1)
        quiet_since, total = time.monotonic(), sum(counts.values())
        while rclpy.ok() and time.monotonic() - quiet_since < 0.3:   # drain
            executor.spin_once(timeout_sec=0.05)
            if sum(counts.values()) != total:
                quiet_since, total = time.monotonic(), sum(counts.values())
    except ExternalShutdownException:
        pass
    finally:
        executor.shutdown()
        Path(output).write_text(json.dumps(counts))
        if times:
            Path(f"{output}.times.json").write_text(json.dumps(arrivals))
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# ----------------------------------------------------------------------------- monitor
class Monitor:
    """Checks every state and effort command; fuzzes a fraction of the incoming messages.

    Built on a node of this process (``node``), so it adds no process of its own.
    """

    #: What is fuzzed, with weights (states twice: they are half the incoming messages).
    KINDS = ("state", "state", "command", "target", "handoff")

    def __init__(self, node, tables, *, fuzz_fraction, rng, kinds=KINDS):
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray, Header, String
        from trajectory_msgs.msg import JointTrajectory

        from cell_controller.core.limits import StateLimits
        from cell_controller.ros import common as rc

        self.node, self.rc, self.rng = node, rc, rng
        self.limits = StateLimits.from_tables(tables)
        self.effort_limits = [float(x) for x in tables.model.effort_limits]
        self.joints = list(tables.joint_names)
        self.fuzz_fraction, self.kinds = fuzz_fraction, tuple(kinds)
        # Fuzz one message for every (1/f − 1) real ones: states and commands come in pairs.
        self.fuzz_probability = min(1.0, 2 * fuzz_fraction / max(1e-9, 1 - fuzz_fraction))
        self.latest = None                   # (stamp_ns, q, qd) of the newest real state
        self.states = self.commands = 0
        self.bad_efforts = []
        self.non_finite_states = 0
        self.max_excursion = 0.0             # beyond the swath box: rad (position) …
        self.max_velocity_excursion = 0.0    # … and rad/s (velocity)
        self.fuzzed = {"state": 0, "command": 0, "target": 0, "handoff": 0}
        self.results, self.result_wall, self.planner_done = [], [], False
        self.result_plant_s = []             # plant time at each result
        #: The planner's newest target (its id, the plant time it was heard) and the last
        #: controller status naming it: what a task left in flight at the end had got to.
        self.in_flight = {"target_id": None, "heard_plant_s": None, "controller": None}
        self.release_requests = 0
        self.takeovers = []                   # plant times (s) fine motion took the arm
        self.losses, self.deferrals = [], []  # the controller's lost / deferred statuses
        self._seen_events = set()
        #: Restarted nodes not heard from since (name → its restart record, which gets the
        #: wall and plant time of the node's first message: ``back_wall``, ``back_plant_s``).
        self.awaiting_back = {}
        deep = _deep_qos(rc.STREAM_QOS)         # checks every message, even when behind
        node.create_subscription(JointState, rc.JOINT_STATES, self._on_state, deep)
        node.create_subscription(String, rc.TASK_RESULT, self._on_result, rc.EVENT_QOS)
        node.create_subscription(String, rc.CONTROLLER_STATUS, self._on_controller_status,
                                 _deep_qos(rc.EVENT_QOS))
        node.create_subscription(Float64MultiArray, rc.EFFORT_COMMANDS, self._on_command, deep)
        node.create_subscription(JointTrajectory, rc.TARGET, self._on_target,
                                 rc.LATCHED_READER_QOS)
        node.create_subscription(Header, rc.RELEASE_REQUEST, self._on_release,
                                 _deep_qos(rc.EVENT_QOS))
        node.create_subscription(String, rc.FINE_STATUS, self._on_fine_status, rc.EVENT_QOS)
        self.pubs = {
            "state": node.create_publisher(JointState, rc.JOINT_STATES, rc.STREAM_QOS),
            "command": node.create_publisher(Float64MultiArray, rc.EFFORT_COMMANDS,
                                             rc.STREAM_QOS),
            "target": node.create_publisher(JointTrajectory, rc.TARGET, rc.LATCHED_QOS),
            "handoff": node.create_publisher(JointState, rc.HANDOFF, rc.EVENT_QOS)}

    @property
    def plant_time_s(self) -> float:
        return 0.0 if self.latest is None else self.latest[0] * 1e-9

    def _heard(self, name):
        record = self.awaiting_back.pop(name, None)
        if record is not None:
            record["back_wall"], record["back_plant_s"] = time.monotonic(), self.plant_time_s

    def _on_state(self, msg):
        if msg.header.frame_id == FUZZ_MARK:
            return
        self.states += 1
        values = list(msg.position) + list(msg.velocity)
        if not all(math.isfinite(x) for x in values):
            self.non_finite_states += 1
            return
        n = len(self.joints)
        q, qd = list(msg.position[:n]), list(msg.velocity[:n])
        self.latest = (self.rc.stamp_to_ns(msg.header.stamp), q, qd)
        self._heard("sim_plant")
        for j in range(n):
            lo, hi = self.limits.position_lo[j], self.limits.position_hi[j]
            self.max_excursion = max(self.max_excursion, lo - q[j], q[j] - hi)
            self.max_velocity_excursion = max(self.max_velocity_excursion,
                                              abs(qd[j]) - self.limits.velocity_abs[j])
        if self.rng.random() < self.fuzz_probability:
            self.fuzz()

    def _on_result(self, msg):
        result = json.loads(msg.data)
        if result.get("done"):
            self.planner_done = True
        elif "index" in result:
            self.results.append(result)
            self.result_wall.append(time.monotonic())
            self.result_plant_s.append(self.plant_time_s)

    def _on_target(self, msg):
        if not msg.header.frame_id.startswith(FUZZ_MARK):
            self.in_flight.update(target_id=msg.header.frame_id,
                                  heard_plant_s=self.plant_time_s, controller=None)

    def _on_fine_status(self, msg):
        self._heard("fine_motion")
        if '"took_over"' in msg.data:          # a substring test: 100 statuses a second
            self.takeovers.append(self.plant_time_s)

    def _on_release(self, _msg):
        self.release_requests += 1

    def _on_controller_status(self, msg):
        self._heard("cell_controller")
        target_id = self.in_flight["target_id"]
        if target_id is not None and f'"{target_id}"' in msg.data:
            status = json.loads(msg.data)
            if status.get("target_id") == target_id:
                self.in_flight["controller"] = {k: status.get(k) for k in (
                    "event", "phase", "stamp_ns", "message")}
        # One status per Δt decision: parsed only when it can be a loss or a deferral.
        if '"lost"' not in msg.data and '"deferred"' not in msg.data:
            return
        status = json.loads(msg.data)
        key = (status.get("event"), status.get("target_id"), status.get("stamp_ns"))
        if status.get("event") not in ("lost", "deferred") or key in self._seen_events:
            return
        self._seen_events.add(key)
        if status["event"] == "lost":
            self.losses.append({k: status.get(k) for k in (
                "target_id", "phase", "stamp_ns", "current_cell", "step", "move_step", "state",
                "hold", "hold_cell", "message")})
        else:
            self.deferrals.append({k: status.get(k) for k in ("target_id", "stamp_ns",
                                                              "reason")})

    def _on_command(self, msg):
        if any(d.label == FUZZ_MARK for d in msg.layout.dim):
            return
        self.commands += 1
        data = list(msg.data)
        if len(data) != len(self.effort_limits) or not all(
                math.isfinite(x) and abs(x) <= limit
                for x, limit in zip(data, self.effort_limits)):
            self.bad_efforts.append(data)

    # ------------------------------------------------------------------ fuzz
    def _bad_value(self, j=0):
        """A value no real state can have at joint ``j``: non-finite, or beyond the
        plausible box (a plausible but wrong value cannot be told from a real one)."""
        beyond = max(abs(self.limits.plausible_lo[j]), abs(self.limits.plausible_hi[j]),
                     self.limits.plausible_velocity_abs[j])
        return self.rng.choice([math.nan, math.inf, -math.inf, 1e308, -1e308, 1e20,
                                self.rng.choice([-1, 1]) * beyond * self.rng.uniform(1.5, 100)])

    def fuzz(self):
        kind = self.rng.choice(self.kinds)
        self.fuzzed[kind] += 1
        getattr(self, f"_fuzz_{kind}")()

    def _fuzz_state(self):
        from builtin_interfaces.msg import Time
        from sensor_msgs.msg import JointState

        stamp_ns, q, qd = self.latest
        names, q, qd = list(self.joints), list(q), list(qd)
        how = self.rng.randrange(5)
        if how == 0:
            q[0] = self._bad_value()
        elif how == 1:
            qd[0] = self._bad_value()
        elif how == 2:
            q = q + [0.0]
        elif how == 3:
            names = ["not_a_joint"] * len(names)
        else:
            q[0], qd[0] = 1e308, -1e308
        # Older than the real state (out of order, dropped). A newer stamp would be answered
        # with a zero command, and in lockstep every command is a plant step: the loop would
        # run a command behind from then on (commands carry no stamp). The nodes' own fuzz
        # tests send new-stamped bad states.
        offset = -self.rng.randrange(1, 10**9)
        msg = JointState(name=names, position=q, velocity=qd)
        msg.header.stamp = self.rc.ns_to_stamp(max(0, stamp_ns + offset), Time)
        msg.header.frame_id = FUZZ_MARK
        self.pubs["state"].publish(msg)

    def _fuzz_command(self):
        from std_msgs.msg import Float64MultiArray, MultiArrayDimension

        # Commands the plant must drop: wrong sizes, non-finite values. (A finite one would be
        # a hostile controller: saturated, but in lockstep an extra plant step, as above.)
        n = len(self.effort_limits)
        size = self.rng.choice([0, n + 1, n + 3, n, n])
        data = [self.rng.choice([math.nan, math.inf, -math.inf])
                for _ in range(size)]
        msg = Float64MultiArray(data=data)
        msg.layout.dim = [MultiArrayDimension(label=FUZZ_MARK, size=len(data), stride=1)]
        self.pubs["command"].publish(msg)

    def _fuzz_target(self):
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        how = self.rng.randrange(4)
        names, positions, points = list(self.joints), [self._bad_value()], None
        if how == 1:
            positions = [self.limits.position_hi[0] + self.rng.uniform(0.5, 5.0)]
        elif how == 2:
            names = ["not_a_joint"]
        elif how == 3:
            points = []
        msg = JointTrajectory(joint_names=names, points=points if points is not None else [
            JointTrajectoryPoint(positions=positions)])
        msg.header.frame_id = f"{FUZZ_MARK}:{sum(self.fuzzed.values())}"
        self.pubs["target"].publish(msg)

    def _fuzz_handoff(self):
        from sensor_msgs.msg import JointState

        msg = JointState(name=list(self.joints), position=[self._bad_value()], velocity=[0.0])
        msg.header.frame_id = self.rng.choice(["", "nobody", "fine_motion_2"])
        self.pubs["handoff"].publish(msg)


# ----------------------------------------------------------------------------- the soak
def _tasks_file(path, n_tasks, rng, timeout_s, tables, robot) -> list:
    """Write the soak's task list; returns the plant's initial position (rad per joint).

    The pendulum alternates between rest positions on either side of the swath. Any other
    robot goes from one compiled rest target (``tables.target_states``) to another, drawn
    with ``rng``, starting at rest at a drawn one: every task is then a move the tables
    compiled a target for."""
    joints = list(tables.joint_names)
    lines = [f"joints: [{', '.join(joints)}]", f"timeout_s: {timeout_s}", "settle: true",
             "tasks:"]
    if robot == "pendulum":
        start = [-1.2]
        for k in range(n_tasks):
            side = RIGHT if k % 2 == 0 else LEFT
            lines.append(f"  - {{name: t{k}, position: [{rng.choice(side)}]}}")
    else:
        n = len(joints)
        targets = [[float(x) for x in row[:n]] for row in getattr(tables, "target_states", ())
                   if all(abs(float(v)) == 0.0 for v in row[n:])]
        if len(targets) < 2:
            raise ValueError(f"soak: the tables hold {len(targets)} compiled rest targets; "
                             f"a task list needs 2 or more")
        at = rng.randrange(len(targets))
        start = targets[at]
        for k in range(n_tasks):
            at = rng.choice([i for i in range(len(targets)) if i != at])
            position = ", ".join(repr(x) for x in targets[at])
            lines.append(f"  - {{name: t{k}_to_{at}, position: [{position}]}}")
    Path(path).write_text("\n".join(lines) + "\n")
    return start


def _mcap_count(path):
    """Messages per topic in a recording (recovered first if it was not finalised)."""
    from mcap.reader import make_reader

    from cell_controller.recording.mcap_io import recover

    counts = {}
    try:
        with open(path, "rb") as handle:
            summary = make_reader(handle).get_summary()
        if summary is None or summary.statistics is None:
            raise ValueError("no summary")
        for channel_id, count in summary.statistics.channel_message_counts.items():
            topic = summary.channels[channel_id].topic
            counts[topic] = counts.get(topic, 0) + count
        return counts, True
    except Exception:  # noqa: BLE001 — a killed recorder's file: recover it
        fixed = Path(path).with_suffix(".recovered.mcap")
        recover(path, fixed)
        with open(fixed, "rb") as handle:
            for _, channel, _ in make_reader(handle).iter_messages():
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
        return counts, False


def run_soak(tables_path, *, plant_hours=1.0, out_dir, seed=1, fuzz_fraction=0.1,
             restart_every_s=120.0, record=True, domain_id=None, wall_limit_s=None,
             progress=None, restart_plan=None, counter_times=False,
             fuzz_kinds=Monitor.KINDS, mismatch_share=None, watchdog_s=0.5) -> dict:
    """Run the soak; returns the report (a dict, see the module docstring).

    ``restart_plan``: [(plant time s, node name, signal)] instead of the round robin every
    ``restart_every_s``. ``counter_times``: the counter also writes each arrival time.
    ``mismatch_share``: the last share of the plant time on the robot's mismatched plant
    (:func:`mismatch_params`; None: 0.5 where the robot has one, else 0), switched on by a
    plant restart (SIGINT) at its start unless a scheduled plant restart falls there.
    ``watchdog_s``: the wall-clock time-outs of the lockstep loop (the plant's
    ``lockstep_timeout_s``, the controllers' ``state_timeout_s``, cell_controller's
    ``release_retry_s``; fine motion's ``takeover_timeout_s`` is twice it). On a loaded
    machine a node starved for longer than these fires them: the plant sends a state again
    and the controllers answer it twice, or a controller commands zero. Every command says
    which state it answers, and the lockstep plant drops those that answer a state it no
    longer awaits, so the loop stays in step (before, the second answer was taken for the
    next state's and from then on every command landed a period late: a CI run's pendulum
    left the swath); each firing still costs wall time.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from cell_controller.ros import common as rc
    from cell_tables.pipeline.tablefile import open_tables, table_meta
    from cell_tables.resources import nodes_params_file, robot_name

    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    tables_path = Path(tables_path).resolve()
    rng = random.Random(seed)
    tables = open_tables(tables_path)
    meta = table_meta(tables_path)["model"]
    robot = robot_name(meta["kind"], meta["params"])
    params_file = nodes_params_file(robot)
    mismatch = mismatch_params(robot)
    if mismatch_share is None:
        mismatch_share = 0.5 if mismatch else 0.0
    if not 0.0 <= mismatch_share <= 1.0 or (mismatch_share > 0 and not mismatch):
        raise ValueError(f"mismatch_share: expected 0 … 1 (and a robot with a mismatch: "
                         f"{robot!r} has {'one' if mismatch else 'none'}) instead of "
                         f"{mismatch_share}")
    domain_id = domain_id if domain_id is not None else 100 + os.getpid() % 100
    env = network_env(domain_id)
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain_id))
    plant_s = plant_hours * 3600.0
    mismatch_from_s = plant_s * (1.0 - mismatch_share) if mismatch_share > 0 else math.inf
    tasks_path = out_dir / "soak_tasks.yaml"
    # More tasks than the plant time can use (a move and settle takes ~0.4–0.9 s): the run
    # ends on plant time, not on a task list that ran out first.
    start = _tasks_file(tasks_path, int(plant_s / 0.25) + 10, rng, timeout_s=5.0,
                        tables=tables, robot=robot)

    # Who listens, in one place: the plant starts once every state listener is there, and
    # the planner's first target waits for every target listener, since a latched topic
    # gives a listener matched late only the last target (a monitor's subscription added
    # without counting it let a CI run's recorder match after the first target and miss it).
    state_listeners = {"cell_controller": 1, "fine_motion": 1, "message_counter": 1,
                       "soak_monitor": 1, "recorder": int(record)}
    target_listeners = {"cell_controller": 2, "message_counter": 1, "soak_monitor": 1,
                        "recorder": int(record)}
    plant_params = {"lockstep": True, "wait_for_subscribers": sum(state_listeners.values()),
                    "start_delay_s": 2.0,       # the other nodes' discovery settles too
                    "initial_position": start,
                    "initial_velocity": [0.0] * len(start), "lockstep_timeout_s": watchdog_s,
                    "ack_timeout_s": 0.2}
    watchdogs = {"state_timeout_s": watchdog_s}
    if mismatch_from_s <= 0.0:
        plant_params.update(mismatch)
    nodes = {
        "sim_plant": NodeProcess("sim_plant", "sim_plant.plant", plant_params, env, out_dir,
                                 params_file=params_file),
        "cell_controller": NodeProcess("cell_controller", "cell_controller.nodes.cell_controller",
                                       {"tables_file": str(tables_path), **watchdogs,
                                        "release_retry_s": watchdog_s}, env, out_dir,
                                       params_file=params_file),
        "fine_motion": NodeProcess("fine_motion", "cell_controller.nodes.fine_motion",
                                   {"tables_file": str(tables_path), **watchdogs,
                                    # Above the watchdogs a starved controller trips (a
                                    # needless takeover is two owners until the next
                                    # status), below a SIGKILLed one's successor (1.5–4 s)
                                    "takeover_timeout_s": 2 * watchdog_s}, env,
                                   out_dir, params_file=params_file),
    }
    if record:
        # Every publisher of the run matched before the recorder listens to the plant, which
        # starts once it does (see the recorder's wait_for_publishers).
        waits_for = {rc.EFFORT_COMMANDS: 2, rc.CONTROLLER_STATUS: 1, rc.FINE_STATUS: 1,
                     rc.HANDOFF: 2, rc.RELEASE_REQUEST: 1, rc.DIAGNOSTICS: 1}
        nodes["recorder"] = NodeProcess("recorder", "cell_controller.recording.recorder",
                                        {"output": str(out_dir / "soak_0.mcap"),
                                         "flush_period_s": 0.5,
                                         "wait_for_publishers": [f"{topic}={count}" for topic, count
                                                                 in waits_for.items()]},
                                        env, out_dir)
    counts_path = out_dir / "counter.json"
    counter = NodeProcess("counter", "sim_plant.soak", {}, env, out_dir,
                          args=["--counter", str(counts_path)]
                          + (["--times"] if counter_times else []))
    counter.start()
    for name in ("recorder", "cell_controller", "fine_motion"):
        if name in nodes:
            nodes[name].start()

    # Ctrl-C (SIGINT) or SIGTERM ends the run as its plant time would: the nodes are stopped,
    # the recordings closed and the report written. rclpy's own handler would shut the context
    # down under the clean-up and leave the node processes running.
    interrupted = []
    previous_handlers = {sig: signal.signal(sig, lambda signum, _: interrupted.append(signum))
                         for sig in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=["soak"], signal_handler_options=SignalHandlerOptions.NO)
    driver = rclpy.create_node("soak_monitor")
    monitor = Monitor(driver, tables, fuzz_fraction=fuzz_fraction, rng=rng, kinds=fuzz_kinds)
    executor = SingleThreadedExecutor()
    executor.add_node(driver)
    planner = NodeProcess("task_planner", "cell_controller.nodes.task_planner",
                          {"tasks_file": str(tasks_path), "wall_timeout_s": 60.0,
                           "exit_when_done": True,
                           "wait_for_subscribers": sum(target_listeners.values())},
                          env, out_dir, params_file=params_file)
    # The planner starts at the plant's first state: a target sent while the nodes still
    # start up (the PUMA's fine motion compiles its kernels first) would time out on the
    # wall clock before the run has begun.
    planner_started = False
    nodes["sim_plant"].start()

    order = [n for n in ("fine_motion", "cell_controller", "sim_plant", "recorder")
             if n in nodes]
    restarts, exits = [], []
    scheduled = 0                        # round-robin restarts so far (not the mismatch's)
    mismatch_on = mismatch_from_s <= 0.0
    mismatch_started_s = 0.0 if mismatch_on else None
    plan = sorted(restart_plan or [], key=lambda item: item[0])
    next_restart_s = (plan[0][0] if plan else
                      restart_every_s if restart_every_s > 0 and restart_plan is None
                      else math.inf)
    t0 = time.monotonic()
    last_progress = t0
    stop_reason = "plant time reached"
    try:
        while monitor.plant_time_s < plant_s:
            executor.spin_once(timeout_sec=0.05)
            if not planner_started and monitor.latest is not None:
                planner.start()
                planner_started = True
            for name, proc in list(nodes.items()) + [("counter", counter),
                                                     ("task_planner", planner)]:
                if proc.proc is not None and proc.proc.poll() is not None:
                    if name == "task_planner":
                        _spin(executor, 0.5)        # its summary lands, if it sent one
                        if monitor.planner_done:    # exit_when_done: the list is done
                            proc.stop()
                            continue
                    exits.append({"node": name, "code": proc.proc.returncode,
                                  "plant_time_s": monitor.plant_time_s})
                    proc.exit_codes.append(proc.proc.returncode)
                    proc.proc = None
                    if name in nodes and len(exits) <= 5:
                        proc.start()            # keep the soak going; the exit is reported
            if monitor.planner_done:
                stop_reason = "task list done"
                break
            if interrupted:
                stop_reason = f"interrupted ({signal.Signals(interrupted[0]).name})"
                break
            if len(exits) > 5 or counter.proc is None or (planner_started
                                                           and planner.proc is None):
                stop_reason = "nodes keep exiting, or the counter or planner exited (see " \
                              "node_exits and the logs)"
                break
            if wall_limit_s is not None and time.monotonic() - t0 > wall_limit_s:
                stop_reason = f"wall limit {wall_limit_s} s"
                break
            if not mismatch_on and monitor.plant_time_s >= mismatch_from_s:
                # The plant restarts on the mismatched model (at a scheduled plant restart if
                # one is due now, else one of its own, counted and listed as the others).
                mismatch_on, mismatch_started_s = True, monitor.plant_time_s
                nodes["sim_plant"].params.update(mismatch)
                plant_due = (monitor.plant_time_s >= next_restart_s and not plan
                             and order[scheduled % len(order)] == "sim_plant")
                if not plant_due:
                    restarts.append(_restart(nodes["sim_plant"], "sim_plant", signal.SIGINT,
                                             monitor, executor, out_dir, len(restarts) + 1,
                                             why="mismatch on"))
                    continue
            if monitor.plant_time_s >= next_restart_s:
                if plan:
                    _, name, sig = plan.pop(0)
                    next_restart_s = plan[0][0] if plan else math.inf
                else:
                    # Each node in turn, SIGINT and SIGKILL alternately: within two rounds
                    # every node has had both.
                    k, scheduled = scheduled, scheduled + 1
                    name = order[k % len(order)]
                    sig = signal.SIGINT if (k + k // len(order)) % 2 == 0 else signal.SIGKILL
                    next_restart_s = monitor.plant_time_s + restart_every_s
                restarts.append(_restart(nodes[name], name, sig, monitor, executor, out_dir,
                                         len(restarts) + 1))
            if progress and time.monotonic() - last_progress > 30:
                last_progress = time.monotonic()
                progress(f"soak: plant {monitor.plant_time_s:.0f} s / {plant_s:.0f} s, "
                         f"{len(monitor.results)} tasks, {len(restarts)} restarts, "
                         f"wall {last_progress - t0:.0f} s")
    finally:
        wall_s = time.monotonic() - t0
        plant_time_s = monitor.plant_time_s
        # Checks the listener counts above against the graph (exact in a run without
        # restarts: a killed node's endpoints stay in the graph until its lease ends).
        listeners_at_end = collections.Counter(
            info.node_name for info in driver.get_subscriptions_info_by_topic(rc.TARGET))
        # The plant first (no more states), then the rest once the last messages landed;
        # the recorder and the counter last, so they see everything.
        codes = {"sim_plant": _stop_spinning(nodes["sim_plant"], executor)}
        _spin(executor, 0.5)
        codes["task_planner"] = _stop_spinning(planner, executor)
        for name in ("cell_controller", "fine_motion", "recorder"):
            if name in nodes:
                codes[name] = _stop_spinning(nodes[name], executor)
        _spin(executor, 0.3)
        codes["counter"] = counter.stop(signal.SIGINT)
        executor.shutdown()
        driver.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous_handlers.items():
            signal.signal(sig, handler)

    # ------------------------------------------------------------------ the report
    hit, results, finish_wall = [], monitor.results, monitor.result_wall
    for index, result in enumerate(results):
        hit.append(_hit_by_restart(restarts, finish_wall[index - 1] if index else t0,
                                   finish_wall[index], monitor.result_plant_s[index]))
    clean = [r for r, h in zip(results, hit) if not h]
    hit_results = [r for r, h in zip(results, hit) if h]
    published = json.loads(counts_path.read_text()) if counts_path.exists() else {}
    recorded, recordings = {}, []
    if record:
        for path in sorted(out_dir.glob("soak_*.mcap")):
            if path.name.endswith(".recovered.mcap"):
                continue
            counts, complete = _mcap_count(path)
            recordings.append({"file": path.name, "complete": complete,
                               "messages": sum(counts.values())})
            for topic, count in counts.items():
                recorded[topic] = recorded.get(topic, 0) + count
    plant_states = 0
    for log in out_dir.glob("sim_plant_*.log"):
        for found in re.finditer(r"published (\d+) states in", log.read_text(errors="replace")):
            plant_states += int(found.group(1))
    succeeded = sum(r["status"] == "succeeded" for r in clean)
    on_mismatch = [mismatch_started_s is not None and t >= mismatch_started_s
                   for t in monitor.result_plant_s]
    halves = {}
    for label, flag in (("plant = model", False), ("mismatch", True)):
        part = [r for r, h, m in zip(results, hit, on_mismatch) if not h and m == flag]
        halves[label] = {"tasks_not_hit": len(part), "succeeded": sum(
            r["status"] == "succeeded" for r in part), "recovered": sum(
            bool(r.get("recovered")) for r in part)}
    for loss in monitor.losses:
        loss["mismatch"] = (mismatch_started_s is not None
                            and loss["stamp_ns"] * 1e-9 >= mismatch_started_s)
    deferred_tasks = [r for r in results if r.get("deferred")]
    report = {
        "plant_time_s": plant_time_s, "wall_s": wall_s,
        "speed_x_real_time": plant_time_s / max(wall_s, 1e-9), "stop_reason": stop_reason,
        "node_exits": exits, "stop_codes": codes,
        "efforts_checked": monitor.commands, "bad_efforts": len(monitor.bad_efforts),
        "bad_effort_examples": monitor.bad_efforts[:5], "states_checked": monitor.states,
        "non_finite_states": monitor.non_finite_states,
        "max_excursion_outside_swath_rad": max(0.0, monitor.max_excursion),
        "max_velocity_excursion_rads": max(0.0, monitor.max_velocity_excursion),
        "fuzzed": monitor.fuzzed,
        "fuzzed_fraction": sum(monitor.fuzzed.values()) / max(
            1, sum(monitor.fuzzed.values()) + monitor.states + monitor.commands),
        "restarts": restarts,
        "tasks": len(results), "tasks_not_hit": len(clean),
        "tasks_not_hit_succeeded": succeeded,
        "success_rate_not_hit": succeeded / max(1, len(clean)),
        "tasks_hit_by_restart": [{"index": r["index"], "status": r["status"],
                                  "reason": r["reason"]} for r in hit_results],
        "failed_not_hit": [{"index": r["index"], "status": r["status"], "reason": r["reason"]}
                           for r in clean if r["status"] != "succeeded"],
        "published_counted": published, "recorded": recorded, "recordings": recordings,
        "plant_states_published": plant_states,
        # The states this process checked over those the plants logged publishing (capped at
        # 1: a SIGKILLed plant logs no count). Under MONITOR_HEARD_SHARE the monitor went
        # deaf and the run's checks are incomplete: seen once, at a plant restart after a
        # SIGKILL, while the recorder and the counter heard everything (Fast DDS's
        # shared-memory transport, eProsima/Fast-DDS#5469, suspected).
        "monitor_heard_share": min(1.0, monitor.states / max(1, plant_states)),
        "robot": robot, "mismatch": mismatch if mismatch_started_s is not None else {},
        "mismatch_from_plant_s": mismatch_started_s, "by_plant": halves,
        "moves_started": sum(1 for r in results if r["status"] != "rejected"),
        "lost_moves": monitor.losses,
        "deferrals": monitor.deferrals,
        "deferred_tasks": [{"index": r["index"], "status": r["status"],
                            "deferred": r["deferred"]} for r in deferred_tasks],
        "release_requests": monitor.release_requests,
        "fine_motion_takeovers_plant_s": monitor.takeovers,
        "task_in_flight": _task_in_flight(monitor, plant_time_s),
        "target_listeners": {"waited_for": {k: n for k, n in target_listeners.items() if n},
                             "matched_at_end": dict(sorted(listeners_at_end.items()))},
    }
    # An interrupted run reports what it saw, but it has not passed: it did not run its time.
    report["ok"] = (not exits and report["bad_efforts"] == 0
                    and report["non_finite_states"] == 0
                    and report["success_rate_not_hit"] >= 0.99
                    and report["monitor_heard_share"] >= MONITOR_HEARD_SHARE
                    and not interrupted)
    return report


def _task_in_flight(monitor, plant_time_s):
    """The task the planner had not finished when the run ended (None if it was done): its
    index, the plant time since the previous result, and what the monitor heard of it (its
    target, the controller's last status naming it). A soak that ends on one long task
    says here how far that task got."""
    if monitor.planner_done:
        return None
    index = len(monitor.results)
    heard = monitor.in_flight
    is_it = heard["target_id"] is not None and heard["target_id"].split(":")[0] == str(index)
    return {"index": index,
            "plant_s_since_previous_result": plant_time_s - (
                monitor.result_plant_s[-1] if monitor.result_plant_s else 0.0),
            "target_heard_plant_s": heard["heard_plant_s"] if is_it else None,
            "controller_last_status": heard["controller"] if is_it else None}


def _stop_spinning(proc, executor, sig=signal.SIGINT):
    """Stop a node process while this process keeps taking its messages."""
    if proc.proc is not None and proc.proc.poll() is None:
        proc.proc.send_signal(sig)
        end = time.monotonic() + 30.0
        while proc.proc.poll() is None and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
    return proc.stop(signal.SIGKILL)


def _spin(executor, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)


def _restart(proc, name, sig, monitor, executor, out_dir, k, why="round robin"):
    """Stop ``proc`` with ``sig`` and start it again; a plant goes on from its last state."""
    start_wall, start_plant = time.monotonic(), monitor.plant_time_s
    code = proc.stop(sig)
    extra = {}
    if name == "sim_plant" and monitor.latest is not None:
        _spin(executor, 0.2)
        stamp_ns, q, qd = monitor.latest
        extra = {"initial_position": [float(x) for x in q],
                 "initial_velocity": [float(x) for x in qd],
                 "initial_time_s": (stamp_ns + 10_000_000) * 1e-9}
    elif name == "recorder":
        extra = {"output": str(Path(out_dir) / f"soak_{k}.mcap")}
    else:
        _spin(executor, 0.5)                  # down for a moment: the others notice
    proc.start(**extra)
    record = {"node": name, "signal": signal.Signals(sig).name, "exit_code": code,
              "plant_time_s": start_plant, "wall_start": start_wall,
              "wall_end": time.monotonic(), "why": why}
    if name in _HEARD_FROM:
        monitor.awaiting_back[name] = record
    return record


#: A run passes only if the monitor checked at least this share of the published states.
MONITOR_HEARD_SHARE = 0.9
#: Nodes whose return the monitor hears (a state, a controller or fine-motion status). The
#: recorder's restart takes nothing from the control loop: only the task in flight is hit.
_HEARD_FROM = ("sim_plant", "cell_controller", "fine_motion")
#: Plant time after a restarted node is heard again in which its recovery (fine motion
#: bringing the arm back, a deferred target) still counts as the restart's doing.
RECOVERY_PLANT_S = 1.0


def _hit_by_restart(restarts, start_wall, end_wall, end_plant_s) -> bool:
    """A task is hit when a restart's outage (from the stop until the node is heard again)
    overlaps it, or when it ended within RECOVERY_PLANT_S of plant time after the node was
    back. Measured from the node's return, not on a fixed wall allowance, so the count does
    not depend on how fast the machine runs the plant."""
    for r in restarts:
        back_wall = r.get("back_wall", math.inf if r["node"] in _HEARD_FROM else r["wall_end"])
        back_plant_s = r.get("back_plant_s", math.inf if r["node"] in _HEARD_FROM
                             else r["plant_time_s"])
        if start_wall <= back_wall and end_wall >= r["wall_start"]:
            return True
        if r["plant_time_s"] <= end_plant_s <= back_plant_s + RECOVERY_PLANT_S:
            return True
    return False


def format_report(report) -> str:
    lines = [
        f"plant time {report['plant_time_s']:.1f} s in {report['wall_s']:.1f} s wall "
        f"({report['speed_x_real_time']:.2f}× real time); stopped: {report['stop_reason']}",
        f"node exits: {len(report['node_exits'])}"
        + (f" {report['node_exits']}" if report["node_exits"] else ""),
        f"efforts checked {report['efforts_checked']}: non-finite or over the limit "
        f"{report['bad_efforts']}; states checked {report['states_checked']}: non-finite "
        f"{report['non_finite_states']}; the monitor heard "
        f"{100 * report['monitor_heard_share']:.1f} % of the states the plants logged "
        f"publishing (≥ {100 * MONITOR_HEARD_SHARE:.0f} %)",
        f"fuzzed {sum(report['fuzzed'].values())} messages {report['fuzzed']} = "
        f"{100 * report['fuzzed_fraction']:.1f} % of the incoming ones",
        f"restarts {len(report['restarts'])}: " + ", ".join(
            f"{r['node']}/{r['signal']}@{r['plant_time_s']:.0f}s" for r in report["restarts"]),
        f"fine motion took the arm from a silent owner "
        f"{len(report['fine_motion_takeovers_plant_s'])} times" + "".join(
            f" @{t:.0f}s" for t in report["fine_motion_takeovers_plant_s"]),
        f"tasks {report['tasks']}: not hit by a restart {report['tasks_not_hit']}, succeeded "
        f"{report['tasks_not_hit_succeeded']} ({100 * report['success_rate_not_hit']:.2f} %)",
        f"tasks hit by a restart {len(report['tasks_hit_by_restart'])}: " + ", ".join(
            f"#{t['index']} {t['status']}" for t in report["tasks_hit_by_restart"]),
        f"max excursion outside the swath {report['max_excursion_outside_swath_rad']:.4f} rad "
        f"(velocity {report['max_velocity_excursion_rads']:.3f} rad/s)",
    ]
    if report.get("by_plant"):
        lines.append("not hit by a restart, by plant: " + "; ".join(
            f"{label}: {v['succeeded']}/{v['tasks_not_hit']} succeeded ({v['recovered']} "
            f"recovered by fine motion)" for label, v in report["by_plant"].items()
            if v["tasks_not_hit"]))
    if report["failed_not_hit"]:
        lines.append(f"failed, not hit by a restart: {report['failed_not_hit']}")
    losses = report.get("lost_moves", [])
    lines.append(f"lost moves (event lost) {len(losses)} of {report.get('moves_started', 0)} "
                 f"tasks; holds in a swath cell: {sum(bool(x['hold_cell']) for x in losses)}")
    for loss in losses[:40]:
        state = [round(x, 3) for x in loss["state"] or []]
        lines.append(f"  {loss['target_id']} {loss['phase']} cell {loss['current_cell']} step "
                     f"{loss['step']} move step {loss['move_step']} state {state} hold cell "
                     f"{loss['hold_cell']}{' (mismatch)' if loss.get('mismatch') else ''}")
    deferred = report.get("deferred_tasks", [])
    lines.append(f"targets deferred {len(report.get('deferrals', []))}; tasks deferred "
                 f"{len(deferred)}, succeeded {sum(t['status'] == 'succeeded' for t in deferred)}")
    flight = report.get("task_in_flight")
    if flight is not None:
        lines.append(f"task in flight at the end: #{flight['index']}, "
                     f"{flight['plant_s_since_previous_result']:.1f} s of plant time after the "
                     f"previous result; its target heard at "
                     f"{flight['target_heard_plant_s']} s; the controller's last status on it: "
                     f"{flight['controller_last_status']}; release requests in the run "
                     f"{report.get('release_requests')}")
    if report["recorded"] or report["recordings"]:
        published, recorded = report["published_counted"], report["recorded"]
        lines.append("messages recorded / counted by an independent subscriber:")
        for topic in sorted(set(published) | set(recorded)):
            lines.append(f"  {topic:<36} {recorded.get(topic, 0):>9} / "
                         f"{published.get(topic, 0):>9}")
        lines.append(f"  recordings: {report['recordings']}")
    lines.append("OK" if report["ok"] else "FAILED")
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--counter"]:               # the independent counter's process
        ros_args = argv[argv.index("--ros-args") + 1:] if "--ros-args" in argv else []
        return run_counter(argv[1], ros_args, times="--times" in argv)
    parser = argparse.ArgumentParser(prog="soak", description=__doc__.split("\n\n")[0])
    parser.add_argument("--plant-hours", type=float, default=1.0,
                        help="plant time to run (hours; default 1)")
    parser.add_argument("--robot", default=None,
                        help="the robot (default: the tables', else pendulum); without "
                             "--tables its shipped compile config, config/<robot>.yaml, is "
                             "compiled into --out-dir")
    parser.add_argument("--tables", type=Path, default=None,
                        help="table file (default: compile the robot's config, e.g. "
                             "config/pendulum.yaml or config/puma560.yaml)")
    parser.add_argument("--out-dir", type=Path, default=Path("build/soak"),
                        help="recordings, logs and the task file go here")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--fuzz-fraction", type=float, default=0.1)
    parser.add_argument("--restart-every-s", type=float, default=120.0,
                        help="plant seconds between node restarts (0: none)")
    parser.add_argument("--fuzz-kinds", nargs="+", default=list(Monitor.KINDS),
                        choices=sorted(set(Monitor.KINDS)), help="what to fuzz")
    parser.add_argument("--no-record", action="store_true")
    parser.add_argument("--domain-id", type=int, default=None)
    parser.add_argument("--wall-limit-s", type=float, default=None)
    parser.add_argument("--watchdog-s", type=float, default=0.5,
                        help="wall-clock time-outs of the lockstep loop (s; a starved node "
                             "fires them: a state sent again, a zero command)")
    parser.add_argument("--mismatch-share", type=float, default=None,
                        help="the last share of the plant time on a mismatched plant (the "
                             "PUMA: 2 kg payload + published friction; default 0.5 for the "
                             "PUMA, 0 for the pendulum, which has none)")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    from cell_tables.errors import CellMappingError
    try:
        return _soak_command(parser, args)
    except CellMappingError as exc:         # bad tables or config: say why, no traceback
        print(f"soak: error: {exc}", file=sys.stderr)
        return 2


def _soak_command(parser, args) -> int:
    tables = args.tables
    if tables is not None and args.robot is not None:
        from cell_tables.pipeline.tablefile import table_meta
        from cell_tables.resources import robot_name
        meta = table_meta(tables)["model"]
        held = robot_name(meta["kind"], meta["params"])
        if held != args.robot:
            parser.error(f"--robot {args.robot}: expected tables of that robot; {tables} "
                         f"holds {held!r}")
    if tables is None:
        # The one compile command, on the robot's shipped config (a robot is its files).
        from cell_tables.resources import config_dir, read_yaml_mapping
        robot = args.robot or "pendulum"
        config = config_dir() / f"{robot}.yaml"
        if not config.is_file():
            parser.error(f"--robot {robot}: no compile config {config}")
        args.out_dir.mkdir(parents=True, exist_ok=True)
        subprocess.run([str(Path(sys.executable).parent / "compile_tables"), "--config",
                        str(config), "--out-dir", str(args.out_dir)], check=True)
        tables = args.out_dir / read_yaml_mapping(config, "a compile config")["output"][
            "table_file"]
    report = run_soak(tables, plant_hours=args.plant_hours, out_dir=args.out_dir,
                      seed=args.seed, fuzz_fraction=args.fuzz_fraction,
                      restart_every_s=args.restart_every_s, record=not args.no_record,
                      domain_id=args.domain_id, wall_limit_s=args.wall_limit_s,
                      progress=lambda line: print(line, flush=True),
                      fuzz_kinds=tuple(args.fuzz_kinds), mismatch_share=args.mismatch_share,
                      watchdog_s=args.watchdog_s)
    print(format_report(report))
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=1, default=str))
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
