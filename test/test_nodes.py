"""The nodes through real rclpy (in-process executors, discovery OFF) and real dynamics."""

import math

import numpy as np
import pytest
from rclpy.parameter import Parameter

from cell_controller.nodes.fine_motion import FineMotionNode
from cell_controller.nodes.cell_controller import CellControllerNode
from cell_tables import TableFileError, TimingError
from conftest import LATTICE_H_X, make_lattice_tables
from sim_plant.plant import SimPlant

pytestmark = pytest.mark.ros
#: Lockstep runs in a loaded test process: the wall-clock state watchdogs (0.5 s) would fire
#: when the process is starved and make the run depend on the machine's load.
_NO_WALL_WATCHDOGS = {"cell_controller": {"state_timeout_s": 30.0},
                      "fine_motion": {"state_timeout_s": 30.0}}
DECISIONS = ("planned", "on_plan", "replanned", "arrived", "lost")


def _node(cls, context, **params):
    return cls(context=context, parameter_overrides=[Parameter(k, value=v)
                                                     for k, v in params.items()])


def _loop(harness, context, tables, *, plant=None, controller=None, fine=None, kind="pendulum",
          joint="pendulum_joint"):
    plant_params = {"model_kind": kind, "lockstep": True, "wait_for_subscribers": 2,
                    **(plant or {})}
    if kind == "double_integrator":
        plant_params["model.joint_name"] = joint
    nodes = {
        "plant": harness.add(_node(SimPlant, context, **plant_params)),
        "controller": harness.add(_node(CellControllerNode, context, tables_file=str(tables),
                                        **(controller or {}))),
        "fine": harness.add(_node(FineMotionNode, context, tables_file=str(tables),
                                  **(fine or {}))),
    }
    return nodes


def _decisions(harness, target_id):
    return [s for s in harness.statuses if s.get("target_id") == target_id
            and s.get("event") in DECISIONS]


def _assert_one_command_per_step(plant):
    # In lockstep each plant step is caused by exactly one command: two controllers
    # commanding the same state would show up as more commands than steps.
    assert plant.commands_received == plant.steps
    assert plant.zero_effort_steps == 0


def test_lattice_plant_equal_to_model_follows_the_nominal_cell_sequence(harness, ros_context,
                                                                        lattice_tables):
    nodes = _loop(harness, ros_context, lattice_tables, kind="double_integrator",
                  joint="slider", plant={"initial_position": [-12 * LATTICE_H_X]},
                  controller={"policy": "nominal"})
    harness.spin_until(lambda: nodes["plant"].steps > 2)
    harness.send_target(["slider"], [12 * LATTICE_H_X], "lattice")
    assert harness.spin_until(lambda: "arrived" in harness.events("lattice"), 20)
    decisions = _decisions(harness, "lattice")
    assert [d["event"] for d in decisions] == (["planned"] + ["on_plan"] * (len(decisions) - 2)
                                               + ["arrived"])
    measured = [d["current_cell"] for d in decisions[1:]]
    assert measured == decisions[0]["nominal_cells"]
    assert decisions[-1]["replans"] == 0
    _assert_one_command_per_step(nodes["plant"])


def test_model_mismatch_replans_and_still_arrives(harness, ros_context, lattice_tables):
    nodes = _loop(harness, ros_context, lattice_tables, kind="double_integrator",
                  joint="slider", plant={"initial_position": [-12 * LATTICE_H_X],
                                         "model.mass_kg": 1.4})
    harness.spin_until(lambda: nodes["plant"].steps > 2)
    harness.send_target(["slider"], [12 * LATTICE_H_X], "heavy")
    assert harness.spin_until(lambda: "arrived" in harness.events("heavy"), 20)
    assert "replanned" in harness.events("heavy")
    assert _decisions(harness, "heavy")[-1]["replans"] > 0


def test_handoff_then_fine_motion_holds_the_target(harness, ros_context, default_tables):
    tables, path, _ = default_tables
    nodes = _loop(harness, ros_context, path, plant={"initial_position": [-0.6]})
    harness.spin_until(lambda: nodes["plant"].steps > 2)
    harness.send_target(["pendulum_joint"], [0.6], "hold")
    assert harness.spin_until(lambda: "arrived" in harness.events("hold"), 20)
    assert harness.spin_until(lambda: any(h.header.frame_id == "fine_motion"
                                          for h in harness.handoffs))
    assert harness.spin_until(lambda: nodes["fine"].active)
    assert not nodes["controller"].gate.owner
    arrival_step = nodes["plant"].steps
    assert harness.spin_until(lambda: nodes["plant"].steps > arrival_step + 300, 30)
    q, qd = nodes["plant"].state
    assert abs(q - 0.6) < 0.03 and abs(qd) < 0.05
    assert harness.fine[-1]["settled"] and harness.fine[-1]["active"]
    assert max(abs(c[0]) for c in harness.commands) <= tables.model.effort_limits[0]
    _assert_one_command_per_step(nodes["plant"])


