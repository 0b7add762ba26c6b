"""analyse_run: per-task report and plots of a recorded run (.mcap).

Usage::

    analyse_run run.mcap --tables T.npz [--plots DIR] [--json report.json]
                [--settle-position-tol-rad 0.03 --settle-velocity-tol-rads 0.05]

Per task (target id): time to arrival (handoff to fine motion) and to settling within the
stated tolerance (and staying there until the next target), both also over the continuous
rest-to-rest minimum time T* (from the position when the target took effect to the target:
:mod:`cell_tables.optimum` for one joint, the CasADi minimum-time OCP of
:mod:`cell_tables.arm.ocp` for the PUMA), the measured cell sequence against
the nominal one planned first, replans, peak commanded and applied effort, and limit
violations; the medians of the ratios. Plots: the trajectory over the cell boundaries in
each joint's (q, q̇) plane with the anticipated cells marked; q, q̇ and τ against plant time
with the handoffs marked.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import typing
from pathlib import Path

import numpy as np

from .closed_loop import SIGN_DEADBAND, sign_changes

_log = logging.getLogger(__name__)


def read_messages(path, topics=None):
    """(topic, log_time_ns, decoded message) in file order, via the mcap ROS 2 decoder."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(topics=topics):
            yield channel.topic, message.log_time, decoded


def _ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


@dataclasses.dataclass
class RunData:
    """A recorded run as arrays. Times are plant time (state stamps), s."""

    joint_names: list
    time_s: np.ndarray            # (K,)
    position: np.ndarray          # (K, n)
    velocity: np.ndarray          # (K, n)
    applied_effort: np.ndarray    # (K, n): effort applied over the period ending at time_s
    commands: np.ndarray          # (M, n) every effort command, in order
    statuses: list                # cell_controller status dicts, in order
    fine_statuses: list
    targets: list                 # (target_id, positions, velocities)
    handoffs: list                # (new owner, stamp_s)
    results: list                 # task_planner results
    target_activation_s: list = dataclasses.field(default_factory=list)
    # per target: the plant time at which it takes effect (its header stamp; 0: at once)

    @classmethod
    def of_sequence(cls, sequence) -> "RunData":
        """A :class:`~cell_controller.offline.closed_loop.SequenceRun` (the nodes run in
        process) as :func:`load_run` reads a recording of the same run."""
        n = len(sequence.joint_names)
        return cls(
            joint_names=list(sequence.joint_names), time_s=sequence.stamps_ns * 1e-9,
            position=sequence.states[:, :n].copy(), velocity=sequence.states[:, n:].copy(),
            applied_effort=sequence.applied.copy(),
            commands=np.array([effort for _, effort in sequence.commands],
                              float).reshape(-1, n),
            statuses=list(sequence.statuses), fine_statuses=list(sequence.fine_statuses),
            targets=[(t.target_id, list(t.target_state[:n]), list(t.target_state[n:]))
                     for t in sequence.tasks],
            handoffs=[(owner, after_ns * 1e-9) for owner, after_ns in sequence.handoffs],
            results=[], target_activation_s=[t.activation_ns * 1e-9 for t in sequence.tasks])


def load_run(path) -> RunData:
    states, commands, statuses, fine, targets, handoffs, results = [], [], [], [], [], [], []
    activations = []
    names = None
    for topic, _, msg in read_messages(path):
        if topic == "/joint_states":
            names = list(msg.name)
            states.append((_ns(msg.header.stamp), list(msg.position), list(msg.velocity),
                           list(msg.effort)))
        elif topic == "/effort_controller/commands":
            commands.append(list(msg.data))
        elif topic == "/cell_controller/status":
            statuses.append(json.loads(msg.data))
        elif topic == "/fine_motion/status":
            fine.append(json.loads(msg.data))
        elif topic == "/cell_controller/joint_trajectory":
            point = msg.points[-1]
            targets.append((msg.header.frame_id, list(point.positions), list(point.velocities)))
            activations.append(_ns(msg.header.stamp) * 1e-9)
        elif topic == "/cell_mapping/handoff":
            handoffs.append((msg.header.frame_id, _ns(msg.header.stamp) * 1e-9))
        elif topic == "/task_planner/result":
            results.append(json.loads(msg.data))
    if not states:
        raise ValueError(f"{path}: no /joint_states messages")
    # A resent state (same stamp) appears twice in a recording: keep the first.
    seen, unique = set(), []
    for s in states:
        if s[0] not in seen:
            seen.add(s[0])
            unique.append(s)
    unique.sort(key=lambda s: s[0])
    n = len(names)
    return RunData(joint_names=names, time_s=np.array([s[0] for s in unique]) * 1e-9,
                   position=np.array([s[1] for s in unique]).reshape(-1, n),
                   velocity=np.array([s[2] for s in unique]).reshape(-1, n),
                   applied_effort=np.array([s[3] for s in unique]).reshape(-1, n),
                   commands=np.array(commands).reshape(-1, n), statuses=statuses,
                   fine_statuses=fine, targets=targets, handoffs=handoffs, results=results,
                   target_activation_s=activations)


