"""Benchmarks of the online half (run by the ``benchmark`` command, never by the tests).

- controller: the core's decision per Δt — state → cell → schedule look-up → command —
  timed over the states of a closed-loop simulation of the default task set.
- optimality: the side-by-side run of issue 7 (:func:`side_by_side`): this package's
  controller for each policy, the tuned saturated PD and the uniform-grid DP at equal and 4×
  table bytes, on the default trips and seeded random tasks, plant = model and mismatched,
  against the continuous optimum T* of :mod:`cell_tables.optimum`; :func:`sweep`: how the
  ratio moves with Δt and the cell count.
- latency: JointState published → effort command received, through rclpy between two
  processes (the real cell_controller node in a child process; this process plays the
  plant and fine motion), loopback-only discovery on a domain of its own.
"""

from __future__ import annotations

import dataclasses
import math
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
    from cell_tables.pipeline.tablefile import load_sparse_tables, save_sparse_tables
    tables, _ = compile_tables(load_compile_config(config_path))
    path = save_sparse_tables(tables, Path(tmp) / "tables.npz")
    return load_sparse_tables(path), path


def _percentile(values, q):
    return float(np.percentile(np.asarray(values), q))


def bench_controller(config_path) -> list:
    from cell_controller.core.controller import CellController, Event
    from cell_tables.tasksets import default_trips

    from .closed_loop import CellMappingLoop, run_tasks
    with tempfile.TemporaryDirectory() as tmp:
        tables, _ = _default_tables(config_path, tmp)
    controller = CellController(tables)
    # The states at the decision instants of a closed loop (plant = model) over the task set.
    loops = []
    trips = default_trips(_load_config(config_path))

    def factory():
        loops.append(CellMappingLoop(tables, "generalized"))
        return loops[-1]

    run_tasks(factory, tables.model, trips)
    times, on_plan = [], []
    for _ in range(20):
        for task, loop in zip(trips, loops):
            controller.set_target(task.target_state)
            for state in loop.decision_states:
                t0 = time.perf_counter_ns()
                decision = controller.decide(state)      # its effort included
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


def _load_config(config_path):
    from cell_tables.config import load_compile_config
    return load_compile_config(config_path)


def bench_latency(samples: int = 3000, rate_hz: float = 200.0) -> list:
    """State → command round trip through rclpy between two processes, one row per executor
    the controller node can be spun in (its ``executor`` parameter)."""
    from cell_controller.ros.common import EXECUTORS
    return [row for kind in EXECUTORS for row in _bench_latency(kind, samples, rate_hz)]


def _bench_latency(executor: str, samples: int, rate_hz: float) -> list:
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
             f"tables_file:={tables_path}", "-p", f"executor:={executor}", "--log-level",
             "warn"],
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
    return [(f"state → command latency through rclpy, two processes (round trip), "
             f"cell_controller in the {executor} executor",
             f"median {np.median(lat):.3f} ms, p99 {np.percentile(lat, 99):.3f} ms, max "
             f"{lat.max():.2f} ms ({lat.size} samples at {rate_hz:.0f} Hz)", "p99 ≤ 1 ms")]


# ------------------------------------------------------------------ optimality, side by side
#: Model mismatch of issue 7: mass ±20 % (sign drawn per task), viscous friction, noise.
MISMATCH_MASS_FACTORS = (0.8, 1.2)
MISMATCH_FRICTION_NMS = 0.3
MISMATCH_NOISE_STD_RAD = 0.005
#: Largest grid-DP resolution tried (nodes per axis); a larger budget is capped (reported).
DP_MAX_NODES_PER_AXIS = 513


def _compile_ours(config, task_set):
    """(tables, table bytes, compile s, how): tables for ``task_set`` if the compile takes a
    task set (by a parameter named task_set or tasks), else the default tables."""
    import inspect

    from cell_tables.compile import compile_tables
    from cell_tables.pipeline.tablefile import load_sparse_tables, save_sparse_tables

    params = inspect.signature(compile_tables).parameters
    kwargs, how = {}, "the default tables (the configuration's trips)"
    if task_set is not None:
        how = "the default tables (this compile takes no task set)"
        for name in ("task_set", "tasks"):
            if name in params:
                kwargs, how = {name: task_set}, "compiled for these tasks"
                break
    t0 = time.perf_counter()
    result = compile_tables(config, **kwargs)
    compile_s = time.perf_counter() - t0
    tables = result[0] if isinstance(result, tuple) else result
    with tempfile.TemporaryDirectory() as tmp:
        path = save_sparse_tables(tables, Path(tmp) / "tables.npz")
        size = path.stat().st_size
        tables = load_sparse_tables(path)
    return tables, size, compile_s, how


