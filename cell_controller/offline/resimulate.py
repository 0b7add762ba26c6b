"""resimulate: feed a recorded run's states into the controller core; compare its decisions.

Usage::

    resimulate run.mcap --tables T.npz [--policy generalized]

A regression harness: for every decision the recorded controller took (its status messages),
the state recorded at that stamp goes into a fresh :class:`CellController` with the same
targets in the same order; the first decision that differs (event, input, current or
anticipated cell, steps to go) is reported. Exit status 0 when all agree.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from cell_controller.offline.analysis import read_messages
from cell_controller.core.controller import CellController, TargetStatus
from cell_controller.core.joint_io import state_from_named

DECISION_EVENTS = ("planned", "on_plan", "replanned", "arrived", "lost")
COMPARED = ("event", "input_index", "current_cell", "anticipated_cell", "steps_to_go")


@dataclasses.dataclass
class ResimulationResult:
    decisions: int
    divergence: dict | None       # {stamp_ns, target_id, recorded, resimulated} or None

    @property
    def agrees(self) -> bool:
        return self.divergence is None


def resimulate(recording, tables, policy="generalized") -> ResimulationResult:
    states, statuses, targets = {}, [], {}
    for topic, _, msg in read_messages(recording, topics=["/joint_states",
                                                          "/cell_controller/status",
                                                          "/cell_controller/joint_trajectory"]):
        if topic == "/joint_states":
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            states.setdefault(stamp, state_from_named(msg.name, msg.position, msg.velocity,
                                                      tables.joint_names))
        elif topic == "/cell_controller/status":
            statuses.append(json.loads(msg.data))
        else:
            point = msg.points[-1]
            targets[msg.header.frame_id] = state_from_named(
                msg.joint_names, point.positions, point.velocities, tables.joint_names)
    core = CellController(tables, policy)
    current_target, count = None, 0
    for status in statuses:
        if status.get("event") not in DECISION_EVENTS or "current_cell" not in status:
            continue
        if status["target_id"] != current_target:
            current_target = status["target_id"]
            if core.set_target(targets[current_target]) is not TargetStatus.ACCEPTED:
                return ResimulationResult(count, {"stamp_ns": status["stamp_ns"],
                                                  "target_id": current_target,
                                                  "recorded": "accepted",
                                                  "resimulated": "rejected"})
        decision = core.decide(states[status["stamp_ns"]])
        mine = {"event": decision.event.value, "input_index": decision.input_index,
                "current_cell": decision.current_cell,
                "anticipated_cell": decision.anticipated_cell,
                "steps_to_go": decision.steps_to_go}
        recorded = {k: status.get(k) for k in COMPARED}
        count += 1
        if mine != recorded:
            return ResimulationResult(count, {"stamp_ns": status["stamp_ns"],
                                              "target_id": current_target,
                                              "recorded": recorded, "resimulated": mine})
    return ResimulationResult(count, None)


def main(argv=None) -> int:
    from cell_tables.tablefile import load_tables

    parser = argparse.ArgumentParser(prog="resimulate", description=__doc__.split("\n\n")[0])
    parser.add_argument("recording")
    parser.add_argument("--tables", required=True)
    parser.add_argument("--policy", choices=CellController.POLICIES, default="generalized")
    args = parser.parse_args(argv)
    result = resimulate(args.recording, load_tables(args.tables), args.policy)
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
