"""The C runtime (issue 18) against the Python core: the same decisions, bit for bit.

The library is compiled here with the system gcc (-std=c99 -Wall -Wextra -Werror -pedantic)
from export_c's output, driven through ctypes, and fed the same seeded states and targets
as a :class:`CellController`: random states over and beyond the swath (cell interiors,
exact edges, NaN and ±inf, the sink), walks along the compiled moves with skips and jumps,
and every state of closed-loop runs; for the pendulum's default tables and two small PUMA
swaths (one with compiled moves and the compile's halo). Every field of every decision and
every effort's bits must agree.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import subprocess

import numpy as np
import pytest
from conftest import compile_small_puma_swath, puma_model

from cell_controller.c_runtime import runtime_source_dir
from cell_controller.c_runtime.binding import (BATCH_FIELDS, EVENTS, INPUT_NONE, PHASES,
                                               TARGET_STATUSES, CRuntime, CRuntimeController)
from cell_controller.c_runtime.build import (C_FLAGS, CXX_FLAGS, build_shared_library, compiler,
                                             run_compiler)
from cell_controller.core.controller import CellController
from cell_controller.core.limits import StateLimits
from cell_controller.core.supervisor import Supervisor
from cell_controller.offline.closed_loop import LoopSettings, cell_mapping_factory, run_tasks
from cell_controller.offline.export_c import export_c
from cell_controller.offline.puma_benchmark import Move
from cell_tables.models import simulate
from cell_tables.pipeline.design import sample_trajectory
from cell_tables.pipeline.moves import EFFORT_TICKS, compile_moves, quantise_efforts
from cell_tables.errors import ConfigError
from cell_tables.pipeline.tablefile import table_meta

pytestmark = pytest.mark.skipif(not (shutil.which("gcc") and shutil.which("g++")),
                                reason="needs the system gcc and g++")

#: Random states per robot in the quick tests (the slow test runs 10⁶ per robot).
QUICK_STATES = 60_000
#: A new target (or a clear) every this many states on average.
TARGET_EVERY = 40

_PHASE_INDEX = {p: i for i, p in enumerate(PHASES)}
_EVENT_INDEX = {e: i for i, e in enumerate(EVENTS)}
_STATUS_INDEX = {s: i for i, s in enumerate(TARGET_STATUSES)}


# ----------------------------------------------------------------------------- fixtures
def _runtime(tables, checksum, cache):
    library, name = build_shared_library(tables, checksum, cache)
    return CRuntime(library, name)


@pytest.fixture(scope="module")
def c_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("c_runtime_cache")


@pytest.fixture(scope="module")
def pendulum(default_tables, c_cache):
    tables, path, _ = default_tables
    return tables, _runtime(tables, table_meta(path)["checksum_sha256"], c_cache)


@pytest.fixture(scope="module")
def puma(small_puma_tables, c_cache):
    path, tables = small_puma_tables
    return tables, _runtime(tables, table_meta(path)["checksum_sha256"], c_cache)


@pytest.fixture(scope="module")
def puma_moves_halo(c_cache):
    """Small PUMA tables around a two-arc law on joint 1, the law compiled as a move, and
    the compile's halo (1.5 cells, as config/puma560.yaml), so that every branch of the
    decision (moves, resynchronisation, the halo) runs in 6-D."""
    model = puma_model()
    start = np.array([0.0, 0.5, -0.8, 0.0, 0.0, 0.0])
    kick = np.zeros(3)
    kick[0] = 0.5 * model.effort_limits[0]
    gravity = model.gravity_effort(start[:3])
    law = np.vstack([np.tile(gravity + kick, (10, 1)), np.tile(gravity - kick, (10, 1))])
    applied = quantise_efforts(law, model.effort_limits) * (model.effort_limits / EFFORT_TICKS)
    state = start.copy()
    for effort in applied:
        state = simulate(model, state, effort, 0.01, 0.005)
    target = np.concatenate([state[:3], np.zeros(3)])
    samples = sample_trajectory(model, start, applied, 0.01, 0.001)
    tables = compile_small_puma_swath(samples, np.vstack([start, target]),
                                      exit_halo_cells=1.5)
    moves = compile_moves(model, CellController(tables).cell_of,
                          [("kick", start, tables.slot_for_target(target), law)], 0.005, 0.01)
    tables = dataclasses.replace(tables, moves=moves)
    return tables, _runtime(tables, "moves-halo", c_cache)


# ----------------------------------------------------------------------------- the oracle
def python_decisions(tables, states, targets, actions, move_deviation="cells"):
    """What :class:`CellController` decides for the sequence (as ``CRuntime.run_batch``):
    ((n,) target statuses, (n, 8) fields, (n, n_joints) efforts, zero without an input)."""
    core = CellController(tables, move_deviation=move_deviation)
    n, n_joints = len(states), tables.model.n_joints
    status = np.full(n, -1, np.int32)
    fields = np.empty((n, len(BATCH_FIELDS)), np.int32)
    efforts = np.zeros((n, n_joints))
    states_list, targets_list = states.tolist(), targets.tolist()
    for i, state in enumerate(states_list):
        if actions[i] == 1:
            status[i] = _STATUS_INDEX[core.set_target(targets_list[i])]
        elif actions[i] == 2:
            core.clear_target()
        d = core.decide(state)
        fields[i] = (_PHASE_INDEX[d.phase], _EVENT_INDEX[d.event],
                     INPUT_NONE if d.input_index is None else d.input_index, d.current_cell,
                     d.anticipated_cell, d.target_cell, d.steps_to_go, d.replans)
        if d.effort is not None:
            efforts[i] = d.effort
    return status, fields, efforts


def assert_same_decisions(tables, runtime, states, targets, actions, move_deviation="cells"):
    """C and Python over one sequence: 0 mismatches in any field or effort bit. Returns
    the Python fields (for the coverage checks of the callers)."""
    expected = python_decisions(tables, states, targets, actions, move_deviation)
    actual = runtime.run_batch(runtime.new_controller(move_deviation), states, targets,
                               actions)
    np.testing.assert_array_equal(actual[0], expected[0], err_msg="set_target statuses")
    rows = np.flatnonzero(np.any(actual[1] != expected[1], axis=1))
    assert rows.size == 0, (f"{rows.size} of {len(states)} decisions differ; first at "
                            f"{rows[0]}: state {states[rows[0]].tolist()}, C "
                            f"{dict(zip(BATCH_FIELDS, actual[1][rows[0]].tolist()))}, Python "
                            f"{dict(zip(BATCH_FIELDS, expected[1][rows[0]].tolist()))}")
    bits = np.flatnonzero(np.any(actual[2].view(np.uint64) != expected[2].view(np.uint64),
                                 axis=1))
    assert bits.size == 0, f"{bits.size} efforts differ; first at {bits[0]}"
    return expected[1]


# ----------------------------------------------------------------------------- inputs
def random_sequence(tables, rng, n):
    """Seeded states, targets and target actions over and beyond the swath.

    States: cell interiors; exact cell corners (edges, where the half-open rule decides);
    the swath's box widened by a fifth each side (mostly the sink in 6-D); a non-finite
    component (NaN, ±inf); the compiled moves' start states within and beyond the start
    tolerance; and walks along a move's anticipated cells with skips, repeats and jumps.
    Targets: the compiled targets exactly, rest positions anywhere in the targets' range,
    random states, non-finite or outside ones; sometimes a clear."""
    grid, d = tables.grid, tables.grid.n_dims
    n_joints = d // 2
    lower, upper = grid.lower_upper(np.arange(1, grid.n_cells + 1))
    box_lo = np.array([e[0] for e in grid.edges])
    box_hi = np.array([e[-1] for e in grid.edges])
    width = box_hi - box_lo
    kinds = rng.choice(6, size=n, p=[0.3, 0.15, 0.2, 0.05, 0.1, 0.2])
    states = np.empty((n, d))
    cells = rng.integers(0, grid.n_cells, n)
    interior = lower[cells] + rng.random((n, d)) * (upper[cells] - lower[cells])
    corner = np.where(rng.random((n, d)) < 0.5, lower[cells], upper[cells])
    wide = box_lo - 0.2 * width + rng.random((n, d)) * 1.4 * width
    states[:] = interior
    states[kinds == 1] = corner[kinds == 1]
    states[kinds == 2] = wide[kinds == 2]
    bad = np.flatnonzero(kinds == 3)
    states[bad, rng.integers(0, d, bad.size)] = rng.choice([np.nan, np.inf, -np.inf], bad.size)
    moves = tables.moves
    if moves is not None:
        tolerance = np.array(CellController.MOVE_START_TOLERANCE).repeat(n_joints)
        near = np.flatnonzero(kinds == 4)
        which = rng.integers(0, moves.n_moves, near.size)
        states[near] = (moves.start_states[which]
                        + rng.uniform(-1.5, 1.5, (near.size, d)) * tolerance)
        centres = grid.centres()
        walks = np.flatnonzero(kinds == 5)
        m, k = 0, 0
        for i in walks:                       # one move's cells in order, now and then off
            if k == 0 or rng.random() < 0.03:
                m, k = int(rng.integers(moves.n_moves)), 0
                states[i] = moves.start_states[m]
                k = 1
                continue
            _, cells_m = moves.steps_of(m)
            k = min(max(k + int(rng.choice([1, 1, 1, 1, 1, 1, 0, 2, -1, 3])), 0),
                    len(cells_m) - 1)
            states[i] = centres[cells_m[k]] if rng.random() > 0.02 else wide[i]
    else:
        states[kinds >= 4] = interior[kinds >= 4]
    actions = np.zeros(n, np.uint8)
    actions[rng.random(n) < 1.0 / TARGET_EVERY] = 1
    actions[rng.random(n) < 0.1 / TARGET_EVERY] = 2
    actions[0] = 1
    targets = np.zeros((n, d))
    compiled = tables.target_states
    q_lo, q_hi = compiled[:, :n_joints].min(axis=0), compiled[:, :n_joints].max(axis=0)
    target_kind = rng.choice(5, size=n, p=[0.35, 0.35, 0.1, 0.1, 0.1])
    targets[:] = compiled[rng.integers(0, len(compiled), n)]
    rest = np.flatnonzero(target_kind == 1)
    targets[rest, :n_joints] = q_lo + rng.random((rest.size, n_joints)) * (q_hi - q_lo)
    targets[rest, n_joints:] = 0.0
    targets[target_kind == 2] = interior[target_kind == 2]
    targets[target_kind == 3] = wide[target_kind == 3]
    odd = np.flatnonzero(target_kind == 4)
    targets[odd, rng.integers(0, d, odd.size)] = rng.choice([np.nan, np.inf], odd.size)
    if moves is not None:
        # A walk is along a move to its compiled target: that target is in effect.
        walks = np.flatnonzero(kinds == 5)
        starts = walks[np.isin(states[walks][:, 0], moves.start_states[:, 0])]
        for i in starts:
            m = int(np.flatnonzero(moves.start_states[:, 0] == states[i, 0])[0])
            actions[i], targets[i] = 1, compiled[moves.target_slots[m]]
    return states, targets, actions


def halo_nearest(tables, states, chunk=2000):
    """((n,) bool ties, (n,) int32 cells): for states in no grid cell, whether the nearest
    centres within the compile's halo tie, and the lowest-id nearest (the rule of
    SparseCellGrid.nearest_cells; SINK where none is within the halo), by brute force over
    every centre. A tie is common in 6-D: cells side by side on one axis share their centre
    on the others, and the max norm is often set by one of those."""
    grid = tables.grid
    ties = np.zeros(len(states), bool)
    cells = np.asarray(grid.cells_of(states), np.int32)
    halo = CellController._halo_of(tables)
    if halo <= 0.0:
        return ties, cells
    scale = np.median(grid.widths()[1:], axis=0)
    centres = grid.centres()[1:] / scale
    outside = np.flatnonzero((cells == 0) & np.all(np.isfinite(states), axis=1))
    for first in range(0, outside.size, chunk):
        rows = outside[first:first + chunk]
        distance = np.max(np.abs((states[rows] / scale)[:, None, :] - centres), axis=2)
        nearest = distance.min(axis=1)
        inside = nearest < halo
        at_nearest = distance == nearest[:, None]
        ties[rows] = inside & (at_nearest.sum(axis=1) > 1)
        cells[rows] = np.where(inside, np.argmax(at_nearest, axis=1) + 1, 0)
    return ties, cells


def _check_coverage(tables, fields):
    """The sequence reached every outcome it can on these tables (the test could fail)."""
    events = set(fields[:, 1].tolist())
    for event in ("planned", "on_plan", "replanned", "arrived", "lost", "none"):
        assert _EVENT_INDEX[next(e for e in EVENTS if e.value == event)] in events, event
    inputs = set(fields[:, 2].tolist())
    assert INPUT_NONE in inputs and 0 in inputs
    if tables.moves is not None:
        assert -1 in inputs                             # a compiled move's step


def _compiled_objects(tables, folder):
    """export_c's tables and runtime in ``folder``, each compiled with the issue's flags."""
    files = export_c(tables, folder, "pendulum")
    objects = []
    for source in (files.tables_c, folder / "cmc_runtime.c"):
        obj = folder / (source.stem + ".o")
        run_compiler([compiler(), *C_FLAGS, "-O2", "-c", source, "-I", folder, "-o", obj])
        objects.append(obj)
    return objects


# ----------------------------------------------------------------------------- tests
def test_the_runtime_builds_warning_free_as_c99(pendulum, tmp_path):
    """The issue's flags (every warning an error), the generated tables included; a
    mutable global would show as .data or .bss."""
    tables, _ = pendulum
    objects = _compiled_objects(tables, tmp_path)
    sizes = subprocess.run(["size", "-A", *objects], capture_output=True, text=True,
                           check=True).stdout
    for line in sizes.splitlines():
        parts = line.split()
        if parts and parts[0] in (".data", ".bss"):
            assert int(parts[1]) == 0, f"mutable global in {line}"
    undefined = subprocess.run(["nm", "-u", objects[1]], capture_output=True, text=True,
                               check=True).stdout.split()
    assert not any(s in undefined for s in ("malloc", "free", "pow", "sqrt", "fabs",
                                            "copysign")), undefined


@pytest.mark.parametrize("robot", ["pendulum", "puma", "puma_moves_halo"])
@pytest.mark.parametrize("move_deviation", ["cells", "fine_motion"])
def test_random_states_decide_as_python(robot, move_deviation, request):
    tables, runtime = request.getfixturevalue(robot)
    rng = np.random.default_rng(18)
    states, targets, actions = random_sequence(tables, rng, QUICK_STATES // 2)
    fields = assert_same_decisions(tables, runtime, states, targets, actions, move_deviation)
    _check_coverage(tables, fields)


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["pendulum", "puma_moves_halo"])
def test_a_million_random_states_decide_as_python(robot, request):
    """10⁶ per robot (the plain small PUMA swath takes no branch the one with a compiled move
    and the halo does not: the quick test covers it)."""
    tables, runtime = request.getfixturevalue(robot)
    rng = np.random.default_rng(1818)
    states, targets, actions = random_sequence(tables, rng, 10 ** 6)
    assert_same_decisions(tables, runtime, states, targets, actions)


def test_cells_of_states_are_the_grids(pendulum, puma_moves_halo):
    """State → cell over 3·10⁴ seeded states per robot: the grid's, and in the halo the
    nearest centre, the lowest id of equally near ones (a brute force over every centre),
    as the Python core's, ties included."""
    for tables, runtime in (pendulum, puma_moves_halo):
        states, _, _ = random_sequence(tables, np.random.default_rng(5), 30_000)
        ties, lowest = halo_nearest(tables, states)
        core = CellController(tables)
        python = np.array([core.cell_of(s) for s in states.tolist()])
        actual = np.array([runtime.cell_of(s) for s in states.tolist()])
        np.testing.assert_array_equal(actual, lowest)
        np.testing.assert_array_equal(python, lowest)
        if core.halo_cells > 0:
            halo = (tables.grid.cells_of(states) == 0) & (actual != 0)
            assert halo.sum() > 300 and ties.sum() > 30     # both kinds were met


