import itertools

import numpy as np
import pytest

from cell_tables import (SINK, UNREACHABLE, DimensionError, DoubleIntegrator, PlanStatus,
                         SparseCellGrid, TransitionTable, compile_schedules, compute_transitions)
from cell_tables.models import double_integrator_min_time


def _graph_table(image):
    image = np.asarray(image, dtype=np.int32)
    share = np.ones(image.shape, np.float32)
    return TransitionTable(image=image, nominal_share=share, gen_images=image[:, :, None],
                           gen_probs=share[:, :, None])


def _random_graph(rng, n_cells, n_inputs):
    image = rng.integers(0, n_cells + 1, size=(n_cells + 1, n_inputs))
    image[SINK] = SINK
    image[rng.random(image.shape) < 0.1] = SINK
    return _graph_table(image)


def _brute_force(image, start, targets, max_switches, max_len, forbidden=()):
    """Shortest input sequence by enumeration (the independent oracle)."""
    n_inputs = image.shape[1]
    if start in targets:
        return 0
    for length in range(1, max_len + 1):
        for seq in itertools.product(range(n_inputs), repeat=length):
            switches = sum(a != b for a, b in zip(seq, seq[1:]))
            if max_switches is not None and switches > max_switches:
                continue
            cell, ok = start, True
            for k, u in enumerate(seq):
                cell = int(image[cell, u])
                if cell == SINK or cell in forbidden:
                    ok = False
                    break
                if cell in targets and k < length - 1:
                    ok = False  # reached earlier: a shorter sequence exists
                    break
            if ok and cell in targets:
                return length
    return UNREACHABLE


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("max_switches", [None, 0, 1, 2])
def test_compiler_matches_brute_force_on_small_graphs(seed, max_switches):
    rng = np.random.default_rng(seed)
    table = _random_graph(rng, n_cells=7, n_inputs=2)
    targets = [int(rng.integers(1, 8))]
    forbidden = [c for c in (int(rng.integers(1, 8)),) if c not in targets]
    schedules = compile_schedules(table, [targets], max_switches=max_switches,
                                  forbidden_cells=forbidden)
    for start in range(1, 8):
        expected = (UNREACHABLE if start in forbidden else
                    _brute_force(table.image, start, targets, max_switches, 8, forbidden))
        plan = schedules.plan(0, start)
        got = plan.steps if plan.status is PlanStatus.OK else (
            0 if plan.status is PlanStatus.AT_TARGET else UNREACHABLE)
        assert got == expected, (start, plan)
        if plan.status is PlanStatus.OK:
            assert max_switches is None or plan.switches <= max_switches
            assert not set(plan.cells[:-1]) & set(forbidden)


@pytest.mark.parametrize("seed", range(4))
def test_steps_to_go_fall_by_exactly_one_along_nominal_paths(seed):
    rng = np.random.default_rng(seed)
    table = _random_graph(rng, n_cells=30, n_inputs=4)
    schedules = compile_schedules(table, list(range(1, 31)), max_switches=None)
    fresh = schedules.fresh_prev_slot
    for slot in range(schedules.n_targets):
        for cell in range(1, 31):
            u, steps, nxt = schedules.lookup(slot, cell, fresh, 0)
            if steps > 0:
                assert nxt == table.image[cell, u]
                _, steps_next, _ = schedules.lookup(slot, nxt, u, 0)
                assert steps_next == steps - 1
            elif steps == UNREACHABLE:
                assert u == UNREACHABLE and nxt == SINK


def test_target_set_of_several_cells_and_slot_lookup():
    # 1 → 2 → 3 → 4 under input 0; input 1 stays.
    image = [[0, 0], [2, 1], [3, 2], [4, 3], [4, 4]]
    schedules = compile_schedules(_graph_table(image), [[3, 4], 4])
    assert schedules.slot_of({4, 3}) == 0 and schedules.slot_of(4) == 1
    assert schedules.slot_of(2) is None
    assert schedules.plan(0, 1).cells == (2, 3)
    assert schedules.plan(1, 1).cells == (2, 3, 4)
    assert schedules.plan(1, 4).status is PlanStatus.AT_TARGET
    assert schedules.plan(1, SINK).status is PlanStatus.OUTSIDE_SWATH


def test_bad_targets_raise():
    table = _graph_table([[0, 0], [1, 1]])
    with pytest.raises(DimensionError, match="expected ids"):
        compile_schedules(table, [5])
    with pytest.raises(DimensionError):
        compile_schedules(table, [])


def test_double_integrator_oracle():
    """Compiled minimum time against the closed form, within a bound set by Δt and cell size."""
    accel, dt_cell_s, n = 1.0, 0.2, 21
    grid = SparseCellGrid.uniform([-2, -2], [2, 2], [n, n])
    table, _, _ = compute_transitions(DoubleIntegrator(effort_limit_nm=accel), grid,
                                      dt_cell_s=dt_cell_s, integration_step_s=0.05,
                                      n_samples=8, progress=False, workers=0)
    schedules = compile_schedules(table, [grid.cell_of((0.0, 0.0))])
    centres = grid.centres()[1:]
    steps = schedules.steps_to_go[0, 1:, schedules.fresh_prev_slot, 0]
    t_star = double_integrator_min_time(centres[:, 0], centres[:, 1], accel)
    near = t_star < 2.0
    assert np.all(steps[near] >= 0), "every cell within 2 s of the origin must reach it"
    cell_size = 4.0 / n
    # Arrival anywhere in the target cell saves up to the time to cross it from rest, and the
    # centre-to-centre quantisation adds up to about one Δt each way.
    bound = 2 * dt_cell_s + 2 * np.sqrt(cell_size / accel)
    err = steps[near] * dt_cell_s - t_star[near]
    assert np.max(np.abs(err)) <= bound
    assert np.mean(np.abs(err)) <= 0.5 * bound


def _pendulum_transitions(tables, max_dwell_steps=1):
    """The mappings (one-Δt, cell-exit) of the default model on a small full box of pendulum
    cells (the default tables keep no transitions)."""
    grid = SparseCellGrid.uniform([-1.5, -6.0], [1.5, 6.0], [31, 25])
    transitions, _, _ = compute_transitions(
        tables.model, grid, dt_cell_s=tables.dt_cell_s,
        integration_step_s=tables.integration_step_s, n_samples=8, progress=False, workers=0,
        max_dwell_steps=max_dwell_steps)
    return grid, transitions


@pytest.mark.parametrize("max_dwell_steps", [1, 6])
def test_generalized_mapping_rows_are_distributions(default_tables, max_dwell_steps):
    tables, _, _ = default_tables
    _, transitions = _pendulum_transitions(tables, max_dwell_steps)
    probs = transitions.gen_probs
    assert np.allclose(probs.sum(axis=-1), 1.0, atol=1e-6)
    share = transitions.nominal_share[1:]
    assert np.all((share >= 0) & (share <= 1))
    # The nominal image is among the generalized images whenever its share is positive.
    gen = transitions.gen_images
    image = transitions.image
    has = (gen == image[:, :, None]).any(axis=-1)
    assert np.all(has[transitions.nominal_share > 0])
