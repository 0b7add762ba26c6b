"""The compiled moves (cell_tables.pipeline.moves): integer laws, the table file, and the controller
following them while the measured cell is the anticipated one, replanning on a deviation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import compile_small_puma_swath, puma_model, synthetic_kick

from cell_controller.core.controller import MOVE_STEP, CellController, Event
from cell_controller.offline.closed_loop import (LoopSettings, cell_mapping_factory, run_tasks,
                                                 sign_changes)
from cell_controller.offline.puma_benchmark import Move
from cell_tables.errors import DimensionError, TableFileError
from cell_tables.models import simulate
from cell_tables.pipeline.cells import SINK
from cell_tables.pipeline.design import sample_trajectory
from cell_tables.pipeline.moves import EFFORT_TICKS, CompiledMoves, compile_moves, quantise_efforts
from cell_tables.pipeline.tablefile import (FORMAT_VERSION, load_sparse_tables,
                                            read_checked_archive, save_sparse_tables,
                                            write_checked_archive)

DT_S = 0.01
STEP_S = 0.005


@pytest.fixture(scope="module")
def followed():
    """Small tables around a synthetic law, with the law compiled as a move."""
    model = puma_model()
    start = np.array([0.0, 0.5, -0.8, 0.0, 0.0, 0.0])
    law, applied, states, target = synthetic_kick(model, start, DT_S, STEP_S)
    samples = sample_trajectory(model, start, applied, DT_S, 0.001)
    tables = compile_small_puma_swath(samples, np.vstack([start, target]))
    slot = tables.slot_for_target(target)
    moves = compile_moves(model, tables.grid.cell_of, [("kick", start, slot, law)], STEP_S, DT_S)
    return model, dataclasses.replace(tables, moves=moves), start, target, applied, states


def test_quantised_efforts_round_and_clip():
    limits = np.array([97.6, 186.4, 89.4])
    efforts = np.array([[97.6, -186.4, 0.0], [200.0, -500.0, 44.7]])
    ticks = quantise_efforts(efforts, limits)
    assert ticks.dtype == np.int16
    np.testing.assert_array_equal(ticks, [[EFFORT_TICKS, -EFFORT_TICKS, 0],
                                          [EFFORT_TICKS, -EFFORT_TICKS, 16384]])
    back = ticks * (limits / EFFORT_TICKS)
    assert np.max(np.abs(back[0] - efforts[0])) < 1e-12
    assert abs(back[1, 2] - 44.7) <= 0.5 * 89.4 / EFFORT_TICKS + 1e-12


@pytest.mark.parametrize("change, message", [
    (dict(n_steps=[0]), "≥ 1 step"),
    (dict(anticipated_cells=[3, SINK, 4]), "sink"),
    (dict(effort_ticks=np.zeros((3, 3))), "effort_ticks"),
    (dict(target_slots=[0, 1]), "target_slots"),
    (dict(start_states=np.zeros((1, 4))), "start_states"),
])
def test_compiled_moves_refuse_inconsistent_arrays(change, message):
    good = dict(start_cells=[3], target_slots=[0], n_steps=[2],
                effort_ticks=np.zeros((2, 3)), anticipated_cells=[3, 4, 5],
                start_states=np.zeros((1, 6)))
    CompiledMoves(**good)
    with pytest.raises(DimensionError, match=message):
        CompiledMoves(**{**good, **change})


def test_anticipated_cells_are_the_cells_of_the_law_integrated_at_the_plant_step(followed):
    """Oracle: the law integrated independently at the plant's 1 ms step passes through the
    anticipated cells (the compile integrated at 5 ms)."""
    model, tables, start, _, applied, _ = followed
    ticks, cells = tables.moves.steps_of(0)
    np.testing.assert_array_equal(ticks * (model.effort_limits / EFFORT_TICKS), applied)
    state, measured = start.copy(), [tables.grid.cell_of(start)]
    for effort in applied:
        state = simulate(model, state, effort, DT_S, 0.001)
        measured.append(tables.grid.cell_of(state))
    assert measured == cells.tolist()
    assert len(set(measured)) > 3                # the law crosses cells: the check can fail


def test_moves_survive_the_table_file_and_an_old_version_is_refused(followed, tmp_path):
    _, tables, *_ = followed
    path = save_sparse_tables(tables, tmp_path / "t.npz")
    loaded = load_sparse_tables(path)
    for name in ("start_cells", "target_slots", "n_steps", "effort_ticks",
                 "anticipated_cells"):
        np.testing.assert_array_equal(getattr(loaded.moves, name), getattr(tables.moves, name))
    assert loaded.moves.names == ("kick",)
    meta, contents = read_checked_archive(path, "cell_mapping_sparse_tables", FORMAT_VERSION)
    old = tmp_path / "old.npz"
    write_checked_archive(old, {**meta, "version": 1}, contents)
    with pytest.raises(TableFileError,
                       match=rf"version {FORMAT_VERSION} instead of 1.*compile_tables"):
        load_sparse_tables(old)


def test_a_move_outside_the_swath_is_left_to_the_cells(followed):
    model, tables, start, target, applied, _ = followed
    far = np.array([1.5, 0.0, 0.0, 0.0, 0.0, 0.0])    # no cell there
    moves = compile_moves(model, tables.grid.cell_of,
                          [("far", far, 0, applied), ("kick", start, 0, applied)], STEP_S, DT_S)
    assert moves.names == ("kick",)
    assert compile_moves(model, tables.grid.cell_of, [("far", far, 0, applied)], STEP_S,
                         DT_S) is None


def test_the_controller_follows_the_move_step_by_step_then_hands_over(followed):
    model, tables, start, target, applied, _ = followed
    # Open loop, as compiled (the PUMA's nodes file tracks moves; these carry no references).
    loop = cell_mapping_factory(tables, "generalized", move_tracking=None)()
    outcome, = run_tasks(lambda: loop, model, [Move("kick", tuple(start), tuple(target))],
                         LoopSettings(window_s=0.4))
    n = len(applied)
    assert loop.events[:n + 1] == ["planned"] + ["on_plan"] * (n - 1) + ["arrived"]
    np.testing.assert_array_equal(outcome.efforts[:n], applied)   # the law, as stored
    assert outcome.arrival_time_s == pytest.approx(n * DT_S)
    core = loop.nodes.supervisor.core
    assert (core.moves_started, core.move_deviations) == (1, 0)
    statuses = [s for s in loop.nodes.statuses if s.get("event") in ("planned", "on_plan")]
    assert {s["input_index"] for s in statuses} == {MOVE_STEP}
    assert len(statuses[0]["nominal_cells"]) == n + 1
    assert list(sign_changes(outcome.efforts[:n], model.effort_limits)) == [1, 0, 0]


def test_a_deviation_replans_through_the_cells():
    """A heavier plant leaves the anticipated cells: the schedules take over with bang-bang
    inputs, and the move is counted as left."""
    model = puma_model()
    start = np.array([0.0, 0.5, -0.8, 0.0, 0.0, 0.0])
    law, applied, _, target = synthetic_kick(model, start, DT_S, STEP_S, n_half=12, share=0.8)
    samples = sample_trajectory(model, start, applied, DT_S, 0.001)
    tables = compile_small_puma_swath(samples, np.vstack([start, target]))
    moves = compile_moves(model, tables.grid.cell_of,
                          [("kick", start, tables.slot_for_target(target), law)], STEP_S, DT_S)
    tables = dataclasses.replace(tables, moves=moves)
    loop = cell_mapping_factory(tables, "generalized", move_deviation="cells",
                                move_tracking=None)()
    heavy = model.with_params(payload_kg=8.0)
    outcome, = run_tasks(lambda: loop, heavy, [Move("kick", tuple(start), tuple(target))],
                         LoopSettings(window_s=0.5))
    core = loop.nodes.supervisor.core
    assert core.move_deviations == 1
    k = loop.events.index("replanned")
    assert 0 < k < len(applied)
    np.testing.assert_array_equal(outcome.efforts[:k], applied[:k])
    inputs = {tuple(row) for row in model.bang_bang_inputs().tolist()}
    assert tuple(outcome.efforts[k]) in inputs
    assert np.all(np.abs(outcome.efforts) <= model.effort_limits + 1e-9)


def test_a_start_across_a_cell_side_takes_the_move(followed):
    """A rest configuration on a cell's side: the measured start a µrad across it is in the
    next cell, and still takes the compiled move (within MOVE_START_TOLERANCE); beyond the
    tolerance it plans through the cells."""
    model, tables, start, target, applied, _ = followed
    edges = tables.grid.edges[0]
    edge = float(edges[np.argmin(np.abs(edges - start[0]))])
    on_side = np.array([edge, *start[1:]])
    slot = tables.slot_for_target(target)
    moves = compile_moves(model, tables.grid.cell_of, [("side", on_side, slot, applied)],
                          STEP_S, DT_S)
    sided = dataclasses.replace(tables, moves=moves)
    across = on_side.copy()
    across[0] -= 1e-6
    assert tables.grid.cell_of(across) != moves.start_cells[0] != SINK
    assert moves.near(across, slot, (0.01,) * 3 + (0.05,) * 3) == 0
    controller = CellController(sided)
    controller.set_target(tuple(target))
    decision = controller.decide(tuple(across))
    assert decision.event is Event.PLANNED and decision.input_index == MOVE_STEP
    assert decision.effort == tuple(applied[0].tolist())
    far = on_side.copy()
    far[0] -= 0.02                                   # beyond the tolerance
    controller.set_target(tuple(target))
    assert controller.decide(tuple(far)).input_index != MOVE_STEP


def test_tables_without_moves_plan_through_the_cells(followed):
    """Without compiled moves the first decision plans through the cell schedules."""
    _, tables, start, target, *_ = followed
    bare = CellController(dataclasses.replace(tables, moves=None))
    bare.set_target(tuple(target))
    decision = bare.decide(tuple(start))
    assert decision.event is Event.PLANNED and decision.input_index != MOVE_STEP
    assert decision.effort == bare.effort_of(decision.input_index)


# ------------------------------------------------------------------- one joint: the pendulum
@pytest.fixture(scope="module")
def pendulum():
    from pathlib import Path

    from cell_tables.config import load_compile_config
    return load_compile_config(Path(__file__).parents[1] / "config" / "pendulum.yaml")


@pytest.mark.parametrize("start_rad, target_rad", [(-1.2, 0.3), (-0.3, 0.3), (1.2, -0.9),
                                                   (0.6, -0.6)])
def test_the_one_switch_optimum_snapped_to_the_grid_ends_at_rest_on_the_target(
        pendulum, start_rad, target_rad):
    """Oracle: the closed-form T* and switch (cell_tables.optimum); the snapped law takes
    ceil(T*/Δt) steps, switches once, in the step holding the optimum's switch, at an
    interior effort, and integrated independently (RK4 at 0.1 ms) ends at rest on the
    target."""
    from cell_tables.optimum import OneJointDynamics, rest_to_rest_optimum
    from cell_tables.pipeline.moves import snap_bang_bang_to_grid

    model = pendulum.model
    optimum = rest_to_rest_optimum(OneJointDynamics.from_model(model), start_rad, target_rad)
    law = snap_bang_bang_to_grid(model, (start_rad, 0.0), (target_rad, 0.0),
                                 lambda t: optimum.input_sign(t)[..., None],
                                 optimum.total_time_s, pendulum.dt_cell_s,
                                 pendulum.integration_step_s)
    assert law.shape == (int(np.ceil(optimum.total_time_s / pendulum.dt_cell_s)), 1)
    limit = model.effort_limits[0]
    # One switch; the last, partial step may already push against gravity at the target.
    assert list(sign_changes(law[:-1], model.effort_limits)) == [1]
    switch_step = int(optimum.switch_time_s // pendulum.dt_cell_s)
    assert abs(law[switch_step, 0]) < limit
    assert np.all(np.abs(law[:switch_step, 0]) == limit)
    state = np.array([start_rad, 0.0])
    for effort in law:
        state = simulate(model, state, effort, pendulum.dt_cell_s, 1e-4)
    np.testing.assert_allclose(state, [target_rad, 0.0], atol=1e-5)


def test_pendulum_tables_carry_their_moves_through_the_file(pendulum, tmp_path):
    from cell_tables.compile import compile_tables, one_joint_moves
    from cell_tables.pipeline.tablefile import FORMAT_NAME
    from cell_tables.pipeline.tablefile import FORMAT_VERSION as SPARSE_VERSION
    from cell_tables.pipeline.tablefile import open_tables

    config = dataclasses.replace(pendulum.with_task((-0.6,), (0.6,)), moves=True,
                                 rest_targets="task")
    tables, _ = compile_tables(config)
    assert tables.moves.n_moves == 1
    assert one_joint_moves(tables, [(-0.6, 0.6)]).names == ("-0.6->+0.6",)
    path = save_sparse_tables(tables, tmp_path / "p.npz")
    loaded = open_tables(path)
    np.testing.assert_array_equal(loaded.moves.effort_ticks, tables.moves.effort_ticks)
    meta, contents = read_checked_archive(path, FORMAT_NAME, SPARSE_VERSION)
    old = tmp_path / "old.npz"
    write_checked_archive(old, {**meta, "version": SPARSE_VERSION - 1}, contents)
    with pytest.raises(TableFileError, match=rf"version {SPARSE_VERSION} instead of "
                                             rf"{SPARSE_VERSION - 1}.*compile_tables"):
        open_tables(old)


@pytest.mark.parametrize("value, moves", [(None, False), (True, True), (False, False)])
def test_schedules_moves_is_optional_and_boolean(tmp_path, value, moves):
    from pathlib import Path

    import yaml

    from cell_tables.config import load_compile_config
    from cell_tables.errors import ConfigError

    doc = yaml.safe_load((Path(__file__).parents[1] / "config" / "pendulum.yaml").read_text())
    doc["schedules"].pop("moves", None)
    if value is not None:
        doc["schedules"]["moves"] = value
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(doc))
    assert load_compile_config(path).moves is moves
    doc["schedules"]["moves"] = 1
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match="schedules.moves"):
        load_compile_config(path)
