"""The hand-over cost: fine motion's closed-loop settle time from each target cell, as the
target cells' value in the schedules (cell_tables.pipeline.handover, the compile's wiring).

Oracles: a plain per-state loop of the law's own single-state ``effort`` for the batched
settle times; the settle times of the target cells' centres for the compiled values.
"""

from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import (PUMA_NEAR, PUMA_START, compile_small_puma_swath, puma_model,
                      write_puma_compile_config)

from cell_controller.core.fine_motion_laws import LAWS
from cell_controller.core.rollout_servo import RolloutServoController, RolloutServoGains
from cell_controller.offline.compile import fine_motion_handover
from cell_tables.errors import ConfigError, DimensionError, TimingError
from cell_tables.models import simulate
from cell_tables.pipeline.handover import settle_steps

CONFIG = Path(__file__).parents[1] / "config"
TARGET = np.array([0.0, 1.0, -0.8, 0.0, 0.0, 0.0])
BOX = dict(position_tol_rad=0.03, velocity_tol_rads=0.05)
TIMING = dict(period_s=0.01, integration_step_s=0.005)


@pytest.fixture(scope="module")
def servo():
    return RolloutServoController(puma_model(), RolloutServoGains(
        kp=(6400.0,), kd=(120.0,), settle_position_tol_rad=0.03, settle_velocity_tol_rads=0.05))


def _moving_states(seed, count=6):
    """States near TARGET moving at up to 2 rad/s, and one already at rest on it."""
    rng = np.random.default_rng(seed)
    offsets = np.hstack([rng.uniform(-0.15, 0.15, (count, 3)), rng.uniform(-2, 2, (count, 3))])
    return np.vstack([TARGET + offsets, TARGET])


def _settle_steps_one_by_one(model, law, state, max_steps, quiet_steps=8):
    """The oracle: one state, the law's single-state effort; the first period k ≤ max_steps
    from which the state is in the box for quiet_steps + 1 periods running, else max_steps."""
    tolerance = np.array([0.03] * 3 + [0.05] * 3)
    inside = []
    for _ in range(max_steps + quiet_steps + 1):
        inside.append(bool(np.all(np.abs(state - TARGET) <= tolerance)))
        state = simulate(model, state, law.effort(state, TARGET), 0.01, 0.005)
    return next((k for k in range(max_steps + 1) if all(inside[k:k + quiet_steps + 1])),
                max_steps)


@pytest.mark.parametrize("seed", [0, 1])
def test_batched_efforts_are_the_single_state_law(servo, seed):
    states = _moving_states(seed)
    expected = np.array([servo.effort(state, TARGET) for state in states])
    np.testing.assert_allclose(servo.efforts_many(states, TARGET), expected, rtol=1e-9,
                               atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1])
def test_settle_steps_match_a_per_state_loop(servo, seed):
    states = _moving_states(seed)
    steps = settle_steps(servo.model, servo, states, TARGET, max_steps=60, **BOX, **TIMING)
    expected = [_settle_steps_one_by_one(servo.model, servo, s, 60) for s in states]
    np.testing.assert_array_equal(steps, expected)
    assert steps[-1] == 0                       # at rest on the target: settled at once
    assert np.all(steps[:-1] > 0)


def test_the_window_caps_at_max_steps_and_counts_a_settle_at_the_cap(servo):
    """At rest on the target: 0 even with max_steps = 1. A moving state that settles at
    period s: s with max_steps = s (the cap itself counts), max_steps with max_steps < s."""
    at_rest = TARGET[None]
    assert settle_steps(servo.model, servo, at_rest, TARGET, max_steps=1, **BOX, **TIMING)[0] == 0
    moving = _moving_states(0)[:1]
    settled_at = settle_steps(servo.model, servo, moving, TARGET, max_steps=60, **BOX, **TIMING)
    s = int(settled_at[0])
    assert 2 <= s < 60
    for cap, expected in ((s, s), (s - 1, s - 1), (1, 1)):
        assert settle_steps(servo.model, servo, moving, TARGET, max_steps=cap, **BOX,
                            **TIMING)[0] == expected


def test_a_law_that_never_settles_costs_max_steps():
    class Limp:                                 # no effort: the arm falls under gravity
        def efforts_many(self, states, target):
            return np.zeros((len(states), 3))

    steps = settle_steps(puma_model(), Limp(), _moving_states(0)[:-1], TARGET, max_steps=15,
                         **BOX, **TIMING)
    np.testing.assert_array_equal(steps, 15)


