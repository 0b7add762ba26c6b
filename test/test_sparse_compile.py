"""The sparse 6-D compile on a small PUMA swath: inputs, schedules, local vs Dask bytes, files.

Oracles and invariants only (no timings). The swath is cut around a smooth synthetic move
between two rest configurations, so no OCP solve is needed.
"""

import dataclasses
import zipfile

import numpy as np
import pytest
from conftest import published_friction, puma_model

from cell_tables import SINK
from cell_tables.errors import ConfigError, TableFileError
from cell_tables.pipeline.design import SwathSpec
from cell_tables.pipeline.pipeline import SparseCompileOptions, compile_sparse_tables
from cell_tables.pipeline.schedules import (UNREACHABLE, compile_exit_cost_schedules,
                                            probability_matrices)
from cell_tables.pipeline.tablefile import load_sparse_tables, save_sparse_tables
from cell_tables.pipeline.transitions import compute_transitions, sobol_unit_points

START = np.array([-0.2, 1.0, -1.2])
TARGET = np.array([0.0, 1.2, -1.0])
REST = np.array([list(START) + [0.0] * 3, list(TARGET) + [0.0] * 3])
SPEC = SwathSpec(position_spacing_rad=(0.1,) * 3, velocity_spacing_rads=(2.0,) * 3,
                 velocity_zero_width_rads=(1.0,) * 3, position_margin_rad=(0.05,) * 3,
                 velocity_margin_rads=(0.5,) * 3, rest_position_radius_rad=(0.05,) * 3,
                 rest_velocity_radius_rads=(0.5,) * 3)
OPTIONS = SparseCompileOptions(integration_step_s=0.005, n_samples=8, chunk_cells=300,
                               refine_passes=0, progress=False,
                               target_position_radius_rad=(0.1,) * 3, workers=0)


def _samples():
    s = np.linspace(0.0, 1.0, 61)[:, None]
    duration_s = 0.3
    q = START + (TARGET - START) * (3 * s**2 - 2 * s**3)
    qd = (TARGET - START) * (6 * s - 6 * s**2) / duration_s
    return np.hstack([q, qd])


@pytest.fixture(scope="module")
def model():
    return puma_model()


@pytest.fixture(scope="module")
def compiled(model):
    tables, report = compile_sparse_tables(model, _samples(), REST, SPEC, OPTIONS)
    return tables, report


def test_eight_bang_bang_inputs(model):
    inputs = model.bang_bang_inputs()
    assert inputs.shape == (8, 3)
    np.testing.assert_array_equal(np.abs(inputs), np.broadcast_to(model.effort_limits, (8, 3)))
    assert len({tuple(np.sign(row)) for row in inputs}) == 8          # every sign pattern once


def test_sobol_set_is_seeded_and_in_the_unit_cube():
    a, b = sobol_unit_points(16, 6, seed=3), sobol_unit_points(16, 6, seed=3)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (16, 6) and np.all((a > 0) & (a < 1))
    assert not np.array_equal(a, sobol_unit_points(16, 6, seed=4))
    with pytest.raises(ConfigError):
        sobol_unit_points(12, 6, seed=0)


def test_swath_holds_targets_and_every_cell_reaches_them(compiled):
    tables, report = compiled
    grid, schedules = tables.grid, tables.generalized
    assert 200 < grid.n_cells < 20_000
    for slot, state in enumerate(REST):
        cell = grid.cell_of(state.tolist())
        assert cell != SINK and schedules.at_target[slot, cell]
        assert tables.slot_for_target(state.tolist()) == slot
        assert np.all(schedules.reachable(slot)[1:])
    assert report["passes"][0]["n_cells"] == grid.n_cells


