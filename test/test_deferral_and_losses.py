"""Issue 19 through real rclpy, on a thin PUMA tube: targets wait for the arm, and a loss is
reported with its state, cell and step, and held inside a swath cell.

In-process executors (discovery OFF, the network rule); the probe plays the plant, so each
state is one the test chose. No sleeps and no timing asserts: every wait is a predicate.
"""

import json

import numpy as np
import pytest
from rclpy.parameter import Parameter

from cell_controller.nodes.cell_controller import CellControllerNode
from cell_controller.nodes.fine_motion import FineMotionNode
from cell_controller.nodes.task_planner import TaskPlanner
from conftest import PUMA_NEAR, PUMA_START

pytestmark = pytest.mark.ros
REST = (0.0, 0.0, 0.0)
PERIOD_NS = 10_000_000


def _node(cls, context, **params):
    return cls(context=context, parameter_overrides=[Parameter(k, value=v)
                                                     for k, v in params.items()])


def _of(harness, target_id, event):
    return [s for s in harness.statuses if s.get("target_id") == target_id
            and s["event"] == event]


class _Plant:
    """The probe as the plant: each state stamped one period after the last."""

    def __init__(self, harness, joints):
        self.harness, self.joints, self.stamp_ns = harness, list(joints), 0

    def send(self, q, qd=REST):
        self.stamp_ns += PERIOD_NS
        self.harness.send_state(self.stamp_ns, self.joints, list(q), list(qd))


def _nodes(harness, context, path, **controller):
    c = harness.add(_node(CellControllerNode, context, tables_file=str(path),
                          state_timeout_s=60.0, **controller))
    harness.add(_node(FineMotionNode, context, tables_file=str(path), state_timeout_s=60.0,
                      law="time_optimal_servo", kp=[6400.0] * 3, kd=[120.0] * 3))
    harness.spin_for(0.2)
    return c


def _off_the_tube(tables):
    """A plausible rest state in no cell of the thin tube, nor in its halo."""
    q = (PUMA_START[0], PUMA_START[1] + 0.6, PUMA_START[2])
    assert tables.grid.cell_of(q + REST) == 0
    return q


