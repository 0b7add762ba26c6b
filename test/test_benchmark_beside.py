"""benchmark --beside: a load command runs for the sections' duration and is stopped after."""

import sys
import time

from cell_controller.offline.benchmark import _Beside


def _alive(pid) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().split()[2] != "Z"      # a zombie has stopped
    except FileNotFoundError:
        return False


def _wait_for(condition, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.05)
    return condition()


def test_a_command_beside_runs_and_is_stopped_with_its_children(tmp_path):
    marker = tmp_path / "child_pid"
    # The command starts a child, as a compile starts its pool workers: both must stop.
    script = (f"import pathlib, subprocess, sys, time; "
              f"child = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)']); "
              f"pathlib.Path({str(marker)!r}).write_text(str(child.pid)); time.sleep(60)")
    with _Beside(f"{sys.executable} -c \"{script}\"") as beside:
        assert _wait_for(lambda: marker.exists() and marker.read_text())
        child_pid = int(marker.read_text())
        assert beside.process.poll() is None and _alive(child_pid)
    assert "still running at the end (stopped)" in beside.description
    assert beside.process.poll() is not None
    assert _wait_for(lambda: not _alive(child_pid)), f"child {child_pid} outlived the command"


def test_a_command_that_ends_early_is_reported_so():
    with _Beside(f"{sys.executable} -c pass") as beside:
        assert _wait_for(lambda: beside.process.poll() is not None)
    assert "ended during the run (exit 0)" in beside.description


def test_nothing_beside_runs_nothing():
    with _Beside(None) as beside:
        assert beside.process is None
    assert beside.description == ""