def test_new_target_preempts_the_current_one(harness, ros_context, default_tables):
    _, path, _ = default_tables
    nodes = _loop(harness, ros_context, path, plant={"initial_position": [-1.2]})
    harness.spin_until(lambda: nodes["plant"].steps > 2)
    harness.send_target(["pendulum_joint"], [1.2], "first")
    assert harness.spin_until(lambda: len(_decisions(harness, "first")) >= 3, 20)
    harness.send_target(["pendulum_joint"], [0.3], "second")
    assert harness.spin_until(lambda: "arrived" in harness.events("second"), 20)
    # The replaced target ends with its own status (phase preempted); the new one is planned.
    assert harness.events("first")[-1] == "preempted"
    assert [s["phase"] for s in harness.statuses if s.get("target_id") == "first"][-1] == \
        "preempted"
    assert "planned" in harness.events("second")
    assert "arrived" not in harness.events("first")
    _assert_one_command_per_step(nodes["plant"])


@pytest.mark.parametrize("joints, positions, expected, reason", [
    (["pendulum_joint"], [3.0], "outside_swath", "outside_swath"),
    (["pendulum_joint"], [math.nan], "non-finite", "invalid"),
    (["elbow"], [0.3], "unknown joint", "invalid"),
    (["pendulum_joint", "elbow"], [0.3, 0.1], "unknown joint", "invalid"),
])
def test_bad_targets_are_rejected_and_control_stays_put(harness, ros_context, default_tables,
                                                        joints, positions, expected, reason):
    _, path, _ = default_tables
    harness.add(_node(CellControllerNode, ros_context, tables_file=str(path)))
    harness.send_target(joints, positions, "bad")
    assert harness.spin_until(lambda: any(s.get("target_id") == "bad" for s in harness.statuses))
    status = [s for s in harness.statuses if s.get("target_id") == "bad"][-1]
    assert status["phase"] == "rejected" and status["level"] == "error"
    assert status["event"] == "rejected" and status["reason"] == reason
    assert expected in status["message"]
    assert not harness.releases            # fine motion was never asked to yield


def test_unreachable_target_hands_over_to_hold(harness, ros_context, tmp_path):
    target = (12 * LATTICE_H_X, 0.0)
    tables = make_lattice_tables(tmp_path / "walled.npz", unreachable_target=target)
    nodes = _loop(harness, ros_context, tables, kind="double_integrator", joint="slider",
                  plant={"initial_position": [-12 * LATTICE_H_X]})
    harness.spin_until(lambda: nodes["plant"].steps > 2)
    harness.send_target(["slider"], [target[0]], "walled")
    assert harness.spin_until(lambda: "lost" in harness.events("walled"), 20)
    lost = [s for s in harness.statuses if s.get("event") == "lost"][-1]
    assert lost["phase"] == "unreachable" and lost["level"] == "error"
    assert harness.spin_until(lambda: any(h.header.frame_id == "fine_motion"
                                          for h in harness.handoffs))
    handoff = [h for h in harness.handoffs if h.header.frame_id == "fine_motion"][-1]
    assert handoff.position[0] == pytest.approx(-12 * LATTICE_H_X, abs=0.02)   # hold here
    step = nodes["plant"].steps
    assert harness.spin_until(lambda: nodes["plant"].steps > step + 50)
    _assert_one_command_per_step(nodes["plant"])


def _take_over_as_plant(harness, context, path):
    """Controller + fine motion with the probe as the plant; returns the controller."""
    # The probe sends states at its own pace: no wall-clock state watchdog here (a loaded
    # machine can pause this process longer than the default 0.5 s).
    controller = harness.add(_node(CellControllerNode, context, tables_file=str(path),
                                   state_timeout_s=60.0))
    harness.add(_node(FineMotionNode, context, tables_file=str(path), state_timeout_s=60.0))
    harness.spin_for(0.2)
    harness.send_state(10_000_000, ["pendulum_joint"], [-0.6], [0.0])
    assert harness.spin_until(lambda: len(harness.commands) == 1)      # fine motion holds
    harness.send_target(["pendulum_joint"], [0.6], "t")
    assert harness.spin_until(lambda: controller.gate.owner)
    harness.send_state(20_000_000, ["pendulum_joint"], [-0.6], [0.0])
    assert harness.spin_until(lambda: len(harness.commands) == 2)
    assert harness.commands[-1] == [15.0]                              # full +τ first
    return controller