@dataclasses.dataclass
class TaskReport:
    target_id: str
    target: list
    outcome: str                  # arrived / recovered / lost / rejected / incomplete
    start_s: float | None
    arrival_time_s: float | None  # until the handoff
    settle_time_s: float | None   # until inside the tolerance for good
    replans: int
    decisions: int
    on_plan_decisions: int
    nominal_cells: list
    measured_cells: list
    peak_effort: list             # per joint, applied, N·m
    start_state: list | None = None       # measured when the target took effect
    optimum_s: float | None = None        # T* from start_state's position, at rest, to target
    arrival_ratio: float | None = None    # arrival_time_s / optimum_s
    settled_ratio: float | None = None    # settle_time_s / optimum_s
    sign_changes: list | None = None      # per joint, gross motion (start to the handoff)
    optimum_switches: list | None = None  # per joint, the optimum's (T*'s) sign changes


@dataclasses.dataclass
class RunReport:
    tasks: list
    peak_command: list
    effort_limits: list
    limit_violations: int
    settle_position_tol_rad: float
    settle_velocity_tol_rads: float
    # The state constraints (with the model's limits): peak |q̇| per joint over the recorded
    # states, its share of the velocity limit, and the states beyond a velocity or position
    # limit (expected: none).
    peak_speed_rads: list | None = None
    velocity_limits_rads: list | None = None
    state_limit_violations: int = 0

    def _ratios(self):
        """(arrival/T*, settled/T*) per task with a T*; ∞ where it did not arrive / settle."""
        with_optimum = [t for t in self.tasks if t.optimum_s]
        return ([np.inf if t.arrival_ratio is None else t.arrival_ratio for t in with_optimum],
                [np.inf if t.settled_ratio is None else t.settled_ratio for t in with_optimum])

    def ratio_medians(self):
        """(median arrival/T*, median settled/T*) over the tasks with T*; a task that did not
        arrive / settle counts as ∞. None where no task has a T*."""
        return tuple(float(np.median(r)) if r else None for r in self._ratios())

    def ratio_worsts(self):
        """(worst arrival/T*, worst settled/T*), as :meth:`ratio_medians`."""
        return tuple(float(np.max(r)) if r else None for r in self._ratios())

    def switching(self):
        """(median, worst) over joints and tasks of the gross motion's sign changes, and of
        their excess over the optimum's switches (where T*'s are known); Nones if no task
        has both."""
        counted = [t for t in self.tasks if t.sign_changes is not None]
        if not counted:
            return None, None, None, None
        changes = np.concatenate([t.sign_changes for t in counted])
        excess = [np.subtract(t.sign_changes, t.optimum_switches) for t in counted
                  if t.optimum_switches is not None]
        excess = np.concatenate(excess) if excess else None
        return (float(np.median(changes)), int(np.max(changes)),
                None if excess is None else float(np.median(excess)),
                None if excess is None else int(np.max(excess)))

    def summary_text(self) -> str:
        """The per-task table (times from the task's first decision, s) with the medians
        and the worst of the ratios to T*."""
        name_width = max([26] + [len(t.target_id) for t in self.tasks])
        header = (f"{'task':<{name_width}} {'outcome':<10} {'T*':>7} {'arrival':>8} "
                  f"{'settled':>8} {'arr/T*':>7} {'set/T*':>7} {'replans':>7} {'peak τ':>7}")
        lines = [header, "-" * len(header)]

        def time_(x):
            return f"{x:7.3f}s" if x is not None else "       -"

        def ratio(x):
            return f"{x:7.3f}" if x is not None and np.isfinite(x) else \
                ("      ∞" if x is not None else "      -")

        for t in self.tasks:
            optimum = f"{t.optimum_s:6.3f}s" if t.optimum_s else "      -"
            lines.append(f"{t.target_id:<{name_width}} {t.outcome:<10} {optimum} "
                         f"{time_(t.arrival_time_s)} {time_(t.settle_time_s)} "
                         f"{ratio(t.arrival_ratio)} {ratio(t.settled_ratio)} {t.replans:>7} "
                         f"{max(t.peak_effort, default=0.0):7.2f}")
        (arrival_median, settled_median), (arrival_worst, settled_worst) = \
            self.ratio_medians(), self.ratio_worsts()
        n_optimum = sum(bool(t.optimum_s) for t in self.tasks)
        if settled_median is not None:
            lines.append("-" * len(header))
            width = header.index("arr/T*") - 1          # the ratios under their columns
            lines.append(f"{'median over ' + str(n_optimum) + ' tasks':<{width}}"
                         f"{ratio(arrival_median)} {ratio(settled_median)}")
            lines.append(f"{'worst':<{width}}{ratio(arrival_worst)} {ratio(settled_worst)}")
            lines.append("T*: the continuous rest-to-rest minimum time from the position where "
                         "the target took effect; a task that did not arrive / settle counts "
                         "as ∞")
        lines.append(f"arrival: the handoff to fine motion; settled: within "
                     f"{self.settle_position_tol_rad} rad and {self.settle_velocity_tol_rads} "
                     f"rad/s of the target for good, until the next target takes effect; "
                     f"both from the task's first decision")
        median_changes, worst_changes, median_excess, worst_excess = self.switching()
        if median_changes is not None:
            lines.append(f"gross-motion sign changes per joint and task: median "
                         f"{median_changes:g}, worst {worst_changes}"
                         + (f"; over the optimum's: median {median_excess:+g}, worst "
                            f"{worst_excess:+d}" if median_excess is not None else "")
                         + f" (|τ| < {SIGN_DEADBAND:g} τmax counts as no sign)")
        lines.append(f"peak commanded effort {self.peak_command} N·m (limits "
                     f"{self.effort_limits}); limit violations: {self.limit_violations}")
        if self.peak_speed_rads is not None:
            share = [f"{p / v:.3f}" if np.isfinite(v) else "–"
                     for p, v in zip(self.peak_speed_rads, self.velocity_limits_rads)]
            lines.append(f"peak |q̇| {self.peak_speed_rads} rad/s (limits "
                         f"{self.velocity_limits_rads}; peak/limit {', '.join(share)}); "
                         f"states beyond a velocity or position limit: "
                         f"{self.state_limit_violations}")
        return "\n".join(lines)

    def to_dict(self):
        return dataclasses.asdict(self)


