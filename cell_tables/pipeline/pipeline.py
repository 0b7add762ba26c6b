"""The sparse compile: swath → transitions (chunked) → expected-time schedules, refined.

Dimension-generic: any model whose state is [q, q̇], any number of rest targets. Each pass
computes the transitions on a process pool or a Dask cluster (:mod:`.executor`), compiles
minimum expected-time schedules per rest target on the sparse graph
(:func:`cell_tables.pipeline.schedules.compile_expected_time_schedules`: one scipy.sparse product per
input and sweep, vectorised over the targets), and, but for the last pass, splits the axis
intervals where images are not unique or the optimal input changes (:mod:`.design`). Then,
with rollout starts and ``growth_rounds`` > 0, each round rolls the compiled policy out on the
model from the starts (and seeded perturbed starts), adds the visited states to the swath's
samples and recompiles (:mod:`.growth`): the swath comes to cover where the closed loop goes.
"""

from __future__ import annotations

import dataclasses
import logging
import resource
import time

import numpy as np

from ..errors import ConfigError
from .cells import SparseCellGrid
from .design import (SwathSpec, design_swath, flag_cells, refine_edges, state_limits,
                     swath_grid)
from .growth import perturbed_starts, rollout_policy
from .handover import settle_steps
from .schedules import HORIZON_STEPS, compile_exit_cost_schedules
from .tables import CellMapTables
from .transitions import compute_transitions, unique_image_share

_log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class SparseCompileOptions:
    """dt_cell_s, integration_step_s (s); n_samples, seed: the Sobol set per cell;
    max_dwell_steps: 1 for the one-Δt mapping, > 1 for the cell-exit mapping (each point
    integrated until it leaves its cell, at most this many Δt steps;
    :func:`.transitions.map_chunk`);
    target_position_radius_rad, target_velocity_radius_rads: per joint, the target set is the
    cells with centres this close to the rest target (and the cell holding it);
    target_braking_accel_rad_s2: per joint (rad/s²), or empty: the target set also takes the
    cells within the position radii that move towards the target no faster than braking at
    this acceleration stops them there (:func:`target_sets`);
    handover_law: None, or the fine-motion law that finishes from the target sets
    (:class:`.handover.BatchedLaw`), whose closed-loop settle time from each target cell's
    centre on the model, in Δt steps, becomes that cell's value (:mod:`.handover`), with
    handover_settle_box (rad, rad/s), at most handover_max_steps Δt, settled once inside
    for handover_quiet_steps;
    exit_accel_rad_s2, exit_penalty_steps: the swath's boundary cost
    (:func:`.transitions.exit_cost_steps`); exit_halo_cells, halo_penalty_steps: samples
    leaving the swath this close to a cell land in it at this cost
    (:func:`.transitions.compute_transitions`); horizon_steps: a cell expected to need more
    Δt steps than this to a target has no way to it (:data:`.schedules.HORIZON_STEPS`);
    refine_passes, split_fraction,
    min_width: refinement; growth_rounds, growth_perturbed_starts, growth_perturb_fraction,
    growth_max_steps, growth_max_outside_steps, growth_seed: closed-loop growth
    (:mod:`.growth`: rounds, perturbed starts per start, their spread as a share of the start
    cell's half-sides, the rollout horizon and its most steps outside the swath in Δt steps,
    the draw's seed); chunk_cells, workers, scheduler, progress: where and how."""

    dt_cell_s: float = 0.01
    integration_step_s: float = 0.002
    n_samples: int = 16
    seed: int = 0
    max_dwell_steps: int = 1
    target_position_radius_rad: tuple = (0.0, 0.0, 0.0)
    target_velocity_radius_rads: tuple = (0.0, 0.0, 0.0)
    target_braking_accel_rad_s2: tuple = ()
    handover_law: object = None
    handover_settle_box: tuple = (0.03, 0.05)
    handover_max_steps: int = 60
    handover_quiet_steps: int = 8
    exit_accel_rad_s2: tuple = (19.0, 27.0, 85.0)
    exit_penalty_steps: float = 10.0
    exit_halo_cells: float = 0.0
    halo_penalty_steps: float = 0.0
    horizon_steps: float = HORIZON_STEPS
    refine_passes: int = 1
    split_fraction: float = 0.25
    min_width: tuple | None = None
    growth_rounds: int = 0
    growth_perturbed_starts: int = 0
    growth_perturb_fraction: float = 1.0
    growth_max_steps: int = 100
    growth_max_outside_steps: int | None = None
    growth_seed: int = 0
    chunk_cells: int = 2048
    workers: int | None = None
    scheduler: object = None
    progress: bool = True


