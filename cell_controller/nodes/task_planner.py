"""task_planner: sends a sequence of targets from a YAML file and waits for each arrival.

Each task is published as a one-point ``trajectory_msgs/JointTrajectory`` (latched) with
``header.frame_id`` = ``"<index>:<name>"``, the id the controller's status echoes, and
``header.stamp`` = the plant time at which it takes effect: ``activation_lead_s`` after the
previous task settled (``first_activation_s`` for the first), so that a lockstep run is the
same every time. A task succeeds when the controller reports arrival and (``settle: true``)
fine motion reports the state settled at the target; it fails when the target is rejected or
lost, or when ``timeout_s`` of plant time passes from the move's start (from the target's
activation while the controller has not started it: a controller that never heard the target,
or died holding it, does not stall the list; the plant time comes from either node's status). A
lost move that the controller hands to fine motion towards the target (its ``on_lost: target``,
phase ``recovering``) succeeds when fine motion settles there, with ``recovered: true`` and no
arrival time in its result. A target the controller defers (the arm is where no move to it can
start yet) is waited for, and its result lists the reasons (``deferred``). Results go to
``/task_planner/result`` (JSON) and the log.

A tasks file lists ``tasks`` (each a ``position``, optionally ``name``, ``velocity``,
``timeout_s``), or is a tour of named rest ``configurations`` with ``moves`` ``[from, to]``
(as ``config/puma560_tasks.yaml``): each move is a task to its ``to`` configuration, named
``<from>_to_<to>``, and each must start where the previous one ended.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import yaml
from builtin_interfaces.msg import Time
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from cell_controller.ros import common as rc
from cell_tables.errors import ConfigError

_TASK_KEYS = {"name", "position", "velocity", "timeout_s"}
_FILE_KEYS = {"joints", "timeout_s", "settle", "tasks"}
#: A tour file's keys instead of ``tasks`` (``move_range_rad`` is the compiler's check).
_TOUR_KEYS = {"configurations", "moves", "move_range_rad"}
#: Controller status phases that end a task (cell_controller.core.supervisor.StatusPhase).
_NEVER_IN_EFFECT = {"rejected", "superseded"}
_FAILED = {"unreachable", "outside_swath", "preempted", "stopped"}
#: Lost, and fine motion takes the arm to the target: the task ends at its settling.
_RECOVERING = "recovering"
#: Accepted, but waiting for the arm to be where a move to it can start (event, phase
#: pending): the task goes on; its result lists the reasons (``deferred``).
_DEFERRED = "deferred"


def load_tasks(path):
    """Read a tasks file; unknown keys are errors naming the key and the file."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read tasks: {exc}") from exc
    if isinstance(doc, dict) and "moves" in doc and "tasks" not in doc:
        doc = _tour_as_tasks(doc, path)
    if not isinstance(doc, dict) or not isinstance(doc.get("tasks"), list):
        raise ConfigError(f"{path}: expected a mapping with a 'tasks' list (or "
                          f"'configurations' and 'moves')")
    unknown = sorted(set(doc) - _FILE_KEYS)
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) {unknown}; expected {sorted(_FILE_KEYS)}")
    joints = list(doc.get("joints", []))
    tasks = []
    for i, task in enumerate(doc["tasks"]):
        if not isinstance(task, dict):
            raise ConfigError(f"{path}: task {i}: expected a mapping instead of {task!r}")
        extra = sorted(set(task) - _TASK_KEYS)
        if extra or "position" not in task:
            raise ConfigError(f"{path}: task {i}: unknown key(s) {extra} or no 'position'")
        if len(task["position"]) != len(joints):
            raise ConfigError(f"{path}: task {i}: expected {len(joints)} positions instead of "
                              f"{len(task['position'])}")
        tasks.append({"name": str(task.get("name", f"task{i}")),
                      "position": [float(x) for x in task["position"]],
                      "velocity": [float(x) for x in task.get("velocity", [0.0] * len(joints))],
                      "timeout_s": float(task.get("timeout_s", doc.get("timeout_s", 5.0)))})
    return joints, bool(doc.get("settle", True)), tasks


def _tour_as_tasks(doc, path) -> dict:
    """A tour file (configurations, moves) as a plain tasks document."""
    unknown = sorted(set(doc) - (_FILE_KEYS - {"tasks"}) - _TOUR_KEYS)
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) {unknown}; expected "
                          f"{sorted((_FILE_KEYS - {'tasks'}) | _TOUR_KEYS)}")
    configurations, moves = doc.get("configurations"), doc["moves"]
    if not isinstance(configurations, dict) or not isinstance(moves, list):
        raise ConfigError(f"{path}: expected 'configurations' (a mapping name: position) and "
                          f"'moves' (a list of [from, to])")
    tasks, at = [], None
    for i, move in enumerate(moves):
        if not (isinstance(move, list) and len(move) == 2
                and all(name in configurations for name in move)):
            raise ConfigError(f"{path}: moves[{i}]: expected [from, to] of configurations "
                              f"{sorted(configurations)} instead of {move!r}")
        if at is not None and move[0] != at:
            raise ConfigError(f"{path}: moves[{i}] starts at {move[0]!r}, not where the tour "
                              f"is ({at!r})")
        at = move[1]
        tasks.append({"name": f"{move[0]}_to_{move[1]}", "position": configurations[move[1]]})
    plain = {k: v for k, v in doc.items() if k in _FILE_KEYS}
    return {**plain, "tasks": tasks}