def _optima_at_starts(model, run, requests, tables=None) -> list:
    """[(start state, T*, the optimum's switches per joint)] for each (start_s, q_ref) of
    ``requests``: a task whose target took effect at ``start_s``, the continuous rest-to-rest
    minimum time from the position there to ``q_ref``, by an independent solver
    (:func:`continuous_optima`, guided by ``tables``' compiled moves where they hold the
    task: :func:`compiled_move_guides`); T* None without a model or one that no solver
    covers."""
    starts = []
    for start_s, _ in requests:
        if start_s is None or run.time_s.size == 0:
            starts.append(None)
            continue
        k = min(int(np.searchsorted(run.time_s, start_s - 1e-9)), run.time_s.size - 1)
        starts.append(k)
    solve = [i for i, k in enumerate(starts) if k is not None and model is not None]
    pairs = [(run.position[starts[i]], requests[i][1]) for i in solve]
    solved = dict(zip(solve, continuous_optima(
        model, pairs, with_switches=True,
        guides=None if tables is None else compiled_move_guides(tables, pairs))))
    out = []
    for i, k in enumerate(starts):
        if k is None:
            out.append((None, None, None))
            continue
        start_state = run.position[k].tolist() + run.velocity[k].tolist()
        optimum, switches = solved.get(i, (None, None))
        if not (optimum and optimum > 0):
            out.append((start_state, None, None))
        else:
            out.append((start_state, optimum, switches.tolist()))
    return out


