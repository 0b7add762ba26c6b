"""Every executable's ``--help`` prints usage and exits 0 without starting anything.

Issue 10.10: ``recorder --help`` started recording and overwrote run.mcap. Each executable in
setup.py's EXECUTABLES is run as a user would, from the venv's bin, in an empty folder, with
rclpy's start-up replaced by one that fails loudly: nothing may call it, and nothing may be
written.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO, ros_process_env

VENV_BIN = Path(sys.executable).parent

#: Imported first by every Python start (PYTHONPATH): rclpy.init and node creation fail.
_NO_RCLPY = """
import sys
import rclpy

def _refuse(*args, **kwargs):
    sys.stderr.write("RCLPY STARTED\\n")
    raise SystemExit(97)

rclpy.init = _refuse
rclpy.create_node = _refuse
"""


def _executables():
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "EXECUTABLES":
            return sorted(ast.literal_eval(node.value))
    raise AssertionError("setup.py has no EXECUTABLES table")


@pytest.fixture(scope="module")
def guard(tmp_path_factory):
    folder = tmp_path_factory.mktemp("guard")
    (folder / "sitecustomize.py").write_text(_NO_RCLPY)
    return folder


@pytest.mark.parametrize("name", _executables())
@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_help_prints_usage_and_starts_nothing(name, flag, guard, tmp_path):
    executable = VENV_BIN / name
    assert executable.is_file(), f"{executable} missing: reinstall the package (make venv)"
    env = ros_process_env(ROS_AUTOMATIC_DISCOVERY_RANGE="OFF")
    env["PYTHONPATH"] = f"{guard}:{REPO}"
    run = subprocess.run([str(executable), flag], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.lower().startswith("usage:"), run.stdout
    assert "RCLPY STARTED" not in run.stderr
    assert list(tmp_path.iterdir()) == []          # nothing written (no run.mcap, no tables)


def test_the_guard_catches_a_started_node(guard, tmp_path):
    """The guard itself: an executable started without --help is stopped at rclpy.init."""
    env = ros_process_env(ROS_AUTOMATIC_DISCOVERY_RANGE="OFF")
    env["PYTHONPATH"] = f"{guard}:{REPO}"
    run = subprocess.run([str(VENV_BIN / "recorder")], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 97 and "RCLPY STARTED" in run.stderr
    assert list(tmp_path.iterdir()) == []