def test_target_selection_is_pythons(pendulum):
    """Every compiled target, midpoints between neighbouring ones (near-ties of the
    distance) and random rest targets, approached from below, above and at rest."""
    tables, runtime = pendulum
    compiled = tables.target_states
    q = np.sort(compiled[:, 0])
    rng = np.random.default_rng(7)
    positions = np.concatenate([q, 0.5 * (q[1:] + q[:-1]), rng.uniform(q[0], q[-1], 3000)])
    checked = 0
    for position in positions.tolist():
        target = (position, 0.0)
        for approach in (None, (position - 0.5, 0.0), (position + 0.5, 0.0), target,
                         (math.nan, 0.0)):
            expected = tables.slot_for_target(
                target, approach_from=approach,
                tolerance_rad=CellController.APPROACH_TOLERANCE_RAD if approach else 0.0)
            actual = runtime.slot_for_target(
                target, approach, CellController.APPROACH_TOLERANCE_RAD if approach else 0.0)
            assert actual == (-1 if expected is None else expected), (target, approach)
            checked += 1
    assert checked > 15_000


def _closed_loop_states(tables, plant, tasks, window_s):
    """Every state the controller saw in closed-loop runs through the nodes' supervisor
    (:func:`run_tasks` with this package's controller), each with its task's target."""
    outcomes = run_tasks(cell_mapping_factory(tables, "generalized"), plant, tasks,
                         LoopSettings(window_s=window_s))
    states, targets, actions = [], [], []
    for task, outcome in zip(tasks, outcomes):
        states.append(outcome.states)
        targets.append(np.tile(task.target_state, (len(outcome.states), 1)))
        action = np.zeros(len(outcome.states), np.uint8)
        action[0] = 1
        actions.append(action)
    return np.vstack(states), np.vstack(targets), np.concatenate(actions)


