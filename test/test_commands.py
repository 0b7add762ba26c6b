"""The README's commands, run as a user would (subprocesses, loopback-only discovery)."""

import subprocess
import sys
import time

import pytest

from conftest import REPO, ros_process_env

pytestmark = pytest.mark.ros


def _run(module, *args, env, timeout=240):
    return subprocess.run([sys.executable, "-m", module, *map(str, args)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_bringup_analyse_resimulate_and_replay_commands(default_tables, tmp_path):
    _, tables, _ = default_tables
    tasks = tmp_path / "tasks.yaml"
    tasks.write_text("joints: [pendulum_joint]\nsettle: true\ntasks:\n"
                     "  - {name: right, position: [0.6]}\n  - {name: left, position: [-0.9]}\n")
    env = ros_process_env(ROS_AUTOMATIC_DISCOVERY_RANGE="OFF")
    recording, plots = tmp_path / "run.mcap", tmp_path / "plots"
    run = _run("sim_plant.bringup", "--tables", tables, "--tasks", tasks, "--record",
               recording, "--plots", plots, "--plant-param", "payload_kg=0.1", env=env)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "2/2 tasks succeeded" in run.stdout and f"recording: {recording}" in run.stdout
    assert "limit violations: 0" in run.stdout and "plots: " in run.stdout
    analysed = _run("cell_controller.offline.analysis", recording, "--tables", tables, "--json",
                    tmp_path / "report.json", env=env)
    assert analysed.returncode == 0 and "0:right" in analysed.stdout
    assert (tmp_path / "report.json").stat().st_size > 0
    resim = _run("cell_controller.offline.resimulate", recording, "--tables", tables, env=env)
    assert resim.returncode == 0 and "all agree" in resim.stdout
    resim_other = _run("cell_controller.offline.resimulate", recording, "--tables", tables, "--policy",
                       "nominal", env=env)
    # The default tables may carry no nominal schedules (config schedules.nominal): then the
    # nominal policy is refused by name, else it diverges from the recorded decisions.
    assert resim_other.returncode != 0
    assert "first divergence" in resim_other.stdout or \
        "needs tables compiled with schedules.nominal" in resim_other.stderr
    # Replayed messages must arrive, not only be counted as sent: a listener in this process.
    env = ros_process_env()
    states = _recorded_states(recording)
    arrived, replay = _listen_while(env, "/joint_states", [
        sys.executable, "-m", "cell_controller.recording.replay", str(recording), "--rate",
        "20", "--topics", "/joint_states", "--wait-for-subscribers", "1"])
    assert replay.returncode == 0, replay.stdout
    assert f"replayed {len(states)} messages on 1 topics" in replay.stdout
    assert len(states) > 100 and arrived == states       # every state, in order, unchanged


def _recorded_states(recording):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(recording, "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        return [(d.header.stamp.sec, d.header.stamp.nanosec, tuple(d.position))
                for _, _, _, d in reader.iter_decoded_messages(topics=["/joint_states"])]


def _listen_while(env, topic, command, timeout_s=120):
    """Run ``command`` while a JointState listener on its domain (loopback discovery) takes
    what arrives; returns (arrivals, the finished process)."""
    import os

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"     # the network rule
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(env["ROS_DOMAIN_ID"]))
    arrived = []
    try:
        node = rclpy.create_node("replay_listener", context=context)
        node.create_subscription(JointState, topic, lambda m: arrived.append(
            (m.header.stamp.sec, m.header.stamp.nanosec, tuple(m.position))),
            QoSProfile(depth=10000))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        proc = subprocess.Popen(command, cwd=REPO, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + timeout_s
        while proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        if proc.poll() is None:
            proc.kill()
        proc.stdout_text = proc.communicate()[0]
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    proc.stdout = proc.stdout_text
    return arrived, proc


@pytest.mark.parametrize("module, extra", [("sim_plant.bringup", ()),
                                           ("sim_plant.soak", ("--out-dir", "{tmp}/out"))])
def test_commands_refuse_a_broken_table_file(tmp_path, module, extra):
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"not a table file")
    run = _run(module, "--tables", broken, *(a.format(tmp=tmp_path) for a in extra),
               env=ros_process_env(ROS_AUTOMATIC_DISCOVERY_RANGE="OFF"), timeout=60)
    assert run.returncode == 2 and "broken.npz" in run.stderr, run.stderr
    assert "Traceback" not in run.stderr, run.stderr
