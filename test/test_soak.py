"""The soak benchmark, for a few plant-seconds: the nodes as separate processes in lockstep,
about 10 % of the incoming messages fuzzed, fine_motion, cell_controller, sim_plant and the
recorder restarted mid-task (SIGINT and SIGKILL). What must hold, holds: no node exits, every
effort finite and within the limits, every task reported (none left pending), ≥ 99 % of the
tasks not hit by a restart succeed, the arm never far outside the swath."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO, ros_process_env, unique_domain_id

from sim_plant.soak import MONITOR_HEARD_SHARE

pytestmark = [pytest.mark.ros, pytest.mark.slow]
VENV_BIN = Path(sys.executable).parent


def _log_tails(out_dir, lines=12):
    """The last lines of the planner's and the effort nodes' logs: a failure in CI, where
    the run's folder is gone, says what the nodes last did."""
    tails = []
    for pattern in ("task_planner_*.log", "cell_controller_*.log", "fine_motion_*.log",
                    "sim_plant_*.log"):
        for log in sorted(Path(out_dir).glob(pattern)):
            text = log.read_text(errors="replace").splitlines()[-lines:]
            tails.append(f"--- {log.name}\n" + "\n".join(line[:300] for line in text))
    return "\n" + "\n".join(tails)


@pytest.mark.timeout(900)       # its subprocess may take 600 s on a loaded machine
def test_short_soak_with_fuzz_and_restarts(default_tables, tmp_path):
    _, tables, _ = default_tables
    # 20 s of plant time: the planner's first target comes ~2 s in, and a task whose handoff
    # falls in fine motion's outage times out after 5 s (hit by the restart, allowed); with
    # 13 s one CI run had room for 2 tasks only.
    def soak(attempt):
        report_path = tmp_path / f"soak_{attempt}.json"
        run = subprocess.run(
            [str(VENV_BIN / "soak"), "--plant-hours", str(20 / 3600), "--tables", str(tables),
             "--out-dir", str(tmp_path / f"soak_{attempt}"), "--restart-every-s", "3",
             "--fuzz-fraction", "0.1", "--seed", "3", "--domain-id", unique_domain_id(),
             "--json", str(report_path)],
            cwd=tmp_path, env=ros_process_env(), capture_output=True, text=True, timeout=600)
        return json.loads(report_path.read_text()), run, tmp_path / f"soak_{attempt}"

    report, run, out_dir = soak(0)
    if report["monitor_heard_share"] < MONITOR_HEARD_SHARE:
        # This process's monitor went deaf (the run's checks are incomplete, not failed):
        # once in a dozen runs here, at a plant restart after a SIGKILL, the recorder and the
        # counter hearing everything (Fast DDS's shared memory, eProsima/Fast-DDS#5469,
        # suspected). Run it again; a second deaf run fails below.
        report, run, out_dir = soak(1)
    summary = run.stdout[-3000:] + run.stderr[-2000:] + _log_tails(out_dir)
    assert report["monitor_heard_share"] >= MONITOR_HEARD_SHARE, summary
    assert report["node_exits"] == [], summary
    assert report["bad_efforts"] == 0, summary
    # Not vacuous: most plant states were answered by a checked effort. Restarts of the two
    # effort nodes take out a load-dependent share (one to two wall seconds each), so the
    # bound is a share of the states seen, not a count fixed for an idle machine.
    assert report["states_checked"] > 500, summary
    assert report["efforts_checked"] >= 0.5 * report["states_checked"], summary
    assert report["non_finite_states"] == 0
    assert 0.05 <= report["fuzzed_fraction"] <= 0.15
    restarts = {(r["node"], r["signal"]) for r in report["restarts"]}
    assert {node for node, _ in restarts} == {"fine_motion", "cell_controller", "sim_plant",
                                              "recorder"}
    assert {sig for _, sig in restarts} == {"SIGINT", "SIGKILL"}
    assert report["tasks"] >= 5 and report["tasks_not_hit"] >= 2, summary
    assert report["success_rate_not_hit"] >= 0.99, report["failed_not_hit"]
    # Every task hit by a restart is reported, succeeded or failed, with a reason.
    assert all(t["status"] in ("succeeded", "failed", "timeout", "rejected")
               for t in report["tasks_hit_by_restart"])
    assert report["max_excursion_outside_swath_rad"] < 0.5
    assert run.returncode == 0, summary
    assert "OK" in run.stdout
    assert out_dir.is_dir() and not list(REPO.glob("soak_*.mcap"))


@pytest.mark.timeout(600)
def test_ctrl_c_stops_every_node_and_writes_the_report(default_tables, tmp_path):
    """SIGINT to the soak alone (a supervisor's stop, not a terminal's group signal): rclpy's
    own handler shut the context down under the clean-up, the soak died in it and left its
    node processes running. Now it stops them, closes the recording and writes its report,
    marked interrupted and not passed."""
    import signal
    import time

    _, tables, _ = default_tables
    out, report_path = tmp_path / "soak", tmp_path / "soak.json"
    proc = subprocess.Popen(
        [str(VENV_BIN / "soak"), "--plant-hours", str(600 / 3600), "--tables", str(tables),
         "--out-dir", str(out), "--restart-every-s", "0", "--fuzz-fraction", "0",
         "--domain-id", unique_domain_id(), "--json", str(report_path)],
        cwd=tmp_path, env=ros_process_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True)
    deadline = time.monotonic() + 300
    while not any(out.glob("task_planner_*.log")) and time.monotonic() < deadline:
        time.sleep(0.5)                                 # the run has begun: planner started
    time.sleep(2.0)
    proc.send_signal(signal.SIGINT)
    output, _ = proc.communicate(timeout=240)
    assert proc.returncode == 1, output[-3000:]
    report = json.loads(report_path.read_text())
    assert report["stop_reason"] == "interrupted (SIGINT)"
    assert not report["ok"] and report["plant_time_s"] < 600
    assert report["recordings"] and report["recordings"][0]["complete"]
    left = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True).stdout
    assert left.strip() == "", left
