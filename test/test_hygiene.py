"""The suite's commands leave the checkout as they found it (issue 9: a killed recorder left
run.mcap at the repository root, and it was committed).

The commands run from the repository root, as a user in a checkout would, each told where to
write (a temporary folder); afterwards ``git status --porcelain`` (ignored files included)
shows nothing new, and is empty if it was empty before.
"""

import shutil
import subprocess
import sys

import pytest

from conftest import REPO, ros_process_env

pytestmark = pytest.mark.ros


def _git_status():
    run = subprocess.run(["git", "status", "--porcelain", "--ignored", "--untracked-files=all"],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    # Bytecode caches are Python's, not the commands' output. (Hypothesis, run by another
    # xdist worker meanwhile, writes outside the checkout: conftest.)
    return {line for line in run.stdout.splitlines()
            if "__pycache__" not in line and not line[3:].startswith(".venv")}


def _in_git_checkout():
    if shutil.which("git") is None:
        return False
    run = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=REPO,
                         capture_output=True, text=True)
    return run.returncode == 0 and run.stdout.strip() == str(REPO)


@pytest.mark.skipif(not _in_git_checkout(), reason="not in a git checkout")
def test_commands_leave_the_checkout_clean(tmp_path):
    before = _git_status()
    env = ros_process_env(ROS_AUTOMATIC_DISCOVERY_RANGE="OFF")
    tasks = tmp_path / "tasks.yaml"
    tasks.write_text("joints: [pendulum_joint]\nsettle: true\ntasks:\n"
                     "  - {name: right, position: [0.6]}\n")
    tables = tmp_path / "tables" / "pendulum_tables.npz"
    recording = tmp_path / "run.mcap"
    commands = [
        ["cell_tables.compile", "--config", REPO / "config" / "pendulum.yaml", "--out-dir",
         tables.parent, "--no-plot"],
        ["sim_plant.bringup", "--tables", tables, "--tasks", tasks, "--record", recording],
        ["cell_controller.offline.analysis", recording, "--tables", tables, "--plots",
         tmp_path / "plots", "--json", tmp_path / "report.json"],
        ["cell_controller.offline.resimulate", recording, "--tables", tables],
        ["cell_controller.recording.recorder", "--help"],
        ["sim_plant.soak", "--help"],
    ]
    for command in commands:
        run = subprocess.run([sys.executable, "-m", *map(str, command)], cwd=REPO, env=env,
                             capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, (command, run.stdout[-2000:], run.stderr[-2000:])
    replay = subprocess.run([sys.executable, "-m", "cell_controller.recording.replay",
                             str(recording), "--rate", "50"], cwd=REPO,
                            env=ros_process_env(), capture_output=True, text=True,
                            timeout=120)
    assert replay.returncode == 0, replay.stdout + replay.stderr
    assert recording.stat().st_size > 0 and tables.is_file()
    after = _git_status()
    assert after - before == set(), f"the commands left {sorted(after - before)}"
    if not before:
        assert after == set()


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_parallel_workers_draw_domain_ids_from_disjoint_shares(workers, monkeypatch):
    """Under pytest-xdist two tests run at once: each worker's ROS domain ids lie in its own
    share of 100–199, so loopback discovery never joins two tests' nodes."""
    from conftest import unique_domain_id

    seen = []
    for worker in range(workers):
        monkeypatch.setenv("PYTEST_XDIST_WORKER_COUNT", str(workers))
        monkeypatch.setenv("PYTEST_XDIST_WORKER", f"gw{worker}")
        seen.append({int(unique_domain_id()) for _ in range(120)})
    share = 100 // workers
    for worker, ids in enumerate(seen):
        assert min(ids) >= 100 + worker * share and max(ids) < 100 + (worker + 1) * share
        assert len(ids) == share              # every id of the share, before any repeats
    assert all(a.isdisjoint(b) for i, a in enumerate(seen) for b in seen[i + 1:])
