"""Benchmarks of the online half (run by the ``benchmark`` command, never by the tests).

- controller: the core's decision per Δt — state → cell → schedule look-up → command —
  timed over the states of a closed-loop simulation of the default task set.
- latency: JointState published → effort command received, through rclpy between two
  processes (the real cell_controller node in a child process; this process plays the
  plant and fine motion), loopback-only discovery on a domain of its own.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cell_tables.resources import config_dir

REPO = Path(__file__).resolve().parents[2]


def _default_tables(config_path, tmp):
    from cell_tables.compile import compile_tables
    from cell_tables.config import load_compile_config
    from cell_tables.tablefile import load_tables, save_tables
    tables, _ = compile_tables(load_compile_config(config_path))
    path = save_tables(tables, Path(tmp) / "tables.npz")
    return load_tables(path), path


def _percentile(values, q):
    return float(np.percentile(np.asarray(values), q))


def bench_controller(config_path) -> list:
    from cell_controller.core.controller import CellController, Event
    with tempfile.TemporaryDirectory() as tmp:
        tables, _ = _default_tables(config_path, tmp)
    controller = CellController(tables)
    # The states at the decision instants of a closed loop (plant = model) over the task set.
    trips = closed_loop_trips(tables, "generalized", tables.model)
    times, on_plan = [], []
    for _ in range(20):
        for (_, q1), _, states in trips:
            controller.set_target((q1, 0.0))
            for state in states:
                t0 = time.perf_counter_ns()
                decision = controller.decide(state)
                if decision.input_index is not None:
                    controller.effort_of(decision.input_index)
                dt = time.perf_counter_ns() - t0
                times.append(dt)
                if decision.event is Event.ON_PLAN:
                    on_plan.append(dt)
    return [("controller decision (state → cell → command, core), all decisions",
             f"median {statistics.median(times) / 1e3:.2f} µs, p99 "
             f"{_percentile(times, 99) / 1e3:.2f} µs ({len(times)} decisions)", "≤ 5 µs"),
            ("controller decision, on-plan steps only (no replan)",
             f"median {statistics.median(on_plan) / 1e3:.2f} µs, p99 "
             f"{_percentile(on_plan, 99) / 1e3:.2f} µs", "")]


def bench_latency(samples: int = 3000, rate_hz: float = 200.0) -> list:
    """State → command round trip through rclpy between two processes."""
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST":
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"   # the network rule
    os.environ["ROS_DOMAIN_ID"] = str(150 + os.getpid() % 50)
    venv = str(Path(sys.executable).parent.parent)
    os.environ["AMENT_PREFIX_PATH"] = venv + (":" + os.environ["AMENT_PREFIX_PATH"]
                                              if os.environ.get("AMENT_PREFIX_PATH") else "")
    import rclpy
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, Header
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from cell_controller.ros import common as rc

    with tempfile.TemporaryDirectory() as tmp:
        _, tables_path = _default_tables(config_dir() / "pendulum.yaml", tmp)
        child = subprocess.Popen(
            [sys.executable, "-m", "cell_controller.nodes.cell_controller", "--ros-args", "-p",
             f"tables_file:={tables_path}", "--log-level", "warn"],
            cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)))
        rclpy.init()
        node = rclpy.create_node("latency_probe")
        received, releases = [], []
        node.create_subscription(Float64MultiArray, rc.EFFORT_COMMANDS,
                                 lambda m: received.append(time.perf_counter_ns()),
                                 rc.STREAM_QOS)
        node.create_subscription(Header, rc.RELEASE_REQUEST, releases.append, rc.EVENT_QOS)
        target_pub = node.create_publisher(JointTrajectory, rc.TARGET, rc.LATCHED_QOS)
        state_pub = node.create_publisher(JointState, rc.JOINT_STATES, rc.STREAM_QOS)
        handoff_pub = node.create_publisher(JointState, rc.HANDOFF, rc.EVENT_QOS)
        try:
            deadline = time.monotonic() + 30
            while state_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.05)
            target = JointTrajectory(joint_names=["pendulum_joint"], points=[
                JointTrajectoryPoint(positions=[1.2], velocities=[0.0])])
            target.header.frame_id = "latency"
            target_pub.publish(target)
            while not releases and time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.05)
            handoff = JointState()
            handoff.header.frame_id = rc.CELL_CONTROLLER
            handoff.header.stamp = rc.ns_to_stamp(-1, Time)
            handoff_pub.publish(handoff)
            period = 1.0 / rate_hz
            latencies = []
            # The state stays at the start: every message is answered (replanning each Δt).
            for k in range(samples + 50):
                msg = JointState(name=["pendulum_joint"], position=[-1.2], velocity=[0.0])
                msg.header.stamp = rc.ns_to_stamp((k + 1) * 10_000_000, Time)
                before = len(received)
                t0 = time.perf_counter_ns()
                state_pub.publish(msg)
                while len(received) == before and time.perf_counter_ns() - t0 < 1e9:
                    rclpy.spin_once(node, timeout_sec=0.001)
                if len(received) > before and k >= 50:       # 50 warm-up samples
                    latencies.append(received[-1] - t0)
                time.sleep(max(0.0, period - (time.perf_counter_ns() - t0) * 1e-9))
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
            child.terminate()
            child.wait(timeout=10)
    lat = np.asarray(latencies) / 1e6
    return [("state → command latency through rclpy, two processes (round trip)",
             f"median {np.median(lat):.3f} ms, p99 {np.percentile(lat, 99):.3f} ms, max "
             f"{lat.max():.2f} ms ({lat.size} samples at {rate_hz:.0f} Hz)", "p99 ≤ 1 ms")]


def closed_loop_trips(tables, policy, plant_model, *, max_decisions=80):
    """Core-only closed loop over every task trip (both ways).

    Returns per trip ((start, target), Δt steps to the target cell or None if not reached,
    the states at the decision instants).
    """
    from cell_controller.core.controller import CellController, Event
    from cell_tables.models import simulate

    controller = CellController(tables, policy)
    starts, targets = tables.info["starts_rad"], tables.info["targets_rad"]
    trips = [(a, b) for a in starts for b in targets] + [(b, a) for a in starts for b in targets]
    results = []
    for q0, q1 in trips:
        state = (q0, 0.0)
        controller.set_target((q1, 0.0))
        reached, states = None, []
        for k in range(max_decisions):
            states.append(state)
            decision = controller.decide(state)
            if decision.event is Event.ARRIVED:
                reached = k
                break
            if decision.input_index is None:
                break
            state = tuple(simulate(plant_model, np.array(state), np.array(controller.effort_of(
                decision.input_index)), tables.dt_cell_s, 0.001).tolist())
        results.append(((q0, q1), reached, states))
    return results


def bench_optimality(config_path) -> list:
    """Compiled and closed-loop times against the continuous time-optimal ones."""
    from cell_tables.compile import task_schedule_rows
    from cell_tables.design import rest_to_rest_trajectories

    with tempfile.TemporaryDirectory() as tmp:
        tables, _ = _default_tables(config_path, tmp)
    starts, targets = tables.info["starts_rad"], tables.info["targets_rad"]
    trajectories = (rest_to_rest_trajectories(tables.model, starts, targets)
                    + rest_to_rest_trajectories(tables.model, targets, starts))
    optimum = {(t.start, t.target): t.total_time_s for t in trajectories}
    rows = task_schedule_rows(tables, trajectories)
    ratios = [r["time_s"] / r["continuous_optimum_s"] for r in rows if r["steps"]]
    out = [("compiled minimum-time schedules vs continuous optimum (32 trips)",
            f"{len(ratios)}/{len(rows)} reachable; time ratio mean {np.mean(ratios):.2f}, "
            f"range {min(ratios):.2f}–{max(ratios):.2f}", "")]
    mismatch = tables.model.with_params(mass_kg=tables.model.params()["mass_kg"] * 1.15,
                                        viscous_friction_nms=0.2)
    for policy in ("generalized", "nominal"):
        for label, plant in (("plant = model", tables.model),
                             ("plant 15 % heavier, friction 0.2", mismatch)):
            trips = closed_loop_trips(tables, policy, plant)
            done = [(trip, k) for trip, k, _ in trips if k is not None]
            ratio = [k * tables.dt_cell_s / optimum[trip] for trip, k in done]
            out.append((f"closed loop (core), {policy} policy, {label}",
                        f"{len(done)}/{len(trips)} arrive; mean {np.mean([k for _, k in done]):.1f}"
                        f" Δt, worst {max(k for _, k in done)} Δt; time ratio to the continuous "
                        f"optimum mean {np.mean(ratio):.2f}", ""))
    return out