def test_bad_arguments_are_refused(servo):
    states = _moving_states(0)
    with pytest.raises(DimensionError, match="states"):
        settle_steps(servo.model, servo, states[:, :3], TARGET, max_steps=5, **BOX, **TIMING)
    for bad in (0, True, 2.5):
        with pytest.raises(ConfigError, match="max_steps"):
            settle_steps(servo.model, servo, states, TARGET, max_steps=bad, **BOX, **TIMING)
    with pytest.raises(TimingError, match="integration_step_s"):
        settle_steps(servo.model, servo, states, TARGET, max_steps=5, period_s=0.01,
                     integration_step_s=0.003, **BOX)


def test_compiled_target_cells_are_worth_their_settle_steps(servo):
    """Compiled with the hand-over cost, each target cell's value is the law's settle steps
    from its centre, and the rest of the swath still reaches the set."""
    start, near = np.array(PUMA_START), np.array(PUMA_NEAR)
    line = np.hstack([start + np.linspace(0, 1, 11)[:, None] * (near - start),
                      np.zeros((11, 3))])
    rest = np.array([list(start) + [0.0] * 3, list(near) + [0.0] * 3])
    tables = compile_small_puma_swath(line, rest, handover_law=servo,
                                      target_position_radius_rad=(0.11,) * 3,
                                      target_velocity_radius_rads=(1.6,) * 3)
    schedules, centres = tables.generalized, tables.grid.centres()
    for slot, state in enumerate(rest):
        members = np.flatnonzero(schedules.at_target[slot])
        assert len(members) > 1
        expected = settle_steps(servo.model, servo, centres[members], state, max_steps=60,
                                period_s=0.01, integration_step_s=0.005, **BOX)
        np.testing.assert_allclose(schedules.expected_steps[slot, members], expected)
        assert np.ptp(expected) > 0             # the cells differ, so the cost matters
        assert np.all(schedules.reachable(slot)[1:])


def test_the_compile_takes_the_nodes_fine_motion_law():
    law, box, info = fine_motion_handover(puma_model(), CONFIG / "puma560_nodes.yaml", 0.01)
    nodes = yaml.safe_load((CONFIG / "puma560_nodes.yaml").read_text())
    params = nodes["fine_motion"]["ros__parameters"]
    # A law without a batched evaluation comes wrapped, evaluated state by state.
    controller = getattr(law, "_controller", law)
    assert type(controller) is LAWS[params["law"]][0] and info["law"] == params["law"]
    assert box == (params["settle_position_tol_rad"], params["settle_velocity_tol_rads"])
    assert info["gains"]["kp"] == params["kp"]
    # A law that holds candidates for a period gets the tables' Δt.
    assert info["gains"].get("period_s", 0.01) == 0.01


def test_fine_motion_is_told_when_it_is_not_the_law_the_tables_assumed():
    from cell_controller.core.fine_motion_laws import handover_mismatch

    info = {"handover": {"law": "rollout_servo"}}
    assert handover_mismatch(info, "rollout_servo") is None
    assert handover_mismatch({}, "computed_torque") is None       # no hand-over cost
    assert handover_mismatch(None, "computed_torque") is None
    message = handover_mismatch(info, "computed_torque")
    assert "rollout_servo" in message and "computed_torque" in message


def test_a_hand_over_config_needs_the_law(tmp_path):
    from cell_tables.arm.compile import compile_arm_tables, load_arm_compile_config

    config = load_arm_compile_config(write_puma_compile_config(tmp_path))
    assert config.handover_nodes_file is not None          # the shipped config has one
    with pytest.raises(ConfigError, match="handover_fine_motion needs the fine-motion law"):
        compile_arm_tables(config, cache_dir=tmp_path)


def test_a_law_without_a_batch_is_evaluated_state_by_state(tmp_path):
    """Computed torque has no efforts_many: the compile evaluates it state by state, as the
    node would."""
    from cell_controller.core.fine_motion_laws import make_fine_motion, make_gains

    nodes = yaml.safe_load((CONFIG / "puma560_nodes.yaml").read_text())
    nodes["fine_motion"]["ros__parameters"].update(law="computed_torque", kp=[400.0] * 3,
                                                   kd=[40.0] * 3)
    path = tmp_path / "nodes.yaml"
    path.write_text(yaml.safe_dump(nodes))
    law, box, info = fine_motion_handover(puma_model(), path, 0.01)
    assert info["law"] == "computed_torque" and box == (0.03, 0.05)
    reference = make_fine_motion(puma_model(), make_gains("computed_torque", kp=[400.0] * 3,
                                                        kd=[40.0] * 3))
    states = _moving_states(1)
    np.testing.assert_allclose(law.efforts_many(states, TARGET),
                               [reference.effort(state, TARGET) for state in states])