def _fine_motion_gains(which):
    """(FineMotionGains, where from) for ``which`` = "nodes" or "core"."""
    from cell_controller.core.fine_motion import FineMotionGains

    from .closed_loop import fine_motion_gains_from_nodes_config
    if which == "nodes":
        return fine_motion_gains_from_nodes_config(), "config/nodes.yaml, as the demo"
    if which == "core":
        return FineMotionGains(), "the core's FineMotionGains defaults"
    raise ValueError(f"fine_motion_gains: expected 'nodes' or 'core' instead of {which!r}")


def _config_with_policy(config, policy):
    """``config`` with the boolean field named ``policy`` switched on (e.g. ``nominal``: also
    compile the simple-cell-mapping schedules), or None if it has no such field."""
    if not isinstance(getattr(config, policy, None), bool):
        return None
    return dataclasses.replace(config, **{policy: True})


def _mismatch_plants(model, n_tasks, seed):
    """One plant per task: the mass × 0.8 or × 1.2 (seeded), viscous friction 0.3 N·m·s.

    For a URDF's one joint (:class:`~cell_tables.serial_arm.SerialArm`) the mass is its
    payload link's, the difference a payload at the payload point: for the pendulum's bob,
    its point mass at the payload point, exactly the mass × the factor."""
    rng = np.random.default_rng(seed)
    factors = rng.choice(MISMATCH_MASS_FACTORS, size=n_tasks)
    params = model.params()
    friction = MISMATCH_FRICTION_NMS
    if "mass_kg" in params:
        return [model.with_params(mass_kg=params["mass_kg"] * f, viscous_friction_nms=friction)
                for f in factors]
    mass = model.payload_link_mass_kg() + params["payload_kg"]
    return [model.with_params(payload_kg=params["payload_kg"] + (f - 1.0) * mass,
                              viscous_friction_nms=(friction,) * model.n_joints)
            for f in factors]


def _time_effort_us(make_controller, outcomes, tasks, max_calls=20000):
    """Median µs of one ``effort`` call (a fresh controller per task, the recorded states);
    for a controller with a handoff only the calls before it (the gross-motion decisions, as
    for ours, whose fine motion is not timed either)."""
    times = []
    for task, outcome in zip(tasks, outcomes):
        controller = make_controller()
        controller.reset(task.target_state)
        for k, state in enumerate(outcome.states[:-1]):
            t0 = time.perf_counter_ns()
            controller.effort(k * 0.01, state)
            dt_ns = time.perf_counter_ns() - t0
            if getattr(controller, "handoff_time_s", None) is not None:
                break
            times.append(dt_ns)
        if len(times) >= max_calls:
            break
    return statistics.median(times) / 1e3 if times else math.nan