def target_sets(grid: SparseCellGrid, rest_states, position_radius, velocity_radius,
                braking_accel=()) -> list:
    """Per rest state, the cell holding it plus every cell whose centre is within the radii.

    ``braking_accel`` (n,) rad/s², or empty: per joint j, a centre moving towards the target
    may also be faster than the velocity radius, up to the braking curve sqrt(2 aⱼ |eⱼ|) at
    its position error eⱼ (still within the position radius): cells fine motion may brake
    from, so the chain need not slow the arm to the velocity radius before it hands over.
    A centre on the curve does not bound its cell: a state there can still overshoot (on the
    PUMA, one move did at aⱼ = 19 / 27 / 85 rad/s²; docs/puma560.md)."""
    rest_states = np.asarray(rest_states, float)
    position_radius = np.asarray(position_radius, float)
    velocity_radius = np.asarray(velocity_radius, float)
    n = position_radius.size
    centres = grid.centres()[1:]
    sets = []
    for state in rest_states:
        error, velocity = centres[:, :n] - state[:n], centres[:, n:] - state[n:]
        speed_limit = np.broadcast_to(velocity_radius, error.shape)
        if len(braking_accel):
            towards = np.sign(error) * velocity < 0.0
            braking = np.sqrt(2.0 * np.asarray(braking_accel, float) * np.abs(error))
            speed_limit = np.where(towards, np.maximum(speed_limit, braking), speed_limit)
        inside = ((np.abs(error) <= position_radius + 1e-12)
                  & (np.abs(velocity) <= speed_limit + 1e-12)).all(axis=1)
        near = np.flatnonzero(inside) + 1
        own = grid.cell_of(state.tolist())
        if own == 0:
            raise ConfigError(f"rest target {state.tolist()} lies outside the swath")
        sets.append(sorted(set(near.tolist()) | {own}))
    return sets


def handover_steps(model, grid: SparseCellGrid, rest_states, sets, options):
    """Per target set, fine motion's settle steps from each member's centre
    (:func:`.handover.settle_steps` with ``options.handover_law``); None without a law."""
    if options.handover_law is None:
        return None
    started = time.perf_counter()
    centres = grid.centres()
    position_tol, velocity_tol = options.handover_settle_box
    out = [settle_steps(model, options.handover_law, centres[np.asarray(members)], state,
                        period_s=options.dt_cell_s,
                        integration_step_s=options.integration_step_s,
                        position_tol_rad=position_tol, velocity_tol_rads=velocity_tol,
                        max_steps=options.handover_max_steps,
                        quiet_steps=options.handover_quiet_steps)
           for members, state in zip(sets, np.asarray(rest_states, float))]
    _log.info("hand-over cost: %d target cells in %.1f s, median %.1f Δt steps",
              sum(len(s) for s in sets), time.perf_counter() - started,
              float(np.median(np.concatenate(out))))
    return out


def _peak_rss_mib() -> dict:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    return {"peak_rss_mib": round(own, 1), "peak_worker_rss_mib": round(children, 1)}