#: A compiled move guides T*'s OCP for a task whose measured start and target each lie
#: within this of the move's (rad, every joint): a move that arrived through the cells.
MOVE_GUIDE_TOLERANCE_RAD = 1e-3
#: A guided T* is kept only within this (relative) of the compile's T* for that move, whose
#: OCP ran all six starts; beyond it (another basin, or a start that matters) the six run.
MOVE_GUIDE_T_STAR_RELATIVE = 1e-3


class MoveGuide(typing.NamedTuple):
    """A compiled move as a warm start for T*'s OCP (:func:`compiled_move_guides`)."""
    label: str
    states: np.ndarray          # (N + 1, 2n) [rad, rad/s]: the reference, then the target
    efforts: np.ndarray         # (N, n) N·m: the move's held efforts
    duration_s: float           # N Δt
    t_star_s: float             # the compile's T* of the move's task (six starts)


def compiled_move_guides(tables, pairs) -> list:
    """For each (start_rad, target_rad) of ``pairs``: a :class:`MoveGuide` from the
    compiled move of ``tables`` whose start and target are nearest, if both lie within
    :data:`MOVE_GUIDE_TOLERANCE_RAD`; else None. None throughout for tables whose moves do
    not carry references, or do not map one to one onto the compile's tasks and their T*
    (``info["tasks"]``, ``info["t_star_s"]``: every task compiled, in order)."""
    moves, info = getattr(tables, "moves", None), getattr(tables, "info", None) or {}
    names, t_star = info.get("tasks") or [], info.get("t_star_s") or {}
    if (moves is None or not moves.has_reference or tables.target_states is None
            or moves.n_moves != len(names) or not all(t_star.get(m) for m in names)):
        return [None] * len(pairs)
    n, dt_s = tables.model.n_joints, tables.dt_cell_s
    starts = np.asarray(moves.start_states, float)[:, :n]
    ends = np.asarray(tables.target_states, float)[np.asarray(moves.target_slots)]
    guides = []
    for start, target in pairs:
        error = np.maximum(np.abs(starts - np.asarray(start, float)).max(axis=1),
                           np.abs(ends[:, :n] - np.asarray(target, float)).max(axis=1))
        m = int(np.argmin(error))
        steps = moves.steps_of(m)[0].shape[0]
        if not (error[m] <= MOVE_GUIDE_TOLERANCE_RAD and steps * dt_s >= t_star[names[m]]):
            guides.append(None)       # (a move shorter than its T* is not that task's)
            continue
        guides.append(MoveGuide(f"move {names[m]}", np.vstack([moves.reference_states(m),
                                                               ends[m]]),
                                moves.efforts_nm(m, tables.model.effort_limits),
                                steps * dt_s, float(t_star[names[m]])))
    return guides


def _optima_chunk(job, start, stop) -> list:
    model, with_switches, pairs, guides = job
    return [continuous_optimum(model, a, b, with_switches=with_switches, guide=g)
            for (a, b), g in zip(pairs[start:stop], guides[start:stop])]


