"""End to end: every node in its own process, talking over loopback DDS (a unique domain)."""

import signal
import subprocess
import sys

import pytest

from conftest import REPO, ros_process_env

pytestmark = pytest.mark.ros


def _start(module, env, *params, log):
    args = [sys.executable, "-m", module, "--ros-args"]
    for p in params:
        args += ["-p", p]
    return subprocess.Popen(args, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)


def _wait_or_kill(proc, timeout_s=30):
    """The exit code, or "hung" (then killed: no process outlives the test)."""
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return "hung"


def test_separate_processes_close_the_loop_and_shut_down_cleanly(default_tables, tmp_path):
    from cell_controller.offline.analysis import load_run

    _, tables, _ = default_tables
    tasks = tmp_path / "tasks.yaml"
    tasks.write_text("joints: [pendulum_joint]\ntimeout_s: 5.0\nsettle: true\ntasks:\n"
                     "  - {name: swing_right, position: [0.9]}\n"
                     "  - {name: back_left, position: [-0.3]}\n")
    recording = tmp_path / "run.mcap"
    env = ros_process_env()
    log = (tmp_path / "nodes.log").open("w")
    procs = [
        _start("cell_controller.recording.recorder", env, f"output:={recording}", log=log),
        _start("cell_controller.nodes.cell_controller", env, f"tables_file:={tables}", log=log),
        _start("cell_controller.nodes.fine_motion", env, f"tables_file:={tables}", log=log),
        _start("sim_plant.plant", env, "lockstep:=true", "wait_for_subscribers:=3",
               "initial_position:=[-0.6]", log=log),
    ]
    try:
        planner = subprocess.run(
            [sys.executable, "-m", "cell_controller.nodes.task_planner", "--ros-args", "-p",
             f"tasks_file:={tasks}", "-p", "exit_when_done:=true", "-p", "wall_timeout_s:=60.0",
             # The first target waits for its three listeners (the controller's two
             # subscriptions, the recorder): under load in CI the planner once ended before
             # the recorder had discovered it, and the recording held no target.
             "-p", "wait_for_subscribers:=3"],
            cwd=REPO, env=env, capture_output=True, text=True, timeout=240)
        assert planner.returncode == 0, planner.stdout + planner.stderr
        assert planner.stderr.count("succeeded (arrived and settled)") == 2
    finally:
        for proc in procs:
            proc.send_signal(signal.SIGINT)
        codes = [_wait_or_kill(proc) for proc in procs]
        log.close()
    # "hung": seen under heavy load, inside Fast DDS's participant deletion (set_listener
    # spinning while a discovery callback runs, eProsima/Fast-DDS#6513), not in a node.
    assert codes == [0, 0, 0, 0], (codes, (tmp_path / "nodes.log").read_text()[-3000:])
    run = load_run(recording)        # finalised on SIGINT: a complete, indexed file
    assert [t[0] for t in run.targets] == ["0:swing_right", "1:back_left"]
    assert sum(s["event"] == "arrived" for s in run.statuses) == 2
    assert abs(run.position[-1, 0] - (-0.3)) < 0.05