def test_closed_loop_runs_decide_as_python(pendulum, puma):
    """A demo-like run per robot (the pendulum's compiled moves on the model and on a 20 %
    heavier plant, which deviates and replans; the PUMA's small swath), every state of it
    through both. (Recordings in build/ are not in the tree; the runs are made here.)"""
    tables, runtime = pendulum
    moves = tables.moves
    tasks = [Move(moves.names[m], tuple(moves.start_states[m]),
                  tuple(tables.target_states[moves.target_slots[m]]))
             for m in range(0, moves.n_moves, 8)]
    total = 0
    for plant in (tables.model, tables.model.with_params(payload_kg=0.2)):
        states, targets, actions = _closed_loop_states(tables, plant, tasks, 0.8)
        fields = assert_same_decisions(tables, runtime, states, targets, actions)
        total += len(states)
    assert _EVENT_INDEX[EVENTS[3]] in set(fields[:, 1].tolist())     # the heavy one replans
    tables, runtime = puma
    rest = tables.target_states
    tasks = [Move("out", tuple(rest[0]), tuple(rest[1])), Move("back", tuple(rest[1]),
                                                                tuple(rest[0]))]
    states, targets, actions = _closed_loop_states(tables, tables.model, tasks, 1.0)
    assert_same_decisions(tables, runtime, states, targets, actions)
    assert total + len(states) > 800


