"""Shared fixtures. ROS fixtures keep every rclpy process on loopback (the network rule)."""

import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
PAPER_DIR = REPO / "config" / "paper"
DEFAULT_CONFIG = REPO / "config" / "pendulum.yaml"

# Never let a test process start DDS discovery off loopback, whatever the caller's shell has.
os.environ.pop("ROS_LOCALHOST_ONLY", None)
if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") not in ("LOCALHOST", "OFF"):
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

# Hypothesis keeps its example database and constants cache in ./.hypothesis by default: the
# suite would write into the checkout (test_hygiene). One folder per user in the temporary
# directory instead, shared by the xdist workers and kept between runs, as the default is.
os.environ.setdefault("HYPOTHESIS_STORAGE_DIRECTORY", str(
    Path(tempfile.gettempdir()) / f"cell_mapping_control-hypothesis-{os.getuid()}"))


@pytest.fixture(scope="session")
def default_tables(tmp_path_factory):
    """The default pendulum tables, compiled once per session into a temporary folder."""
    from cell_tables.compile import compile_tables
    from cell_tables.config import load_compile_config
    from cell_tables.pipeline.tablefile import load_sparse_tables, save_sparse_tables

    config = load_compile_config(DEFAULT_CONFIG)
    tables, trajectories = compile_tables(config)
    path = save_sparse_tables(tables, tmp_path_factory.mktemp("tables") / "pendulum_tables.npz")
    return load_sparse_tables(path), path, trajectories


def puma_model(**overrides):
    """The shipped PUMA 560 (the model section of config/puma560.yaml: its URDF through
    Pinocchio) on the numpy closed form, with ``overrides`` (:meth:`Model.with_params`)."""
    from cell_tables.models import model_from_file
    return model_from_file(DEFAULT_CONFIG.parent / "puma560.yaml").with_params(
        **{"evaluation": "closed_form", **overrides})


def published_friction():
    """The PUMA's published friction (config/robots/), as SerialArm overrides."""
    from cell_tables.models import model_overrides_from_file
    return model_overrides_from_file(DEFAULT_CONFIG.parent / "robots"
                                     / "puma560_published_friction.yaml")


#: The small PUMA swath's two rest configurations (rad).
PUMA_START = (-0.2, 1.0, -1.2)
PUMA_NEAR = (-0.1, 1.1, -1.1)


def synthetic_kick(model, start, dt_s=0.01, step_s=0.005, n_half=10, share=0.5):
    """A two-arc law on joint 1 (gravity held at the start): +share·τmax for n_half steps,
    then −share·τmax; joints 2 and 3 nearly still. Not optimal: a trajectory to follow.
    Returns (law (2 n_half, 3) N·m, the law as applied in effort ticks, the states (2 n_half
    + 1, 6) it runs through from ``start`` (6,) on the model, the rest target (6,) it ends at)."""
    from cell_tables.models import simulate
    from cell_tables.pipeline.moves import EFFORT_TICKS, quantise_efforts

    gravity = model.gravity_effort(np.asarray(start[:3], float))
    kick = np.zeros(3)
    kick[0] = share * model.effort_limits[0]
    law = np.vstack([np.tile(gravity + kick, (n_half, 1)), np.tile(gravity - kick, (n_half, 1))])
    applied = quantise_efforts(law, model.effort_limits) * (model.effort_limits / EFFORT_TICKS)
    state, states = np.array(start, float), [np.array(start, float)]
    for effort in applied:
        state = simulate(model, state, effort, dt_s, step_s)
        states.append(state)
    return law, applied, states, np.concatenate([states[-1][:3], np.zeros(3)])


def compile_small_puma_swath(samples, rest_states, *, model=None, **options):
    """Sparse PUMA tables around ``samples`` (K, 6) with rest targets ``rest_states`` (R, 6):
    0.1 rad / 2 rad/s cells, a one-cell tube, 4 Sobol samples, no refinement (about a
    thousand cells, seconds; no OCP). ``model``: another arm (default :func:`puma_model`);
    ``options``: other :class:`SparseCompileOptions`."""
    from cell_tables.pipeline.design import SwathSpec
    from cell_tables.pipeline.pipeline import SparseCompileOptions, compile_sparse_tables

    spec = SwathSpec((0.1,) * 3, (2.0,) * 3, (1.0,) * 3, (0.1,) * 3, (1.0,) * 3,
                     (0.1,) * 3, (1.0,) * 3)
    options = SparseCompileOptions(integration_step_s=0.005, n_samples=4, refine_passes=0,
                                   progress=False, workers=0,
                                   **{"target_position_radius_rad": (0.05,) * 3, **options})
    return compile_sparse_tables(puma_model() if model is None else model, samples,
                                 rest_states, spec, options)[0]