def side_by_side(config_path, *, seed=None, n_random=100, mismatch=True, plots_dir=None,
                 fine_motion_gains="nodes", log=None) -> dict:
    """Every controller on the 32 default trips and ``n_random`` seeded random tasks, plant =
    model and mismatched: settled/T* and arrival/T*, table bytes, compile s, decision µs.

    ``fine_motion_gains``: ``"nodes"`` (config/nodes.yaml, as the demo runs the nodes) or
    ``"core"`` (FineMotionGains' defaults) for this package's fine motion.

    Returns a JSON-able dict: ``results`` (one entry per controller × task set × plant, with
    per-task ratios), ``notes`` and the facts of the run.
    """
    from cell_controller.core.controller import CellController
    from cell_controller.core.fine_motion import FineMotionGains
    from cell_tables.optimum import rest_to_rest_optimum
    from cell_tables.tasksets import (DEFAULT_SEED, default_position_range, default_trips,
                                      random_tasks)

    from . import peers
    from .closed_loop import (CellMappingLoop, LoopSettings, RatioSummary, ratios_to_optimum,
                              run_tasks)

    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    seed = DEFAULT_SEED if seed is None else int(seed)
    config = _load_config(config_path)
    model = config.model
    task_sets = [default_trips(config),
                 random_tasks(n_random, seed, position_range_rad=default_position_range(config))]
    settings = LoopSettings()
    noisy = dataclasses.replace(settings, noise_position_std_rad=MISMATCH_NOISE_STD_RAD,
                                noise_seed=seed + 2)
    notes, results, trajectories = [], [], {}
    core_defaults = FineMotionGains()
    gains, source = _fine_motion_gains(fine_motion_gains)
    notes.append(f"cell mapping: fine motion kp {list(gains.kp)}, kd {list(gains.kd)} "
                 f"({source})")
    notes.append("cell mapping runs through the nodes' own implementation (the Supervisor and "
                 "fine motion's handoff rules, closed_loop.InProcessNodes); its decision µs is "
                 "one state through all of it, status payloads included, as the node spends "
                 "it per state (the core's bare decision: the controller rows of the "
                 "benchmark); a peer's is one effort call")
    if (tuple(gains.kp), tuple(gains.kd)) != (tuple(core_defaults.kp), tuple(core_defaults.kd)):
        notes.append(f"NOTE: config/nodes.yaml's fine-motion gains differ from the core's "
                     f"defaults (kp {list(core_defaults.kp)}, kd {list(core_defaults.kd)})")
    optimum = {ts.name: [rest_to_rest_optimum(model, t.start_rad, t.target_rad).total_time_s
                         for t in ts] for ts in task_sets}
    log("tuning the saturated PD on the default trips ...")
    tuning = peers.tune_pd(model, task_sets[0], optimum[task_sets[0].name], settings)
    notes.append(f"PD tuned on the default trips (plant = model): kp {tuning.gains.kp:.1f}, "
                 f"kd {tuning.gains.kd:.1f}, median settled/T* {tuning.median_ratio:.3f}, "
                 f"{tuning.tuning_s:.1f} s")

    def record(controller, detail, ts, plant_label, outcomes, table_bytes, compile_s,
               decision_us):
        settled, arrival = ratios_to_optimum(outcomes, optimum[ts.name])
        entry = {"controller": controller, "detail": detail, "task_set": ts.name,
                 "plant": plant_label, "n_tasks": len(ts),
                 "settled": dataclasses.asdict(RatioSummary.of(settled)),
                 "arrival": dataclasses.asdict(RatioSummary.of(arrival)),
                 "table_bytes": table_bytes, "compile_s": compile_s,
                 "decision_us": decision_us,
                 "peak_effort_nm": max(o.peak_effort for o in outcomes),
                 "effort_limit_nm": float(model.effort_limits.max()),
                 "per_task": [{"start_rad": t.start_rad, "target_rad": t.target_rad,
                               "optimum_s": opt, "settled_ratio": s, "arrival_ratio": a}
                              for t, opt, s, a in zip(ts, optimum[ts.name], settled, arrival)]}
        results.append(entry)
        if plant_label == "model":
            trajectories[(controller, ts.name)] = outcomes
        log(f"  {controller:<28} {ts.name:<16} {plant_label:<9} settled/T* median "
            f"{entry['settled']['median']:.3f} worst {entry['settled']['worst']:.3f} "
            f"({entry['settled']['count']}/{len(ts)} settled)")

    for ts in task_sets:
        log(f"task set {ts.name}: {len(ts)} tasks")
        plants = [("model", model, settings)]
        if mismatch:
            plants.append(("mismatch", _mismatch_plants(model, len(ts), seed + 1), noisy))
        tables, ours_bytes, ours_compile_s, how = _compile_ours(
            config, None if ts.name == "default_trips" else ts)
        notes.append(f"{ts.name}: this package's tables: {how}")
        for policy in CellController.POLICIES:
            label = f"cell mapping, {policy}"
            policy_tables, policy_bytes, policy_compile_s, policy_how = \
                tables, ours_bytes, ours_compile_s, how
            try:
                CellController(tables, policy)
            except Exception as exc:    # a policy the default tables were not compiled for
                variant = _config_with_policy(config, policy)
                if variant is None:
                    notes.append(f"{ts.name}: {label}: skipped ({exc})")
                    continue
                try:
                    policy_tables, policy_bytes, policy_compile_s, policy_how = _compile_ours(
                        variant, None if ts.name == "default_trips" else ts)
                    CellController(policy_tables, policy)
                except Exception as exc2:   # the variant's compile refused: say why
                    notes.append(f"{ts.name}: {label}: skipped ({exc2})")
                    continue
                policy_how += f", with schedules.{policy}: true"
                notes.append(f"{ts.name}: {label}: {policy_how}")
            for plant_label, plant, loop_settings in plants:
                loops = []

                def factory(policy=policy, policy_tables=policy_tables):
                    loops.append(CellMappingLoop(policy_tables, policy, gains))
                    return loops[-1]

                outcomes = run_tasks(factory, plant, ts, loop_settings)
                decision_ns = [x for loop in loops for x in loop.decision_ns]
                record(label, policy_how, ts, plant_label, outcomes, policy_bytes,
                       policy_compile_s,
                       statistics.median(decision_ns) / 1e3 if decision_ns else math.nan)
        pd_label = f"saturated PD + gravity (kp {tuning.gains.kp:.0f}, kd {tuning.gains.kd:.0f})"
        for plant_label, plant, loop_settings in plants:
            outcomes = run_tasks(peers.SaturatedPD.from_gains(model, tuning.gains), plant, ts,
                                 loop_settings)
            us = _time_effort_us(lambda: peers.SaturatedPD.from_gains(model, tuning.gains),
                                 outcomes, ts)
            record(pd_label, "tuned by grid search", ts, plant_label, outcomes, 0,
                   tuning.tuning_s, us)
        targets = np.unique(ts.targets_rad)
        box = peers.dp_box_for(model, ts.position_range_rad)
        compiled = {}
        for factor in (1, 4):
            n = peers.grid_counts_for_budget(factor * ours_bytes, targets.size)
            capped = n > DP_MAX_NODES_PER_AXIS
            n = min(n, DP_MAX_NODES_PER_AXIS)
            if n not in compiled:
                log(f"  grid DP {n}² for {targets.size} targets ({factor}× our bytes) ...")
                compiled[n] = peers.compile_grid_dp(model, targets, nodes_per_axis=n, box=box,
                                                    keep_value=False)
            policy_dp = compiled[n]
            label = f"grid DP, {factor}× our bytes ({n}²)"
            if capped:
                notes.append(f"{ts.name}: {label}: capped at {n}² nodes (the budget allows "
                             f"more)")
            for plant_label, plant, loop_settings in plants:
                outcomes = run_tasks(lambda: peers.GridDPController(policy_dp), plant, ts,
                                     loop_settings)
                us = _time_effort_us(lambda: peers.GridDPController(policy_dp), outcomes, ts)
                record(label, f"{n}×{n} nodes, 1 bit per node and target", ts, plant_label,
                       outcomes, policy_dp.table_bytes, policy_dp.compile_s, us)
    out = {"seed": seed, "n_random": n_random, "settings": dataclasses.asdict(settings),
           "mismatch": {"mass_factors": MISMATCH_MASS_FACTORS,
                        "viscous_friction_nms": MISMATCH_FRICTION_NMS,
                        "noise_position_std_rad": MISMATCH_NOISE_STD_RAD},
           "pd_gains": dataclasses.asdict(tuning.gains), "notes": notes, "results": results}
    if plots_dir is not None:
        from . import benchmark_plots
        out["plots"] = [str(p) for p in benchmark_plots.write_side_by_side_plots(
            out, trajectories, task_sets, model, plots_dir)]
    return out