def test_the_node_adapter_decides_as_python(pendulum):
    """CRuntimeController (what the node's backend c runs) gives the Python controller's
    Decision tuples, nominal cells included, over a seeded sequence."""
    tables, runtime = pendulum
    states, targets, actions = random_sequence(tables, np.random.default_rng(3), 5000)
    python, c = CellController(tables), CRuntimeController(tables, runtime)
    for state, target, action in zip(states.tolist(), targets.tolist(), actions.tolist()):
        if action == 1:
            assert c.set_target(target) is python.set_target(target)
        elif action == 2:
            c.clear_target(), python.clear_target()
        assert c.decide(state) == python.decide(state)
        assert (c.phase, c.replans, c.lost_move_step) == (python.phase, python.replans,
                                                          python.lost_move_step)


def test_a_policy_switch_keeps_the_c_backend(pendulum):
    """The supervisor's policy switch (``ros2 param set policy``) builds a controller of the
    core's own kind: on the C backend the nominal schedules are refused, naming the backend,
    and the C controller stays in charge (it used to be replaced by a Python one)."""
    tables, runtime = pendulum
    core = CRuntimeController(tables, runtime)
    supervisor = Supervisor(core, StateLimits.from_tables(tables), tables.dt_cell_s)
    with pytest.raises(ConfigError, match="C backend runs the generalized schedules only"):
        supervisor.set_policy("nominal")
    supervisor.set_policy("generalized")
    assert supervisor.core is core
    fresh = core.with_policy("generalized")
    assert type(fresh) is CRuntimeController and fresh is not core
    assert type(CellController(tables).with_policy("generalized")) is CellController


