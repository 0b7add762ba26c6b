"""rclpy helpers shared by the nodes: QoS profiles, topic names, parameters, the main idiom.

Imported by node modules only (the core never imports this).
"""

from __future__ import annotations

import inspect
import json
import sys
import time

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout, String

from cell_controller.core.period_budget import freeze_heap
from cell_tables.errors import CellMappingError, ConfigError

# Topic names, relative: a namespace (``--ros-args -r __ns:=/arm1``) or a remap puts two
# robots side by side in one graph. /clock stays absolute: ROS time reads it there.
JOINT_STATES = "joint_states"
EFFORT_COMMANDS = "effort_controller/commands"
TARGET = "cell_controller/joint_trajectory"
CONTROLLER_STATUS = "cell_controller/status"
HANDOFF = "cell_mapping/handoff"
RELEASE_REQUEST = "fine_motion/release"
FINE_STATUS = "fine_motion/status"
TASK_RESULT = "task_planner/result"
DIAGNOSTICS = "diagnostics"
CLOCK = "/clock"

#: The label of an effort command's one layout dimension, followed by the stamp (ns) of the
#: state the command answers. Consumers that take the plain array (forward_command_controller)
#: ignore the layout; a lockstep sim_plant steps only on the answer to the state it awaits, so
#: a late answer, or a second answer to a state sent again, is never taken for the next state's.
ANSWERS_STAMP_LABEL = "answers_stamp_ns="

CELL_CONTROLLER = "cell_controller"
FINE_MOTION = "fine_motion"

#: State and command streams: reliable (a recorder sees every message), keep last 10.
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: Goals are latched: a controller started late still gets the last target.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: A latched target subscription keeps more than one sample: a late joiner is sent the last
#: target of every latched publisher on the topic at once, and with depth 1 the one that landed
#: last (another planner's, a bad one) took the place of the rest before they were read. Depth
#: is not part of QoS matching: the publishers keep theirs.
LATCHED_READER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                                reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Targets from a volatile publisher (``ros2 topic pub``'s default), as
#: joint_trajectory_controller subscribes: the system default QoS, depth 10.
TARGET_VOLATILE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.VOLATILE)
#: Status and handoff events: reliable, a late joiner gets the recent ones.
EVENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)


#: A writer's history does not take part in QoS matching, so a publisher of a per-period stream
#: can keep more than its readers ask for. It must: a reliable reader in another process that
#: misses a sample (a starved recorder) gets it repaired only while the writer still holds it,
#: and a keep-last-10 writer at a lockstep plant's rate has replaced it by then (a CI run lost
#: 114 of 601 commands and 95 of 546 fine-motion statuses). 1000 is the plant's own depth: its
#: lockstep waits for acknowledgements before half of that is outstanding.
DEEP_HISTORY_DEPTH = 1000


