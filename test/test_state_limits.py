"""Velocity and position limits as state constraints (issue 17, target 4), and the UR5.

- The swath ends at a limit (:func:`cell_tables.pipeline.design.clip_edges`): no cell lies
  beyond one; edges within the limits are unchanged (the PUMA and the pendulum as before).
- Oracle for the tables: every cell and input re-mapped here one Δt on the compile's own
  Sobol points; a scheduled input never sends a sample beyond a velocity limit where another
  input of that cell does not (the invariant over the compiled tables, checked to bind).
- The OCPs respect the bounds (T*, the move law on the Δt grid) and the unbounded OCP does
  not (so the bound is what holds them).
- The fine motion never commands beyond what keeps |q̇| ≤ the limit, in closed loop on the
  model, where the same law without the limit exceeds it; TOPP-RA's line holds it too.
- The UR5's compile config, task set and node parameters; another arm from
  example-robot-data through a config and a task file only (skipped without the package).
"""

import importlib.metadata
from pathlib import Path

import numpy as np
import pytest
import yaml

from cell_tables.models import model_from_file, simulate
from cell_tables.pipeline.design import clip_edges, state_limits, within_limits
from cell_tables.pipeline.transitions import sobol_unit_points

from conftest import PUMA_NEAR, PUMA_START, compile_small_puma_swath, puma_model

CONFIG = Path(__file__).resolve().parents[1] / "config"
SPEED_LIMIT_RADS = 1.5        # the small PUMA's, under its swath's 2.5 rad/s cells
UR5_START = (-0.25, -1.6, 1.3)     # ready_up of config/ur5_tasks.yaml
UR5_TARGET = (0.75, -1.1, 1.8)     # pick_left


def ur5_model():
    return model_from_file(CONFIG / "ur5.yaml").with_params(evaluation="closed_form")


def test_clip_edges_ends_at_the_limits_and_leaves_others_alone():
    edges = np.array([-3.5, -2.5, -1.5, -0.5, 0.5, 1.5, 2.5, 3.5])
    assert np.array_equal(clip_edges(edges, -np.inf, np.inf), edges)
    assert np.array_equal(clip_edges(edges, -4.0, 4.0), edges)
    assert clip_edges(edges, -3.15, 3.15).tolist() == [-3.15, -2.5, -1.5, -0.5, 0.5, 1.5,
                                                         2.5, 3.15]
    # a sliver of 0.1 beside a cell of 1.0 joins it
    assert clip_edges(edges, -2.6, 2.6).tolist() == [-2.6, -1.5, -0.5, 0.5, 1.5, 2.6]


def test_state_limits_of_the_robots():
    # The pendulum: its URDF's <limit>, ±π and 100 rad/s (a revolute joint needs them), far
    # beyond its swath (±1.3 rad, ~10 rad/s).
    lo, hi = state_limits(model_from_file("pendulum.yaml"))
    assert lo.tolist() == [-np.pi, -100.0] and hi.tolist() == [np.pi, 100.0]
    lo, hi = state_limits(puma_model())
    assert np.all(np.isfinite(lo[:3])) and np.all(np.isinf(hi[3:]))  # speed limits overridden
    lo, hi = state_limits(ur5_model())
    assert hi[3:].tolist() == [3.15] * 3 and lo[3:].tolist() == [-3.15] * 3
    assert np.allclose(hi[:3], [2 * np.pi, 2 * np.pi, np.pi])


@pytest.fixture(scope="module")
def speed_limited_tables():
    """Small PUMA tables with a 1.5 rad/s speed limit: samples along PUMA_START → PUMA_NEAR
    at up to 2.5 rad/s, so the unclipped swath would reach beyond the limit."""
    model = puma_model(velocity_limits_rads=(SPEED_LIMIT_RADS,) * 3)
    start, near = np.array(PUMA_START), np.array(PUMA_NEAR)
    s = np.linspace(0.0, 1.0, 21)
    speed = 2.5 * np.sin(np.pi * s)[:, None] * np.sign(near - start)
    samples = np.hstack([start + s[:, None] * (near - start), speed])
    rest = np.array([list(start) + [0.0] * 3, list(near) + [0.0] * 3])
    return model, compile_small_puma_swath(samples, rest, model=model)


