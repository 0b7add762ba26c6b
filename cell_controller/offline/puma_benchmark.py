"""The PUMA 560's closed loop side by side (no ROS): ``benchmark --only puma``.

The harness of :mod:`cell_controller.offline.closed_loop` (RK4 at 1 ms, 10 ms zero-order
hold) on the task set of ``config/puma560_tasks.yaml``, every move from rest at its start:

- this package: the sparse tables through :class:`~.closed_loop.InProcessNodes` (the node's
  supervisor and fine motion's handoff rules, the law and gains of
  ``config/puma560_nodes.yaml``);
- the peers a user would pick instead, straight to the target with no cells: saturated
  computed torque (tuned: the best ω of a sweep, ζ = 1, by median settled time), the
  proximate time-optimal servo through the inverse dynamics
  (:mod:`cell_controller.core.time_optimal_servo`, its defaults), and the rollout servo on
  top of it (:mod:`cell_controller.core.rollout_servo`, its defaults; the PUMA's fine
  motion);

plant = model, and a mismatch (2 kg payload on link 3 and the joints' published viscous and
Coulomb friction, unmodelled). Settled/T* and arrival/T*, T* per move from the CasADi
minimum-time OCP (:mod:`cell_tables.puma.ocp`, the same torque and joint limits), solved here,
independently of the tables.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cell_controller.core.fine_motion_laws import make_fine_motion, make_gains, with_period
from cell_controller.offline.closed_loop import (LoopSettings, RatioSummary, cell_mapping_factory,
                                                 ratios_to_optimum, run_tasks)
from cell_tables.errors import ConfigError

#: ω (rad/s) tried for the computed-torque peer (Kp = ω², Kd = 2ω).
PEER_OMEGAS = (10.0, 15.0, 20.0, 25.0, 35.0, 50.0)


@dataclasses.dataclass(frozen=True)
class Move:
    """One rest-to-rest move: ``start_state``/``target_state`` (6,) [q (rad), q̇ (rad/s)]."""

    name: str
    start_state: tuple
    target_state: tuple


def moves_of(task_set) -> list:
    """The moves of a :class:`cell_tables.puma.tasks.PumaTaskSet`, each from rest to rest."""
    rest = (0.0,) * 3
    return [Move(t.name, tuple(t.start_rad) + rest, tuple(t.target_rad) + rest)
            for t in task_set.tasks]


class FineMotionOnly:
    """A peer: a fine-motion law (its ``gains`` say which) from the start, no cells (one
    task)."""

    has_handoff = False

    def __init__(self, model, gains):
        self.law = make_fine_motion(model, gains)

    def reset(self, target_state) -> None:
        self.target = np.asarray(target_state, float)

    def effort(self, t_s, state):
        return self.law.effort(state, self.target)


def optimal_times(model, moves) -> list:
    """T* (s) per move: the minimum-time OCP (torque and joint limits), None if it fails
    (:func:`cell_controller.offline.analysis.continuous_optimum`, as the run analysis)."""
    from cell_controller.offline.analysis import continuous_optimum

    return [continuous_optimum(model, m.start_state[:3], m.target_state[:3]) for m in moves]


def _summaries(outcomes, optimum_s):
    settled, arrival = ratios_to_optimum(outcomes, optimum_s)
    return RatioSummary.of(settled), RatioSummary.of(arrival), settled


def table_timings(tables_path, tables, *, n_loads=10, n_states=20000, seed=0) -> dict:
    """Open the table file ``n_loads`` times (validated, checksummed) and time
    :meth:`CellController.decide` on ``n_states`` seeded states, each uniform in a uniformly
    drawn swath cell, for every compiled target in turn (s and µs; median, p90, best)."""
    import time

    from cell_controller.core.controller import CellController, Phase
    from cell_tables.table_files import open_tables

    loads = []
    for _ in range(n_loads):
        started = time.perf_counter()
        open_tables(tables_path)
        loads.append(time.perf_counter() - started)
    rng = np.random.default_rng(seed)
    cells = rng.integers(1, tables.grid.n_cells + 1, n_states)
    lower, upper = tables.grid.lower_upper(cells)
    states = (lower + rng.random(lower.shape) * (upper - lower)).tolist()
    controller = CellController(tables)
    targets = [tuple(t) for t in np.asarray(tables.target_states, float)]
    decide_ns = []
    for k, state in enumerate(states):
        if k % (n_states // len(targets)) == 0 or controller.phase is not Phase.MOVING:
            controller.set_target(targets[min(k * len(targets) // n_states, len(targets) - 1)])
        started = time.perf_counter_ns()
        controller.decide(state)
        decide_ns.append(time.perf_counter_ns() - started)
    decide_us = np.asarray(decide_ns) * 1e-3
    return {"load_best_s": min(loads), "load_median_s": float(np.median(loads)),
            "decide_median_us": float(np.median(decide_us)),
            "decide_p90_us": float(np.percentile(decide_us, 90)), "decide_states": n_states}


def bench_puma(tables_path, *, tasks_file=None, window_s=2.0, json_out=None) -> list:
    """Rows (what, result, target) of the side-by-side run; details into ``json_out``."""
    from cell_tables.puma import load_puma_tasks, published_friction
    from cell_tables.table_files import open_tables

    tables = open_tables(tables_path)
    model = tables.model
    moves = moves_of(load_puma_tasks(tasks_file, model.position_limits_rad))
    compiled = np.asarray(tables.target_states, float)
    foreign = [m.name for m in moves
               if not np.any(np.all(np.isclose(compiled, m.target_state, atol=1e-9), axis=1))]
    if foreign:
        raise ConfigError(f"{tables_path}: no compiled target for the moves {foreign} of "
                          f"{tasks_file or 'the shipped task set'}: compile the tables for "
                          f"that task file (compile_puma_tables --tasks)")
    optimum = optimal_times(model, moves)
    if any(t is None for t in optimum):
        usable = [i for i, t in enumerate(optimum) if t is not None]
        moves, optimum = [moves[i] for i in usable], [optimum[i] for i in usable]
    settings = LoopSettings(window_s=window_s)
    plants = {"plant = model": model,
              "2 kg payload + published friction, unmodelled":
                  model.with_params(payload_kg=2.0, **published_friction())}
    rows, details = [], {"tasks": [m.name for m in moves], "t_star_s": optimum}
    timings = table_timings(tables_path, tables)
    details["timings"] = timings
    rows.append(("PUMA table file: open_tables (validated, checksummed), "
                 f"{tables.grid.n_cells} cells",
                 f"{timings['load_best_s'] * 1e3:.1f} ms best, median "
                 f"{timings['load_median_s'] * 1e3:.1f} ms", "≤ 100 ms"))
    rows.append(("PUMA decision (CellController.decide, 6-D, "
                 f"{timings['decide_states']} seeded swath states)",
                 f"median {timings['decide_median_us']:.1f} µs, p90 "
                 f"{timings['decide_p90_us']:.1f} µs", "≤ 10 µs median"))

    def peer_factory(omega):
        gains = make_gains("computed_torque", kp=(omega ** 2,) * 3, kd=(2 * omega,) * 3)
        return lambda: FineMotionOnly(model, gains)

    # The peer is tuned on plant = model, by median settled time; then run as tuned.
    tuning = {}
    for omega in PEER_OMEGAS:
        outcomes = run_tasks(peer_factory(omega), model, moves, settings)
        tuning[omega] = _summaries(outcomes, optimum)[0].median
    best_omega = min(tuning, key=tuning.get)
    details["peer_tuning_median_settled"] = {str(k): v for k, v in tuning.items()}

    def servo_peer(label, law):
        # Its defaults, but the loop's period and settle box: the rollout servo's choice
        # depends on the box it aims for.
        box = dict(settle_position_tol_rad=settings.settle_position_tol_rad,
                   settle_velocity_tol_rads=settings.settle_velocity_tol_rads)
        gains = with_period(make_gains(law, **box), settings.controller_period_s)
        return f"{label} alone ({law}, defaults)", lambda: FineMotionOnly(model, gains)

    for label, plant in plants.items():
        for name, factory in (("cell mapping (this package)",
                               cell_mapping_factory(tables, "generalized")),
                              (f"computed torque alone, tuned (ω = {best_omega:g} rad/s)",
                               peer_factory(best_omega)),
                              servo_peer("time-optimal servo", "time_optimal_servo"),
                              servo_peer("rollout servo", "rollout_servo")):
            outcomes = run_tasks(factory, plant, moves, settings)
            settled, arrival, per_task = _summaries(outcomes, optimum)
            peak = max(float(np.max(np.abs(o.efforts) / model.effort_limits)) for o in outcomes)
            # How the moves ended: through the cells (arrival), or lost and handed to fine
            # motion towards the target (on_lost: target).
            through_cells = sum(o.arrival_time_s is not None for o in outcomes)
            recovered = sum(o.recovery_time_s is not None for o in outcomes)
            how = (f"; {through_cells} arrived through the cells, {recovered} lost and "
                   f"recovered by fine motion" if name.startswith("cell") else "")
            rows.append((f"PUMA {label}: {name}",
                         f"settled {settled.count}/{settled.n_tasks}; settled/T* median "
                         f"{settled.median:.3f}, worst {settled.worst:.3f}; arrival/T* median "
                         f"{arrival.median:.3f}; peak |τ|/τmax {peak:.3f}{how}",
                         "median ≤ 1.25, worst ≤ 1.5; mismatch ≥ 11/12 settle"
                         if name.startswith("cell") else "(peer)"))
            details.setdefault("runs", []).append({
                "plant": label, "controller": name, "settled_over_t_star": per_task,
                "median_settled": settled.median, "worst_settled": settled.worst,
                "median_arrival": arrival.median, "settled_count": settled.count,
                "arrived_through_cells": through_cells, "recovered": recovered,
                "peak_effort_fraction": peak})
    if json_out is not None:
        json_out.update(details)
    return rows


__all__ = ["FineMotionOnly", "Move", "PEER_OMEGAS", "bench_puma", "moves_of",
           "optimal_times", "table_timings"]
