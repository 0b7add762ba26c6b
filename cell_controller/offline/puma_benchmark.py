"""The PUMA 560's closed loop side by side (no ROS): ``benchmark --only puma``.

The harness of :mod:`cell_controller.offline.closed_loop` (RK4 at 1 ms, 10 ms zero-order
hold) on the task set of ``config/puma560_tasks.yaml``, every move from rest at its start:

- this package: the sparse tables through :class:`~.closed_loop.InProcessNodes` (the node's
  supervisor and fine motion's handoff rules, the law and gains of
  ``config/puma560_nodes.yaml``, its moves tracked); on tables whose moves carry reference
  states also the same with the moves the other way: open loop where that file tracks them,
  tracked (:class:`~cell_controller.core.move_tracking.MoveTracking` defaults) where not;
- the peers a user would pick instead: the straight joint-space line timed by TOPP-RA and
  tracked by computed torque with its feed-forward (:mod:`.toppra_peer`, what a MoveIt user
  runs), and, straight to the target with no path: saturated computed torque (tuned: the
  best ω of a sweep, ζ = 1, by median settled time), the proximate time-optimal servo
  through the inverse dynamics (:mod:`cell_controller.core.time_optimal_servo`, its
  defaults), and the rollout servo on top of it (:mod:`cell_controller.core.rollout_servo`,
  its defaults; the PUMA's fine motion);

plant = model, and a mismatch (2 kg payload on link 3 and the joints' published viscous and
Coulomb friction, unmodelled). Settled/T* and arrival/T*, T* per move from the CasADi
minimum-time OCP (:mod:`cell_tables.arm.ocp`, the same torque and joint limits), solved here,
independently of the tables. For each: the sign changes of the effort per joint and move
(from the start to settling; for the cells also to the hand-over), against the optimum's
own, and the wall time of each controller period (everything the controller does in it).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from cell_controller.core.fine_motion_laws import make_fine_motion, make_gains, with_period
from cell_controller.core.period_budget import freeze_heap
from cell_controller.core.move_tracking import MoveTracking
from cell_controller.offline.closed_loop import (SIGN_DEADBAND, LoopSettings, RatioSummary,
                                                 cell_mapping_factory,
                                                 move_tracking_from_nodes_config,
                                                 outcome_sign_changes, ratios_to_optimum,
                                                 run_tasks)
from cell_tables.errors import ConfigError

#: ω (rad/s) tried for the computed-torque peer (Kp = ω², Kd = 2ω).
PEER_OMEGAS = (10.0, 15.0, 20.0, 25.0, 35.0, 50.0)
#: The peers :func:`puma_peer_runs` knows.
PEERS = ("toppra", "rollout_servo", "time_optimal_servo", "computed_torque")
#: Runs only when asked for by name: the compiled moves re-planned every period on the
#: identified plant (:class:`cell_controller.core.move_replanning.ReplannedMove`) alone,
#: inline, holding the target itself at the end: the nodes' re-planning (the cells' row,
#: ``move_replanning: true``) without their hand-over to fine motion, a minute per task set.
OPTIONAL_PEERS = ("replanned_moves",)
REPLANNED_LABEL = "the compiled moves re-planned"


@dataclasses.dataclass(frozen=True)
class Move:
    """One rest-to-rest move: ``start_state``/``target_state`` (2n,) [q (rad), q̇ (rad/s)]."""

    name: str
    start_state: tuple
    target_state: tuple


def moves_of(task_set) -> list:
    """The moves of a :class:`cell_tables.arm.tasks.ArmTaskSet`, each from rest to rest."""
    return [Move(t.name, tuple(t.start_rad) + (0.0,) * len(t.start_rad),
                 tuple(t.target_rad) + (0.0,) * len(t.target_rad)) for t in task_set.tasks]


class ReplannedFromTables:
    """The ``replanned_moves`` peer, :class:`~cell_controller.core.move_replanning.ReplannedMove`
    (one task): at its first period it takes the compiled move of ``tables`` from the measured
    state to the target, as the cells do, and re-plans it from then on. Tables without such
    a move are a misuse (:class:`ConfigError`)."""

    has_handoff = False

    def __init__(self, tables, settings=None):
        from cell_controller.core.move_replanning import ReplanSettings
        settings = settings or ReplanSettings(period_s=tables.dt_cell_s)
        if abs(settings.period_s - tables.dt_cell_s) > 1e-12:
            # a move's steps are the tables' Δt: planned on another grid they would not be it
            raise ConfigError(f"re-planned moves: period_s {settings.period_s} s, but the "
                              f"tables' moves are on Δt = {tables.dt_cell_s} s")
        self.tables, self.settings = tables, settings
        self.controller = None

    def reset(self, target_state) -> None:
        self.target = np.asarray(target_state, float)
        self.controller = None

    def effort(self, t_s, state):
        if self.controller is None:
            from cell_controller.core.move_replanning import ReplannedMove
            moves, model = self.tables.moves, self.tables.model
            slot = self.tables.slot_for_target(tuple(self.target))
            move = (None if moves is None or slot is None else
                    moves.near(state, slot, np.full(len(state), 1e-6)))
            if move is None:
                raise ConfigError(f"re-planned moves: no compiled move from {list(state)} to "
                                  f"{self.target.tolist()}")
            self.controller = ReplannedMove(model, moves.efforts_nm(move, model.effort_limits),
                                            self.settings)
            self.controller.reset(self.target)
        return self.controller.effort(t_s, state)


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


def optimal_times(model, moves, *, with_switches: bool = False) -> list:
    """T* (s) per move: the minimum-time OCP (torque and joint limits), None if it fails
    (:func:`cell_controller.offline.analysis.continuous_optimum`, as the run analysis);
    ``with_switches``: (T*, the optimum's sign changes per joint) per move."""
    from cell_controller.offline.analysis import continuous_optima

    n = model.n_joints
    return continuous_optima(model, [(m.start_state[:n], m.target_state[:n]) for m in moves],
                             with_switches=with_switches)


def _summaries(outcomes, optimum_s):
    settled, arrival = ratios_to_optimum(outcomes, optimum_s)
    return RatioSummary.of(settled), RatioSummary.of(arrival), settled


class Timed:
    """A controller with the wall time of each ``effort`` call kept (``call_ns``): the whole
    online cost of one controller period, whatever the controller does in it."""

    def __init__(self, controller):
        self.controller = controller
        self.call_ns = []

    def __getattr__(self, name):                  # handoff_time_s, has_handoff, …
        return getattr(self.controller, name)

    def reset(self, target_state) -> None:
        self.controller.reset(target_state)
        freeze_heap()          # as the nodes do once a target is taken up (period_budget)

    def effort(self, t_s, state):
        started = time.perf_counter_ns()
        effort = self.controller.effort(t_s, state)
        self.call_ns.append(time.perf_counter_ns() - started)
        return effort


@dataclasses.dataclass(frozen=True)
class PeerRun:
    """One controller on one plant over a task set: settled/T* and arrival/T* summaries, the
    sign changes per joint and move from the start to settling (and, for the cells, to the
    hand-over), their excess over the optimum's switches, and the online cost per period."""

    plant: str
    controller: str
    settled: RatioSummary
    arrival: RatioSummary
    settled_per_task: list
    sign_changes: list            # per move (settled ones), per joint
    gross_sign_changes: list      # per move (handed-over ones), per joint, cells only
    excess_median: float | None
    excess_worst: int | None
    period_median_us: float
    period_p99_us: float
    peak_effort_fraction: float
    arrived_through_cells: int
    recovered: int
    replans: int = 0              # re-plans of the moves (the re-planning controllers only)
    replan_median_ms: float | None = None
    replan_p99_ms: float | None = None
    replans_over_period: int = 0  # re-plans whose CPU time was over a controller period


def _excess(changes, switches):
    rows = [np.subtract(c, w) for c, w in zip(changes, switches)
            if c is not None and w is not None]
    if not rows:
        return None, None
    flat = np.concatenate(rows)
    return float(np.median(flat)), int(np.max(flat))


def run_peer(label, controller_name, factory, plant, moves, optimum, switches, settings,
             effort_limits) -> PeerRun:
    """Run ``factory``'s controller on ``plant`` over ``moves``: a :class:`PeerRun`."""
    timed = []

    def timed_factory():
        timed.append(Timed(factory()))
        return timed[-1]

    outcomes = run_tasks(timed_factory, plant, moves, settings)
    settled, arrival, per_task = _summaries(outcomes, optimum)
    period = settings.controller_period_s
    changes = [outcome_sign_changes(o, effort_limits, period) for o in outcomes]
    handed = [o.arrival_time_s is not None for o in outcomes]
    cells = bool(getattr(timed[0].controller, "has_handoff", False))
    gross = [outcome_sign_changes(o, effort_limits, period, until="handover") if cells
             else None for o in outcomes]
    excess_median, excess_worst = _excess(gross if cells else changes, switches)
    call_us = np.concatenate([t.call_ns for t in timed]) * 1e-3
    replan_ms = np.array([ns for t in timed for ns in _replan_cpu_ns(t.controller)]) * 1e-6
    return PeerRun(
        plant=label, controller=controller_name, settled=settled, arrival=arrival,
        settled_per_task=per_task,
        sign_changes=[c.tolist() for c in changes if c is not None],
        gross_sign_changes=[g.tolist() for g in gross if g is not None],
        excess_median=excess_median, excess_worst=excess_worst,
        period_median_us=float(np.median(call_us)),
        period_p99_us=float(np.percentile(call_us, 99)),
        peak_effort_fraction=max(float(np.max(np.abs(o.efforts) / effort_limits))
                                 for o in outcomes),
        arrived_through_cells=sum(handed) if cells else 0,
        recovered=sum(o.recovery_time_s is not None for o in outcomes),
        replans=int(replan_ms.size),
        replan_median_ms=float(np.median(replan_ms)) if replan_ms.size else None,
        replan_p99_ms=float(np.percentile(replan_ms, 99)) if replan_ms.size else None,
        replans_over_period=int(np.sum(replan_ms > period * 1e3)))


def _replan_cpu_ns(controller) -> list:
    """The CPU times (ns) of the re-plans a benchmark controller made: the nodes' core's
    (:class:`~.closed_loop.CellMappingLoop`), the re-planner's alone
    (:class:`ReplannedFromTables`), else none."""
    nodes = getattr(controller, "nodes", None)
    if nodes is not None:
        return list(getattr(nodes.supervisor.core, "replan_cpu_ns", ()))
    inner = getattr(controller, "controller", None)
    return list(getattr(inner, "replan_cpu_ns", ())) if inner is not None else []


def _changes_text(rows) -> str:
    if not rows:
        return "-"
    flat = np.concatenate(rows)
    return f"{np.median(flat):g} / {int(np.max(flat))}"


def peer_row(run: PeerRun, target: str, robot: str = "PUMA") -> tuple:
    """(what, result, target) of one :class:`PeerRun` of ``robot`` for the benchmark table."""
    cells = run.controller.startswith("cell")
    how = (f"; {run.arrived_through_cells} arrived through the cells, {run.recovered} handed "
           f"to fine motion at a loss or a deviation; gross-motion sign changes "
           f"{_changes_text(run.gross_sign_changes)}" if cells else "")
    replans = ("" if not run.replans else
               f" (waiting for the re-plans: {run.replans} made, CPU time median "
               f"{run.replan_median_ms:.2f} ms, p99 {run.replan_p99_ms:.1f} ms, "
               f"{run.replans_over_period} longer than a period)")
    excess = ("-" if run.excess_median is None
              else f"{run.excess_median:+g} / {run.excess_worst:+d}")
    return (f"{robot} {run.plant}: {run.controller}",
            f"settled {run.settled.count}/{run.settled.n_tasks}; settled/T* median "
            f"{run.settled.median:.3f}, worst {run.settled.worst:.3f}; arrival/T* median "
            f"{run.arrival.median:.3f}; sign changes per joint and move (to settled) median / "
            f"worst {_changes_text(run.sign_changes)}, over the optimum's {excess}"
            f"{' (gross motion)' if cells else ''}; online cost per period median "
            f"{run.period_median_us:.0f} µs, p99 {run.period_p99_us:.0f} µs{replans}; peak "
            f"|τ|/τmax {run.peak_effort_fraction:.3f}{how}", target)


def table_timings(tables_path, tables, *, n_loads=10, n_states=20000, seed=0) -> dict:
    """Open the table file ``n_loads`` times (validated, checksummed) and time
    :meth:`CellController.decide` on ``n_states`` seeded states, each uniform in a uniformly
    drawn swath cell, for every compiled target in turn (s and µs; median, p90, best)."""
    import time

    from cell_controller.core.controller import CellController, Phase
    from cell_tables.pipeline.tablefile import open_tables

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


def tune_computed_torque(model, moves, optimum, settings) -> tuple:
    """(best ω, {ω: median settled/T*}): the computed-torque peer tuned on plant = model by
    median settled time over :data:`PEER_OMEGAS`."""
    tuning = {}
    for omega in PEER_OMEGAS:
        outcomes = run_tasks(computed_torque_factory(model, omega), model, moves, settings)
        tuning[omega] = _summaries(outcomes, optimum)[0].median
    return min(tuning, key=tuning.get), tuning


def computed_torque_factory(model, omega):
    """Saturated computed torque straight to the target (Kp = ω², Kd = 2ω), no cells."""
    n = model.n_joints
    gains = make_gains("computed_torque", kp=(omega ** 2,) * n, kd=(2 * omega,) * n)
    return lambda: FineMotionOnly(model, gains)


def servo_factory(model, law, settings):
    """A servo law alone from the start (its defaults, the loop's period and settle box: the
    rollout servo's choice depends on the box it aims for)."""
    box = dict(settle_position_tol_rad=settings.settle_position_tol_rad,
               settle_velocity_tol_rads=settings.settle_velocity_tol_rads)
    gains = with_period(make_gains(law, **box), settings.controller_period_s)
    return lambda: FineMotionOnly(model, gains)


def compile_config_folder(tables):
    """The folder of the compile config the arm's ``tables`` name (``info["source"]``), a
    Path, or None where they name none: a robot's own files are found there."""
    from pathlib import Path

    source = (tables.info or {}).get("source")
    return Path(source).parent if source else None


def compiled_with(tables) -> tuple:
    """(node parameters file, task file) the arm's ``tables`` were compiled with, each a
    Path or None: the hand-over's nodes file and the tasks file, both beside the compile
    config the tables name (``info``: ``source``, ``handover.nodes_file``, ``tasks_file``).
    A robot is its config and task file: its node parameters come from where it was
    compiled, not from a list of robots."""
    info = tables.info or {}
    folder = compile_config_folder(tables)

    def beside(name):
        path = None if folder is None or not name else folder / name
        return path if path is not None and path.is_file() else None

    return (beside((info.get("handover") or {}).get("nodes_file")),
            beside(info.get("tasks_file")))


def puma_peer_runs(tables, moves, optimum, switches, plants, settings, *, peers=PEERS,
                   cells: bool = True, details=None, nodes_file=None) -> list:
    """:class:`PeerRun` of this package (``cells``) and of each of ``peers`` on each of
    ``plants`` (label → model), in the same loop. The computed-torque peer is tuned on the
    model first; the TOPP-RA peer runs without a torque margin and with its documented one.
    ``nodes_file``: the node parameters of the cells' nodes (fine motion, on_lost,
    move_deviation; None: those shipped for the robot,
    :func:`cell_tables.resources.nodes_params_file`)."""
    from cell_controller.offline import toppra_peer

    model = tables.model
    factories = [("cell mapping (this package)",
                  cell_mapping_factory(tables, "generalized", nodes_file=nodes_file))
                 ] if cells else []
    if cells and tables.moves is not None and tables.moves.has_reference:
        # Beside the nodes' own: the moves the other way (tracked if the nodes run them open
        # loop, with MoveTracking's defaults; open loop if the nodes track them).
        nodes_tracking = move_tracking_from_nodes_config(nodes_file, model=model)
        if nodes_tracking is None:
            tracking = MoveTracking()
            factories.append((f"cell mapping, moves tracked (ω = {tracking.omega_rads:g}, "
                              f"tube {tracking.tube_position_rad:g} rad / "
                              f"{tracking.tube_velocity_rads:g} rad/s)",
                              cell_mapping_factory(tables, "generalized", nodes_file=nodes_file,
                                                   move_tracking=tracking)))
        else:
            factories.append(("cell mapping, moves open loop (move_tracking_omega_rads 0)",
                              cell_mapping_factory(tables, "generalized", nodes_file=nodes_file,
                                                   move_tracking=None)))
    if "toppra" in peers:
        # Two torque margins, as a user would tune it: none (the fastest plan, best when the
        # model is exact) and the documented default (best under the mismatch).
        for margin in (0.0, toppra_peer.DEFAULT_TORQUE_MARGIN):
            factories.append((f"TOPP-RA line + computed torque (margin {margin:g}, ω = "
                              f"{toppra_peer.DEFAULT_OMEGA_RADS:g})",
                              toppra_peer.factory(model, torque_margin=margin)))
    for law in ("rollout_servo", "time_optimal_servo"):
        if law in peers:
            factories.append((f"{law.replace('_', ' ')} alone ({law}, defaults)",
                              servo_factory(model, law, settings)))
    if "computed_torque" in peers:
        best_omega, tuning = tune_computed_torque(model, moves, optimum, settings)
        if details is not None:
            details["peer_tuning_median_settled"] = {str(k): v for k, v in tuning.items()}
        factories.append((f"computed torque alone, tuned (ω = {best_omega:g} rad/s)",
                          computed_torque_factory(model, best_omega)))
    if "replanned_moves" in peers and tables.moves is not None:
        from cell_controller.core.move_replanning import ReplanSettings
        latency = ReplanSettings().latency_periods
        factories.append((f"{REPLANNED_LABEL} every period on the identified plant, alone "
                          f"(the core's ReplannedMove inline, latency {latency} period"
                          f"{'s' * (latency != 1)}, its own hold at the end: no hand-over)",
                          lambda: ReplannedFromTables(tables)))
    return [run_peer(label, name, factory, plant, moves, optimum, switches, settings,
                     model.effort_limits)
            for label, plant in plants.items() for name, factory in factories]


def peers_beside_run(report, tables, *, peers=("toppra", "rollout_servo"),
                     window_s: float = 2.0) -> str:
    """Lines that put a node run's result (``report``, :func:`.analysis.analyse`) beside the
    peers' on the same moves: each task that had a T* from its start state, run in process
    on plant = model with the same T* and optimum switches (no OCP solved again)."""
    tasks = [t for t in report.tasks if t.optimum_s and t.start_state is not None]
    if not tasks:
        return "peers: no task with a T* to compare"
    n = tables.model.n_joints
    moves = [Move(t.target_id, tuple(t.start_state),
                  tuple(t.target) + (0.0,) * n) for t in tasks]
    optimum = [t.optimum_s for t in tasks]
    switches = [t.optimum_switches for t in tasks]
    settings = LoopSettings(window_s=window_s)
    settled = [np.inf if t.settled_ratio is None else t.settled_ratio for t in tasks]
    gross = [t.sign_changes for t in tasks if t.sign_changes is not None]
    lines = [f"{'controller':<58} {'settled/T* median':>17} {'worst':>6} "
             f"{'sign changes median / worst':>28}",
             f"{'cell mapping, through the nodes (this run; gross motion)':<58} "
             f"{np.median(settled):17.3f} {np.max(settled):6.3f} {_changes_text(gross):>28}"]
    for run in puma_peer_runs(tables, moves, optimum, switches, {"plant = model": tables.model},
                              settings, peers=peers, cells=False):
        lines.append(f"{run.controller[:58]:<58} {run.settled.median:17.3f} "
                     f"{run.settled.worst:6.3f} {_changes_text(run.sign_changes):>28}")
    lines.append(f"optimum (the OCP's T* efforts): sign changes "
                 f"{_changes_text([w for w in switches if w is not None])}; peers in process "
                 f"(RK4 at 1 ms, 10 ms hold), sign changes to settled, |τ| < "
                 f"{SIGN_DEADBAND:g} τmax counts as no sign")
    return "\n".join(lines)


def _jsonable_run(run: PeerRun) -> dict:
    out = dataclasses.asdict(run)
    for key in ("settled", "arrival"):
        out[key] = dataclasses.asdict(getattr(run, key))
    return out


def bench_puma(tables_path, *, tasks_file=None, window_s=2.0, json_out=None, peers=PEERS,
               mismatch: bool = True) -> list:
    """Rows (what, result, target) of the side-by-side run; details into ``json_out``.
    ``peers``: which of :data:`PEERS` and :data:`OPTIONAL_PEERS` run beside the cells;
    ``mismatch``: the mismatched plant too."""
    unknown = sorted(set(peers) - set(PEERS + OPTIONAL_PEERS))
    if unknown:
        raise ConfigError(f"peers: unknown {unknown}; expected some of "
                          f"{list(PEERS + OPTIONAL_PEERS)}")
    from cell_tables.arm import load_arm_tasks
    from cell_tables.pipeline.tablefile import open_tables
    from cell_tables.resources import benchmark_mismatch, robot_name

    tables = open_tables(tables_path)
    model = tables.model
    robot = robot_name(model.kind, model.params())
    nodes_file, compiled_tasks = compiled_with(tables)
    tasks_file = tasks_file or compiled_tasks
    moves = moves_of(load_arm_tasks(tasks_file, model.position_limits_rad))
    compiled = np.asarray(tables.target_states, float)
    foreign = [m.name for m in moves
               if not np.any(np.all(np.isclose(compiled, m.target_state, atol=1e-9), axis=1))]
    if foreign:
        raise ConfigError(f"{tables_path}: no compiled target for the moves {foreign} of "
                          f"{tasks_file or 'the shipped task set'}: compile the tables for "
                          f"that task file (compile_tables --config CONFIG --tasks)")
    solved = optimal_times(model, moves, with_switches=True)
    usable = [i for i, (t, _) in enumerate(solved) if t is not None]
    moves = [moves[i] for i in usable]
    optimum = [solved[i][0] for i in usable]
    switches = [solved[i][1] for i in usable]
    settings = LoopSettings(window_s=window_s)
    plants = {"plant = model": model}
    # The mismatch beside the compile config the tables name (a user's arm), else shipped.
    overrides, description = benchmark_mismatch(robot, compile_config_folder(tables),
                                                with_description=True)
    if mismatch and overrides:                       # a robot without one: the model alone
        plants[description] = model.with_params(**overrides)
    rows, details = [], {"tasks": [m.name for m in moves], "t_star_s": optimum,
                         "optimum_switches": [w.tolist() for w in switches]}
    timings = table_timings(tables_path, tables)
    details["timings"] = timings
    rows.append((f"{robot} table file: open_tables (validated, checksummed), "
                 f"{tables.grid.n_cells} cells",
                 f"{timings['load_best_s'] * 1e3:.1f} ms best, median "
                 f"{timings['load_median_s'] * 1e3:.1f} ms", "≤ 100 ms"))
    rows.append((f"{robot} decision (CellController.decide, {2 * model.n_joints}-D, "
                 f"{timings['decide_states']} seeded swath states)",
                 f"median {timings['decide_median_us']:.1f} µs, p90 "
                 f"{timings['decide_p90_us']:.1f} µs", "≤ 10 µs median"))
    rows.append((f"{robot} optimum (CasADi OCP): sign changes per joint and move",
                 _changes_text([w for w in switches]), "(reference)"))
    for run in puma_peer_runs(tables, moves, optimum, switches, plants, settings,
                              peers=peers, details=details, nodes_file=nodes_file):
        cells = run.controller.startswith("cell")
        replanned = run.controller.startswith(REPLANNED_LABEL)
        rows.append(peer_row(run, "median ≤ 1.10, worst ≤ 1.20 (plant = model); mismatch "
                             "12/12, median ≤ 1.25; sign changes ≤ optimum + 1 / + 3"
                             if cells else "(the nodes' re-planning without the cells' "
                             "hand-over to fine motion)" if replanned
                             else "(peer)", robot))
        details.setdefault("runs", []).append(_jsonable_run(run))
    if json_out is not None:
        json_out.update(details)
    return rows


__all__ = ["FineMotionOnly", "Move", "OPTIONAL_PEERS", "PEERS", "PEER_OMEGAS", "PeerRun",
           "ReplannedFromTables", "Timed", "bench_puma",
           "compiled_with", "computed_torque_factory", "moves_of", "optimal_times", "peer_row",
           "peers_beside_run",
           "puma_peer_runs", "run_peer", "servo_factory", "table_timings",
           "tune_computed_torque"]