def deep_history(qos: QoSProfile) -> QoSProfile:
    """``qos`` with a history of :data:`DEEP_HISTORY_DEPTH` (the same matching)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEEP_HISTORY_DEPTH,
                      reliability=qos.reliability, durability=qos.durability)


#: The package's topics → (message type name, QoS the recorder subscribes with).
TOPIC_TYPES = {
    JOINT_STATES: ("sensor_msgs/msg/JointState", STREAM_QOS),
    EFFORT_COMMANDS: ("std_msgs/msg/Float64MultiArray", STREAM_QOS),
    TARGET: ("trajectory_msgs/msg/JointTrajectory", LATCHED_QOS),
    CONTROLLER_STATUS: ("std_msgs/msg/String", EVENT_QOS),
    FINE_STATUS: ("std_msgs/msg/String", EVENT_QOS),
    HANDOFF: ("sensor_msgs/msg/JointState", EVENT_QOS),
    RELEASE_REQUEST: ("std_msgs/msg/Header", EVENT_QOS),
    TASK_RESULT: ("std_msgs/msg/String", EVENT_QOS),
    DIAGNOSTICS: ("diagnostic_msgs/msg/DiagnosticArray", STREAM_QOS),
    CLOCK: ("rosgraph_msgs/msg/Clock", STREAM_QOS),
}


def message_class(type_name: str):
    """The Python class of ``pkg/msg/Type``."""
    import importlib
    package, _, name = type_name.replace("/msg/", "/").partition("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def qos_to_dict(qos) -> dict:
    """A QoSProfile as the plain dict :func:`cell_controller.recording.mcap_io.qos_yaml` takes."""
    def duration(d):
        ns = d.nanoseconds
        return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000} if ns > 0 else None

    def name(policy):
        return policy.name.lower() if policy.name != "SYSTEM_DEFAULT" else "system_default"

    return {"history": name(qos.history), "depth": qos.depth,
            "reliability": name(qos.reliability), "durability": name(qos.durability),
            "deadline": duration(qos.deadline), "lifespan": duration(qos.lifespan),
            "liveliness": name(qos.liveliness),
            "liveliness_lease_duration": duration(qos.liveliness_lease_duration),
            "avoid_ros_namespace_conventions": qos.avoid_ros_namespace_conventions}


def stamp_to_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int, stamp_cls):
    return stamp_cls(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def declare(node, name, default, description, *, read_only=False, range_=None):
    """Declare a parameter with a descriptor (description, range, read-only); return value."""
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if range_ is not None:
        lo, hi = range_
        if isinstance(default, float):
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                                  to_value=float(hi))]
        elif isinstance(default, int) and not isinstance(default, bool):
            descriptor.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi),
                                                     step=1)]
    return node.declare_parameter(name, default, descriptor).value


def honour_parameters(node, appliers: dict) -> None:
    """Honour ``ros2 param set`` for the parameters named in ``appliers``.

    ``appliers[name](value)`` validates the new value and returns a callable that applies it,
    or raises CellMappingError / ValueError / TypeError with the reason. A set is checked in
    full before anything is applied, so that a refused set changes nothing. Parameters declared
    read-only are refused by rclpy with its own reason; give every other parameter an
    applier.
    """
    from rcl_interfaces.msg import SetParametersResult

    def on_set(params):
        apply = []
        for param in params:
            if param.name in appliers:
                try:
                    apply.append(appliers[param.name](param.value))
                except (CellMappingError, ValueError, TypeError) as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
        for fn in apply:
            fn()
        return SetParametersResult(successful=True)

    node.honoured_parameters = frozenset(appliers)
    node.add_on_set_parameters_callback(on_set)


#: Executors a node can spin in (``executor`` parameter).
EXECUTORS = ("single_threaded", "events")


def declare_executor(node) -> str:
    """Declare the read-only ``executor`` parameter; return its value (checked)."""
    kind = declare(node, "executor", "single_threaded",
                   "executor run_node spins this node in: single_threaded, or events "
                   "(rclpy.experimental.EventsExecutor)", read_only=True)
    if kind not in EXECUTORS:
        raise ConfigError(f"executor: expected one of {EXECUTORS} instead of {kind!r}")
    return kind


def make_executor(kind: str = "single_threaded", context=None):
    """A SingleThreadedExecutor, or rclpy's experimental EventsExecutor (``events``)."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind == "single_threaded":
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    raise ConfigError(f"executor: expected one of {EXECUTORS} instead of {kind!r}")


def record_period(node, budget, elapsed_s: float) -> None:
    """Record a state callback's wall time in ``budget``
    (:class:`cell_controller.core.period_budget.PeriodBudget`); an overrun is logged."""
    if budget.record(elapsed_s):
        node.get_logger().warning(
            f"controller period overrun: a state callback took {elapsed_s * 1e3:.2f} ms > "
            f"{budget.period_s * 1e3:.2f} ms ({budget.overruns} of {budget.calls} so far)",
            throttle_duration_sec=1.0)


def period_diagnostics(node, budget):
    """A DiagnosticStatus of ``budget``'s counts (WARN once any callback overran)."""
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    return DiagnosticStatus(
        level=DiagnosticStatus.WARN if budget.overruns else DiagnosticStatus.OK,
        name=node.get_fully_qualified_name().lstrip("/") + "/period",
        message=f"{budget.overruns} of {budget.calls} state callbacks overran the "
                f"{budget.period_s * 1e3:g} ms period",
        hardware_id="cell_mapping_control",
        values=[KeyValue(key=k, value=v) for k, v in budget.summary().items()])


def json_message(payload: dict) -> String:
    return String(data=json.dumps(payload, separators=(",", ":")))


def wants_help(args, usage: str) -> bool:
    """``--help``/``-h`` before any ``--ros-args``: print ``usage`` and start nothing."""
    argv = list(sys.argv[1:] if args is None else args)
    if "--ros-args" in argv:
        argv = argv[:argv.index("--ros-args")]
    if "-h" in argv or "--help" in argv:
        print(usage.strip())
        return True
    return False