def test_fixed_point_states_decide_as_their_doubles(pendulum):
    tables, runtime = pendulum
    rng = np.random.default_rng(11)
    states, targets, actions = random_sequence(tables, rng, 4000)
    fixed = np.clip(np.nan_to_num(np.rint(states * 2 ** 16)), -2 ** 31, 2 ** 31 - 1)
    as_double = fixed * 2.0 ** -16
    ctrl_fixed, ctrl_double = runtime.new_controller(), runtime.new_controller()
    for f, s, t, a in zip(fixed, as_double, targets, actions):
        if a == 1:
            runtime.set_target(ctrl_fixed, t), runtime.set_target(ctrl_double, t)
        elif a == 2:
            runtime.clear_target(ctrl_fixed), runtime.clear_target(ctrl_double)
        one, two = runtime.decide_fixed(ctrl_fixed, f), runtime.decide(ctrl_double, s)
        assert bytes(one) == bytes(two)


def test_safety_rules_of_one_decision(pendulum, tmp_path):
    """cmc_step refuses what the supervisor refuses (non-finite, implausible: the
    StateLimits rule, as its oracle), stale and out-of-order states, with zero effort."""
    import ctypes

    from cell_controller.c_runtime.binding import DecisionStruct

    tables, runtime = pendulum
    lib = runtime.lib
    limits = StateLimits.from_tables(tables)

    class Guard(ctypes.Structure):
        _fields_ = [("max_age_ns", ctypes.c_int64), ("last_stamp_ns", ctypes.c_int64),
                    ("has_last", ctypes.c_int32), ("effort_clamped", ctypes.c_int32)]

    lib.cmc_step.restype = ctypes.c_int
    lib.cmc_step.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64,
                             ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    ctrl, guard = runtime.new_controller(), Guard()
    lib.cmc_guard_init(ctypes.byref(guard), ctypes.c_int64(50_000_000))
    target = tuple(tables.target_states[0])
    runtime.set_target(ctrl, target)
    effort = (ctypes.c_double * 1)()
    decision = DecisionStruct()

    def step(stamp_ns, now_ns, state):
        values = (ctypes.c_double * 2)(*state)
        return lib.cmc_step(ctypes.byref(ctrl), ctypes.byref(guard), stamp_ns, now_ns, values,
                            effort, ctypes.byref(decision))

    rng = np.random.default_rng(2)
    lo, hi = np.array(limits.plausible_lo + (-limits.plausible_velocity_abs[0],)), np.array(
        limits.plausible_hi + limits.plausible_velocity_abs)
    outcomes = set()
    stamp = 0
    for state in (lo - 0.5 * (hi - lo) + rng.random((3000, 2)) * 2 * (hi - lo)).tolist():
        stamp += 10_000_000
        outcome = step(stamp, stamp, state)
        implausible = limits.implausible(state) is not None
        assert (outcome == 2) == implausible, (state, outcome)
        outcomes.add(outcome)
        if outcome != 0 or decision.input_index == INPUT_NONE:
            assert effort[0] == 0.0
        else:
            assert effort[0] == decision.effort[0] and abs(effort[0]) <= 15.0
    assert outcomes == {0, 2}
    good = tuple(tables.grid.centres()[tables.grid.cell_of(target)])
    assert step(stamp + 5, stamp + 5, good) == 0
    assert step(stamp + 6, stamp + 6, (math.nan, 0.0)) == 1 and effort[0] == 0.0
    assert step(stamp + 5, stamp + 7, good) == 3 and effort[0] == 0.0      # not newer
    assert step(stamp + 10, stamp + 10 + 60_000_000, good) == 4             # stale
    assert step(stamp + 20, stamp + 20, good) == 0