def compile_sparse_tables(model, samples, rest_states, spec: SwathSpec,
                          options: SparseCompileOptions, *, info=None, rollout_starts=None,
                          rollout_slots=None):
    """(CellMapTables, report): tables on a swath around ``samples`` (K, 2n) for the rest
    targets ``rest_states`` (R, 2n), and per pass the cell count, unique-image shares,
    reachability, time and memory.

    ``rollout_starts`` (S, 2n) with ``rollout_slots`` (S,) (the index in ``rest_states`` of
    each start's target): the closed loop's starts, for growth and for the report's rollout
    of the final policy (arrival share and steps on the compiler's model).
    """
    rest_states = np.asarray(rest_states, float)
    samples = np.asarray(samples, float)
    limits = state_limits(model)
    grid = design_swath(samples, rest_states, spec, limits)
    if options.growth_rounds < 0 or options.refine_passes < 0:
        raise ConfigError(f"refine_passes and growth_rounds must be ≥ 0, got "
                          f"{options.refine_passes} and {options.growth_rounds}")
    if options.growth_rounds and rollout_starts is None:
        raise ConfigError("growth_rounds > 0 needs rollout starts")
    n_passes = options.refine_passes + options.growth_rounds + 1
    passes = []
    for refinement in range(n_passes):
        started = time.perf_counter()
        transitions, exit_cost, dwell_steps = compute_transitions(
            model, grid, dt_cell_s=options.dt_cell_s,
            integration_step_s=options.integration_step_s, n_samples=options.n_samples,
            seed=options.seed, chunk_cells=options.chunk_cells, scheduler=options.scheduler,
            workers=options.workers, progress=options.progress, exit_targets=rest_states,
            exit_accel_rad_s2=options.exit_accel_rad_s2,
            exit_penalty_steps=options.exit_penalty_steps,
            exit_halo_cells=options.exit_halo_cells,
            halo_penalty_steps=options.halo_penalty_steps,
            max_dwell_steps=options.max_dwell_steps, state_limits=limits)
        mapped = time.perf_counter()
        sets = target_sets(grid, rest_states, options.target_position_radius_rad,
                           options.target_velocity_radius_rads,
                           options.target_braking_accel_rad_s2)
        handover = handover_steps(model, grid, rest_states, sets, options)
        schedules = compile_exit_cost_schedules(transitions, exit_cost, sets,
                                                dwell_steps=dwell_steps,
                                                handover_steps=handover,
                                                horizon_steps=options.horizon_steps)
        done = time.perf_counter()
        reachable = [float(np.mean(schedules.reachable(s)[1:])) for s in range(len(sets))]
        passes.append({"pass": refinement, "n_cells": grid.n_cells, "counts": list(grid.counts),
                       **{f"unique_{k}": v for k, v in unique_image_share(transitions).items()},
                       "reachable_share": reachable, "target_set_sizes": [len(s) for s in sets],
                       "transitions_s": round(mapped - started, 2),
                       "schedules_s": round(done - mapped, 2), **_peak_rss_mib()})
        _log.info("pass %d: %s", refinement, passes[-1])
        if rollout_starts is not None and (refinement >= options.refine_passes):
            started = time.perf_counter()
            starts, slots = perturbed_starts(
                rollout_starts, rollout_slots, grid,
                options.growth_perturbed_starts if refinement < n_passes - 1 else 0,
                options.growth_perturb_fraction, options.growth_seed + refinement)
            rollouts = rollout_policy(model, grid, schedules, starts, slots,
                                      dt_cell_s=options.dt_cell_s,
                                      integration_step_s=options.integration_step_s,
                                      max_steps=options.growth_max_steps,
                                      max_outside_steps=options.growth_max_outside_steps)
            passes[-1]["rollouts"] = rollouts.summary()
            passes[-1]["rollout_s"] = round(time.perf_counter() - started, 2)
            _log.info("pass %d rollouts: %s", refinement, passes[-1]["rollouts"])
        if refinement == n_passes - 1:
            break
        if refinement >= options.refine_passes:
            # Growth: the visited states join the samples; same edges, same margins.
            samples = np.concatenate([samples, rollouts.visited])
            grid = swath_grid(grid.edges, samples, rest_states, spec)
            del transitions, schedules, exit_cost, dwell_steps
            continue
        flagged = flag_cells(transitions, schedules.best_input)
        passes[-1]["flagged_share"] = float(flagged[1:].mean())
        edges = refine_edges(grid, flagged, split_fraction=options.split_fraction,
                             min_width=options.min_width)
        grid = swath_grid(edges, samples, rest_states, spec)
        del transitions, schedules, exit_cost, dwell_steps
    tables = CellMapTables(model=model, dt_cell_s=options.dt_cell_s,
                           integration_step_s=options.integration_step_s, grid=grid,
                           transitions=None, schedules=None, generalized=schedules,
                           # No times or memory in the file: the same inputs, the same bytes.
                           info={**(info or {}), "n_samples": options.n_samples,
                                 "seed": options.seed,
                                 "max_dwell_steps": options.max_dwell_steps,
                                 # The online controller applies the same halo.
                                 "exit_halo_cells": options.exit_halo_cells,
                                 "passes": [{k: v for k, v in p.items()
                                             if not k.endswith(("_s", "_mib"))}
                                            for p in passes]},
                           target_states=rest_states)
    return tables, {"passes": passes}
