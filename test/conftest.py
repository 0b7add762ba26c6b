"""Shared fixtures. ROS fixtures keep every rclpy process on loopback (the network rule)."""

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
PAPER_DIR = REPO / "config" / "paper"
DEFAULT_CONFIG = REPO / "config" / "pendulum.yaml"

# Never let a test process start DDS discovery off loopback, whatever the caller's shell has.
os.environ.pop("ROS_LOCALHOST_ONLY", None)
if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") not in ("LOCALHOST", "OFF"):
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


@pytest.fixture(scope="session")
def default_tables(tmp_path_factory):
    """The default pendulum tables, compiled once per session into a temporary folder."""
    from cell_tables.compile import compile_tables
    from cell_tables.config import load_compile_config
    from cell_tables.tablefile import load_tables, save_tables

    config = load_compile_config(DEFAULT_CONFIG)
    tables, trajectories = compile_tables(config)
    path = save_tables(tables, tmp_path_factory.mktemp("tables") / "pendulum_tables.npz")
    return load_tables(path), path, trajectories