def test_a_target_sent_while_the_arm_is_off_the_tube_is_deferred_then_started(
        harness, ros_context, small_puma_tables):
    """A valid target arriving while fine motion has the arm outside the swath is deferred
    (status ``deferred``, reason ``outside_swath``), not refused: no release is asked for
    until a state is back inside, and then the move starts from there. A target in no cell
    is refused at once, as before."""
    path, tables = small_puma_tables
    controller = _nodes(harness, ros_context, path, on_lost="target")
    plant = _Plant(harness, tables.joint_names)
    off = _off_the_tube(tables)
    plant.send(off)
    assert harness.spin_until(lambda: len(harness.commands) >= 1)        # fine motion holds
    harness.send_target(tables.joint_names, PUMA_NEAR, "near")
    assert harness.spin_until(lambda: _of(harness, "near", "deferred"))
    deferred = _of(harness, "near", "deferred")[-1]
    assert deferred["phase"] == "pending" and deferred["reason"] == "outside_swath"
    assert deferred["level"] == "warn"
    for _ in range(5):                                  # still off the tube: it keeps waiting
        plant.send(off)
        assert harness.spin_until(lambda: controller.counts["states"] >= plant.stamp_ns
                                  // PERIOD_NS)
    assert not harness.releases and not controller.gate.owner
    assert not _of(harness, "near", "lost") and not _of(harness, "near", "rejected")
    # Refused at once: a target the tables cannot serve from anywhere.
    harness.send_target(tables.joint_names, (3.0, 3.0, 3.0), "never")
    assert harness.spin_until(lambda: _of(harness, "never", "rejected"))
    assert not _of(harness, "never", "deferred")
    harness.send_target(tables.joint_names, PUMA_NEAR, "near2")
    assert harness.spin_until(lambda: _of(harness, "near2", "deferred"))
    # Back inside the tube (fine motion brought it): control is asked for, and taken.
    plant.send(PUMA_START)
    assert harness.spin_until(lambda: harness.releases)
    for _ in range(3):
        plant.send(PUMA_START)
        harness.spin_until(lambda: controller.gate.owner, 2.0)
    assert harness.spin_until(lambda: _of(harness, "near2", "planned"))
    assert not _of(harness, "near2", "lost")
    assert controller.supervisor.deferrals == 2


@pytest.mark.parametrize("on_lost", ["hold", "target"])
def test_a_loss_from_the_thin_tube_is_reported_and_held_in_a_swath_cell(
        harness, ros_context, small_puma_tables, on_lost):
    """The state leaves the one-cell tube mid-move: the ``lost`` status carries the measured
    state, the cell (0: none), the step of the target, and the hold with its swath cell; the
    hold handed to fine motion is that one, inside a swath cell, and the message names it."""
    path, tables = small_puma_tables
    controller = _nodes(harness, ros_context, path, on_lost=on_lost)
    plant = _Plant(harness, tables.joint_names)
    plant.send(PUMA_START)
    assert harness.spin_until(lambda: len(harness.commands) >= 1)
    harness.send_target(tables.joint_names, PUMA_NEAR, "t")
    assert harness.spin_until(lambda: harness.releases)
    for _ in range(3):
        plant.send(PUMA_START)
        harness.spin_until(lambda: _of(harness, "t", "planned"), 2.0)
    assert _of(harness, "t", "planned") and controller.gate.owner
    planned_ns = _of(harness, "t", "planned")[-1]["stamp_ns"]
    off = _off_the_tube(tables)
    plant.send(off, (0.5, 0.0, 0.0))
    assert harness.spin_until(lambda: _of(harness, "t", "lost"))
    lost = _of(harness, "t", "lost")[-1]
    assert lost["state"] == pytest.approx(list(off) + [0.5, 0.0, 0.0])
    assert lost["current_cell"] == 0 and lost["move_step"] is None
    assert lost["step"] == (plant.stamp_ns - planned_ns) // int(tables.dt_cell_s * 1e9)
    hold = lost["hold"]
    assert lost["hold_cell"] == tables.grid.cell_of(tuple(hold)) != 0
    assert f"cell {lost['hold_cell']}" in lost["message"]
    if on_lost == "target":
        assert lost["phase"] == "recovering" and hold == pytest.approx(list(PUMA_NEAR) + [0] * 3)
    else:
        assert lost["phase"] == "outside_swath" and hold[3:] == [0.0] * 3
    assert harness.spin_until(lambda: any(h.header.frame_id == "fine_motion"
                                          for h in harness.handoffs))
    handed = [h for h in harness.handoffs if h.header.frame_id == "fine_motion"][-1]
    assert list(handed.position) == pytest.approx(hold[:3])
    assert controller.supervisor.losses == 1


def test_the_planner_waits_for_a_deferred_target_and_says_so(harness, ros_context, tmp_path):
    """A deferred target is not a failed task: the planner waits, and the task's result
    lists why it waited."""
    from std_msgs.msg import String

    from cell_controller.ros import common as rc

    tasks = tmp_path / "tasks.yaml"
    tasks.write_text("joints: [j]\nsettle: true\ntasks:\n  - {name: a, position: [0.5]}\n")
    planner = harness.add(_node(TaskPlanner, ros_context, tasks_file=str(tasks)))
    status_pub = harness.probe.create_publisher(String, rc.CONTROLLER_STATUS, rc.EVENT_QOS)
    fine_pub = harness.probe.create_publisher(String, rc.FINE_STATUS, rc.EVENT_QOS)
    results = []
    harness.probe.create_subscription(String, rc.TASK_RESULT,
                                      lambda m: results.append(json.loads(m.data)),
                                      rc.EVENT_QOS)

    def controller(event, phase, stamp_ns, **extra):
        status_pub.publish(String(data=json.dumps({
            "stamp_ns": stamp_ns, "phase": phase, "event": event, "target_id": "0:a",
            "message": event, "target_started_ns": extra.pop("started", None),
            "replans": 0, **extra})))

    controller("none", "idle", 0)
    assert harness.spin_until(lambda: planner.index == 0)
    controller("target_received", "pending", 10_000_000)
    controller("deferred", "pending", 20_000_000, reason="outside_swath")
    harness.spin_for(0.3)
    assert not results                                    # waiting, not failed
    controller("planned", "moving", 900_000_000, started=900_000_000)
    controller("arrived", "arrived", 1_200_000_000, started=900_000_000)
    assert harness.spin_until(lambda: planner._current is not None
                              and planner._current["arrived"] is not None)
    fine_pub.publish(String(data=json.dumps({
        "stamp_ns": 1_300_000_000, "active": True, "target": [0.5, 0.0], "settled": True,
        "position_error": [0.0]})))
    assert harness.spin_until(lambda: results)
    assert results[0]["status"] == "succeeded"
    assert results[0]["deferred"] == ["outside_swath"]


def test_holds_after_seeded_losses_on_a_thin_tube_are_in_swath_cells(small_puma_tables):
    """Seeded off-tube states (the plant pushed anywhere plausible around the tube, at any
    velocity): under either ``on_lost`` the hold handed to fine motion is in a swath cell,
    and the status's ``hold_cell`` is that cell (the message says so)."""
    from cell_controller.core.supervisor import Handoff, Status, Supervisor

    _, tables = small_puma_tables
    rng = np.random.default_rng(19)
    checked = 0
    for on_lost in ("hold", "target"):
        for k in range(30):
            sup = Supervisor.from_tables(tables, on_lost=on_lost)
            sup.started()
            sup.on_target(0, PUMA_NEAR + REST, "t", 0.0)
            sup.on_handoff(-1, 0.0)
            sup.on_state(0, PUMA_START + REST, 0.0)
            q = np.array(PUMA_START) + rng.uniform(-0.5, 0.5, 3)
            qd = rng.uniform(-3.0, 3.0, 3)
            state = tuple(q.tolist() + qd.tolist())
            if sup.limits.implausible(state) is not None or sup.core.cell_of(state) != 0:
                continue
            out = sup.on_state(PERIOD_NS, state, 0.01)
            lost = [a.payload for a in out if type(a) is Status][-1]
            hold = [a for a in out if type(a) is Handoff][-1].target
            assert lost["event"] == "lost" and tuple(lost["hold"]) == hold
            assert lost["hold_cell"] == tables.grid.cell_of(hold) != 0, (on_lost, k, state)
            assert f"cell {lost['hold_cell']}" in lost["message"]
            assert lost["state"] == list(state)
            checked += 1
    assert checked >= 20