def write_puma_compile_config(tmp_path, cells=None, *, without_optional=False, **optimum):
    """The shipped config/puma560.yaml in ``tmp_path`` with ``cells`` and ``optimum`` keys
    changed, its files made absolute; ``without_optional``: as written before the optional
    keys existed."""
    import yaml

    from cell_tables.arm.compile import _OPTIONAL

    doc = yaml.safe_load((Path(__file__).parents[1] / "config" / "puma560.yaml").read_text())
    if without_optional:          # as a file written before the optional keys existed
        for section, keys in _OPTIONAL.items():
            for key in keys:
                doc[section].pop(key, None)
    doc["optimum"].update(optimum)
    doc["cells"].update(cells or {})
    config_dir = Path(__file__).parents[1] / "config"
    doc["tasks_file"] = str(config_dir / "puma560_tasks.yaml")
    if doc["schedules"].get("handover_fine_motion"):
        doc["schedules"]["handover_fine_motion"] = str(
            config_dir / doc["schedules"]["handover_fine_motion"])
    path = tmp_path / "puma.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def kernel_probe(code, cache, cwd, *args) -> dict:
    """The last line of ``python -c code *args``, parsed as JSON: a fresh process with the
    kernel cache at ``cache`` (a folder, or "off") and the checkout on its path."""
    import json
    import subprocess

    env = dict(os.environ, CELL_MAPPING_KERNEL_CACHE=str(cache), PYTHONPATH=str(REPO))
    run = subprocess.run([sys.executable, "-c", code, *map(str, args)], env=env, cwd=cwd,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="session")
def small_puma_tables(tmp_path_factory):
    """(path, tables): sparse PUMA tables of about a thousand 6-D cells around the straight
    line PUMA_START → PUMA_NEAR, both rest targets (:func:`compile_small_puma_swath`)."""
    from cell_tables.pipeline.tablefile import save_sparse_tables

    start, near = np.array(PUMA_START), np.array(PUMA_NEAR)
    line = np.hstack([start + np.linspace(0, 1, 11)[:, None] * (near - start),
                      np.zeros((11, 3))])
    rest = np.array([list(start) + [0.0] * 3, list(near) + [0.0] * 3])
    tables = compile_small_puma_swath(line, rest)
    path = save_sparse_tables(tables, tmp_path_factory.mktemp("puma") / "puma_small.npz")
    return path, tables


# ----------------------------------------------------------------------------- ROS fixtures
import itertools  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

_DOMAINS = itertools.count()


def unique_domain_id() -> str:
    """A domain id unique to this test in this run (0–232 is valid; 100–199 used here).

    Under pytest-xdist (``make test`` runs ``-n 2``) each worker draws from its own share of
    the range, so two tests running at once never meet on one domain."""
    workers = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    worker = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0)
    share = 100 // workers
    return str(100 + worker * share + (os.getpid() * 7 + next(_DOMAINS)) % share)


def ros_process_env(**extra) -> dict:
    """Environment of an rclpy child process: loopback-only discovery, a unique domain."""
    env = dict(os.environ)
    env.pop("ROS_LOCALHOST_ONLY", None)
    venv = str(Path(sys.executable).parent.parent)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=unique_domain_id(),
               AMENT_PREFIX_PATH=venv + (":" + env["AMENT_PREFIX_PATH"]
                                          if env.get("AMENT_PREFIX_PATH") else ""),
               PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
    if extra.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF") not in ("LOCALHOST", "OFF"):
        raise ValueError("the network rule: discovery stays LOCALHOST or OFF")
    env.update(extra)
    return env


@pytest.fixture
def ros_context():
    """A private rclpy Context with discovery OFF: in-process nodes only, zero UDP."""
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
    os.environ["ROS_DOMAIN_ID"] = unique_domain_id()
    venv = str(Path(sys.executable).parent.parent)
    if venv not in os.environ.get("AMENT_PREFIX_PATH", ""):
        os.environ["AMENT_PREFIX_PATH"] = venv
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


