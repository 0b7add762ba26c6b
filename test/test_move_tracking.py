"""Tracked compiled moves: each step's reference state in the table file, and the controller
correcting the step's effort towards it (cell_controller.core.move_tracking)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import (compile_small_puma_swath, puma_model, synthetic_kick,
                      write_puma_compile_config)

from cell_controller.core.controller import MOVE_STEP, CellController, Event
from cell_controller.core.move_tracking import MoveTracking
from cell_tables.errors import ConfigError, DimensionError, TableFileError
from cell_tables.models import simulate
from cell_tables.pipeline.design import sample_trajectory
from cell_tables.pipeline.moves import (REFERENCE_POSITION_TICK_RAD, REFERENCE_VELOCITY_TICK_RADS,
                                        compile_moves, quantise_reference)
from cell_tables.pipeline.tablefile import load_sparse_tables, save_sparse_tables

DT_S = 0.01
STEP_S = 0.005


@pytest.fixture(scope="module")
def tracked():
    """Small tables around the law, its move compiled with its reference states."""
    model = puma_model()
    start = np.array([0.0, 0.5, -0.8, 0.0, 0.0, 0.0])
    law, applied, states, target = synthetic_kick(model, start, DT_S, STEP_S)
    # A wider tube than the law's own: the heavier plants below run beside it.
    samples = np.vstack([sample_trajectory(model, start, applied * scale, DT_S, 0.001)
                         for scale in (0.9, 1.0)])
    tables = compile_small_puma_swath(samples, np.vstack([start, target]))
    moves = compile_moves(model, tables.grid.cell_of,
                          [("kick", start, tables.slot_for_target(target), law)], STEP_S, DT_S,
                          with_reference=True)
    return model, dataclasses.replace(tables, moves=moves), start, target, applied, states


def test_reference_states_are_the_compiles_integration_to_the_ticks(tracked):
    """Oracle: the law integrated here, independently; the stored reference is each step's
    start state within half a tick."""
    _, tables, start, _, applied, states = tracked
    reference = tables.moves.reference_states(0)
    assert reference.shape == (len(applied), 6)
    half = 0.5 * np.repeat([REFERENCE_POSITION_TICK_RAD, REFERENCE_VELOCITY_TICK_RADS], 3)
    assert np.all(np.abs(reference - np.array(states[:-1])) <= half + 1e-12)
    np.testing.assert_allclose(reference[0], start, atol=1e-12)


def test_a_compiled_move_guides_the_ocp_of_its_task_and_only_of_its_task(tracked):
    """The run analysis's T* guide (compiled_move_guides): the move's reference states, then
    its target, its efforts and its time, with the compile's T* of its task; none for a
    task farther than the tolerance, for tables whose moves do not map onto their tasks'
    T*, or for moves without references."""
    from cell_controller.offline.analysis import MOVE_GUIDE_TOLERANCE_RAD, compiled_move_guides

    model, tables, start, target, applied, _ = tracked
    duration_s = len(applied) * DT_S
    tables = dataclasses.replace(tables, info={**tables.info, "tasks": ["kick"],
                                               "t_star_s": {"kick": 0.9 * duration_s}})
    near = start[:3] + 0.5 * MOVE_GUIDE_TOLERANCE_RAD
    far = start[:3] + 2.0 * MOVE_GUIDE_TOLERANCE_RAD
    guide, close, away = compiled_move_guides(
        tables, [(start[:3], target[:3]), (near, target[:3]), (far, target[:3])])
    assert away is None and close is not None
    assert guide.duration_s == pytest.approx(duration_s)
    assert guide.t_star_s == pytest.approx(0.9 * duration_s)
    np.testing.assert_allclose(guide.states[:-1], tables.moves.reference_states(0))
    np.testing.assert_allclose(guide.states[-1], tables.target_states[tables.moves.target_slots[0]])
    np.testing.assert_allclose(guide.efforts, tables.moves.efforts_nm(0, model.effort_limits))
    pair = [(start[:3], target[:3])]
    longer = dataclasses.replace(tables, info={**tables.info, "t_star_s": {"kick": 2 * duration_s}})
    unmapped = dataclasses.replace(tables, info={**tables.info, "tasks": ["kick", "other"]})
    bare = dataclasses.replace(tables, moves=dataclasses.replace(tables.moves,
                                                                 reference_ticks=None))
    for other in (longer, unmapped, bare):
        assert compiled_move_guides(other, pair) == [None]


def test_reference_survives_the_file_and_moves_without_one_say_so(tracked, tmp_path):
    _, tables, *_ = tracked
    loaded = load_sparse_tables(save_sparse_tables(tables, tmp_path / "t.npz"))
    np.testing.assert_array_equal(loaded.moves.reference_ticks, tables.moves.reference_ticks)
    bare = dataclasses.replace(tables.moves, reference_ticks=None)
    assert not bare.has_reference
    with pytest.raises(TableFileError, match="no reference states"):
        bare.reference_states(0)
    with pytest.raises(ConfigError, match="no reference states"):
        CellController(dataclasses.replace(tables, moves=bare), move_tracking=MoveTracking())


def test_reference_ticks_of_the_wrong_shape_are_refused():
    from cell_tables.pipeline.moves import CompiledMoves

    good = dict(start_cells=[3], target_slots=[0], n_steps=[2], effort_ticks=np.zeros((2, 3)),
                anticipated_cells=[3, 4, 5], start_states=np.zeros((1, 6)))
    assert CompiledMoves(**good, reference_ticks=np.zeros((2, 6))).has_reference
    for shape in ((3, 6), (2, 3)):
        with pytest.raises(DimensionError, match="reference_ticks"):
            CompiledMoves(**good, reference_ticks=np.zeros(shape))


@pytest.mark.parametrize("state", [[7.0, 0, 0, 0, 0, 0], [0, 0, 0, 40.0, 0, 0],
                                   [np.nan, 0, 0, 0, 0, 0]])
def test_a_reference_beyond_the_ticks_is_refused(state):
    with pytest.raises(DimensionError, match="reference states"):
        quantise_reference(np.array([state]), np.zeros(6))


@pytest.mark.parametrize("bad", [dict(omega_rads=0.0), dict(tube_position_rad=-1.0),
                                 dict(tube_velocity_rads=np.inf), dict(omega_rads=True)])
def test_tracking_parameters_are_checked(bad):
    with pytest.raises(ConfigError, match=next(iter(bad))):
        MoveTracking(**bad)
    assert MoveTracking.from_parameters(0.0, 0.1, 1.0) is None


def test_on_the_model_tracking_applies_the_feed_forward(tracked):
    """Plant = model: the error is the ticks' rounding and the plant's finer integration
    step (1 ms against the compile's 5 ms), so the tracked efforts are the law's within 1 %
    of τmax, and the move runs to its end as untracked."""
    model, tables, start, target, applied, _ = tracked
    controller = CellController(tables, move_tracking=MoveTracking())
    controller.set_target(tuple(target))
    state, n = start.copy(), len(applied)
    for k in range(n):
        decision = controller.decide(tuple(state))
        assert decision.input_index == MOVE_STEP
        assert decision.event is (Event.PLANNED if k == 0 else Event.ON_PLAN)
        assert np.all(np.abs(np.array(decision.effort) - applied[k])
                      <= 1e-2 * model.effort_limits)
        state = simulate(model, state, decision.effort, DT_S, 0.001)
    assert controller.decide(tuple(state)).event is Event.ARRIVED
    assert controller.move_deviations == 0


def test_tracking_keeps_a_heavier_plant_on_the_move_within_the_limits(tracked):
    """A 3 kg payload, unmodelled: open loop the move is left (the cells differ); tracked it
    runs to its end, nearer the target, never beyond the limits."""
    model, tables, start, target, applied, _ = tracked
    heavy = model.with_params(payload_kg=3.0)
    ends = {}
    for tracking in (None, MoveTracking(omega_rads=25.0)):
        controller = CellController(tables, move_tracking=tracking,
                                    move_deviation="fine_motion")
        controller.set_target(tuple(target))
        state = start.copy()
        for _ in range(len(applied)):
            decision = controller.decide(tuple(state))
            if decision.input_index is None:
                break
            effort = np.array(decision.effort)
            assert np.all(np.abs(effort) <= model.effort_limits)
            state = simulate(heavy, state, effort, DT_S, 0.001)
        ends[tracking is None] = (controller.move_deviations, state)
    assert ends[True][0] == 1                               # open loop: left
    assert ends[False][0] == 0                              # tracked: kept
    assert (np.abs(ends[False][1][:3] - target[:3]).max()
            < np.abs(ends[True][1][:3] - target[:3]).max())


def test_outside_the_tube_or_not_finite_the_move_is_left(tracked):
    model, tables, start, target, applied, _ = tracked
    tracking = MoveTracking(tube_position_rad=0.02, tube_velocity_rads=2.0)
    controller = CellController(tables, move_tracking=tracking, move_deviation="fine_motion")
    controller.set_target(tuple(target))
    controller.decide(tuple(start))
    off = start.copy()
    off[0] += 0.05                                 # beyond the tube, still in the swath
    decision = controller.decide(tuple(off))
    assert decision.event is Event.LOST and decision.input_index is None
    assert controller.move_deviations == 1
    controller.set_target(tuple(target))
    controller.decide(tuple(start))
    nan = start.copy()
    nan[4] = np.nan
    assert not tracking.inside(tuple(start), tuple(nan))
    assert controller.decide(tuple(nan)).input_index is None
    # A non-finite correction falls back on the feed-forward, clipped.
    effort = tracking.effort(model, (1e9, 0.0, 0.0), tuple(start), tuple(nan))
    assert effort == (float(model.effort_limits[0]), 0.0, 0.0)


def test_moves_effort_margin_is_optional_and_checked(tmp_path):
    from cell_tables.arm.compile import load_arm_compile_config

    assert load_arm_compile_config(write_puma_compile_config(
        tmp_path, without_optional=True)).moves_effort_margin == 0.0
    assert load_arm_compile_config(write_puma_compile_config(
        tmp_path, moves_effort_margin=0.1)).moves_effort_margin == 0.1
    for bad in (-0.1, 1.0, "some"):
        with pytest.raises(ConfigError, match="moves_effort_margin"):
            load_arm_compile_config(write_puma_compile_config(tmp_path,
                                                               moves_effort_margin=bad))


@pytest.mark.ros
def test_the_node_takes_the_tracking_read_only(ros_context, lattice_tables):
    from rclpy.parameter import Parameter

    from cell_controller.nodes.cell_controller import CellControllerNode

    overrides = [Parameter("tables_file", value=str(lattice_tables)),
                 Parameter("controller_period_s", value=0.05),
                 Parameter("move_tracking_omega_rads", value=30.0),
                 Parameter("move_tracking_tube_position_rad", value=0.2)]
    node = CellControllerNode(context=ros_context, parameter_overrides=overrides)
    try:
        tracking = node.supervisor.core.move_tracking
        assert (tracking.omega_rads, tracking.tube_position_rad,
                tracking.tube_velocity_rads) == (30.0, 0.2, MoveTracking.tube_velocity_rads)
        assert node.describe_parameter("move_tracking_omega_rads").read_only
        assert not node.set_parameters([Parameter("move_tracking_omega_rads",
                                                  value=0.0)])[0].successful
    finally:
        node.destroy_node()


def test_the_c_backend_refuses_move_tracking(tracked, tmp_path):
    """The C runtime follows a move open loop: asking it to track is a configuration error
    naming the parameter, not a silently untracked move."""
    from cell_controller.c_runtime.binding import controller_for_backend

    tables = tracked[1]
    with pytest.raises(ConfigError, match="move_tracking_omega_rads"):
        controller_for_backend("c", tables, tmp_path / "unused.npz",
                               move_tracking=MoveTracking())


@pytest.mark.slow
def test_a_tracked_run_through_the_nodes_resimulates_with_its_own_parameters(ros_context,
                                                                             tracked, tmp_path):
    """A 3 kg payload, unmodelled, through the real nodes on the PUMA's shipped parameters
    with its moves tracked instead of re-planned, recorded: the move runs to its end, every
    recorded decision re-simulates equal with those parameters, and with the moves open
    loop (``move_tracking_omega_rads: 0`` too) the re-simulation diverges within the move."""
    import yaml

    from cell_controller.offline.resimulate import resimulate
    from cell_tables.resources import nodes_params_file
    from sim_plant.bringup import build_nodes, run_until_done

    model, tables, start, target, applied, _ = tracked
    path = save_sparse_tables(tables, tmp_path / "tracked.npz")
    tasks = tmp_path / "tasks.yaml"
    tasks.write_text("joints: [puma_joint_1, puma_joint_2, puma_joint_3]\ntimeout_s: 2.0\n"
                     f"settle: true\ntasks:\n  - {{name: kick, position: {target[:3].tolist()}}}\n")
    recording = tmp_path / "tracked.mcap"
    # Tracked, not re-planned (the shipped parameters re-plan: test_move_replanning.py).
    tracked_params = tmp_path / "tracked.yaml"
    doc = yaml.safe_load(nodes_params_file("puma560").read_text())
    doc["cell_controller"]["ros__parameters"]["move_replanning"] = False
    tracked_params.write_text(yaml.safe_dump(doc))
    nodes = build_nodes(path, tasks, record=recording, context=ros_context,
                        params_file=tracked_params,
                        plant_overrides={"initial_position": [float(x) for x in start[:3]],
                                         "model.payload_kg": 3.0})
    try:
        assert run_until_done(nodes, 120, context=ros_context)
        core = nodes["cell_controller"].supervisor.core
        assert core.move_tracking is not None                   # config/puma560_nodes.yaml
        assert (core.moves_started, core.move_deviations) == (1, 0)
    finally:
        for node in reversed(list(nodes.values())):
            node.destroy_node()
    result = resimulate(recording, tables, params_file=tracked_params)
    assert result.agrees, result.divergence
    assert result.decisions >= len(applied)
    doc["cell_controller"]["ros__parameters"]["move_tracking_omega_rads"] = 0.0
    open_loop = tmp_path / "open_loop.yaml"
    open_loop.write_text(yaml.safe_dump(doc))
    other = resimulate(recording, tables, params_file=open_loop)
    assert not other.agrees
    # The open-loop controller re-synchronises the heavier arm's move by its cells (another
    # step to go, then a deviation), where the tracked one went on step by step in time.
    assert other.divergence["recorded"] != other.divergence["resimulated"]
    assert 1 < other.decisions <= len(applied)
