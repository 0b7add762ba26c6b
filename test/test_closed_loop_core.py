"""The controller core in closed loop on the default tables (no ROS): deterministic oracles."""


import numpy as np
import pytest

from cell_controller.core.controller import CellController, Event, TargetStatus
from cell_controller.core.fine_motion import FineMotionController, FineMotionGains
from cell_tables.models import simulate
from cell_tables.optimum import OneJointDynamics, rest_to_rest_optimum


def _rest_to_rest_optimum(q0, q1):
    """T* of the default pendulum, from the independent quadrature of cell_tables.optimum."""
    return rest_to_rest_optimum(OneJointDynamics(accel_limit=15.0, gravity_ratio=9.81),
                                q0, q1).total_time_s


def _run(tables, q0, q1, plant, window_s=2.0):
    controller = CellController(tables, "generalized")
    fine = FineMotionController(tables.model, FineMotionGains())
    assert controller.set_target((q1, 0.0)) is TargetStatus.ACCEPTED
    state, arrived, in_fine, inside = np.array([q0, 0.0]), None, False, []
    for k in range(int(round(window_s / 0.01))):
        inside.append(abs(state[0] - q1) <= 0.03 and abs(state[1]) <= 0.05)
        if not in_fine:
            decision = controller.decide(tuple(state))
            if decision.event is Event.ARRIVED:
                in_fine, arrived = True, k * 0.01
            else:
                assert decision.input_index is not None, decision
                effort = np.array(decision.effort)
        if in_fine:
            effort = fine.effort(state, (q1, 0.0))
        assert np.all(np.abs(effort) <= 15.0)
        state = simulate(plant, state, effort, 0.01, 0.001)
    inside = np.array(inside)
    assert inside[-1], "settled for good by the end of the window"
    settled = (np.flatnonzero(~inside)[-1] + 1) * 0.01
    return arrived, settled


@pytest.mark.parametrize("q0, q1", [(-1.2, 1.2), (-0.3, 0.3), (0.9, -0.6), (1.2, -0.3)])
def test_default_trips_settle_near_the_continuous_optimum(default_tables, q0, q1):
    tables, _, _ = default_tables
    arrived, settled = _run(tables, q0, q1, tables.model)
    t_star = _rest_to_rest_optimum(q0, q1)
    # Deterministic (plant = model, no noise); measured 1.00–1.10 over the 32 trips.
    assert arrived is not None and arrived <= 1.10 * t_star
    assert settled <= 1.12 * t_star


def test_trip_settles_under_mismatch(default_tables):
    tables, _, _ = default_tables
    heavy = tables.model.with_params(payload_kg=0.2, viscous_friction_nms=(0.3,))
    arrived, settled = _run(tables, -1.2, 0.9, heavy)
    assert arrived is not None and settled <= 1.3 * _rest_to_rest_optimum(-1.2, 0.9)


def test_any_rest_target_in_the_range_is_served(default_tables):
    """Every position cell of the range is a rest target: a target between the configured
    ones (0.6411 rad, refused ``no_schedule`` by the tables of 8 targets) is accepted and
    reached, settled within the settle box near T*; beyond the swath it is refused."""
    tables, _, _ = default_tables
    controller = CellController(tables)
    for q in np.linspace(-1.2, 1.2, 97):
        assert controller.check_target((float(q), 0.0)) is TargetStatus.ACCEPTED, q
    assert controller.check_target((5.0, 0.0)) is TargetStatus.OUTSIDE_SWATH
    arrived, settled = _run(tables, -0.6, 0.6411, tables.model)
    assert arrived is not None and settled <= 1.10 * _rest_to_rest_optimum(-0.6, 0.6411)


def _directional_oracle(tables, target, start, tolerance):
    """Brute force over every target set holding the target's cell: the nearest compiled
    target among those at or beyond the target from ``start`` (short by ≤ tolerance),
    else the nearest."""
    holding = [s for s in range(tables.n_targets)
               if tables.grid.cell_of(target) in tables.target_members[s]]
    distance = {s: float(np.sum((tables.target_states[s] - target) ** 2)) for s in holding}
    n = len(target) // 2
    d = np.sign(np.asarray(target[:n]) - np.asarray(start[:n]))
    beyond = [s for s in holding
              if np.all((tables.target_states[s][:n] - target[:n]) * d >= -tolerance - 1e-9)]
    return min(beyond or holding, key=distance.get)


def test_the_target_set_is_chosen_in_the_direction_of_approach(default_tables):
    """At the first decision the controller serves the target with the set whose compiled
    target lies at or beyond it from where the arm comes (the oracle: brute force over the
    sets), so it does not stop short by a set's width; approached from the other side the
    choice mirrors."""
    tables, _, _ = default_tables
    tolerance = CellController.APPROACH_TOLERANCE_RAD
    rng = np.random.default_rng(5)
    differs = 0
    for q in rng.uniform(-1.1, 1.1, 40):
        target = (float(q), 0.0)
        for start in ((-1.2, 0.0), (1.2, 0.0)):
            controller = CellController(tables)
            assert controller.set_target(target) is TargetStatus.ACCEPTED
            controller.decide(start)
            expected = _directional_oracle(tables, np.array(target), start, tolerance)
            assert controller._slot == expected
            offset = (tables.target_states[controller._slot][0] - q) * np.sign(q - start[0])
            assert offset >= -tolerance - 1e-9
            differs += controller._slot != tables.slot_for_target(target)
    assert differs > 0                      # the rule is not the nearest set's in disguise