def _forbidden_inputs(model, tables, n_samples=4, seed=0):
    """(N + 1, U) bool: cell and input with a sample ending beyond the limits after one Δt,
    on the compile's own unit points (the oracle, computed here)."""
    grid = tables.grid
    ids = np.arange(1, grid.n_cells + 1)
    lower, upper = grid.lower_upper(ids)
    unit = sobol_unit_points(n_samples, grid.n_dims, seed)
    points = lower[:, None, :] + unit[None] * (upper - lower)[:, None]      # (N, M, d)
    inputs = model.bang_bang_inputs()
    end = simulate(model, points[:, None], inputs[None, :, None], tables.dt_cell_s,
                   tables.integration_step_s)                                # (N, U, M, d)
    forbidden = np.zeros((grid.n_cells + 1, inputs.shape[0]), bool)
    forbidden[1:] = ~within_limits(end, state_limits(model)).all(axis=-1)
    return forbidden


def test_no_cell_beyond_a_velocity_limit(speed_limited_tables):
    model, tables = speed_limited_tables
    lower, upper = tables.grid.lower_upper(np.arange(1, tables.grid.n_cells + 1))
    assert np.all(np.abs(lower[:, 3:]) <= SPEED_LIMIT_RADS + 1e-12)
    assert np.all(np.abs(upper[:, 3:]) <= SPEED_LIMIT_RADS + 1e-12)
    assert np.isclose(np.abs(upper[:, 3:]).max(), SPEED_LIMIT_RADS)   # it does reach it
    assert tables.grid.cell_of(list(PUMA_START) + [SPEED_LIMIT_RADS + 0.01, 0.0, 0.0]) == 0


def test_schedules_never_route_beyond_a_velocity_limit(speed_limited_tables):
    model, tables = speed_limited_tables
    forbidden = _forbidden_inputs(model, tables)
    avoidable = forbidden.any(axis=1) & ~forbidden.all(axis=1)
    assert avoidable.sum() >= 20, "the limit must bind for the invariant to mean anything"
    checked = 0
    for best in tables.generalized.best_input:             # per target set
        cells = np.flatnonzero((best >= 0) & avoidable)
        checked += cells.size
        assert not forbidden[cells, best[cells]].any(), \
            f"scheduled into a forbidden state from cells {cells[forbidden[cells, best[cells]]]}"
    assert checked >= 20


def test_ocp_respects_the_velocity_limits():
    from cell_tables.arm.ocp import solve_bang_bang_seed, solve_min_time

    model = ur5_model()
    limit = model.velocity_limits
    bounded = solve_min_time(model, UR5_START, UR5_TARGET, n_intervals=30, n_starts=1)
    free = solve_min_time(model, UR5_START, UR5_TARGET, n_intervals=30, n_starts=1,
                          velocity_limits_rad_s=np.inf)
    assert bounded.success and free.success
    assert np.all(bounded.peak_velocity_rad_s <= limit * (1 + 1e-6))
    assert np.any(free.peak_velocity_rad_s > 1.2 * limit)         # the bound binds
    assert bounded.final_time_s > free.final_time_s
    # at least the longest travel at the limit
    assert bounded.final_time_s >= 1.0 / 3.15
    law = solve_bang_bang_seed(model, bounded, 0.01, slack=0.04, objective="track_optimum",
                               velocity_fraction=0.995)
    assert law.success
    assert np.abs(law.states[:, 3:]).max() <= 0.995 * 3.15 * (1 + 1e-6)


