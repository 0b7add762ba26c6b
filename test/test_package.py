"""Packaging: a real colcon build puts the executables where `ros2 run` looks."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO

VENV_BIN = Path(sys.executable).parent
EXPECTED_EXECUTABLES = {"compile_tables", "paper_check", "benchmark", "sim_plant",
                        "cell_controller", "fine_motion", "task_planner", "bringup",
                        "recorder", "recover_mcap", "replay", "analyse_run", "resimulate",
                        "soak", "export_c", "c_benchmark"}


def _declared_executables():
    sys.path.insert(0, str(REPO))
    import ast
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "EXECUTABLES":
            return set(ast.literal_eval(node.value))
    raise AssertionError("setup.py has no EXECUTABLES table")


def test_package_xml_parses_and_declares_dependencies():
    from catkin_pkg.package import parse_package

    package = parse_package(str(REPO / "package.xml"))
    assert package.name == "cell_mapping_control" and package.package_format == 3
    assert package.get_build_type() == "ament_python"
    deps = {d.name for d in package.exec_depends}
    assert {"rclpy", "sensor_msgs", "std_msgs", "trajectory_msgs", "diagnostic_msgs",
            "rosgraph_msgs", "pinocchio", "python3-numpy"} <= deps


def test_setup_declares_every_executable():
    assert _declared_executables() == EXPECTED_EXECUTABLES


@pytest.mark.slow
def test_colcon_build_installs_executables_where_ros2_run_looks(tmp_path):
    colcon = shutil.which("colcon", path=str(VENV_BIN)) or shutil.which("colcon")
    assert colcon, "colcon (colcon-common-extensions) is part of the pinned environment"
    src = tmp_path / "ws" / "src" / "cell_mapping_control"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "install", "log", "__pycache__", "*.egg-info"))
    env = dict(os.environ, PATH=f"{VENV_BIN}:{os.environ['PATH']}")
    result = subprocess.run([colcon, "build", "--event-handlers", "console_direct-"],
                            cwd=tmp_path / "ws", env=env, capture_output=True, text=True,
                            timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    prefix = tmp_path / "ws" / "install" / "cell_mapping_control"
    lib = prefix / "lib" / "cell_mapping_control"
    assert {p.name for p in lib.iterdir()} >= EXPECTED_EXECUTABLES
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages"
            / "cell_mapping_control").is_file()
    assert (prefix / "share" / "cell_mapping_control" / "config" / "pendulum.yaml").is_file()
    assert (prefix / "share" / "cell_mapping_control" / "config" / "paper"
            / "table1_transitions.csv").is_file()
    # The installed executable runs from the install space (as `ros2 run` would start it).
    site = next(prefix.glob("lib/python3*/site-packages"))
    # The C runtime's sources, which export_c copies and backend c compiles (package data).
    assert {p.name for p in (site / "cell_controller" / "c_runtime").iterdir()} >= {
        "cmc_runtime.c", "cmc_runtime.h", "cmc_batch.c", "cmc_example_update.cpp"}
    run = subprocess.run([str(lib / "paper_check")], cwd=tmp_path,
                         env=dict(env, PYTHONPATH=str(site),
                                  AMENT_PREFIX_PATH=f"{prefix}:{VENV_BIN.parent}"),
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert "17/20 rows agree" in run.stdout


def test_core_imports_without_rclpy_or_messages():
    code = ("import sys\n"
            "class Block:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name.split('.')[0] in ('rclpy', 'sensor_msgs', 'std_msgs',\n"
            "                'trajectory_msgs', 'diagnostic_msgs', 'rosgraph_msgs'):\n"
            "            raise ImportError('blocked: ' + name)\n"
            "sys.meta_path.insert(0, Block())\n"
            "import cell_tables, cell_tables.compile, cell_tables.paper\n"
            "import cell_controller.core, cell_controller.core.fine_motion\n"
            "print('ok')\n")
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                            text=True, timeout=60)
    assert result.stdout.strip() == "ok", result.stderr


def test_launch_file_starts_declared_executables():
    import ast
    text = (REPO / "launch" / "cell_mapping_demo.launch.py").read_text()
    tree = ast.parse(text)           # launch itself is not installable here: check the source
    started = {node.args[0].value for node in ast.walk(tree)
               if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "node"}
    assert started == {"recorder", "sim_plant", "cell_controller", "fine_motion",
                       "task_planner"}
    assert started <= _declared_executables()