def continuous_optima(model, pairs, *, with_switches: bool = False, workers=None,
                      guides=None) -> list:
    """:func:`continuous_optimum` for each (start_rad, target_rad) of ``pairs``, in order;
    ``guides``: a :class:`MoveGuide` or None for each pair (:func:`compiled_move_guides`).

    An arm's OCPs (about 10 s each on the PUMA with six warm starts, 3 s guided by a move)
    are independent: they are solved one a chunk on a local process pool of ``workers``
    processes (:func:`cell_tables.pipeline.executor.run_chunks`; default every core, 0 in
    this process). The one-joint quadrature is instant and runs here."""
    from cell_tables.errors import DimensionError
    from cell_tables.pipeline.executor import run_chunks

    pairs = [(np.asarray(a, float), np.asarray(b, float)) for a, b in pairs]
    guides = list(guides) if guides is not None else [None] * len(pairs)
    if len(guides) != len(pairs):
        raise DimensionError(f"guides: expected one per pair ({len(pairs)}) instead of "
                             f"{len(guides)}")
    in_process = len(pairs) <= 1 or getattr(model, "n_joints", 1) == 1
    return [result for chunk in run_chunks(
        _optima_chunk, (model, with_switches, pairs, guides),
        [(k, k + 1) for k in range(len(pairs))],
        workers=0 if in_process else workers, progress=False, label="T*") for result in chunk]


def continuous_optimum(model, start_rad, target_rad, *, with_switches: bool = False,
                       guide: MoveGuide | None = None):
    """Rest-to-rest minimum time (s) from ``start_rad`` to ``target_rad``: for one joint by
    quadrature (:mod:`cell_tables.optimum`), for the PUMA by the CasADi minimum-time OCP
    (:mod:`cell_tables.arm.ocp`, torque and joint limits). None where neither applies or the
    solver fails (the report then shows no ratio rather than a wrong one).

    ``with_switches``: (T*, switches) instead, ``switches`` (n,) int the optimum's sign
    changes per joint (one for the one-joint optimum's single switch; the OCP's efforts
    counted by :func:`~cell_controller.offline.closed_loop.sign_changes`), or (None, None).

    ``guide``: the arm's OCP starts from the compiled move and the straight line only, and
    keeps that T* if it is within :data:`MOVE_GUIDE_T_STAR_RELATIVE` of the compile's (which
    ran the six starts); otherwise, and without a guide, it runs its six starts
    (:func:`cell_tables.arm.ocp.solve_min_time`)."""
    from cell_tables.errors import CellMappingError

    nothing = (None, None) if with_switches else None
    if np.max(np.abs(np.asarray(target_rad, float) - np.asarray(start_rad, float))) < 1e-3:
        return nothing                  # already there: no move to compare with
    try:
        if len(target_rad) == 1:
            from cell_tables.optimum import rest_to_rest_optimum
            t_star = rest_to_rest_optimum(model, float(start_rad[0]),
                                          float(target_rad[0])).total_time_s
            return (t_star, np.array([1])) if with_switches else t_star
        if model.kind == "serial_arm":
            from cell_tables.arm.ocp import solve_min_time
            ends = (tuple(float(x) for x in start_rad), tuple(float(x) for x in target_rad))
            solution = None
            if guide is not None:
                solution = solve_min_time(model, *ends, n_starts=1,
                                          guesses=[(guide.label, guide.states, guide.efforts,
                                                    guide.duration_s)])
                bound_s = guide.t_star_s * (1.0 + MOVE_GUIDE_T_STAR_RELATIVE)
                if not (solution.success and solution.final_time_s <= bound_s):
                    _log.info(f"T* guided by {guide.label}: {solution.final_time_s:.6f} s "
                              f"against the compile's {guide.t_star_s:.6f} s; six starts")
                    solution = None
            if solution is None:
                solution = solve_min_time(model, *ends)
            if not solution.success:
                _log.warning(f"no T* from {list(start_rad)} to {list(target_rad)}: the OCP "
                             f"failed ({solution.solver_status})")
                return nothing
            if with_switches:
                return (solution.final_time_s,
                        sign_changes(solution.efforts, model.effort_limits))
            return solution.final_time_s
    except CellMappingError as exc:
        _log.warning(f"no T* from {list(start_rad)} to "
                                            f"{list(target_rad)}: {exc}")
    return nothing


def _takes_effect_s(target_id, starts, activation_of):
    """When a target takes effect: its stated activation time, or (at once, or not stated)
    its first decision."""
    activation = activation_of.get(target_id)
    started = starts.get(target_id)
    if activation:
        return activation if started is None else min(activation, started)
    return started