def _closed_loop_peak_speed(model, law, start, target, n_periods=60, period_s=0.01):
    """(peak |q̇| per joint over every 1 ms of the loop, final state): ``law`` on ``model``
    from rest at ``start`` to rest at ``target``, efforts held per period."""
    state = np.concatenate([start, np.zeros(3)])
    goal = np.concatenate([target, np.zeros(3)])
    peak = np.zeros(3)
    for _ in range(n_periods):
        effort = law.effort(state, goal)
        assert np.all(np.abs(effort) <= model.effort_limits + 1e-9)
        for _ in range(10):
            state = simulate(model, state, effort, period_s / 10, 0.001)
            peak = np.maximum(peak, np.abs(state[3:]))
    return peak, state


@pytest.mark.parametrize("law", ["time_optimal_servo", "rollout_servo"])
def test_fine_motion_keeps_the_velocity_limit_in_closed_loop(law):
    from cell_controller.core.fine_motion_laws import make_fine_motion, make_gains

    model = ur5_model()
    gains = make_gains(law, kp=(6400.0,) * 3, kd=(120.0,) * 3, settle_position_tol_rad=0.03)
    start, target = np.array(UR5_START), np.array(UR5_TARGET)
    periods = 50 if law == "time_optimal_servo" else 12
    peak, state = _closed_loop_peak_speed(model, make_fine_motion(model, gains), start,
                                          target, periods)
    assert np.all(peak <= 3.15 * (1 + 1e-3)), peak
    unlimited = model.with_params(velocity_limits_rads=(np.inf,) * 3)
    peak_free, _ = _closed_loop_peak_speed(unlimited, make_fine_motion(unlimited, gains),
                                           start, target, 12)
    assert peak_free.max() > 4.0                               # the limit binds
    if law == "time_optimal_servo":
        assert np.abs(state[:3] - target).max() < 0.03         # and it still gets there


def test_toppra_line_keeps_the_velocity_limit():
    pytest.importorskip("toppra")
    from cell_controller.offline.toppra_peer import plan_straight_line

    model = ur5_model()
    line = plan_straight_line(model, UR5_START, UR5_TARGET)
    times = np.linspace(0.0, line.duration_s, 400)
    speeds = np.abs(np.array([line.state(t)[3:] for t in times]))
    assert speeds.max() <= 3.15 * (1 + 1e-3)
    assert speeds.max() >= 3.0                                    # it cruises at it
    assert line.duration_s >= 1.0 / 3.15


def test_ur5_configs():
    from cell_tables.arm import load_arm_tasks
    from cell_tables.arm.compile import load_arm_compile_config

    config = load_arm_compile_config(CONFIG / "ur5.yaml")
    shipped = model_from_file("robots/ur5.yaml")
    assert config.model.with_params(evaluation="closed_form").params() == shipped.params()
    assert config.moves and config.moves_velocity_fraction < 1.0
    tasks = load_arm_tasks(config.tasks_file, config.model.position_limits_rad)
    assert len(tasks.configurations) == 4 and len(tasks.tasks) == 12 and tasks.is_tour
    nodes = yaml.safe_load((CONFIG / "ur5_nodes.yaml").read_text())
    plant = nodes["sim_plant"]["ros__parameters"]
    assert model_from_file(plant["model_config"]).params() == config.model.params()
    assert tuple(plant["initial_position"]) == tasks.tasks[0].start_rad


def _example_robot_data_urdf(name):
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed")
    path = Path(dist.locate_file(
        f"cmeel.prefix/share/example-robot-data/robots/ur_description/urdf/{name}"))
    if not path.is_file():
        pytest.skip(f"example-robot-data has no {name}")
    return path