def node_usage(executable: str, node_cls) -> str:
    """Usage text of a node executable: its class docstring and the ROS arguments idiom."""
    doc = inspect.getdoc(sys.modules[node_cls.__module__]) or ""
    return (f"usage: ros2 run cell_mapping_control {executable} [--ros-args -p NAME:=VALUE "
            f"... -r __ns:=/NAMESPACE]\n\n{doc}\n\nParameters and their defaults: "
            f"config/nodes.yaml and the parameter table in docs/ros.md.")


def _wait_for_acks(node, timeout_s: float = 0.3) -> None:
    """Before a node goes, let every reliable subscriber acknowledge what it last sent: a
    writer destroyed with samples in flight drops them for the readers that had not taken
    them yet, so a recorder and another listener could end a run one message apart. At most
    ``timeout_s`` in all (a reader that died never acknowledges; loopback needs ms)."""
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout_s
    for publisher in list(node.publishers):
        left_s = deadline - time.monotonic()
        if left_s <= 0.0:
            node.get_logger().debug("shutdown: stopped waiting for acknowledgements")
            break
        try:
            publisher.wait_for_all_acked(Duration(nanoseconds=int(left_s * 1e9)))
        except Exception as exc:  # noqa: BLE001 — best effort while shutting down
            node.get_logger().debug(f"shutdown: no acknowledgement wait ({exc})")


def run_node(node_factory, args=None, until=None, usage: str | None = None) -> int:
    """The Jazzy main idiom, once: init, build the node, spin, clean up.

    ``until(node)``, if given, ends the spin when true and gives the exit status
    (``node.exit_status``, 0 if absent). With ``usage`` given, ``--help`` prints it and
    returns 0 before rclpy starts. The node spins in the executor its ``executor_kind``
    names (:func:`declare_executor`; single-threaded if absent). A node class with an
    ``on_shutdown()`` method gets it called on SIGINT or SIGTERM while the context is still
    up, so that it can leave the robot in a safe state. For every node SIGINT and SIGTERM only
    end the spin, between callbacks: rclpy's own handlers, which shut the context down first,
    are not installed (with them a signal landing while the executor builds its wait set
    raised "context is not valid" from rcl and the node exited 1).
    """
    if usage is not None and wants_help(args, usage):
        return 0
    graceful = callable(getattr(node_factory, "on_shutdown", None))
    stop = []                 # the signal that ended the spin (checked between callbacks)
    import signal

    from rclpy.signals import SignalHandlerOptions

    def interrupt(signum, frame):
        stop.append(signum)   # no exception: it could land inside a callback

    # Both, explicitly: a background process may have inherited SIGINT ignored.
    signal.signal(signal.SIGINT, interrupt)
    signal.signal(signal.SIGTERM, interrupt)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = node_factory()
        executor = make_executor(getattr(node, "executor_kind", "single_threaded"))
        freeze_heap()          # the tables and the node, out of the collector's reach
    except CellMappingError as exc:  # start-up misconfiguration: say why, exit non-zero
        rclpy.logging.get_logger("cell_mapping_control").fatal(str(exc))
        rclpy.try_shutdown()
        return 2
    executor.add_node(node)
    try:
        while rclpy.ok() and not stop and not (until is not None and until(node)):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if graceful and rclpy.ok():
            try:
                node.on_shutdown()
                executor.spin_once(timeout_sec=0.05)    # let the last messages go out
            except Exception as exc:  # noqa: BLE001 — shutting down: report, carry on
                node.get_logger().error(f"on_shutdown: {exc}")
        if rclpy.ok():
            _wait_for_acks(node)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return getattr(node, "exit_status", 0)


def effort_command(effort, stamp_ns: int) -> Float64MultiArray:
    """An effort command (one value per joint, N·m) answering the state stamped ``stamp_ns``."""
    data = [float(x) for x in effort]
    label = f"{ANSWERS_STAMP_LABEL}{int(stamp_ns)}"
    return Float64MultiArray(layout=MultiArrayLayout(dim=[MultiArrayDimension(
        label=label, size=len(data), stride=len(data))]), data=data)


def answered_stamp_ns(msg) -> int | None:
    """The stamp (ns) of the state an effort command answers; None when it does not say (a
    controller other than this package's) or says it unreadably."""
    for dim in msg.layout.dim:
        if dim.label.startswith(ANSWERS_STAMP_LABEL):
            try:
                return int(dim.label[len(ANSWERS_STAMP_LABEL):])
            except ValueError:
                return None
    return None
