"""A deviation from a compiled move handed to fine motion (``move_deviation="fine_motion"``).

Oracles: the default rule (``"cells"``) on the same plant gives the step at which the move is
left; the opt-in rule must take exactly the same decisions up to that step, then end the gross
motion there (no input) and, under the supervisor with ``on_lost: target``, hand fine motion
the target itself. On plant = model both rules take identical decisions.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import compile_small_puma_swath, puma_model

from cell_controller.core.controller import MOVE_STEP, CellController, Event, Phase
from cell_controller.core.limits import StateLimits
from cell_controller.core.supervisor import Command, Handoff, StatusEvent, StatusPhase, Supervisor
from cell_tables.errors import ConfigError
from cell_tables.models import simulate
from cell_tables.pipeline.design import sample_trajectory
from cell_tables.pipeline.moves import EFFORT_TICKS, compile_moves, quantise_efforts

DT_S, STEP_S = 0.01, 0.001


@pytest.fixture(scope="module")
def kick():
    """Small tables around a two-arc law on joint 1, compiled as a move (as in
    test_compiled_moves), and a heavier plant that leaves it."""
    model = puma_model()
    start = np.array([0.0, 0.5, -0.8, 0.0, 0.0, 0.0])
    gravity = model.gravity_effort(start[:3])
    push = np.zeros(3)
    push[0] = 0.8 * model.effort_limits[0]
    law = np.vstack([np.tile(gravity + push, (12, 1)), np.tile(gravity - push, (12, 1))])
    applied = quantise_efforts(law, model.effort_limits) * (model.effort_limits / EFFORT_TICKS)
    state = start.copy()
    for effort in applied:
        state = simulate(model, state, effort, DT_S, STEP_S)
    target = np.concatenate([state[:3], np.zeros(3)])
    samples = sample_trajectory(model, start, applied, DT_S, STEP_S)
    tables = compile_small_puma_swath(samples, np.vstack([start, target]))
    moves = compile_moves(model, tables.grid.cell_of,
                          [("kick", start, tables.slot_for_target(target), law)], STEP_S, DT_S)
    tables = dataclasses.replace(tables, moves=moves)
    return model, tables, start, target, applied, model.with_params(payload_kg=8.0)


def _run_core(core, plant, start, target, n_max=60):
    """Decisions of ``core`` closing the loop on ``plant`` until it applies no input."""
    core.set_target(tuple(target))
    state, decisions = start.copy(), []
    for _ in range(n_max):
        decision = core.decide(tuple(state))
        decisions.append(decision)
        if decision.input_index is None:
            break
        state = simulate(plant, state, np.asarray(decision.effort), DT_S, STEP_S)
    return decisions


def _first_left(decisions):
    """Index of the first decision that is not a step of the compiled move."""
    return next(i for i, d in enumerate(decisions) if d.input_index != MOVE_STEP)


def test_unknown_rule_is_refused(kick):
    _, tables, *_ = kick
    with pytest.raises(ConfigError, match="move_deviation"):
        CellController(tables, move_deviation="replan")
    limits = StateLimits.from_tables(tables)
    with pytest.raises(ConfigError, match="on_lost"):
        # A hold at the deviation would end the task there.
        Supervisor(CellController(tables), limits, DT_S, on_lost="hold",
                   move_deviation="fine_motion")
    with pytest.raises(ConfigError, match="move_deviation"):
        Supervisor(CellController(tables), limits, DT_S, on_lost="target",
                   move_deviation="nope")


def test_plant_equal_to_model_takes_the_same_decisions(kick):
    model, tables, start, target, _, _ = kick
    cells = _run_core(CellController(tables), model, start, target)
    fine = _run_core(CellController(tables, move_deviation="fine_motion"), model, start,
                     target)
    assert [(d.event, d.input_index, d.effort) for d in fine] == \
        [(d.event, d.input_index, d.effort) for d in cells]
    assert fine[-1].event is Event.ARRIVED


def test_a_deviation_ends_the_gross_motion_where_the_cells_would_replan(kick):
    _, tables, start, target, applied, heavy = kick
    cells_core = CellController(tables)
    k = _first_left(_run_core(cells_core, heavy, start, target))
    assert cells_core.move_deviations == 1 and 0 < k < len(applied)
    core = CellController(tables, move_deviation="fine_motion")
    decisions = _run_core(core, heavy, start, target)
    assert len(decisions) == k + 1                       # stopped at the deviation
    for decision, effort in zip(decisions[:k], applied):
        assert decision.input_index == MOVE_STEP
        np.testing.assert_array_equal(decision.effort, effort)
    last = decisions[k]
    assert (last.event, last.input_index, last.phase) == (Event.LOST, None, Phase.DEVIATED)
    assert (core.moves_started, core.move_deviations) == (1, 1)
    assert core.decide(tuple(start)).event is Event.NONE   # no target any more


def test_supervisor_hands_fine_motion_the_target_at_the_deviation(kick):
    _, tables, start, target, _, heavy = kick
    supervisor = Supervisor.from_tables(tables, on_lost="target",
                                        move_deviation="fine_motion")
    supervisor.on_target(0, tuple(target), "kick", 0.0)
    supervisor.on_handoff(-1, 0.0)
    state, outputs = start.copy(), []
    for step in range(60):
        out = supervisor.on_state(step * int(DT_S * 1e9), tuple(state), step * DT_S)
        outputs.extend(out)
        commands = [o for o in out if isinstance(o, Command)]
        if not commands:
            break
        effort = np.asarray(commands[-1].effort)
        assert np.all(np.abs(effort) <= tables.model.effort_limits * (1 + 1e-12))
        state = simulate(heavy, state, effort, DT_S, STEP_S)
    handoffs = [o for o in outputs if isinstance(o, Handoff)]
    assert len(handoffs) == 1
    np.testing.assert_allclose(handoffs[0].target, target)
    lost = [o for o in outputs if hasattr(o, "payload") and o.event is StatusEvent.LOST]
    assert len(lost) == 1 and lost[0].payload["phase"] == StatusPhase.RECOVERING.value
    assert not supervisor.gate.owner
    assert supervisor.core.move_deviations == 1