def settled_from(time_s, position, velocity, q_ref, qd_ref, arrival_s, position_tol_rad,
                 velocity_tol_rads):
    """The first sample time from which the state stays within the tolerance of the target
    to the end of the samples (the task's window), counting only samples from ``arrival_s``
    (the handoff) on; None if it is outside at the end. ``time_s`` (K,), ``position`` and
    ``velocity`` (K, n), ``q_ref``/``qd_ref`` (n,)."""
    time_s = np.asarray(time_s, float)
    after = time_s >= arrival_s - 1e-12
    inside = ((np.abs(np.asarray(position) - q_ref) <= position_tol_rad).all(1)
              & (np.abs(np.asarray(velocity) - qd_ref) <= velocity_tol_rads).all(1) & after)
    if not after.any() or not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return float(time_s[outside[-1] + 1]) if outside.size else float(time_s[0])


def analyse(run: RunData, effort_limits, *, settle_position_tol_rad=0.03,
            settle_velocity_tol_rads=0.05, model=None, tables=None) -> RunReport:
    """Per-task report of ``run``; with ``model`` (the tables' model) also the ratios to T*,
    its OCPs guided by ``tables``' compiled moves where given (:func:`compiled_move_guides`)."""
    limits = np.asarray(effort_limits, dtype=float)
    target_of, activation_of = {}, {}
    for k, target in enumerate(run.targets):          # a target heard twice counts once
        target_of.setdefault(target[0], target)
        if k < len(run.target_activation_s):
            activation_of.setdefault(target[0], run.target_activation_s[k])
    target_ids = list(target_of)
    # A task starts at its first Δt decision (the first state from its activation time).
    starts = {}
    for status in run.statuses:
        tid = status.get("target_id")
        if tid in target_of and status.get("target_started_ns") is not None:
            starts.setdefault(tid, status["target_started_ns"] * 1e-9)
    optima = _optima_at_starts(model, run, [(starts.get(tid), target_of[tid][1])
                                            for tid in target_ids], tables)
    tasks = []
    for k, tid in enumerate(target_ids):
        mine = [s for s in run.statuses if s.get("target_id") == tid]
        decisions = [s for s in mine if s.get("event") in ("planned", "on_plan", "replanned",
                                                            "arrived", "lost")]
        outcome = "incomplete"
        for s in mine:
            if s["event"] == "arrived":
                outcome = "arrived"
            elif s["event"] == "lost":
                # on_lost: target hands the move to fine motion, which may still settle it.
                outcome = "recovered" if s["phase"] == "recovering" else "lost"
            elif s["phase"] == "rejected":
                outcome = "rejected"
        start = starts.get(tid)
        end = _takes_effect_s(target_ids[k + 1], starts, activation_of) \
            if k + 1 < len(target_ids) else None
        arrival = next((s["stamp_ns"] * 1e-9 for s in mine if s["event"] == "arrived"), None)
        handed = arrival if arrival is not None else next(
            (s["stamp_ns"] * 1e-9 for s in mine if s["phase"] == "recovering"), None)
        window = np.ones(run.time_s.shape, bool)
        if start is not None:
            window &= run.time_s >= start
        if end is not None:
            window &= run.time_s < end
        _, q_ref, qd_ref = target_of[tid]
        qd_ref = qd_ref or [0.0] * len(q_ref)
        settle = None
        if handed is not None and start is not None and window.any():
            settled_at = settled_from(run.time_s[window], run.position[window],
                                      run.velocity[window], q_ref, qd_ref, handed,
                                      settle_position_tol_rad, settle_velocity_tol_rads)
            settle = None if settled_at is None else settled_at - start
        planned = next((s for s in mine if s.get("event") == "planned"), None)
        peak = (np.abs(run.applied_effort[window]).max(axis=0).tolist() if window.any()
                else [0.0] * len(limits))
        arrival_time = None if arrival is None or start is None else arrival - start
        start_state, optimum, switches = optima[k]
        changes = None
        if start is not None and handed is not None:
            # The effort stamped at a state was applied over the period before it.
            gross = (run.time_s > start + 1e-9) & (run.time_s <= handed + 1e-9)
            changes = sign_changes(run.applied_effort[gross], limits).tolist()
        tasks.append(TaskReport(
            target_id=tid, target=list(q_ref), outcome=outcome, start_s=start,
            arrival_time_s=arrival_time,
            settle_time_s=settle, replans=max((s.get("replans", 0) for s in mine), default=0),
            decisions=len(decisions),
            on_plan_decisions=sum(s["event"] == "on_plan" for s in decisions),
            nominal_cells=(planned or {}).get("nominal_cells", []),
            measured_cells=[s["current_cell"] for s in decisions if "current_cell" in s],
            peak_effort=peak, start_state=start_state, optimum_s=optimum,
            arrival_ratio=(arrival_time / optimum if optimum and arrival_time is not None
                           else None),
            settled_ratio=settle / optimum if optimum and settle is not None else None,
            sign_changes=changes, optimum_switches=switches))
    commanded = np.abs(run.commands).max(axis=0) if run.commands.size else limits * 0
    # A violation: an applied or a commanded effort beyond the limit (expected: none).
    violations = int((np.abs(run.applied_effort) > limits + 1e-9).any(axis=1).sum()
                     + (np.abs(run.commands) > limits + 1e-9).any(axis=1).sum())
    return RunReport(tasks=tasks, peak_command=np.round(commanded, 4).tolist(),
                     effort_limits=limits.tolist(), limit_violations=violations,
                     settle_position_tol_rad=settle_position_tol_rad,
                     settle_velocity_tol_rads=settle_velocity_tol_rads,
                     **_state_limits_report(run, model))