def test_the_cpp_example_loop_builds_and_commands_the_plant(pendulum, tmp_path):
    """The ~50-line C++ update() example, built with g++: it accepts a target and writes
    the efforts the Python controller decides along a closed-loop run."""
    tables, _ = pendulum
    objects = _compiled_objects(tables, tmp_path)
    program = tmp_path / "example"
    run_compiler([compiler("g++"), *CXX_FLAGS, "-O2", "-I", tmp_path,
                  '-DCMC_EXAMPLE_HEADER="cmc_tables_pendulum.h"',
                  "-DCMC_EXAMPLE_TABLES=cmc_tables_pendulum",
                  runtime_source_dir() / "cmc_example_update.cpp", *objects, "-o", program])
    moves = tables.moves
    task = Move("m", tuple(moves.start_states[0]),
                tuple(tables.target_states[moves.target_slots[0]]))
    states, _, _ = _closed_loop_states(tables, tables.model, [task], 0.6)
    lines = [f"0 {float(task.target_state[0])!r} {float(task.target_state[1])!r}"] + [
        f"{(k + 1) * 10_000_000} {s[0]!r} {s[1]!r}" for k, s in enumerate(states.tolist())]
    out = subprocess.run([program], input="\n".join(lines) + "\n", capture_output=True,
                         text=True, check=True).stdout.splitlines()
    assert out[0] == "target accepted"
    core = CellController(tables)
    core.set_target(task.target_state)
    handed_over = False
    for line, state in zip(out[1:], states.tolist()):
        d = core.decide(state)
        expected = d.effort[0] if d.input_index is not None else 0.0
        assert float(line.split()[0]) == expected
        handed_over |= line.endswith("handover")
        if d.input_index is None:
            break
    assert handed_over