@pytest.mark.parametrize("names, position, velocity, match", [
    (["pendulum_joint"], [math.nan], [0.0], "non-finite"),
    (["pendulum_joint"], [0.1], [math.inf], "non-finite"),
    (["shoulder"], [0.1], [0.0], "unknown joint"),
    (["pendulum_joint"], [0.1, 0.2], [0.0], "expected 1 positions"),
])
def test_bad_states_give_zero_effort_and_a_status(harness, ros_context, default_tables, names,
                                                  position, velocity, match):
    _, path, _ = default_tables
    controller = _take_over_as_plant(harness, ros_context, path)
    harness.send_state(30_000_000, names, position, velocity)
    assert harness.spin_until(lambda: len(harness.commands) == 3)
    assert harness.commands[-1] == [0.0]
    assert harness.statuses[-1]["event"] == "bad_state" and match in harness.statuses[-1][
        "message"]
    # Still alive and in control: the next good state gets a bang-bang command again.
    harness.send_state(40_000_000, ["pendulum_joint"], [-0.59], [0.1])
    assert harness.spin_until(lambda: len(harness.commands) == 4)
    assert abs(harness.commands[-1][0]) == 15.0 and controller.gate.owner


def test_out_of_order_and_resent_states(harness, ros_context, default_tables):
    _, path, _ = default_tables
    _take_over_as_plant(harness, ros_context, path)
    harness.send_state(15_000_000, ["pendulum_joint"], [-0.6], [0.0])   # older: dropped
    assert harness.spin_until(lambda: harness.statuses[-1]["event"] == "out_of_order")
    assert len(harness.commands) == 2
    harness.send_state(20_000_000, ["pendulum_joint"], [-0.6], [0.0])   # resent: answered
    assert harness.spin_until(lambda: len(harness.commands) == 3)
    assert harness.commands[-1] == harness.commands[-2]


def test_stale_state_stream_gives_zero_effort_then_recovers(harness, ros_context,
                                                           default_tables):
    _, path, _ = default_tables
    nodes = _loop(harness, ros_context, path, plant={"initial_position": [-1.2]},
                  controller={"state_timeout_s": 0.2})
    harness.spin_until(lambda: nodes["plant"].steps > 2)
    harness.send_target(["pendulum_joint"], [1.2], "stale")
    assert harness.spin_until(lambda: len(_decisions(harness, "stale")) >= 2, 20)
    plant = nodes["plant"]
    last_stamp = plant.time_ns
    harness.remove(plant)                                  # the state stream stops
    assert harness.spin_until(lambda: "state_lost" in harness.events(), 5)
    assert harness.spin_until(lambda: harness.commands[-1] == [0.0], 2)
    harness.send_state(last_stamp + 10_000_000, ["pendulum_joint"], [0.0], [3.0])
    assert harness.spin_until(lambda: "state_restored" in harness.events(), 5)
    assert harness.spin_until(lambda: harness.statuses[-1]["event"] in ("replanned",
                                                                        "planned"), 5)


def test_start_up_refuses_mismatched_or_broken_tables(ros_context, default_tables, tmp_path):
    _, path, _ = default_tables
    with pytest.raises(TableFileError, match="joints"):
        _node(CellControllerNode, ros_context, tables_file=str(path), joints=["elbow"])
    with pytest.raises(TimingError, match="0.03"):
        _node(CellControllerNode, ros_context, tables_file=str(path), controller_period_s=0.03)
    broken = tmp_path / "broken.npz"
    broken.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(TableFileError):
        _node(CellControllerNode, ros_context, tables_file=str(broken))
    with pytest.raises(TableFileError, match="required"):
        _node(FineMotionNode, ros_context)


