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


def estimate_of(plant):
    """The plant's own parameters as an estimate (exact where its Coulomb term is smoothed
    as the planner's)."""
    return PlantEstimate(plant.payload_kg, tuple(plant.viscous_friction_nms),
                         tuple(plant.coulomb_friction_pos_nm),
                         tuple(plant.coulomb_friction_neg_nm))


@pytest.mark.parametrize("use_kernels", [False, True])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_estimated_plant_is_the_arm_with_that_payload_and_friction(seed, use_kernels):
    # Oracle: the SerialArm built with the payload and a smoothed Coulomb term, its two
    # sides drawn apart.
    rng = np.random.default_rng(seed)
    friction = published_friction()
    forward, backward = tuple(rng.uniform(2.0, 20.0, 3)), tuple(rng.uniform(2.0, 20.0, 3))
    estimate = PlantEstimate(float(rng.uniform(0.5, 3.0)), friction["viscous_friction_nms"],
                             forward, backward)
    arm = ParametricArm(puma_model(), SETTINGS.coulomb_smoothing_rads, use_kernels=use_kernels)
    oracle = puma_model(payload_kg=estimate.payload_kg, viscous_friction_nms=estimate.viscous_nms,
                        coulomb_friction_pos_nm=forward, coulomb_friction_neg_nm=backward,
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
        assert np.all(np.abs(estimate.coulomb_pos_nm) < 1.0)
        assert np.all(np.abs(estimate.coulomb_neg_nm) < 1.0)
        return
    assert abs(estimate.payload_kg - 2.0) < 0.25
    np.testing.assert_allclose(estimate.viscous_nms, plant.viscous_friction_nms, rtol=0.25)
    # Each side of the Coulomb term within 3 N·m of the plant's own.
    np.testing.assert_allclose(estimate.coulomb_pos_nm, plant.coulomb_friction_pos_nm, atol=3.0)
    np.testing.assert_allclose(estimate.coulomb_neg_nm, plant.coulomb_friction_neg_nm, atol=3.0)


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
    estimate = estimate_of(plant) if mismatch else PlantEstimate.none(3)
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


@pytest.mark.parametrize("use_kernels", [False, True])
def test_a_period_on_the_estimate_is_the_rk4_period_of_the_arm_with_it(use_kernels):
    # Oracle: the SerialArm with the payload and the smoothed friction, through the models'
    # own RK4 at the planning step (the fused kernels and the numpy path alike).
    rng = np.random.default_rng(5)
    estimate = PlantEstimate(1.5, (5.0, 8.0, 3.0), (20.0, 12.0, 6.0), (25.0, 8.0, 5.0))
    oracle = puma_model(payload_kg=1.5, viscous_friction_nms=estimate.viscous_nms,
                        coulomb_friction_pos_nm=estimate.coulomb_pos_nm,
                        coulomb_friction_neg_nm=estimate.coulomb_neg_nm,
                        coulomb_smoothing_rads=SETTINGS.coulomb_smoothing_rads)
    arm = ParametricArm(puma_model(), SETTINGS.coulomb_smoothing_rads, use_kernels=use_kernels)
    assert (arm.kernels is not None) == use_kernels
    states = np.hstack([rng.uniform(-1.0, 1.0, (6, 3)), rng.uniform(-3.0, 3.0, (6, 3))])
    efforts = rng.uniform(-1.0, 1.0, (6, 3)) * oracle.effort_limits
    expected = simulate(oracle, states, efforts, SETTINGS.period_s, SETTINGS.planning_step_s)
    np.testing.assert_allclose(arm.period(states, efforts, estimate, SETTINGS), expected,
                               rtol=1e-9, atol=1e-9)


def test_the_fused_solve_finds_the_plan_the_numpy_solve_finds():
    """The same Levenberg–Marquardt both ways: the same plan to 1e-6 steps and N·m fractions,
    the same end error to 1e-9, on the mismatched estimate."""
    estimate = estimate_of(mismatched(SETTINGS.coulomb_smoothing_rads))
    fused = ParametricArm(puma_model(), SETTINGS.coulomb_smoothing_rads)
    plain = ParametricArm(puma_model(), SETTINGS.coulomb_smoothing_rads, use_kernels=False)
    plan = first_plan(PlantEstimate.none(3))
    results = [solve_plan(arm, START, plan.resized(plan.n_steps + 2), TARGET, estimate,
                          SETTINGS, 6) for arm in (fused, plain)]
    (plan_f, error_f), (plan_p, error_p) = results
    assert error_f == pytest.approx(error_p, rel=1e-6, abs=1e-9)
    np.testing.assert_allclose(plan_f.vector(), plan_p.vector(), atol=1e-6)
    assert error_f < 0.05                      # and it went somewhere: from about 0.2


@pytest.mark.parametrize("use_kernels", [False, True])
def test_a_plan_past_a_position_limit_carries_its_excursion_in_its_error(use_kernels):
    """Oracle: the plan integrated on the arm, its largest excursion past a limit that cuts
    the move's path in two, weighted, is the error of the plan as it stands (no iteration)."""
    from cell_controller.core.replan_kernels import LIMIT_WEIGHT

    plan = first_plan(PlantEstimate.none(3))
    efforts = plan.efforts(puma_model().effort_limits)
    low, high = puma_model().position_limits_rad
    middle = 0.5 * (START[0] + TARGET[0])                  # joint 0 rises through it
    limited = puma_model(position_hi_rad=(middle,) + tuple(high[1:]))
    arm = ParametricArm(limited, SETTINGS.coulomb_smoothing_rads, use_kernels=use_kernels)
    state, excursion = START.copy(), 0.0
    for effort in efforts:
        state = simulate(limited, state, effort, SETTINGS.period_s, SETTINGS.planning_step_s)
        excursion = max(excursion, state[0] - middle)
    _, error = solve_plan(arm, START, plan, TARGET, PlantEstimate.none(3), SETTINGS, 0)
    assert excursion > 0.04
    assert error == pytest.approx(LIMIT_WEIGHT * excursion, rel=1e-9)


# ------------------------------------------------------------------ in the cell controller
@pytest.fixture(scope="module")
def replanned_tables():
    """Small tables around a bang-bang move START → TARGET (solved on the model), that move
    compiled into them with its reference states."""
    import dataclasses

    from cell_tables.pipeline.design import sample_trajectory
    from cell_tables.pipeline.moves import compile_moves
    from conftest import compile_small_puma_swath

    model = puma_model()
    law = first_plan(PlantEstimate.none(3)).efforts(model.effort_limits)
    tables = compile_small_puma_swath(sample_trajectory(model, START, law, 0.01, 0.001),
                                      np.vstack([START, TARGET]))
    moves = compile_moves(model, tables.grid.cell_of,
                          [("near", START, tables.slot_for_target(TARGET), law)], 0.005, 0.01,
                          with_reference=True)
    return model, dataclasses.replace(tables, moves=moves)


def closed_loop(tables, plant, tracking, n_periods=80):
    """(controller, states decided on, efforts, events, state at the end) of a CellController
    on ``plant`` from START to TARGET."""
    from cell_controller.core.controller import CellController

    controller = CellController(tables, move_tracking=tracking, move_deviation="fine_motion")
    controller.set_target(tuple(TARGET))
    state, states, efforts, events = START.copy(), [], [], []
    for _ in range(n_periods):
        decision = controller.decide(tuple(state))
        events.append(decision.event.value)
        if decision.input_index is None:
            break
        states.append(state)
        efforts.append(decision.effort)
        state = simulate(plant, state, np.array(decision.effort), 0.01, 0.001)
    return controller, states, np.array(efforts), events, state


def test_the_cell_controller_replans_its_move_on_the_mismatch_and_arrives_at_its_end(
        replanned_tables):
    """The mismatch (2 kg, the published friction): open loop the move is left within its
    first steps; re-planned on the worker it runs to its end within the limits, ends at the
    target, and is the inline re-planner's (oracle: ReplannedMove fed the same states, no
    thread), step for step, and the same again on a second run."""
    from cell_controller.core.move_replanning import MoveReplanning

    model, tables = replanned_tables
    plant = mismatched()
    controller, states, efforts, events, end = closed_loop(tables, plant, MoveReplanning())
    assert events[0] == "planned" and events[-1] == "arrived"
    assert set(events[1:-1]) == {"on_plan"}
    assert controller.move_replanning.settings.period_s == tables.dt_cell_s
    assert controller.move_deviations == 0 and controller.late_plans == 0
    assert np.all(np.abs(efforts) <= model.effort_limits)
    assert np.abs(end[:3] - TARGET[:3]).max() < 0.01 and np.abs(end[3:]).max() < 0.2
    inline = ReplannedMove(model, tables.moves.efforts_nm(0, model.effort_limits),
                           ReplanSettings(period_s=tables.dt_cell_s))
    inline.reset(TARGET)
    np.testing.assert_array_equal([inline.effort(0.0, s) for s in states], efforts)
    again = closed_loop(tables, plant, MoveReplanning())[2]
    np.testing.assert_array_equal(again, efforts)
    open_loop = closed_loop(tables, plant, None)
    assert open_loop[0].move_deviations == 1 and len(open_loop[2]) < len(efforts)


class HeldWorker:
    """An executor whose jobs run only when the test releases them: a plan as late as the
    test says, deterministically."""

    def __init__(self):
        self.jobs = []

    def submit(self, function, *args):
        import concurrent.futures

        future = concurrent.futures.Future()
        self.jobs.append((future, function, args))
        return future

    def release(self):
        for future, function, args in self.jobs:
            future.set_result(function(*args))
        self.jobs.clear()


def test_a_late_plan_lets_the_one_held_go_on_and_is_taken_up_when_done():
    """No wait: a decision whose plan is not done applies the next step of the plan it
    holds (counted late), starts no second re-plan, and takes the late plan up when done,
    advanced by the periods it was late."""
    model = puma_model()
    limits = model.effort_limits
    compiled = first_plan(PlantEstimate.none(3))
    worker = HeldWorker()
    move = ReplannedMove(model, compiled.efforts(limits), SETTINGS, worker=worker, wait_s=0.0)
    move.reset(TARGET)
    state = START.copy()
    efforts = []
    for _ in range(3):
        efforts.append(move.effort(0.0, state))
        state = simulate(model, state, efforts[-1], 0.01, 0.001)
    assert len(worker.jobs) == 1 and move.late_plans == 2       # one job, two periods late
    held = compiled.efforts(limits)
    np.testing.assert_array_equal(efforts, held[:3])            # the held plan went on
    (future, function, args), = worker.jobs
    made = function(*args)[0]                                   # the plan made for period 1
    worker.jobs[0] = (future, lambda: (made, move.estimate), ())
    worker.release()
    effort = move.effort(0.0, state)                            # period 3
    np.testing.assert_array_equal(effort, made.advanced().advanced().efforts(limits)[0])
    assert move.late_plans == 2 and len(worker.jobs) == 1       # a new re-plan under way


def test_node_parameters_ask_for_replanning_and_name_a_bad_wait():
    from cell_controller.c_runtime.binding import controller_for_backend
    from cell_controller.core.move_replanning import MoveReplanning
    from cell_controller.core.move_tracking import MoveTracking, move_tracking_from_parameters

    assert move_tracking_from_parameters({"move_replanning": True}) == MoveReplanning()
    assert move_tracking_from_parameters({"move_replanning": True,
                                          "move_replanning_wait_s": 0.004}).wait_s == 0.004
    assert move_tracking_from_parameters({"move_tracking_omega_rads": 25.0}) == MoveTracking()
    assert move_tracking_from_parameters({}) is None
    with pytest.raises(ConfigError, match="wait_s: expected None or a finite number ≥ 0 "
                                          "instead of nan"):
        MoveReplanning(wait_s=float("nan"))
    with pytest.raises(ConfigError, match="re-planning"):
        controller_for_backend("c", None, "unused.npz", move_tracking=MoveReplanning())


@pytest.mark.ros
def test_the_node_takes_replanning_read_only(ros_context, small_puma_tables):
    from rclpy.parameter import Parameter

    from cell_controller.nodes.cell_controller import CellControllerNode

    overrides = [Parameter("tables_file", value=str(small_puma_tables[0])),
                 Parameter("move_replanning", value=True),
                 Parameter("move_replanning_wait_s", value=0.005)]
    node = CellControllerNode(context=ros_context, parameter_overrides=overrides)
    try:
        assert node.supervisor.core.move_replanning.wait_s == 0.005
        assert node.describe_parameter("move_replanning").read_only
        assert not node.set_parameters([Parameter("move_replanning",
                                                  value=False)])[0].successful
    finally:
        node.destroy_node()


@pytest.mark.slow
def test_a_replanned_run_through_the_nodes_resimulates_with_its_own_parameters(
        ros_context, replanned_tables, tmp_path):
    """A 2 kg payload, unmodelled, through the real nodes on the PUMA's shipped parameters
    (the moves re-planned on the worker thread, waited for), recorded: the move runs to its
    end, every recorded decision re-simulates equal, and without re-planning (a params file
    with ``move_replanning: false``) the re-simulation diverges within the move."""
    import yaml

    from cell_controller.offline.resimulate import resimulate
    from cell_tables.pipeline.tablefile import save_sparse_tables
    from cell_tables.resources import nodes_params_file
    from sim_plant.bringup import build_nodes, run_until_done

    model, tables = replanned_tables
    path = save_sparse_tables(tables, tmp_path / "replanned.npz")
    tasks = tmp_path / "tasks.yaml"
    tasks.write_text("joints: [puma_joint_1, puma_joint_2, puma_joint_3]\ntimeout_s: 2.0\n"
                     f"settle: true\ntasks:\n  - {{name: near, position: {list(PUMA_NEAR)}}}\n")
    recording = tmp_path / "replanned.mcap"
    nodes = build_nodes(path, tasks, record=recording, context=ros_context,
                        plant_overrides={"initial_position": list(PUMA_START),
                                         "model.payload_kg": 2.0})
    try:
        assert run_until_done(nodes, 120, context=ros_context)
        core = nodes["cell_controller"].supervisor.core
        assert core.move_replanning is not None                 # config/puma560_nodes.yaml
        assert (core.moves_started, core.move_deviations, core.late_plans) == (1, 0, 0)
    finally:
        for node in reversed(list(nodes.values())):
            node.destroy_node()
    result = resimulate(recording, tables)
    assert result.agrees, result.divergence
    assert result.decisions >= 10
    doc = yaml.safe_load(nodes_params_file("puma560").read_text())
    doc["cell_controller"]["ros__parameters"]["move_replanning"] = False
    tracked = tmp_path / "tracked.yaml"
    tracked.write_text(yaml.safe_dump(doc))
    assert not resimulate(recording, tables, params_file=tracked).agrees
