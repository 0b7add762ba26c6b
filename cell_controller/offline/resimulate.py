"""resimulate: replay a recorded run's messages into the supervisor; compare its decisions.

Usage::

    resimulate run.mcap --tables T.npz [--policy generalized] [--controller-period-s 0.01]
               [--namespace /arm1] [--params-file NODES.yaml]

A regression harness for table, controller or supervisor changes: the recorded targets,
joint states and fine motion's handoffs go, in the order they were recorded, into a fresh
:class:`cell_controller.core.supervisor.Supervisor` — the same implementation the node runs —
and every Δt decision it takes (its decision statuses) is compared with the recorded
controller's: the first that differs (stamp, target, event, input, current or anticipated
cell, steps to go) is reported. Exit status 0 when all agree.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from cell_controller.core.controller import CellController
from cell_controller.core.joint_io import StateError, state_from_named
from cell_controller.core.limits import StateLimits
from cell_controller.core.supervisor import Status, Supervisor
from cell_controller.offline.analysis import read_messages
from cell_tables.errors import CellMappingError

DECISION_EVENTS = ("planned", "on_plan", "replanned", "arrived", "lost")
COMPARED = ("stamp_ns", "target_id", "event", "input_index", "current_cell",
            "anticipated_cell", "steps_to_go")


@dataclasses.dataclass
class ResimulationResult:
    decisions: int
    divergence: dict | None       # {stamp_ns, target_id, recorded, resimulated} or None

    @property
    def agrees(self) -> bool:
        return self.divergence is None


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _decision(payload) -> dict | None:
    if payload.get("event") not in DECISION_EVENTS or payload.get("current_cell") is None:
        return None
    return {k: payload.get(k) for k in COMPARED}


def resimulate(recording, tables, policy="generalized", controller_period_s=0.01,
               namespace="/", backend="python", tables_file=None,
               params_file=None) -> ResimulationResult:
    """Feed a recording's states, targets and handoffs to a fresh supervisor and compare its
    decisions with the recorded ones. ``backend`` ``"c"``: the decisions of the C runtime built
    from ``tables`` (``tables_file``, the file they were loaded from, keys its build cache).
    ``params_file``: the node parameters the run used (cell_controller's ``on_lost``,
    ``move_deviation``, move tracking); None: those shipped for the tables' robot."""
    from cell_controller.c_runtime.binding import controller_for_backend
    from cell_controller.offline.closed_loop import (move_deviation_from_nodes_config,
                                                     move_tracking_from_nodes_config,
                                                     on_lost_from_nodes_config)

    prefix = "/" + namespace.strip("/") + "/" if namespace.strip("/") else "/"
    topics = {prefix + "joint_states": "state", prefix + "cell_controller/status": "status",
              prefix + "cell_controller/joint_trajectory": "target",
              prefix + "cell_mapping/handoff": "handoff"}
    model = tables.model
    tracking = move_tracking_from_nodes_config(params_file, model=model)
    supervisor = Supervisor(controller_for_backend(backend, tables, tables_file, policy,
                                                   move_tracking=tracking),
                            StateLimits.from_tables(tables), controller_period_s,
                            state_timeout_s=float("inf"),
                            on_lost=on_lost_from_nodes_config(params_file, model=model),
                            move_deviation=move_deviation_from_nodes_config(params_file,
                                                                            model=model))
    joints = tables.joint_names
    recorded, mine = [], []
    for topic, log_time_ns, msg in read_messages(recording, topics=list(topics)):
        kind, now_s = topics[topic], log_time_ns * 1e-9
        if kind == "status":
            decision = _decision(json.loads(msg.data))
            if decision is not None:
                recorded.append(decision)
            continue
        if kind == "state":
            try:
                state, error = state_from_named(msg.name, msg.position, msg.velocity,
                                                joints), None
            except StateError as exc:
                state, error = None, str(exc)
            actions = supervisor.on_state(_ns(msg.header.stamp), state, now_s, error)
        elif kind == "target":
            try:
                if not msg.points:
                    raise StateError("trajectory has no points")
                point = msg.points[-1]
                target, error = state_from_named(msg.joint_names, point.positions,
                                                 point.velocities, joints), None
            except StateError as exc:
                target, error = None, str(exc)
            actions = supervisor.on_target(_ns(msg.header.stamp), target,
                                           msg.header.frame_id or str(_ns(msg.header.stamp)),
                                           now_s, error)
        elif msg.header.frame_id == "cell_controller":
            actions = supervisor.on_handoff(_ns(msg.header.stamp), now_s)
        else:
            continue
        for action in actions:
            if type(action) is Status:
                decision = _decision(action.payload)
                if decision is not None:
                    mine.append(decision)
    for count, (rec, sim) in enumerate(zip(recorded, mine), start=1):
        if rec != sim:
            return ResimulationResult(count, {"stamp_ns": rec["stamp_ns"],
                                              "target_id": rec["target_id"],
                                              "recorded": rec, "resimulated": sim})
    if len(recorded) != len(mine):
        longer = recorded if len(recorded) > len(mine) else mine
        extra = longer[min(len(recorded), len(mine))]
        return ResimulationResult(min(len(recorded), len(mine)), {
            "stamp_ns": extra["stamp_ns"], "target_id": extra["target_id"],
            "recorded": extra if longer is recorded else None,
            "resimulated": extra if longer is mine else None})
    return ResimulationResult(len(recorded), None)


def main(argv=None) -> int:
    from cell_tables.pipeline.tablefile import open_tables

    parser = argparse.ArgumentParser(prog="resimulate", description=__doc__.split("\n\n")[0])
    parser.add_argument("recording")
    parser.add_argument("--tables", required=True)
    parser.add_argument("--policy", choices=CellController.POLICIES, default="generalized")
    parser.add_argument("--controller-period-s", type=float, default=0.01)
    parser.add_argument("--namespace", default="/", help="the recorded robot's namespace")
    parser.add_argument("--backend", choices=["python", "c"], default="python",
                        help="who re-takes the decisions: the Python core or the C runtime "
                             "(export_c's tables, built with the system gcc)")
    parser.add_argument("--params-file", default=None,
                        help="the node parameters the run used (default: those shipped for "
                             "the tables' robot)")
    args = parser.parse_args(argv)
    try:
        result = resimulate(args.recording, open_tables(args.tables), args.policy,
                            args.controller_period_s, args.namespace, args.backend, args.tables,
                            args.params_file)
    except CellMappingError as exc:       # e.g. a policy the tables have no schedules for
        print(f"resimulate: error: {exc}", file=sys.stderr)
        return 2
    if result.agrees:
        print(f"{result.decisions} decisions re-simulated: all agree with the recording")
        return 0
    d = result.divergence
    print(f"first divergence at decision {result.decisions} (t = {d['stamp_ns'] * 1e-9:.3f} s, "
          f"target {d['target_id']}):\n  recorded    {d['recorded']}\n  resimulated "
          f"{d['resimulated']}")
    return 1


if __name__ == "__main__":
    sys.exit(main())