def test_nominal_policy_needs_nominal_schedules(default_tables):
    from cell_tables.errors import ConfigError
    tables, _, _ = default_tables
    with pytest.raises(ConfigError, match="nominal"):
        CellController(tables, "nominal")


@pytest.fixture(scope="module")
def compiled_in_memory():
    from cell_tables.compile import compile_tables
    from cell_tables.config import load_compile_config
    from conftest import DEFAULT_CONFIG
    tables, _ = compile_tables(load_compile_config(DEFAULT_CONFIG))
    return tables


@pytest.mark.parametrize("q0, q1", [(-1.2, 0.3), (0.6, -0.9)])
def test_expected_time_falls_along_the_closed_loop(compiled_in_memory, q0, q1):
    """Along a closed-loop trip (plant = model) the compiled expected steps-to-go of the
    visited cells fall: by at least 3 over every 5 decisions, and the start's value is the
    trip's length within 10 %. The cell schedules' own property: the compiled moves
    (which would take the trip instead) are left out."""
    import dataclasses

    tables = dataclasses.replace(compiled_in_memory, moves=None)
    controller = CellController(tables)
    controller.set_target((q1, 0.0))
    slot = controller._slot
    value = tables.generalized.expected_steps[slot]
    state, values = np.array([q0, 0.0]), []
    for _ in range(200):
        decision = controller.decide(tuple(state))
        if decision.event is Event.ARRIVED:
            break
        values.append(float(value[decision.current_cell]))
        state = simulate(tables.model, state, np.array(decision.effort), 0.01, 0.001)
    values = np.array(values)
    assert decision.event is Event.ARRIVED
    assert np.all(values[:-5] - values[5:] >= 3.0)
    assert values[0] == pytest.approx(len(values), rel=0.1)


@pytest.mark.parametrize("on_lost, status", [("hold", "failed"), ("target", "succeeded")])
def test_a_move_lost_outside_the_swath_is_recovered_by_fine_motion_or_held(
        small_puma_tables, on_lost, status):
    """From a start outside the small PUMA swath every move is lost at its first decision.
    ``on_lost: target``: computed torque takes the arm to the target and settles it there
    (the planner's success, with no arrival through the cells); ``hold``: the task fails."""
    import dataclasses

    from cell_controller.offline import closed_loop
    from conftest import PUMA_NEAR, PUMA_START

    _, tables = small_puma_tables
    start = np.array(PUMA_START) + [0.0, 0.0, 0.5]                # in no cell
    assert tables.grid.cell_of(tuple(start) + (0.0,) * 3) == 0
    target = tuple(PUMA_NEAR) + (0.0,) * 3
    planner = dataclasses.replace(closed_loop.PlannerSettings(), timeout_s=3.0)
    # A deviation handed to fine motion needs on_lost: target; with hold, the cells replan.
    run = closed_loop.run_sequence(tables, tables.model, tuple(start) + (0.0,) * 3,
                                   [("near", target)], planner=planner, on_lost=on_lost,
                                   move_deviation="cells" if on_lost == "hold" else None)
    task = run.tasks[0]
    assert task.status == status and task.arrival_ns is None
    phases = [s["phase"] for s in run.statuses if s["event"] == "lost"]
    assert phases[:1] == (["recovering"] if on_lost == "target" else ["outside_swath"])
    limits = np.asarray(tables.model.effort_limits)
    assert np.all(np.abs(run.applied) <= limits + 1e-9)
    if on_lost == "target":
        final = run.states[-1]
        assert task.settled_ns is not None
        assert np.max(np.abs(final[:3] - np.array(PUMA_NEAR))) < 0.03
        assert np.max(np.abs(final[3:])) < 0.05


@pytest.mark.parametrize("kind", [tuple, list, np.array])
def test_fine_motion_errors_are_numpys_on_plain_floats_and_keep_a_nan(kind):
    """Oracle: numpy's max |target − state| per half (the old form), on seeded pairs with a
    NaN or an infinity here and there, whatever sequence holds them; a wrong size raises."""
    import math

    from cell_tables.errors import DimensionError
    from conftest import puma_model

    fine = FineMotionController(puma_model(), FineMotionGains(settle_position_tol_rad=0.5,
                                                              settle_velocity_tol_rads=0.5))
    rng = np.random.default_rng(20261225)
    for _ in range(500):
        state, target = rng.normal(size=6), rng.normal(size=6)
        if rng.random() < 0.2:
            state[rng.integers(6)] = np.nan
        if rng.random() < 0.1:
            target[rng.integers(6)] = rng.choice([np.inf, -np.inf])
        expected = (float(np.max(np.abs(target[:3] - state[:3]))),
                    float(np.max(np.abs(target[3:] - state[3:]))))
        got = fine.errors(kind(state.tolist()), kind(target.tolist()))
        for mine, theirs in zip(got, expected):
            assert (math.isnan(mine) and math.isnan(theirs)) or mine == theirs
        assert fine.settled(kind(state.tolist()), kind(target.tolist())) == (
            expected[0] <= 0.5 and expected[1] <= 0.5)
    with pytest.raises(DimensionError, match="expected 6"):
        fine.errors(kind([0.0] * 5), kind([0.0] * 6))
