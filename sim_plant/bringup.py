"""bringup: plant, controller, fine motion, planner (and recorder) in one process.

Usage::

    bringup --tables T.npz --tasks config/tasks.yaml [--record run.mcap] [--plots DIR]
            [--plant-param payload_kg=0.15 ...] [--policy nominal] [--real-time]
            [--executor events|single]

The nodes are composed in one executor (as ros2/examples ``composed.py``): rclpy.experimental's
EventsExecutor (the default: its C++ event queue dispatches a callback in a fraction of the
SingleThreadedExecutor's time, which rebuilds a wait set over every entity of the five nodes
at each spin: the PUMA's lockstep 3.1× against 1.1× real time, 6.6 against 1.8 plant seconds
per CPU second; a test runs both and gets the same run bit for bit), or with ``--executor
single`` the SingleThreadedExecutor; the plant runs in lockstep simulated time unless ``--real-time``. Prints a per-task summary and
exits 0 when every task succeeded. Start it with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (the
repository's scripts do).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException, ShutdownException
from rclpy.parameter import Parameter

from cell_controller.core.period_budget import freeze_heap
from cell_controller.nodes.cell_controller import CellControllerNode
from cell_controller.nodes.fine_motion import FineMotionNode
from cell_controller.nodes.task_planner import TaskPlanner
from cell_controller.ros import common as rc
from cell_tables.errors import CellMappingError, ConfigError
from cell_tables.pipeline.tablefile import table_meta
from cell_tables.resources import config_dir, nodes_params_file, robot_name, tasks_file
from sim_plant.plant import SimPlant


def default_config_dir() -> Path:
    return config_dir()


_NODE_NAMES = {"SimPlant": "sim_plant", "CellControllerNode": "cell_controller",
               "FineMotionNode": "fine_motion", "TaskPlanner": "task_planner",
               "Recorder": "recorder"}


#: Wall-clock time-outs relaxed in single-process lockstep runs (see build_nodes).
_LOCKSTEP_WATCHDOGS = {"cell_controller": {"state_timeout_s": 60.0, "release_retry_s": 60.0},
                       "fine_motion": {"state_timeout_s": 60.0, "takeover_timeout_s": 60.0},
                       "sim_plant": {"lockstep_timeout_s": 60.0}}


def build_nodes(tables, tasks, *, params_file=None, plant_overrides=(), policy=None,
                lockstep=True, record=None, recorder_options=None, context=None,
                extra_overrides=None, executor="single"):
    """The demo's nodes, configured; returns a dict name → node (not yet spinning).

    ``extra_overrides`` maps a node name to more parameter overrides for it; ``executor``
    names the executor they will be spun by (the events executor delivers no message info).
    """
    if params_file is None:           # the file shipped for the tables' robot
        model = table_meta(tables)["model"]
        params_file = nodes_params_file(robot_name(model["kind"], model["params"]))
    cli = ["--ros-args", "--params-file", str(params_file)]
    extra_overrides = dict(extra_overrides or {})
    if lockstep:
        # One process, one executor, simulated time: a state stream cannot go stale without
        # the whole process stalling, so the wall-clock watchdogs could only misfire (on a
        # loaded machine). Each misfire is an extra, unstamped command that the plant takes as
        # the next state's, and every command after it lands one step late.
        for name, timeouts in _LOCKSTEP_WATCHDOGS.items():
            extra_overrides[name] = {**timeouts, **extra_overrides.get(name, {})}

    if executor not in EXECUTORS:
        raise ConfigError(f"executor: expected one of {sorted(EXECUTORS)} instead of "
                          f"{executor!r}")

    def make(cls, overrides):
        name = cls.__name__
        # Every node knows the executor it is spun by (fine_motion subscribes accordingly).
        overrides = {"executor": EXECUTORS[executor], **overrides,
                     **extra_overrides.get(_NODE_NAMES.get(name, name), {})}
        return cls(cli_args=cli, context=context,
                   parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])

    nodes = {}
    if record is not None:
        from cell_controller.recording.recorder import Recorder

        # First, so that it is listening before anything is published.
        nodes["recorder"] = make(Recorder, {"output": str(record), **(recorder_options or {})})
    plant = {"lockstep": lockstep, **dict(plant_overrides)}
    # In lockstep the plant starts once the controllers (and the recorder) listen.
    plant["wait_for_subscribers"] = 2 + (record is not None)
    nodes["sim_plant"] = make(SimPlant, plant)
    controller = {"tables_file": str(tables)}
    if policy:
        controller["policy"] = policy
    nodes["cell_controller"] = make(CellControllerNode, controller)
    nodes["fine_motion"] = make(FineMotionNode, {"tables_file": str(tables)})
    nodes["task_planner"] = make(TaskPlanner, {"tasks_file": str(tasks)})
    return nodes


#: ``--executor`` → the node parameter ``executor`` (cell_controller.ros.common).
EXECUTORS = {"single": "single_threaded", "events": "events"}


def make_executor(kind: str = "single", context=None):
    """``single``: rclpy's SingleThreadedExecutor; ``events``: rclpy.experimental's
    EventsExecutor (callbacks straight from the middleware's events, no wait set)."""
    if kind not in EXECUTORS:
        raise ConfigError(f"executor: expected one of {sorted(EXECUTORS)} instead of "
                          f"{kind!r}")
    return rc.make_executor(EXECUTORS[kind], context)


def run_until_done(nodes, wall_timeout_s: float, context=None, executor: str = "single",
                   timings: dict | None = None) -> bool:
    """Spin the nodes in one executor until the planner is done; False on wall time-out.
    ``timings``, if given, gets the wall seconds of the run (``loop_s``: until the planner
    is done) and of the drain after it (``drain_s``: messages in flight reach the recorder)."""
    spinner = make_executor(executor, context)
    for node in nodes.values():
        spinner.add_node(node)
    planner = nodes["task_planner"]
    started = time.monotonic()
    deadline = started + wall_timeout_s
    try:
        while not planner.done and time.monotonic() < deadline:
            spinner.spin_once(timeout_sec=0.1)
        looped = time.monotonic()
        nodes["sim_plant"].stop()       # the run is over: no more states, so it goes quiet
        drain(spinner, nodes)
        if timings is not None:
            timings.update(loop_s=looped - started, drain_s=time.monotonic() - looped)
    finally:
        spinner.shutdown()
    return planner.done


def _activity(nodes) -> tuple:
    """Counters that move whenever a message of the run is taken (for draining)."""
    plant, recorder = nodes.get("sim_plant"), nodes.get("recorder")
    return (plant.commands_seen if plant else 0,
            sum(recorder.counts.values()) if recorder else 0,
            len(nodes["task_planner"].results) if "task_planner" in nodes else 0)


def drain(executor, nodes, quiet_s: float = 0.3, max_s: float = 3.0) -> None:
    """Spin until nothing has moved for ``quiet_s``: messages in flight reach the recorder."""
    end = time.monotonic() + max_s
    last_work, seen = time.monotonic(), _activity(nodes)
    while time.monotonic() < end and time.monotonic() - last_work < quiet_s:
        try:
            executor.spin_once(timeout_sec=0.05)
        except (ShutdownException, ExternalShutdownException):
            return
        now = _activity(nodes)
        if now != seen:
            seen, last_work = now, time.monotonic()


def format_summary(results) -> str:
    name_width = max([24] + [len(r["name"]) for r in results])
    lines = [f"{'#':>3} {'task':<{name_width}} {'result':<10} {'arrival':>8} {'settled':>8} "
             f"{'replans':>7} {'|Δq| final':>10}"]

    def fmt(result, key, spec, width, unit=""):
        # A missing value is a dash under its column (a recovered task has no arrival).
        value = result.get(key)
        return f"{format(value, spec)}{unit}" if value is not None else f"{'-':>{width}}"

    for r in results:
        lines.append(f"{r['index']:>3} {r['name']:<{name_width}} {r['status']:<10} "
                     f"{fmt(r, 'arrival_time_s', '7.2f', 8, 's')} "
                     f"{fmt(r, 'settle_time_s', '7.2f', 8, 's')} "
                     f"{fmt(r, 'replans', '>7', 7)} {fmt(r, 'position_error', '10.4f', 10)}")
    ok = sum(r["status"] == "succeeded" for r in results)
    lines.append(f"{ok}/{len(results)} tasks succeeded")
    return "\n".join(lines)


def _plant_params(items) -> dict:
    """``NAME=VALUE`` strings (VALUE in YAML) → the plant's ``model.NAME`` overrides."""
    import yaml

    overrides = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise ConfigError(f"--plant-param: expected NAME=VALUE instead of {item!r}")
        try:
            overrides[f"model.{name}"] = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--plant-param {name}: unreadable value {text!r}: {exc}") from exc
    return overrides


def arm_plant_overrides(meta: dict, tasks) -> dict:
    """sim_plant's ``model_config`` and ``initial_position`` for an arm's tables (``meta``,
    :func:`table_meta`): the compile config the tables name (``info.source``) where it still
    gives the tables' model, and the first move's start of the arm task file ``tasks``. So a
    new arm runs on any arm's node parameters (the UR5's): the plant is the tables' robot,
    at the tour's start. {} for other tables, or where the config is gone or changed."""
    from cell_tables.arm import load_arm_tasks
    from cell_tables.models import model_from_config, model_from_file

    model = meta.get("model", {})
    source = (meta.get("info") or {}).get("source")
    if model.get("kind") != "serial_arm" or not source or not Path(source).is_file():
        return {}
    try:
        config = Path(source).resolve()
        tables_model = model_from_config(model["kind"], model["params"])
        if model_from_file(config).params() != tables_model.params():
            return {}
        first = load_arm_tasks(tasks, tables_model.position_limits_rad).tasks[0]
    except CellMappingError:
        return {}
    return {"model_config": str(config), "initial_position": list(first.start_rad)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="bringup", description=__doc__.split("\n\n")[0])
    parser.add_argument("--tables", type=Path, required=True)
    parser.add_argument("--tasks", type=Path, default=None)
    parser.add_argument("--params-file", type=Path, default=None,
                        help="node parameters (default: the file shipped for the tables' "
                             "robot, config/nodes.yaml or config/puma560_nodes.yaml)")
    parser.add_argument("--record", type=Path, default=None, help="write the run to this .mcap")
    parser.add_argument("--plots", type=Path, default=None, help="write plots of the run here")
    parser.add_argument("--policy", choices=["generalized", "nominal"], default=None)
    parser.add_argument("--plant-param", action="append", default=[], metavar="NAME=VALUE",
                        help="model mismatch, any model: the plant's model.NAME parameter "
                             "(VALUE in YAML, e.g. payload_kg=2.0 or "
                             "viscous_friction_nms=[5.8,9.5,4.0]); repeatable")
    parser.add_argument("--peers", action="store_true",
                        help="with --record and --plots, for an arm: also run the TOPP-RA "
                             "straight line and the rollout servo in process on the same "
                             "moves and print them beside this run")
    parser.add_argument("--real-time", action="store_true", help="wall-clock plant, no lockstep")
    parser.add_argument("--wall-timeout-s", type=float, default=600.0)
    parser.add_argument("--executor", choices=sorted(EXECUTORS), default="events",
                        help="events (rclpy.experimental.EventsExecutor, default) or single "
                             "(SingleThreadedExecutor)")
    args = parser.parse_args(argv)
    try:
        meta = table_meta(args.tables)
        model = meta["model"]
        robot = robot_name(model["kind"], model["params"])
        overrides = _plant_params(args.plant_param)
    except (CellMappingError, KeyError, TypeError) as exc:
        print(f"bringup: error: {exc}", file=sys.stderr)
        return 2
    tasks = args.tasks or tasks_file(robot)
    overrides = {**arm_plant_overrides(meta, tasks), **overrides}
    rclpy.init()
    try:
        nodes = build_nodes(args.tables, tasks,
                            params_file=args.params_file or nodes_params_file(robot),
                            plant_overrides=overrides, policy=args.policy,
                            lockstep=not args.real_time, record=args.record,
                            executor=args.executor)
    except CellMappingError as exc:
        print(f"bringup: error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    freeze_heap()              # as run_node does for a node on its own (period_budget)
    t0, cpu0 = time.monotonic(), time.process_time()
    finished, timings = False, {}
    try:
        finished = run_until_done(nodes, args.wall_timeout_s, executor=args.executor,
                                  timings=timings)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in reversed(list(nodes.values())):
            node.destroy_node()      # the recorder finalises its file here
        rclpy.try_shutdown()
    wall_s, cpu_s = time.monotonic() - t0, time.process_time() - cpu0
    planner = nodes["task_planner"]
    print(format_summary(planner.results))
    plant = nodes["sim_plant"]
    # The CPU time too: on a busy machine the wall time says more about the others. The
    # loop's rate apart: after it the plant is stopped, and the drain (at least 0.3 s quiet)
    # and the recording's close are fixed costs, a quarter of a PUMA run's wall.
    plant_s, loop_s = plant.time_ns * 1e-9, timings.get("loop_s", wall_s)
    print(f"plant time {plant_s:.2f} s in {wall_s:.1f} s wall, {cpu_s:.1f} s CPU "
          f"({plant_s / max(wall_s, 1e-9):.1f}× real time, "
          f"{plant_s / max(cpu_s, 1e-9):.1f}× per CPU second, {args.executor} executor; "
          f"the loop {loop_s:.1f} s, {plant_s / max(loop_s, 1e-9):.1f}× real time, "
          f"then {wall_s - loop_s:.1f} s to drain and close)"
          + ("" if finished else "; STOPPED before the task list ended"))
    if args.record is not None:
        print(f"recording: {args.record}")
        if args.plots is not None:
            from cell_controller.offline.analysis import analyse_file
            report = analyse_file(args.record, tables_path=args.tables, plots_dir=args.plots)
            print(report.summary_text())
            print("plots: " + ", ".join(report.plots))
            if args.peers:
                from cell_controller.offline.puma_benchmark import peers_beside_run
                from cell_tables.pipeline.tablefile import open_tables
                print(peers_beside_run(report, open_tables(args.tables)))
    ok = finished and all(r["status"] == "succeeded" for r in planner.results)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