def test_sim_plant_drops_bad_commands_and_saturates(harness, ros_context):
    from std_msgs.msg import Float64MultiArray

    from cell_controller.ros import common as rc
    plant = harness.add(_node(SimPlant, ros_context, lockstep=True, wait_for_subscribers=0,
                              initial_position=[0.5]))
    pub = harness.probe.create_publisher(Float64MultiArray, rc.EFFORT_COMMANDS, rc.STREAM_QOS)
    harness.spin_until(lambda: plant.states_published == 1)
    for data in ([1.0, 2.0], [math.nan]):
        pub.publish(Float64MultiArray(data=data))
    assert harness.spin_until(lambda: plant.commands_rejected == 2)
    assert plant.steps == 0 and np.array_equal(plant.state, [0.5, 0.0])
    pub.publish(Float64MultiArray(data=[1e6]))
    assert harness.spin_until(lambda: plant.steps == 1)
    assert plant.effort.tolist() == [15.0]


def test_lockstep_runs_are_deterministic(ros_context, default_tables, tmp_path):
    from sim_plant.bringup import build_nodes, run_until_done

    _, path, _ = default_tables
    tasks = tmp_path / "tasks.yaml"
    tasks.write_text("joints: [pendulum_joint]\nsettle: true\ntasks:\n"
                     "  - {name: a, position: [0.9]}\n  - {name: b, position: [-0.3]}\n")
    outcomes = []
    for _ in range(2):
        nodes = build_nodes(path, tasks, context=ros_context,
                            extra_overrides=_NO_WALL_WATCHDOGS)
        assert run_until_done(nodes, 120, context=ros_context)
        # Every number the run produced, compared bit for bit (floats from the states).
        outcomes.append([(r["status"], r["arrival_time_s"], r["settle_time_s"],
                          r["position_error"], r["replans"])
                         for r in nodes["task_planner"].results])
        for node in nodes.values():
            node.destroy_node()
    assert outcomes[0] == outcomes[1]
    assert [r[0] for r in outcomes[0]] == ["succeeded", "succeeded"]


def test_real_time_mode_closes_the_loop_and_zeroes_effort_when_commands_stop(
        harness, ros_context, default_tables):
    _, path, _ = default_tables
    nodes = _loop(harness, ros_context, path, plant={"lockstep": False,
                                                     "initial_position": [-0.6],
                                                     "command_timeout_s": 0.2},
                  controller={"state_timeout_s": 5.0})
    assert harness.spin_until(lambda: nodes["plant"].steps > 5)
    harness.send_target(["pendulum_joint"], [0.6], "wall")
    assert harness.spin_until(lambda: "arrived" in harness.events("wall"), 20)
    plant = nodes["plant"]
    # Only before the first command, or when this process was starved (a loaded machine).
    assert plant.zero_effort_steps <= max(2, plant.steps // 10)
    harness.remove(nodes["fine"])             # nobody commands any more
    steps, zero = plant.steps, plant.zero_effort_steps
    assert harness.spin_until(lambda: plant.steps > steps + 60)
    assert plant.zero_effort_steps - zero >= 15   # the command timeout applies zero effort


def test_measurement_noise_is_seeded_and_leaves_the_true_state_alone(harness, ros_context):
    from sensor_msgs.msg import JointState

    from cell_controller.ros import common as rc
    seen = []
    harness.probe.create_subscription(JointState, rc.JOINT_STATES,
                                      lambda m: seen.append(m.position[0]), rc.STREAM_QOS)
    values = []
    for _ in range(2):
        plant = harness.add(_node(SimPlant, ros_context, lockstep=True, wait_for_subscribers=1,
                                  initial_position=[0.5], noise_position_std_rad=0.01,
                                  noise_seed=7))
        seen.clear()
        assert harness.spin_until(lambda: len(seen) >= 1)
        values.append(seen[0])
        assert plant.state[0] == 0.5                    # noise is on the measurement only
        harness.remove(plant)
    assert values[0] == values[1] != 0.5                # same seed, same noise
    assert abs(values[0] - 0.5) < 0.05


def test_rejected_target_is_an_error_on_diagnostics(harness, ros_context, default_tables):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    from cell_controller.ros import common as rc
    _, path, _ = default_tables
    diagnostics = []
    harness.probe.create_subscription(DiagnosticArray, rc.DIAGNOSTICS, diagnostics.append,
                                      rc.STREAM_QOS)
    harness.add(_node(CellControllerNode, ros_context, tables_file=str(path)))
    harness.spin_for(0.2)
    harness.send_target(["pendulum_joint"], [3.0], "far")
    assert harness.spin_until(lambda: any(d.status[0].level == DiagnosticStatus.ERROR
                                          for d in diagnostics))
    status = next(d.status[0] for d in diagnostics if d.status[0].level == DiagnosticStatus.ERROR)
    assert status.name == "cell_controller" and "outside_swath" in status.message
    assert {kv.key for kv in status.values} >= {"phase", "event", "target_id"}