class Harness:
    """Nodes in one executor of a test context, plus a probe that plays planner or plant."""

    def __init__(self, context, nodes=(), executor_kind="single_threaded"):
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray, Header, String
        from trajectory_msgs.msg import JointTrajectory

        from cell_controller.ros import common as rc

        self.rc = rc
        self.executor = rc.make_executor(executor_kind, context=context)
        self.nodes = list(nodes)
        for node in self.nodes:
            self.executor.add_node(node)
        probe = Node("probe", context=context)
        self.probe = probe
        self.statuses, self.fine, self.commands, self.handoffs, self.releases = [], [], [], [], []
        probe.create_subscription(String, rc.CONTROLLER_STATUS,
                                  lambda m: self.statuses.append(json.loads(m.data)),
                                  rc.EVENT_QOS)
        probe.create_subscription(String, rc.FINE_STATUS,
                                  lambda m: self.fine.append(json.loads(m.data)), rc.EVENT_QOS)
        self.answered = []            # per command, the stamp (ns) of the state it answers

        def command(msg):
            self.commands.append(list(msg.data))
            self.answered.append(rc.answered_stamp_ns(msg))
        probe.create_subscription(Float64MultiArray, rc.EFFORT_COMMANDS, command, rc.STREAM_QOS)
        probe.create_subscription(JointState, rc.HANDOFF, self.handoffs.append, rc.EVENT_QOS)
        probe.create_subscription(Header, rc.RELEASE_REQUEST, self.releases.append,
                                  rc.EVENT_QOS)
        self.target_pub = probe.create_publisher(JointTrajectory, rc.TARGET, rc.LATCHED_QOS)
        self.state_pub = probe.create_publisher(JointState, rc.JOINT_STATES, rc.STREAM_QOS)
        self.executor.add_node(probe)

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def remove(self, node):
        self.executor.remove_node(node)
        self.nodes.remove(node)
        node.destroy_node()

    def send_target(self, joints, positions, target_id, velocities=None, stamp_ns=0):
        from builtin_interfaces.msg import Time
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
        msg = JointTrajectory(joint_names=list(joints), points=[JointTrajectoryPoint(
            positions=list(positions), velocities=list(velocities or []))])
        msg.header.frame_id = target_id
        msg.header.stamp = self.rc.ns_to_stamp(stamp_ns, Time)
        self.target_pub.publish(msg)

    def send_state(self, stamp_ns, names, positions, velocities):
        from builtin_interfaces.msg import Time
        from sensor_msgs.msg import JointState
        msg = JointState(name=list(names), position=list(positions), velocity=list(velocities))
        msg.header.stamp = self.rc.ns_to_stamp(stamp_ns, Time)
        self.state_pub.publish(msg)

    def spin_until(self, predicate, timeout_s=10.0):
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def spin_for(self, seconds):
        self.spin_until(lambda: False, seconds)

    def events(self, target_id=None):
        return [s["event"] for s in self.statuses
                if target_id is None or s.get("target_id") == target_id]

    def close(self):
        for node in list(self.nodes):
            self.remove(node)
        self.executor.remove_node(self.probe)
        self.probe.destroy_node()
        self.executor.shutdown()


@pytest.fixture
def harness(ros_context):
    h = Harness(ros_context)
    yield h
    h.close()


# ----------------------------------------------------------------------------- lattice tables
LATTICE_DT_S = 0.1
LATTICE_H_X = 0.5 * LATTICE_DT_S ** 2       # u Δt² / 2 with u = 1
LATTICE_H_V = LATTICE_DT_S                  # u Δt


def make_lattice_tables(path, *, unreachable_target=None):
    """Double-integrator tables on which every cell centre maps onto a cell centre.

    x'' = u, |u| ≤ 1: from (x_i, v_j) one Δt later v_j ± uΔt and x_i + v_j Δt ± uΔt²/2, both on
    centres of this lattice. So with the plant equal to the model the measured cell sequence
    is exactly the nominal one. ``unreachable_target``: forbid every cell that can map into
    that cell (nominal or generalized image), so that no schedule reaches it.
    """
    from cell_tables import (CellMapTables, DoubleIntegrator, SparseCellGrid,
                             compile_expected_time_schedules, compile_schedules,
                             compute_transitions, save_sparse_tables)

    model = DoubleIntegrator(effort_limit_nm=1.0, joint_name="slider")
    grid = SparseCellGrid.uniform([-30.5 * LATTICE_H_X, -10.5 * LATTICE_H_V],
                                  [30.5 * LATTICE_H_X, 10.5 * LATTICE_H_V], [61, 21])
    transitions, _, _ = compute_transitions(model, grid, dt_cell_s=LATTICE_DT_S,
                                            integration_step_s=0.01, n_samples=8,
                                            progress=False, workers=0)
    forbidden = []
    if unreachable_target is not None:
        target = grid.cell_of(unreachable_target)
        forbidden = sorted({int(c) for c in range(1, grid.n_cells + 1)
                            if c != target and (target in transitions.image[c]
                                                or target in transitions.gen_images[c])})
    # Targets: the cells at rest (the tests' targets), to keep the fixture fast.
    targets = sorted({grid.cell_of((k * LATTICE_H_X, 0.0)) for k in range(-30, 31)})
    tables = CellMapTables(
        model=model, dt_cell_s=LATTICE_DT_S, integration_step_s=0.01, grid=grid,
        transitions=transitions,
        schedules=compile_schedules(transitions, targets, forbidden_cells=forbidden),
        generalized=compile_expected_time_schedules(transitions, targets,
                                                    forbidden_cells=forbidden),
        info={"lattice": True})
    return save_sparse_tables(tables, path)


@pytest.fixture(scope="session")
def lattice_tables(tmp_path_factory):
    return make_lattice_tables(tmp_path_factory.mktemp("lattice") / "lattice.npz")
