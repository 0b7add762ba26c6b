"""The re-planned moves (cell_controller.core.move_replanning): the estimated plant against the
arm with those parameters, the plan's grid law, the identification on the mismatched PUMA, and
a move re-planned in the closed loop against the per-joint servo on the same plant."""

import numpy as np
import pytest

from cell_controller.core.move_replanning import (GridBangBangPlan, ParametricArm,
                                                  PlantEstimate, PlantIdentifier,
                                                  ReplannedMove, ReplanSettings, solve_plan)
from cell_tables.errors import ConfigError, DimensionError
from cell_tables.models import simulate
from conftest import PUMA_NEAR, PUMA_START, published_friction, puma_model

SETTINGS = ReplanSettings()
START = np.array(PUMA_START + (0.0,) * 3)
TARGET = np.array(PUMA_NEAR + (0.0,) * 3)


def mismatched(smoothing=0.0):
    """The benchmark's mismatch: 2 kg at the payload point and the published friction."""
    return puma_model(payload_kg=2.0, coulomb_smoothing_rads=smoothing, **published_friction())


def symmetric_estimate(plant):
    return PlantEstimate(plant.payload_kg, tuple(plant.viscous_friction_nms),
                         tuple(0.5 * (np.asarray(plant.coulomb_friction_pos_nm)
                                      + np.asarray(plant.coulomb_friction_neg_nm))))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_estimated_plant_is_the_arm_with_that_payload_and_friction(seed):
    # Oracle: the SerialArm built with the payload and a symmetric smoothed Coulomb term.
    rng = np.random.default_rng(seed)
    friction = published_friction()
    coulomb = tuple(rng.uniform(2.0, 20.0, 3))
    estimate = PlantEstimate(float(rng.uniform(0.5, 3.0)), friction["viscous_friction_nms"],
                             coulomb)
    arm = ParametricArm(puma_model(), SETTINGS.coulomb_smoothing_rads)
    oracle = puma_model(payload_kg=estimate.payload_kg, viscous_friction_nms=estimate.viscous_nms,
                        coulomb_friction_pos_nm=coulomb, coulomb_friction_neg_nm=coulomb,
                        coulomb_smoothing_rads=SETTINGS.coulomb_smoothing_rads)
    states = np.hstack([rng.uniform(-1.0, 1.0, (8, 3)), rng.uniform(-3.0, 3.0, (8, 3))])
    efforts = rng.uniform(-1.0, 1.0, (8, 3)) * oracle.effort_limits
    accelerations = arm.acceleration(states, efforts, estimate)
    np.testing.assert_allclose(accelerations,
                               oracle.acceleration(states[:, :3], states[:, 3:], efforts),
                               rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(arm.inverse(states, accelerations, estimate), efforts,
                               rtol=1e-9, atol=1e-7)


def test_an_arm_with_friction_of_its_own_is_refused():
    with pytest.raises(ConfigError, match="friction"):
        ParametricArm(puma_model(**published_friction()), 0.05)


def grid_law():
    """Efforts (12, 3) N·m written out by hand: bang-bang arcs on 10 steps, a switch inside a
    step holding the time-weighted mean (joint 1 at 4.3; joint 2 at 2.6 and 7.25; joint 3 at
    the edge 5.0), then 2 free steps."""
    limits = puma_model().effort_limits
    fractions = np.array(
        [[1, -1, 1], [1, -1, 1], [1, -0.2, 1], [1, 1, 1], [-0.4, 1, 1],
         [-1, 1, -1], [-1, 1, -1], [-1, -0.5, -1], [-1, -1, -1], [-1, -1, -1],
         [0.3, -0.7, 0.1], [-0.9, 0.2, 0.5]], float)
    return fractions * limits, limits


def test_a_plan_gives_back_the_grid_law_it_was_read_from_and_advances_by_a_step():
    efforts, limits = grid_law()
    plan = GridBangBangPlan.from_efforts(efforts, limits, free_steps=2)
    assert plan.signs == ((1.0, -1.0), (-1.0, 1.0, -1.0), (1.0, -1.0))
    for times, expected in zip(plan.switch_steps, [(4.3,), (2.6, 7.25), (5.0,)]):
        np.testing.assert_allclose(times, expected, atol=1e-12)
    np.testing.assert_allclose(plan.efforts(limits), efforts, atol=1e-9)
    later = plan.advanced()
    np.testing.assert_allclose(later.efforts(limits), efforts[1:], atol=1e-9)
    for _ in range(efforts.shape[0] - 2):
        later = later.advanced()
    np.testing.assert_allclose(later.efforts(limits), efforts[-1:], atol=1e-9)
    longer = plan.resized(plan.n_steps + 2).efforts(limits)
    np.testing.assert_allclose(longer[:10], efforts[:10], atol=1e-9)
    np.testing.assert_allclose(longer[10:12] / limits, [[-1.0, -1.0, -1.0]] * 2, atol=1e-12)
    with pytest.raises(DimensionError):
        GridBangBangPlan.from_efforts(np.zeros(3), limits, 2)


def excite(plant, n_periods=30):
    """States and efforts of the plant from START under gravity plus ±0.6 τmax arcs that
    switch at different periods per joint (an excitation, not a move)."""
    limits = plant.effort_limits
    state, states, efforts = START.copy(), [START.copy()], []
    for k in range(n_periods):
        signs = np.array([1.0 if k < 12 else -1.0, -1.0 if k < 8 else 1.0,
                          1.0 if k < 15 else -1.0])
        effort = np.clip(plant.gravity_effort(state[:3]) + 0.6 * signs * limits, -limits,
                         limits)
        state = simulate(plant, state, effort, 0.01, 0.001)
        states.append(state)
        efforts.append(effort)
    return states, efforts


@pytest.mark.parametrize("mismatch", [True, False])
def test_the_identifier_finds_the_payload_and_friction_the_model_leaves_out(mismatch):
    # Oracle: the plant's own parameters; on plant = model the estimate stays at nothing.
    plant = mismatched() if mismatch else puma_model()
    identifier = PlantIdentifier(ParametricArm(puma_model(), 0.05), 0.01)
    states, efforts = excite(plant)
    for before, after, effort in zip(states, states[1:], efforts):
        identifier.add(before, after, effort)
    estimate = identifier.estimate()
    assert identifier.n_equations > 60
    if not mismatch:
        assert abs(estimate.payload_kg) < 0.05
        assert np.all(np.abs(estimate.viscous_nms) < 0.3)
        assert np.all(np.abs(estimate.coulomb_nm) < 1.0)
        return
    assert abs(estimate.payload_kg - 2.0) < 0.25
    np.testing.assert_allclose(estimate.viscous_nms, plant.viscous_friction_nms, rtol=0.25)
    # The model's Coulomb term is symmetric: between the plant's two sides (± 3 N·m).
    low = np.minimum(plant.coulomb_friction_pos_nm, plant.coulomb_friction_neg_nm)
    high = np.maximum(plant.coulomb_friction_pos_nm, plant.coulomb_friction_neg_nm)
    assert np.all((np.asarray(estimate.coulomb_nm) > low - 3.0)
                  & (np.asarray(estimate.coulomb_nm) < high + 3.0)), estimate


def first_plan(estimate):
    """A plan from START to TARGET on ``estimate``, from a crude two-arc guess."""
    arm = ParametricArm(puma_model(), SETTINGS.coulomb_smoothing_rads)
    limits = arm.model.effort_limits
    signs = np.sign(TARGET[:3] - START[:3])
    guess = np.vstack([np.tile(signs, (6, 1)), np.tile(-signs, (6, 1))]) * limits
    plan = GridBangBangPlan.from_efforts(guess, limits, SETTINGS.free_steps)
    for extra in range(SETTINGS.max_extra_steps + 1):
        solved, error = solve_plan(arm, START, plan.resized(plan.n_steps + extra), TARGET,
                                   estimate, SETTINGS, 20)
        if error <= SETTINGS.tolerance:
            return solved
    raise AssertionError("no plan")


@pytest.mark.parametrize("mismatch", [False, True])
def test_a_solved_plan_ends_at_the_target_on_the_arm_it_was_solved_for(mismatch):
    # Oracle: the plan's efforts integrated on the SerialArm itself (RK4 at 1 ms, not the
    # planner's 5 ms on its blended terms).
    plant = mismatched(SETTINGS.coulomb_smoothing_rads) if mismatch else puma_model()
    estimate = symmetric_estimate(plant) if mismatch else PlantEstimate.none(3)
    if mismatch:     # the planner's Coulomb term is symmetric: so is this plant's
        plant = plant.with_params(coulomb_friction_pos_nm=estimate.coulomb_nm,
                                  coulomb_friction_neg_nm=estimate.coulomb_nm)
    plan = first_plan(estimate)
    state = START.copy()
    efforts = plan.efforts(plant.effort_limits)
    assert np.all(np.abs(efforts) <= plant.effort_limits * (1 + 1e-12))
    for effort in efforts:
        state = simulate(plant, state, effort, 0.01, 0.001)
    np.testing.assert_allclose(state[:3], TARGET[:3], atol=3e-3)
    np.testing.assert_allclose(state[3:], TARGET[3:], atol=3e-2)


@pytest.mark.parametrize("latency", [0, 1])
def test_a_replanned_move_settles_on_the_mismatch_before_the_servo_and_within_limits(latency):
    from cell_controller.core.fine_motion_laws import make_gains, with_period
    from cell_controller.offline.closed_loop import LoopSettings, run_tasks
    from cell_controller.offline.puma_benchmark import FineMotionOnly, Move

    model, plant = puma_model(), mismatched()
    nominal = first_plan(PlantEstimate.none(3)).efforts(model.effort_limits)
    settings = LoopSettings(window_s=1.0)
    move = Move("near", tuple(START), tuple(TARGET))
    replanned = []

    def factory():
        replanned.append(ReplannedMove(model, nominal, ReplanSettings(latency_periods=latency)))
        return replanned[-1]

    outcome = run_tasks(factory, plant, [move], settings)[0]
    servo = run_tasks(lambda: FineMotionOnly(model, with_period(
        make_gains("time_optimal_servo"), 0.01)), plant, [move], settings)[0]
    assert outcome.settled and servo.settled
    assert outcome.settled_time_s < servo.settled_time_s
    assert np.all(np.abs(outcome.efforts) <= model.effort_limits * (1 + 1e-12))
    assert abs(replanned[0].identifier.estimate().payload_kg - 2.0) < 0.5


def test_a_non_finite_state_gives_a_safe_effort_and_the_move_goes_on():
    model = puma_model()
    move = ReplannedMove(model, first_plan(PlantEstimate.none(3)).efforts(model.effort_limits))
    move.reset(TARGET)
    first = move.effort(0.0, START)
    blind = move.effort(0.01, np.full(6, np.nan))
    assert np.all(np.isfinite(blind)) and np.all(np.abs(blind) <= model.effort_limits)
    after = move.effort(0.02, simulate(model, START, first, 0.01, 0.001))
    assert np.all(np.isfinite(after)) and np.all(np.abs(after) <= model.effort_limits)


@pytest.mark.parametrize("field, value, expected", [
    ("planning_step_s", 0.003, "planning_step_s 0.003 s must divide period_s 0.01 s"),
    ("free_steps", 0, "free_steps: expected an integer ≥ 1 instead of 0"),
    ("tolerance", float("nan"), "tolerance: expected a finite number > 0 instead of nan"),
    ("max_extra_steps", -1, "max_extra_steps: expected an integer ≥ 0 instead of -1"),
    ("latency_periods", 2, "latency_periods: expected 0 or 1 instead of 2"),
])
def test_settings_name_the_value_and_what_was_expected(field, value, expected):
    with pytest.raises(ConfigError, match=expected.replace("(", r"\(")):
        ReplanSettings(**{field: value})


def test_the_benchmark_knows_the_replanned_peer_by_name_and_refuses_others(small_puma_tables):
    from cell_controller.offline.puma_benchmark import (OPTIONAL_PEERS, PEERS,
                                                        ReplannedFromTables, bench_puma)

    assert "replanned_moves" in OPTIONAL_PEERS and "replanned_moves" not in PEERS
    with pytest.raises(ConfigError, match=r"unknown \['nope'\]"):
        bench_puma("unused.npz", peers=("replanned_moves", "nope"))
    path, tables = small_puma_tables
    with pytest.raises(ConfigError, match=rf"period_s 0.02 s, but the tables' moves are on "
                                          rf"Δt = {tables.dt_cell_s} s"):
        ReplannedFromTables(tables, ReplanSettings(period_s=0.02))
    # Tables without a compiled move from the start to the target: a clear error, not a crash.
    controller = ReplannedFromTables(tables)
    controller.reset(TARGET)
    with pytest.raises(ConfigError, match="no compiled move"):
        controller.effort(0.0, START)