@pytest.mark.ros
def test_the_node_with_backend_c_decides_as_the_python_core(ros_context, default_tables,
                                                            tmp_path, monkeypatch):
    """The demo's nodes through real rclpy, cell_controller with ``backend: c`` (built at
    start-up into a cache folder): the tasks succeed, and every recorded decision
    re-simulates equal through the Python core's supervisor and through the C runtime
    (``resimulate``, ``--backend c``)."""
    from cell_controller.c_runtime.binding import CRuntimeController
    from cell_controller.offline.resimulate import resimulate
    from sim_plant.bringup import build_nodes, run_until_done

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    tables, path, _ = default_tables
    tasks = tmp_path / "tasks.yaml"
    tasks.write_text("joints: [pendulum_joint]\ntimeout_s: 4.0\nsettle: true\ntasks:\n"
                     "  - {name: up, position: [0.3]}\n  - {name: down, position: [-0.9]}\n"
                     "  - {name: between, position: [0.6411]}\n")
    recording = tmp_path / "run.mcap"
    nodes = build_nodes(path, tasks, context=ros_context, record=recording,
                        extra_overrides={"cell_controller": {"backend": "c"}})
    try:
        assert isinstance(nodes["cell_controller"].supervisor.core, CRuntimeController)
        assert run_until_done(nodes, 120, context=ros_context)
        results = list(nodes["task_planner"].results)
    finally:
        for node in reversed(list(nodes.values())):
            node.destroy_node()
    assert [r["status"] for r in results] == ["succeeded"] * 3, results
    assert list((tmp_path / "cache").rglob("libcmc_pendulum.so"))
    result = resimulate(recording, tables)
    assert result.agrees, result.divergence
    assert result.decisions > 50
    # And through the C runtime again (resimulate --backend c, as on the demo's recordings).
    again = resimulate(recording, tables, backend="c", tables_file=path)
    assert again.agrees and again.decisions == result.decisions, again.divergence