def side_by_side_markdown(out: dict) -> str:
    """The side-by-side results as a Markdown table (one row per controller × set × plant)."""
    def ratio(summary):
        if summary["count"] == 0:
            return "– | – | 0 | 0"
        worst = "∞" if not math.isfinite(summary["worst"]) else f"{summary['worst']:.3f}"
        return (f"{summary['median']:.3f} | {worst} | {summary['within_1_05']} | "
                f"{summary['within_1_10']}")

    lines = ["| controller | tasks | plant | settled/T* median | worst | ≤ 1.05 | ≤ 1.10 | "
             "arrival/T* median | worst | ≤ 1.05 | ≤ 1.10 | settled | table bytes | "
             "compile s | decision µs |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in out["results"]:
        lines.append(f"| {r['controller']} | {r['task_set']} | {r['plant']} | "
                     f"{ratio(r['settled'])} | {ratio(r['arrival'])} | "
                     f"{r['settled']['count']}/{r['n_tasks']} | {r['table_bytes']:,} | "
                     f"{r['compile_s']:.2f} | {r['decision_us']:.2f} |")
    lines += [f"- {note}" for note in out["notes"]]
    return "\n".join(lines)


def bench_optimality(config_path, *, seed=None, n_random=100, plots_dir=None,
                     json_out=None, fine_motion_gains="nodes") -> list:
    """The side-by-side run as benchmark rows (its Markdown table printed first)."""
    out = side_by_side(config_path, seed=seed, n_random=n_random, plots_dir=plots_dir,
                       fine_motion_gains=fine_motion_gains)
    print(side_by_side_markdown(out))
    print()
    if json_out is not None:
        json_out.update(out)
    rows = []
    for r in out["results"]:
        s = r["settled"]
        rows.append((f"{r['controller']}, {r['task_set']}, plant = {r['plant']}: settled/T*",
                     f"median {s['median']:.3f}, worst {s['worst']:.3f}, "
                     f"{s['count']}/{r['n_tasks']} settled", ""))
    return rows


# ------------------------------------------------------------------------------- the sweep
def _design_variant(base, dt_cell_s, spacing_scale):
    """``base`` with another Δt and every cell side (the swath spec's spacings and widths,
    :meth:`SwathSpec.scaled`) scaled."""
    return dataclasses.replace(base, spec=base.spec.scaled(spacing_scale),
                               options=dataclasses.replace(base.options, dt_cell_s=dt_cell_s))


def sweep(config_path, *, dt_cell_values_s=(0.01, 0.02, 0.03, 0.05),
          spacing_scales=(2.0, 1.0, 0.5), policy="generalized", plots_dir=None,
          fine_motion_gains="nodes", log=None) -> dict:
    """How settled/T* (default trips, plant = model) moves with Δt and the cell count.

    The cell count is varied by scaling every cell spacing of the configuration's design;
    a design that fails to compile (e.g. a task left unreachable) is reported as such.
    """
    from cell_tables.errors import CellMappingError
    from cell_tables.optimum import rest_to_rest_optimum
    from cell_tables.tasksets import default_trips

    from .closed_loop import CellMappingLoop, RatioSummary, ratios_to_optimum, run_tasks

    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    base = _load_config(config_path)
    gains, _ = _fine_motion_gains(fine_motion_gains)
    trips = default_trips(base)
    optimum = [rest_to_rest_optimum(base.model, t.start_rad, t.target_rad).total_time_s
               for t in trips]
    points = []
    for scale in spacing_scales:
        for dt in dt_cell_values_s:
            point = {"dt_cell_s": dt, "spacing_scale": scale}
            try:
                config = _design_variant(base, dt, scale)
                tables, size, compile_s, _ = _compile_ours(config, None)
                pol = policy if policy in _policies(tables) else "nominal"
                outcomes = run_tasks(lambda: CellMappingLoop(tables, pol, gains), tables.model,
                                     trips)
                settled, arrival = ratios_to_optimum(outcomes, optimum)
                point.update(n_cells=int(tables.grid.n_cells), table_bytes=size,
                             compile_s=compile_s, policy=pol,
                             settled=dataclasses.asdict(RatioSummary.of(settled)),
                             arrival=dataclasses.asdict(RatioSummary.of(arrival)))
            except (CellMappingError, TypeError, ValueError) as exc:
                point["error"] = f"{type(exc).__name__}: {exc}"
            log(f"  Δt {dt} s, spacings × {scale}: "
                + (point.get("error") or f"{point['n_cells']} cells, settled/T* median "
                   f"{point['settled']['median']:.3f}"))
            points.append(point)
    out = {"policy": policy, "fine_motion_gains": fine_motion_gains, "points": points}
    if plots_dir is not None:
        from . import benchmark_plots
        out["plots"] = [str(benchmark_plots.write_sweep_plot(out, plots_dir))]
    return out


def _policies(tables):
    from cell_controller.core.controller import CellController
    ok = []
    for policy in CellController.POLICIES:
        try:
            CellController(tables, policy)
            ok.append(policy)
        except Exception:       # not compiled for this policy
            pass
    return ok