def _state_limits_report(run: RunData, model) -> dict:
    """RunReport's state-constraint fields for ``run`` on ``model``'s limits ({} without a
    model with velocity limits, or without states)."""
    speeds = getattr(model, "velocity_limits", None)
    if speeds is None or not run.velocity.size:
        return {}
    speeds = np.broadcast_to(np.asarray(speeds, float), run.velocity.shape[1:])
    beyond = np.any(np.abs(run.velocity) > speeds, axis=1)
    positions = getattr(model, "position_limits_rad", None)
    if positions is not None:
        lo, hi = (np.asarray(v, float) for v in positions)
        beyond |= np.any((run.position < lo) | (run.position > hi), axis=1)
    return {"peak_speed_rads": np.round(np.abs(run.velocity).max(axis=0), 4).tolist(),
            "velocity_limits_rads": speeds.tolist(),
            "state_limit_violations": int(beyond.sum())}


def _projected_boxes(tables, axes, anticipated):
    """The swath's cells projected onto two state axes: unique (lo, hi) rectangles, with
    whether any cell projecting there was anticipated; a 6-D swath's 10⁵ cells project onto
    a few hundred."""
    grid = tables.grid
    ids = np.arange(1, grid.n_cells + 1)
    lower, upper = grid.lower_upper(ids)
    rects = np.column_stack([lower[:, axes], upper[:, axes]])
    unique, inverse = np.unique(rects, axis=0, return_inverse=True)
    marked = np.zeros(len(unique), bool)
    hit = np.isin(ids, np.fromiter(anticipated, int, len(anticipated)))
    marked[np.asarray(inverse).ravel()[hit]] = True
    return unique, marked