@pytest.mark.parametrize("max_dwell_steps, with_handover", [(1, False), (6, False), (6, True)])
def test_expected_steps_satisfy_the_bellman_equation(model, compiled, max_dwell_steps,
                                                     with_handover):
    """Value 0 on the target set (or its hand-over steps), ≥ 1 more elsewhere, and one more
    sweep changes nothing: the chosen input attains the minimum over the 8 inputs of the
    one-step equation. With the cell-exit mapping a transition costs its mean dwell, a step
    into a target cell too, plus that cell's hand-over steps."""
    tables, _ = compiled
    grid = tables.grid
    transitions, exit_cost, dwell = compute_transitions(
        model, grid, dt_cell_s=OPTIONS.dt_cell_s, integration_step_s=OPTIONS.integration_step_s,
        n_samples=OPTIONS.n_samples, seed=OPTIONS.seed, chunk_cells=OPTIONS.chunk_cells,
        workers=0, progress=False, exit_targets=REST, max_dwell_steps=max_dwell_steps,
        exit_accel_rad_s2=OPTIONS.exit_accel_rad_s2,
        exit_penalty_steps=OPTIONS.exit_penalty_steps)
    sets = [[c for c in row if c] for row in tables.target_members.tolist()]
    rng = np.random.default_rng(7)
    handover = [rng.uniform(0.0, 20.0, len(s)) for s in sets] if with_handover else None
    schedules = compile_exit_cost_schedules(transitions, exit_cost, sets, dwell_steps=dwell,
                                            handover_steps=handover, tolerance_steps=1e-5)
    if max_dwell_steps == 1:          # the compile's own tables (one-Δt mapping)
        np.testing.assert_array_equal(schedules.best_input, tables.generalized.best_input)
    value = schedules.expected_steps.astype(np.float64)              # (T, rows)
    matrices = probability_matrices(transitions)
    for slot in range(len(sets)):
        goal = schedules.at_target[slot]
        terminal = np.zeros(goal.shape)
        if with_handover:
            terminal[sets[slot]] = handover[slot]
        np.testing.assert_allclose(value[slot][goal], terminal[goal], rtol=1e-6)
        assert np.all(value[slot][1:][~goal[1:]] >= 1 - 1e-6)
        v = value[slot].copy()
        v[0] = 0.0
        q = np.stack([matrices[u] @ v + dwell[:, u] + exit_cost[:, u, slot]
                      for u in range(8)], axis=1)                       # (rows, U)
        arrive = goal[transitions.image]                                # (rows, U)
        q = np.where(arrive, dwell + terminal[transitions.image], q)
        rows = np.flatnonzero(~goal)[1:]
        best = schedules.best_input[slot][rows]
        assert np.all(best >= 0)
        np.testing.assert_allclose(value[slot][rows], q[rows].min(axis=1), rtol=1e-4,
                                   atol=1e-3)
        np.testing.assert_allclose(q[rows, best], q[rows].min(axis=1), rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("max_dwell_steps", [1, 6])
def test_cell_exit_mapping_follows_each_point_until_it_leaves_its_cell(model, compiled,
                                                                       max_dwell_steps):
    """Oracle: a plain Δt-by-Δt loop. The centre's image is the first cell other than its own
    (its own only after ``max_dwell_steps``), and a transition's duration is its samples'
    mean number of steps; with one step it is the one-Δt mapping, every duration 1."""
    from cell_tables.models import simulate
    grid = compiled[0].grid
    kw = dict(dt_cell_s=OPTIONS.dt_cell_s, integration_step_s=OPTIONS.integration_step_s,
              n_samples=OPTIONS.n_samples, seed=OPTIONS.seed, chunk_cells=OPTIONS.chunk_cells,
              workers=0, progress=False)
    table, _, dwell = compute_transitions(model, grid, max_dwell_steps=max_dwell_steps, **kw)
    assert dwell.shape == (grid.n_cells + 1, 8)
    assert np.all((dwell[1:] >= 1.0) & (dwell[1:] <= max_dwell_steps))
    if max_dwell_steps == 1:
        np.testing.assert_array_equal(dwell, 1.0)
    else:
        assert dwell[1:].mean() > 1.05               # some points dwell in their cells
    inputs = model.bang_bang_inputs()
    unit = sobol_unit_points(OPTIONS.n_samples, 6, OPTIONS.seed)
    for cell in np.random.default_rng(2).integers(1, grid.n_cells + 1, 5):
        lower, upper = grid.lower_upper(np.array([cell]))
        points = np.vstack([0.5 * (lower + upper), lower + unit * (upper - lower)])
        for u in (0, 5):
            steps = []
            for point in points:
                state, k = point, 0
                while k < max_dwell_steps and (k == 0 or grid.cell_of(state.tolist()) == cell):
                    state = simulate(model, state, inputs[u], OPTIONS.dt_cell_s,
                                     OPTIONS.integration_step_s)
                    k += 1
                steps.append((grid.cell_of(state.tolist()), k))
            assert table.image[cell, u] == steps[0][0]
            assert dwell[cell, u] == pytest.approx(np.mean([k for _, k in steps[1:]]))


@pytest.mark.parametrize("max_dwell_steps", [1, 6])
@pytest.mark.parametrize("overrides", [{}, {"payload_kg": 2.0, **published_friction()}],
                         ids=["nominal", "payload_and_friction"])
def test_the_compiled_exit_mapping_gives_the_batched_one_bit_for_bit(compiled, max_dwell_steps,
                                                                     overrides, monkeypatch):
    """Oracle: the batched RK4 and look-ups (the path of every model without a compiled
    period). The arm under numba maps each point in one compiled call, and every array of
    the transitions is the same to the bit, the halo's and the exit costs' included."""
    pytest.importorskip("numba")
    from cell_tables.models import SerialArm
    numba_model = puma_model(evaluation="closed_form_numba", **overrides)
    grid = compiled[0].grid
    kw = dict(dt_cell_s=OPTIONS.dt_cell_s, integration_step_s=OPTIONS.integration_step_s,
              n_samples=OPTIONS.n_samples, seed=OPTIONS.seed, chunk_cells=OPTIONS.chunk_cells,
              workers=0, progress=False, exit_targets=REST, exit_accel_rad_s2=(19.0,) * 3,
              exit_penalty_steps=20.0, exit_halo_cells=1.5, halo_penalty_steps=2.0,
              max_dwell_steps=max_dwell_steps)
    compiled_calls, real = [], SerialArm.period_kernel_with
    monkeypatch.setattr(SerialArm, "period_kernel_with",
                        lambda self, *args: compiled_calls.append(real(self, *args))
                        or compiled_calls[-1])
    fused = compute_transitions(numba_model, grid, **kw)
    assert compiled_calls and all(c is not None for c in compiled_calls)   # the compiled path
    monkeypatch.setattr(SerialArm, "period_kernel_with", lambda self, *args: None)
    batched = compute_transitions(numba_model, grid, **kw)
    (fused_table, *fused_rest), (batched_table, *batched_rest) = fused, batched
    for name in ("image", "nominal_share", "gen_images", "gen_probs"):
        np.testing.assert_array_equal(getattr(fused_table, name), getattr(batched_table, name))
    for mine, theirs in zip(fused_rest, batched_rest):
        np.testing.assert_array_equal(mine, theirs)
    assert np.any(fused_rest[0][1:] > 0)              # samples left the swath, some by the halo


def test_local_pool_and_dask_cluster_give_the_same_bytes(model, tmp_path):
    distributed = pytest.importorskip("distributed")
    samples = _samples()
    local = dataclasses.replace(OPTIONS, workers=2)
    tables_local, _ = compile_sparse_tables(model, samples, REST, SPEC, local)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        dask = dataclasses.replace(OPTIONS, scheduler=cluster.scheduler_address)
        tables_dask, _ = compile_sparse_tables(model, samples, REST, SPEC, dask)
    a = save_sparse_tables(tables_local, tmp_path / "local.npz").read_bytes()
    b = save_sparse_tables(tables_dask, tmp_path / "dask.npz").read_bytes()
    assert a == b


def test_table_file_round_trip(compiled, tmp_path):
    tables, _ = compiled
    path = save_sparse_tables(tables, tmp_path / "puma.npz")
    loaded = load_sparse_tables(path)
    assert loaded.grid.same_as(tables.grid)
    np.testing.assert_array_equal(loaded.generalized.best_input, tables.generalized.best_input)
    # The file keeps the anticipated cell where a schedule applies an input; every decision,
    # in every cell for every target, is the compiled one.
    for slot in range(tables.generalized.n_targets):
        for cell in range(tables.grid.n_cells + 1):
            assert (loaded.generalized.lookup(slot, cell)
                    == tables.generalized.lookup(slot, cell))
    stored = loaded.generalized.image != SINK
    assert 0 < stored.sum() < stored.size
    np.testing.assert_array_equal(loaded.generalized.image[stored],
                                  tables.generalized.image[stored])
    np.testing.assert_array_equal(loaded.target_states, tables.target_states)
    assert loaded.model.params() == tables.model.params()
    assert loaded.dt_cell_s == tables.dt_cell_s and loaded.info == tables.info
    state = (REST[0] + [0.02, -0.01, 0.0, 0.1, 0.0, 0.0]).tolist()
    assert (loaded.generalized.lookup(1, loaded.grid.cell_of(state))
            == tables.generalized.lookup(1, tables.grid.cell_of(state)))


def test_corrupted_truncated_or_edited_files_are_refused(compiled, tmp_path):
    tables, _ = compiled
    path = save_sparse_tables(tables, tmp_path / "puma.npz")
    raw = path.read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(TableFileError, match="truncated or corrupted"):
        load_sparse_tables(truncated)
    # Edit one array member and re-zip it: readable, but the checksum no longer matches.
    edited = tmp_path / "edited.npz"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(edited, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "image_steps.npy":
                data = data[:-1] + bytes([data[-1] ^ 1])
            dst.writestr(item, data)
    with pytest.raises(TableFileError, match="checksum mismatch"):
        load_sparse_tables(edited)
    with pytest.raises(TableFileError, match="no such table file"):
        load_sparse_tables(tmp_path / "missing.npz")


def test_unreachable_marks_cells_that_never_leave(model):
    # A cell whose every sample stays put under every input is unreachable, never a loop.
    from cell_tables.pipeline.transitions import TransitionTable
    image = np.array([[0] * 8, [1] * 8, [2] * 8], np.int32)
    gen = np.zeros((3, 8, 1), np.int32)
    gen[1], gen[2] = 1, 2
    table = TransitionTable(image=image, nominal_share=np.ones((3, 8), np.float32),
                            gen_images=gen, gen_probs=np.ones((3, 8, 1), np.float32))
    schedules = compile_exit_cost_schedules(table, np.zeros((3, 8, 1), np.float32), [[2]])
    assert schedules.best_input[0].tolist() == [UNREACHABLE] * 3
    assert not schedules.reachable(0)[1] and schedules.reachable(0)[2]


def test_a_loop_no_input_leaves_is_unreachable_and_the_rest_converges(caplog):
    """Oracle: a deterministic chain 1 → 2 → 3 → 4 → 5 (the target) under input 0; cells 6
    and 7 map onto each other under both inputs (a loop no input leaves); cell 8 risks the
    loop under input 0 (half its samples to 7, half to the target) and joins the chain under
    input 1. Expected steps: 4, 3, 2, 1 on the chain, 2 from cell 8 by input 1; the loop is
    unreachable, found as such, and the iteration converges (it used to rise to 10⁶)."""
    from cell_tables.pipeline.transitions import TransitionTable
    n_rows = 9
    image = np.zeros((n_rows, 2), np.int32)
    gen = np.zeros((n_rows, 2, 2), np.int32)
    prob = np.zeros((n_rows, 2, 2), np.float32)

    def maps(cell, u, *images_probs):
        image[cell, u] = images_probs[0][0]
        for k, (to, p) in enumerate(images_probs):
            gen[cell, u, k], prob[cell, u, k] = to, p

    for cell in range(1, 5):
        maps(cell, 0, (cell + 1, 1.0))
        maps(cell, 1, (cell, 1.0))                 # stays put: never leaves
    maps(5, 0, (5, 1.0))
    maps(5, 1, (5, 1.0))
    for cell, other in ((6, 7), (7, 6)):
        maps(cell, 0, (other, 1.0))
        maps(cell, 1, (other, 1.0))
    maps(8, 0, (7, 0.5), (5, 0.5))
    maps(8, 1, (4, 1.0))
    table = TransitionTable(image=image, nominal_share=np.where(prob[:, :, 0] > 0,
                                                                prob[:, :, 0], 1.0),
                            gen_images=gen, gen_probs=prob)
    with caplog.at_level("INFO", logger="cell_tables.pipeline.schedules"):
        schedules = compile_exit_cost_schedules(table, np.zeros((n_rows, 2, 1), np.float32),
                                                [[5]], max_sweeps=2000)
    assert "no convergence" not in caplog.text
    best, steps = schedules.best_input[0], schedules.expected_steps[0]
    assert best[[6, 7]].tolist() == [UNREACHABLE] * 2
    assert best[[1, 2, 3, 4, 8]].tolist() == [0, 0, 0, 0, 1]
    np.testing.assert_allclose(steps[[1, 2, 3, 4, 8]], [4, 3, 2, 1, 2])


@pytest.mark.parametrize("horizon_steps", [None, 250.0, 150.0])
def test_a_leaky_loop_is_reachable_within_the_horizon_only(horizon_steps):
    """Oracle: cells 1 ⇄ 2, from 2 a share p = 0.01 of the samples reaches the target (3):
    E₁ = 1 + E₂, E₂ = 1 + (1 − p) E₁, so E₁ = 200 and E₂ = 199 steps (closed form). Within
    the horizon (the default 1000 steps, or 250) they are those; past it (150), no way."""
    from cell_tables.pipeline.transitions import TransitionTable
    p = 0.01
    image = np.array([[0], [2], [1], [3]], np.int32)
    gen = np.array([[[0, 0]], [[2, 0]], [[1, 3]], [[3, 0]]], np.int32)
    prob = np.array([[[1, 0]], [[1, 0]], [[1 - p, p]], [[1, 0]]], np.float32)
    table = TransitionTable(image=image, nominal_share=prob[:, :, 0], gen_images=gen,
                            gen_probs=prob)
    horizon = {} if horizon_steps is None else {"horizon_steps": horizon_steps}
    schedules = compile_exit_cost_schedules(table, np.zeros((4, 1, 1), np.float32), [[3]],
                                            **horizon)
    best, steps = schedules.best_input[0], schedules.expected_steps[0]
    if horizon_steps == 150.0:
        assert best[[1, 2]].tolist() == [UNREACHABLE] * 2
    else:
        assert best[[1, 2]].tolist() == [0, 0]
        # The iteration stops when a sweep changes no value by 10⁻³ step; from below, with
        # this loop's contraction 0.99 a sweep, it is then ~0.2 step short (0.1 %).
        assert np.all(steps[[1, 2]] <= [200.0, 199.0])
        np.testing.assert_allclose(steps[[1, 2]], [200.0, 199.0], rtol=2e-3)


def _mapping(model, grid, **halo):
    return compute_transitions(
        model, grid, dt_cell_s=OPTIONS.dt_cell_s, integration_step_s=OPTIONS.integration_step_s,
        n_samples=OPTIONS.n_samples, seed=OPTIONS.seed, chunk_cells=OPTIONS.chunk_cells,
        workers=0, progress=False, exit_targets=REST,
        exit_accel_rad_s2=OPTIONS.exit_accel_rad_s2,
        exit_penalty_steps=OPTIONS.exit_penalty_steps, **halo)[:2]


def test_halo_maps_leaving_samples_to_the_nearest_cell(model, compiled):
    """With a halo, samples leaving the swath near it land in a cell at the halo penalty:
    the shares still sum to 1, the sink's share only falls, and with an unbounded halo no
    sample is lost and the exit cost is the penalty times the share that left."""
    grid = compiled[0].grid
    plain, plain_cost = _mapping(model, grid)
    near, near_cost = _mapping(model, grid, exit_halo_cells=1.5, halo_penalty_steps=2.0)
    every, every_cost = _mapping(model, grid, exit_halo_cells=1e9, halo_penalty_steps=2.0)

    def sink_share(table):
        return np.where(table.gen_images == SINK, table.gen_probs, 0.0).sum(axis=-1)[1:]

    for table in (near, every):
        np.testing.assert_allclose(table.gen_probs[1:].sum(axis=-1), 1.0, atol=1e-6)
    assert np.all(sink_share(near) <= sink_share(plain) + 1e-6)
    assert sink_share(near).sum() < sink_share(plain).sum()
    np.testing.assert_array_equal(sink_share(every), 0.0)
    left = sink_share(plain)                                             # (N, U)
    np.testing.assert_allclose(every_cost[1:], 2.0 * np.broadcast_to(
        left[..., None], every_cost[1:].shape), atol=1e-5)
    # The centre images (the anticipated cells) are the plain ones.
    np.testing.assert_array_equal(near.image, plain.image)


def test_perturbed_starts_are_seeded_and_stay_near_the_start(compiled):
    from cell_tables.pipeline.growth import perturbed_starts
    grid = compiled[0].grid
    starts, slots = perturbed_starts(REST[:1], [1], grid, 4, 0.5, seed=7)
    again, _ = perturbed_starts(REST[:1], [1], grid, 4, 0.5, seed=7)
    np.testing.assert_array_equal(starts, again)
    assert starts.shape == (5, 6) and slots.tolist() == [1] * 5
    np.testing.assert_array_equal(starts[0], REST[0])
    half = 0.5 * grid.widths()[grid.cell_of(REST[0].tolist())]
    assert np.all(np.abs(starts - REST[0]) <= 0.5 * half + 1e-12)
    assert np.all(grid.cells_of(starts) == grid.cell_of(REST[0].tolist()))


def test_rollouts_follow_the_policy_and_growth_only_adds_cells(model, compiled):
    """A rollout from a target cell arrives at once; from the other rest state it applies the
    compiled input of the cell it is in at every step. Growth keeps the edges and every cell,
    and adds the cells around the visited states."""
    from cell_tables.models import simulate
    from cell_tables.pipeline.growth import rollout_policy
    tables, _ = compiled
    grid, schedules = tables.grid, tables.generalized
    kw = dict(dt_cell_s=OPTIONS.dt_cell_s, integration_step_s=OPTIONS.integration_step_s)
    at_target = rollout_policy(model, grid, schedules, REST[1:], [1], max_steps=5, **kw)
    assert at_target.arrived_step.tolist() == [0] and at_target.visited.shape == (0, 6)
    result = rollout_policy(model, grid, schedules, REST[:1], [1], max_steps=3, **kw)
    assert 1 <= result.visited.shape[0] <= 3
    np.testing.assert_array_equal(result.visited[0], REST[0])
    inputs = model.bang_bang_inputs()
    for a, b in zip(result.visited, result.visited[1:]):
        if grid.cell_of(a.tolist()) == SINK:
            continue                  # outside: the nearest cell's input (not checked here)
        u = schedules.best_input[1, grid.cell_of(a.tolist())]
        np.testing.assert_allclose(b, simulate(model, a, inputs[u], OPTIONS.dt_cell_s,
                                               OPTIONS.integration_step_s), atol=1e-12)
    grown_options = dataclasses.replace(OPTIONS, growth_rounds=1, growth_perturbed_starts=2,
                                        growth_max_steps=30)
    grown, report = compile_sparse_tables(model, _samples(), REST, SPEC, grown_options,
                                          rollout_starts=REST[:1], rollout_slots=[1])
    assert len(report["passes"]) == 2 and "rollouts" in report["passes"][-1]
    assert all(np.array_equal(a, b) for a, b in zip(grown.grid.edges, grid.edges))
    assert np.all(np.isin(grid.keys, grown.grid.keys))
    assert grown.grid.n_cells >= grid.n_cells
    first = report["passes"][0]["rollouts"]
    assert first["rollouts"] == 3 and first["visited_states"] >= 1
    with pytest.raises(ConfigError, match="rollout starts"):
        compile_sparse_tables(model, _samples(), REST, SPEC, grown_options)


@pytest.mark.parametrize("accel", [(19.0, 27.0, 85.0), (200.0, 200.0, 200.0)])
def test_braking_target_sets_add_the_cells_braking_stops_at_the_target(compiled, accel):
    """The target set along each joint's braking curve, against a per-cell, per-joint loop:
    within the position radius, a centre moving towards the target up to sqrt(2 a |e|) joins
    it; one moving away never does beyond the velocity radius."""
    from cell_tables.pipeline.pipeline import target_sets

    grid = compiled[0].grid
    position_radius, velocity_radius = (0.1,) * 3, (0.5,) * 3
    plain = target_sets(grid, REST, position_radius, velocity_radius)
    braking = target_sets(grid, REST, position_radius, velocity_radius, accel)
    centres = grid.centres()
    for rest, without, with_braking in zip(REST, plain, braking):
        expected = set(without)
        for cell in range(1, grid.n_cells + 1):
            inside = True
            for j in range(3):
                e, v = centres[cell, j] - rest[j], centres[cell, 3 + j]
                limit = velocity_radius[j]
                if e * v < 0.0:                              # towards the target
                    limit = max(limit, (2.0 * accel[j] * abs(e)) ** 0.5)
                inside &= abs(e) <= position_radius[j] + 1e-12 and abs(v) <= limit + 1e-12
            if inside:
                expected.add(cell)
        assert set(with_braking) == expected
        assert set(without) < set(with_braking)             # the curve adds cells here
        for cell in set(with_braking) - set(without):
            e, v = centres[cell, :3] - rest[:3], centres[cell, 3:]
            fast = np.abs(v) > 0.5 + 1e-12
            assert np.all(e[fast] * v[fast] < 0.0)          # only faster towards the target