def test_another_arm_is_a_config_and_a_task_file(tmp_path):
    """A UR10 from example-robot-data: the UR5's files with the URDF and the configurations
    changed, nothing else; limits from its URDF, a closed form equal to Pinocchio."""
    from cell_tables.arm import load_arm_tasks
    from cell_tables.arm.compile import load_arm_compile_config

    urdf = _example_robot_data_urdf("ur10_robot.urdf")
    doc = yaml.safe_load((CONFIG / "ur5.yaml").read_text())
    doc["model"]["params"]["urdf_file"] = str(urdf)
    doc["model"]["evaluation"] = "closed_form"
    doc["schedules"]["handover_fine_motion"] = str(CONFIG / "ur5_nodes.yaml")
    doc["tasks_file"] = "ur10_tasks.yaml"
    (tmp_path / "ur10.yaml").write_text(yaml.safe_dump(doc))
    tasks = yaml.safe_load((CONFIG / "ur5_tasks.yaml").read_text())
    (tmp_path / "ur10_tasks.yaml").write_text(yaml.safe_dump(tasks))
    config = load_arm_compile_config(tmp_path / "ur10.yaml")
    model = config.model
    assert model.effort_limits.tolist() == [330.0, 330.0, 150.0]   # the UR10's <limit>
    assert model.velocity_limits.tolist() == [2.16, 2.16, 3.15]
    reference = model.with_params(evaluation="pinocchio")
    rng = np.random.default_rng(3)
    q, qd = rng.uniform(-np.pi, np.pi, (20, 3)), rng.uniform(-3, 3, (20, 3))
    tau = rng.uniform(-1, 1, (20, 3)) * model.effort_limits
    assert np.allclose(model.acceleration(q, qd, tau), reference.acceleration(q, qd, tau),
                       rtol=1e-10, atol=1e-10)
    assert len(load_arm_tasks(config.tasks_file, model.position_limits_rad).tasks) == 12


def test_bringup_and_benchmark_take_the_arm_from_its_tables(tmp_path):
    """The plant and the benchmark's node parameters come from where the tables were
    compiled (their info), so another arm needs no node file of its own."""
    from types import SimpleNamespace

    from cell_controller.offline.puma_benchmark import compiled_with
    from sim_plant.bringup import arm_plant_overrides

    model = ur5_model()
    source = str(CONFIG / "ur5.yaml")
    meta = {"model": {"kind": model.kind, "params": model.params()},
            "info": {"source": source, "tasks_file": "ur5_tasks.yaml",
                     "handover": {"nodes_file": "ur5_nodes.yaml"}}}
    overrides = arm_plant_overrides(meta, CONFIG / "ur5_tasks.yaml")
    assert overrides == {"model_config": str(Path(source).resolve()),
                         "initial_position": list(UR5_START)}
    changed = dict(meta, model={"kind": model.kind,
                                "params": {**model.params(), "armature_kgm2": [0.1] * 3}})
    assert arm_plant_overrides(changed, CONFIG / "ur5_tasks.yaml") == {}   # not that model
    assert arm_plant_overrides({"model": {"kind": "pendulum", "params": {}}}, None) == {}
    tables = SimpleNamespace(info=meta["info"])
    assert compiled_with(tables) == (CONFIG / "ur5_nodes.yaml", CONFIG / "ur5_tasks.yaml")
    assert compiled_with(SimpleNamespace(info={})) == (None, None)


def test_run_analysis_counts_states_beyond_the_limits():
    from types import SimpleNamespace

    from cell_controller.offline.analysis import _state_limits_report

    model = ur5_model()
    velocity = np.array([[0.0, 1.0, -3.0], [3.1, -3.15, 0.0], [0.0, 0.0, 3.2]])
    position = np.array([[0.0, -1.6, 1.3], [0.0, -1.6, 3.3], [0.0, -1.6, 1.3]])
    report = _state_limits_report(SimpleNamespace(velocity=velocity, position=position), model)
    assert report["peak_speed_rads"] == [3.1, 3.15, 3.2]
    assert report["velocity_limits_rads"] == [3.15] * 3
    assert report["state_limit_violations"] == 2          # q3 beyond π, then q̇3 beyond 3.15
    assert _state_limits_report(SimpleNamespace(velocity=velocity, position=position),
                                None) == {}