def plot_run(run: RunData, tables, out_dir) -> list:
    """Write phase_plane_<joint>.png (each joint's (q, q̇) plane), for several joints also
    positions_<joint>_<joint>.png (joint pairs: 2-D projections of the cells and the
    trajectory, like the paper's Figure 4), and time_series.png; returns their paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    n = len(run.joint_names)
    anticipated = {s["anticipated_cell"] for s in run.statuses
                   if s.get("anticipated_cell", 0) > 0}
    state = np.hstack([run.position, run.velocity])
    names = [f"{j} q (rad)" for j in run.joint_names] + \
        [f"{j} q̇ (rad/s)" for j in run.joint_names]
    planes = [(f"phase_plane_{joint}", (j, n + j)) for j, joint in enumerate(run.joint_names)]
    planes += [(f"positions_{run.joint_names[a]}_{run.joint_names[b]}", (a, b))
               for a in range(n) for b in range(a + 1, n)]
    for stem, axes in planes:
        fig, ax = plt.subplots(figsize=(11, 7), dpi=110)
        if tables is not None and tables.grid.n_dims == 2 * n:
            rects, marked = _projected_boxes(tables, list(axes), anticipated)
            boxes = [[(r[0], r[1]), (r[2], r[1]), (r[2], r[3]), (r[0], r[3])] for r in rects]
            colours = np.where(marked, "#f8c471", "#f4f6f7")
            ax.add_collection(PolyCollection(boxes, facecolors=colours, edgecolors="#aab7b8",
                                             linewidths=0.5, alpha=0.6 if n > 1 else 1.0))
        ax.plot(state[:, axes[0]], state[:, axes[1]], color="#1f618d", linewidth=0.8,
                label="measured trajectory")
        for _, q_ref, qd_ref in run.targets:
            target = list(q_ref) + list(qd_ref or [0.0] * n)
            ax.plot(target[axes[0]], target[axes[1]], "x", color="#c0392b", markersize=7)
        ax.autoscale_view()
        ax.set_xlabel(names[axes[0]])
        ax.set_ylabel(names[axes[1]])
        projected = " (the 6-D cells projected)" if n > 1 else ""
        ax.set_title(f"trajectory over the cells{projected}: anticipated cells shaded, "
                     f"targets ×")
        ax.legend(loc="upper right")
        fig.tight_layout()
        path = out_dir / f"{stem}.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    fig, axs = plt.subplots(3, 1, figsize=(12, 8), dpi=110, sharex=True)
    for j, joint in enumerate(run.joint_names):
        axs[0].plot(run.time_s, run.position[:, j], label=joint, linewidth=0.8)
        axs[1].plot(run.time_s, run.velocity[:, j], linewidth=0.8)
        axs[2].step(run.time_s, run.applied_effort[:, j], where="pre", linewidth=0.8)
    for owner, stamp_s in run.handoffs:
        colour = "#27ae60" if owner == "fine_motion" else "#8e44ad"
        for ax in axs:
            ax.axvline(stamp_s, color=colour, linewidth=0.5, alpha=0.6)
    axs[0].set_ylabel("q (rad)")
    axs[1].set_ylabel("q̇ (rad/s)")
    axs[2].set_ylabel("τ (N·m)")
    axs[2].set_xlabel("plant time (s); handoffs: green → fine motion, purple → cell controller")
    axs[0].legend(loc="upper right")
    fig.tight_layout()
    path = out_dir / "time_series.png"
    fig.savefig(path)
    plt.close(fig)
    paths.append(path)
    return paths


def analyse_file(path, *, tables_path=None, plots_dir=None, settle_position_tol_rad=0.03,
                 settle_velocity_tol_rads=0.05):
    from cell_tables.pipeline.tablefile import open_tables

    tables = open_tables(tables_path) if tables_path else None
    run = load_run(path)
    limits = (tables.model.effort_limits.tolist() if tables is not None
              else np.abs(run.applied_effort).max(axis=0).tolist())
    report = analyse(run, limits, settle_position_tol_rad=settle_position_tol_rad,
                     settle_velocity_tol_rads=settle_velocity_tol_rads,
                     model=tables.model if tables is not None else None, tables=tables)
    if plots_dir is not None:
        report.plots = [str(p) for p in plot_run(run, tables, plots_dir)]
    return report


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="analyse_run", description=__doc__.split("\n\n")[0])
    parser.add_argument("recording", type=Path)
    parser.add_argument("--tables", type=Path, default=None)
    parser.add_argument("--plots", type=Path, default=None)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--settle-position-tol-rad", type=float, default=0.03)
    parser.add_argument("--settle-velocity-tol-rads", type=float, default=0.05)
    args = parser.parse_args(argv)
    report = analyse_file(args.recording, tables_path=args.tables, plots_dir=args.plots,
                          settle_position_tol_rad=args.settle_position_tol_rad,
                          settle_velocity_tol_rads=args.settle_velocity_tol_rads)
    print(report.summary_text())
    if getattr(report, "plots", None):
        print("plots: " + ", ".join(report.plots))
    if args.json:
        args.json.write_text(json.dumps(report.to_dict(), indent=1))
    return 0 if report.limit_violations == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
