"""The README's commands, run as a user would (subprocesses, loopback-only discovery)."""

import subprocess
import sys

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
               recording, "--plots", plots, "--plant-mass-kg", "1.1", env=env)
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
    assert resim_other.returncode == 1 and "first divergence" in resim_other.stdout
    replay = _run("cell_controller.recording.replay", recording, "--rate", "20", "--topics",
                  "/joint_states", env=ros_process_env())
    assert replay.returncode == 0 and "on 1 topics" in replay.stdout


def test_bringup_refuses_a_broken_table_file(tmp_path):
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"not a table file")
    run = _run("sim_plant.bringup", "--tables", broken,
               env=ros_process_env(ROS_AUTOMATIC_DISCOVERY_RANGE="OFF"), timeout=60)
    assert run.returncode == 2 and "broken.npz" in run.stderr
