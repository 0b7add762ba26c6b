"""Cell-phase design options: the nest of target cells (rest_split_levels), the PUMA
config's optional keys, and the bang-bang swath seeds on the cells' Δt grid."""

import numpy as np
import pytest
import yaml
from conftest import puma_model, write_puma_compile_config
from test_sparse_cells import _spec  # the same small 2-D design

from cell_tables.errors import ConfigError
from cell_tables.pipeline.cells import SINK
from cell_tables.pipeline.design import _margins_in_cells, axis_edges, design_swath, split_towards


def test_split_towards_nests_cells_on_the_anchor():
    edges = np.array([-1.0, -0.3, 0.3, 1.0, 2.0])
    np.testing.assert_array_equal(split_towards(edges, [0.0], 0), edges)
    out = split_towards(edges, [0.0], 2)
    np.testing.assert_allclose(out, [-1.0, -0.3, -0.15, -0.075, 0.075, 0.15, 0.3, 1.0, 2.0])
    # Only the anchor's cell is split, and the innermost cell is 2^levels narrower, centred.
    out = split_towards(edges, [1.5], 3)
    inner = np.searchsorted(out, 1.5, side="right") - 1
    assert out[inner + 1] - out[inner] == pytest.approx(1.0 / 8)
    assert 0.5 * (out[inner] + out[inner + 1]) == pytest.approx(1.5)
    np.testing.assert_array_equal(out[:4], edges[:4])
    # An anchor outside the edges changes nothing.
    np.testing.assert_array_equal(split_towards(edges, [5.0], 2), edges)


def test_rest_split_levels_narrow_the_target_cells_only():
    t = np.linspace(0, 1, 200)[:, None]
    samples = np.hstack([t * [1.0, -0.5], np.sin(np.pi * t) * [3.0, -1.5]])
    rest = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, -0.5, 0.0, 0.0]])
    plain = axis_edges(samples, rest[:, :2], _spec())
    split = axis_edges(samples, rest[:, :2], _spec(rest_split_levels=(2, 0)))
    # Joint 1 (axes 0 and 2): 2 levels, 4 more edges per anchor; joint 2 untouched.
    assert split[0].size == plain[0].size + 4 * 2 and split[2].size == plain[2].size + 4
    np.testing.assert_array_equal(split[1], plain[1])
    np.testing.assert_array_equal(split[3], plain[3])
    grid = design_swath(samples, rest, _spec(rest_split_levels=(2, 0)))
    widths = grid.widths()
    for state in rest:
        cell = grid.cell_of(state.tolist())
        assert cell != SINK
        np.testing.assert_allclose(grid.centres()[cell], state, atol=1e-12)
        assert widths[cell, 0] == pytest.approx(0.2 / 4)      # position, joint 1
        assert widths[cell, 2] == pytest.approx(0.6 / 4)      # rest velocity, joint 1
    assert np.all(grid.cells_of(samples) != SINK)
    # The nest's thin slices do not turn the physical margins into more cells.
    assert _margins_in_cells(split, _spec(rest_split_levels=(2, 0)), rest[:, :2]) == \
        _margins_in_cells(plain, _spec())
    with pytest.raises(ConfigError):
        axis_edges(samples, rest[:, :2], _spec(rest_split_levels=(-1, 0)))
    # Velocity axes alone: the position axes keep their edges.
    only = axis_edges(samples, rest[:, :2], _spec(rest_velocity_split_levels=(2, 1)))
    for a in (0, 1):
        np.testing.assert_array_equal(only[a], plain[a])
    assert only[2].size == plain[2].size + 4 and only[3].size == plain[3].size + 2


def _with_key(tmp_path, section, key, value):
    """The shipped config with ``section.key`` set to ``value``."""
    path = write_puma_compile_config(tmp_path)
    doc = yaml.safe_load(path.read_text())
    doc[section][key] = value
    path.write_text(yaml.safe_dump(doc))
    return path