class TaskPlanner(Node):
    def __init__(self, **kwargs):
        super().__init__("task_planner", **kwargs)
        tasks_file = rc.declare(self, "tasks_file", "", "tasks YAML", read_only=True)
        if not tasks_file:
            raise ConfigError("parameter tasks_file is required")
        self.joints, self.settle, self.tasks = load_tasks(tasks_file)
        self.exit_when_done = rc.declare(self, "exit_when_done", False,
                                         "end the process when the task list is done (exit "
                                         "status 0 if every task succeeded)", read_only=True)
        self.wall_timeout_s = rc.declare(self, "wall_timeout_s", 60.0,
                                         "per-task guard in wall time (s), for a dead system",
                                         range_=(0.1, 3600.0))
        self.activation_lead_s = rc.declare(self, "activation_lead_s", 0.1,
                                            "a target takes effect this long (plant time) "
                                            "after the previous one settled (s)",
                                            range_=(0.0, 60.0))
        self.first_activation_s = rc.declare(self, "first_activation_s", 0.5,
                                             "plant time at which the first target takes "
                                             "effect (s)", range_=(0.0, 3600.0))
        self.wait_for_subscribers = rc.declare(
            self, "wait_for_subscribers", 0, "the first target waits until this many "
            "subscribers listen on the target topic (a recorder or monitor in another process "
            "would miss targets sent before it is matched)", range_=(0, 100), read_only=True)
        self.executor_kind = rc.declare_executor(self)
        rc.honour_parameters(self, {
            "wall_timeout_s": lambda v: lambda: setattr(self, "wall_timeout_s", float(v)),
            "activation_lead_s": lambda v: lambda: setattr(self, "activation_lead_s",
                                                           float(v)),
            "first_activation_s": lambda v: lambda: setattr(self, "first_activation_s",
                                                            float(v))})
        self.results = []
        self.done = False
        self.exit_status = 0
        self.latest_plant_ns = 0
        self.index = -1
        self._current = None
        self._controller_ready = False
        self.target_pub = self.create_publisher(JointTrajectory, rc.TARGET, rc.LATCHED_QOS)
        self.result_pub = self.create_publisher(String, rc.TASK_RESULT, rc.EVENT_QOS)
        self.create_subscription(String, rc.CONTROLLER_STATUS, self._on_controller,
                                 rc.EVENT_QOS)
        self.create_subscription(String, rc.FINE_STATUS, self._on_fine, rc.EVENT_QOS)
        self.create_timer(0.01, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))

    # ----------------------------------------------------------------- task flow
    def _send_next(self, after_ns=None):
        self.index += 1
        if self.index >= len(self.tasks):
            self.done = True
            self.exit_status = int(not all(r["status"] == "succeeded" for r in self.results))
            summary = {"done": True, "succeeded": sum(r["status"] == "succeeded"
                                                      for r in self.results),
                       "tasks": len(self.results)}
            self.result_pub.publish(rc.json_message(summary))
            self.get_logger().info(f"all tasks done: {summary['succeeded']}/{summary['tasks']}"
                                   f" succeeded")
            return
        task = self.tasks[self.index]
        task_id = f"{self.index}:{task['name']}"
        self._current = {"task": task, "id": task_id, "started_ns": None, "arrived": None,
                         "latest_ns": None, "wall": time.monotonic(), "phase": None}
        msg = JointTrajectory(joint_names=list(self.joints), points=[JointTrajectoryPoint(
            positions=task["position"], velocities=task["velocity"])])
        msg.header.frame_id = task_id
        lead_ns = int(self.activation_lead_s * 1e9)
        activation_ns = (max(int(self.first_activation_s * 1e9), self.latest_plant_ns + lead_ns)
                         if self.index == 0 else
                         (after_ns if after_ns is not None else self.latest_plant_ns) + lead_ns)
        msg.header.stamp = rc.ns_to_stamp(activation_ns, Time)
        self._current["activation_ns"] = activation_ns
        self.target_pub.publish(msg)
        self.get_logger().info(f"task {task_id}: target {task['position']}")

    def _finish(self, status, reason, after_ns=None, **extra):
        current = self._current
        result = {"index": self.index, "name": current["task"]["name"], "status": status,
                  "reason": reason, "target": current["task"]["position"], **extra}
        if current.get("deferred"):
            result["deferred"] = current["deferred"]
        self.results.append(result)
        self.result_pub.publish(rc.json_message(result))
        # One call site per severity: rclpy refuses a severity change at one call site.
        if status == "succeeded":
            self.get_logger().info(f"task {current['id']}: {status} ({reason})")
        else:
            self.get_logger().error(f"task {current['id']}: {status} ({reason})")
        self._current = None
        self._send_next(after_ns)

    def _tick(self):
        if self.done:
            return
        if self._current is None:
            # Only the first target waits for listeners: the latched topic keeps one message,
            # so a listener matched late would miss every target sent before it but the last.
            if self._controller_ready and (
                    self.index >= 0 or
                    self.target_pub.get_subscription_count() >= self.wait_for_subscribers):
                self._send_next()
            return
        if time.monotonic() - self._current["wall"] > self.wall_timeout_s:
            self._finish("timeout", f"no result within {self.wall_timeout_s} s of wall time")

    def _plant_time_check(self, stamp_ns):
        """Time the task out on the plant clock: ``timeout_s`` from the move's start, or, for a
        task the controller has not started (it never heard the target, or it died holding
        it), from the target's activation: no task waits on the wall-clock guard alone while
        the plant runs."""
        current = self._current
        current["latest_ns"] = stamp_ns
        self.latest_plant_ns = max(self.latest_plant_ns, stamp_ns)
        timeout_s = current["task"]["timeout_s"]
        if current["started_ns"] is not None:
            if (stamp_ns - current["started_ns"]) * 1e-9 > timeout_s:
                self._finish("timeout", f"{timeout_s} s of plant time passed")
                return True
        elif (stamp_ns - current["activation_ns"]) * 1e-9 > timeout_s:
            self._finish("timeout", f"not started {timeout_s} s of plant time after the target "
                                    f"took effect (the controller's last phase for it: "
                                    f"{current['phase']})")
            return True
        return False

    # ----------------------------------------------------------------- status
    def _on_controller(self, msg: String):
        status = json.loads(msg.data)
        self._controller_ready = True
        self.latest_plant_ns = max(self.latest_plant_ns, status.get("stamp_ns", 0))
        current = self._current
        if current is None or status.get("target_id") != current["id"]:
            return
        if status.get("target_started_ns") is not None and current["started_ns"] is None:
            current["started_ns"] = status["target_started_ns"]
        # Every status names its own target's phase (a received target is "pending").
        phase = current["phase"] = status.get("phase")
        if self._plant_time_check(status["stamp_ns"]):
            return
        if phase in _NEVER_IN_EFFECT:
            self._finish("rejected", status["message"])
        elif phase in _FAILED or (phase == _RECOVERING and not self.settle):
            self._finish("failed", status["message"], replans=status.get("replans"))
        elif phase == _RECOVERING:
            current["arrived"], current["recovered"] = status, True
        elif status["event"] == _DEFERRED:
            # Accepted, waiting for the arm (not a failure): the result says it waited.
            current.setdefault("deferred", []).append(status.get("reason"))
        elif status["event"] == "arrived":
            current["arrived"] = status
            if not self.settle:
                self._finish("succeeded", "arrived", **self._times(status["stamp_ns"]))

    def _on_fine(self, msg: String):
        status = json.loads(msg.data)
        self.latest_plant_ns = max(self.latest_plant_ns, status.get("stamp_ns", 0))
        current = self._current
        if current is None or "stamp_ns" not in status:
            return
        # Fine motion's clock times the task out too (it holds the arm while the controller
        # is silent, e.g. restarting).
        if self._plant_time_check(status["stamp_ns"]):
            return
        if current["arrived"] is None or "settled" not in status:
            return
        target = list(current["task"]["position"]) + list(current["task"]["velocity"])
        same_target = len(status["target"]) == len(target) and all(
            abs(a - b) < 1e-9 for a, b in zip(status["target"], target))
        if status["active"] and same_target and status["settled"]:
            recovered = current.get("recovered", False)
            self._finish("succeeded", "lost, then settled by fine motion" if recovered
                         else "arrived and settled", after_ns=status["stamp_ns"],
                         settle_time_s=(status["stamp_ns"] - current["started_ns"]) * 1e-9,
                         position_error=status["position_error"],
                         **self._times(current["arrived"]["stamp_ns"]))

    def _times(self, arrival_ns):
        current = self._current
        recovered = current.get("recovered", False)
        times = {"arrival_time_s": None if recovered else
                 (arrival_ns - current["started_ns"]) * 1e-9,
                 "replans": current["arrived"]["replans"] if current["arrived"] else None}
        if recovered:
            times["recovered"] = True
        return times


def main(args=None):
    return rc.run_node(TaskPlanner, args, usage=rc.node_usage('task_planner', TaskPlanner),
                       until=lambda node: node.exit_when_done and node.done)


if __name__ == "__main__":
    raise SystemExit(main())