def test_optional_config_keys_default_to_the_old_behaviour(tmp_path):
    from cell_tables.arm.compile import load_arm_compile_config

    config = load_arm_compile_config(write_puma_compile_config(tmp_path, without_optional=True))
    assert config.seeds == "min_time"
    assert config.spec.rest_split_levels == (0, 0, 0)
    assert config.spec.rest_velocity_split_levels is None
    assert config.options.max_dwell_steps == 1
    assert config.options.target_braking_accel_rad_s2 == ()
    assert config.handover_nodes_file is None and config.options.handover_law is None
    shipped = load_arm_compile_config(write_puma_compile_config(tmp_path))
    assert shipped.seeds == "bang_bang" and shipped.options.max_dwell_steps == 12
    assert shipped.options.target_braking_accel_rad_s2 == (19.0, 27.0, 85.0)
    assert shipped.handover_nodes_file.name == "puma560_nodes.yaml"
    assert shipped.options.handover_max_steps == 60
    assert shipped.options.horizon_steps == pytest.approx(300.0)  # 3 s at Δt = 10 ms
    from cell_tables.pipeline.schedules import HORIZON_STEPS
    assert config.options.horizon_steps == HORIZON_STEPS        # left out: 10 s at 10 ms
    horizon = _with_key(tmp_path, "schedules", "horizon_s", 2.5)
    assert load_arm_compile_config(horizon).options.horizon_steps == pytest.approx(250.0)
    braking = _with_key(tmp_path, "schedules", "target_braking_accel_rad_s2", [18, 18.0, 73.0])
    assert load_arm_compile_config(braking).options.target_braking_accel_rad_s2 == (
        18.0, 18.0, 73.0)
    for section, key, bad in [("schedules", "target_braking_accel_rad_s2", value)
                              for value in ([0.0, 27.0, 85.0], [19.0, 27.0], "fast")] + [
            ("transitions", "max_dwell_steps", value) for value in (0, 1.5)] + [
            ("schedules", "handover_max_steps", value) for value in (0, 2.5, True)] + [
            ("schedules", "horizon_s", value) for value in (0.0, -1.0, "long")] + [
            ("schedules", "handover_fine_motion", value) for value in ("no_such.yaml", 3)]:
        with pytest.raises(ConfigError, match=key):
            load_arm_compile_config(_with_key(tmp_path, section, key, bad))
    config = load_arm_compile_config(write_puma_compile_config(tmp_path, seeds="bang_bang",
                                                    bang_bang_slack=0.05))
    assert config.seeds == "bang_bang" and config.bang_bang_slack == 0.05
    config = load_arm_compile_config(write_puma_compile_config(
        tmp_path, cells={"rest_split_levels": [1, 0, 0], "rest_velocity_split_levels": [2, 2, 1]}))
    assert config.spec.rest_split_levels == (1, 0, 0)
    assert config.spec.rest_velocity_split_levels == (2, 2, 1)
    for bad in ({"seeds": "bang"}, {"bang_bang_slack": -0.1}, {"slack": 0.1}):
        with pytest.raises(ConfigError):
            load_arm_compile_config(write_puma_compile_config(tmp_path, **bad))
    for bad in ({"rest_split_levels": [1.5, 0, 0]}, {"rest_velocity_split_levels": [1, 1]},
                {"rest_velocity_split_levels": 2}):
        with pytest.raises(ConfigError):
            load_arm_compile_config(write_puma_compile_config(tmp_path, cells=bad))


@pytest.mark.slow
def test_bang_bang_seed_is_near_full_effort_and_rest_to_rest():
    pytest.importorskip("casadi")
    from cell_tables.arm.ocp import resimulate, solve_bang_bang_seed, solve_min_time

    model = puma_model()
    start, target = np.array([-0.2, 1.0, -1.2]), np.array([0.2, 1.4, -1.6])
    optimum = solve_min_time(model, start, target, n_intervals=20)
    seed = solve_bang_bang_seed(model, optimum, 0.01, slack=0.05)
    with pytest.raises(ConfigError):
        solve_bang_bang_seed(model, optimum, 0.0)
    assert seed.success, seed.solver_status
    n = seed.efforts.shape[0]
    assert n == int(np.ceil(1.05 * optimum.final_time_s / 0.01 - 1e-9))
    assert seed.final_time_s == pytest.approx(n * 0.01)
    assert np.all(np.abs(seed.efforts) <= model.effort_limits * (1 + 1e-6))
    # Near full effort: only the steps next to the rest ends and a switch may be interior.
    assert seed.saturated_share >= 0.8
    assert seed.saturated_share == pytest.approx(
        np.mean(np.abs(seed.efforts) >= 0.99 * model.effort_limits))
    # Its efforts, held per Δt, take the model from rest to rest at the target.
    states = resimulate(model, np.r_[start, np.zeros(3)], seed.efforts, 0.01, 8)
    np.testing.assert_allclose(states[-1], np.r_[target, np.zeros(3)], atol=1e-4)
