"""The benchmark's closed-loop harness and its peers: limits, outcomes as values, a coarse
grid DP reaching every target. Deterministic; no timing is asserted."""

import numpy as np
import pytest

from cell_controller.offline.closed_loop import LoopSettings, RatioSummary, run_tasks, settle_times
from cell_controller.offline.peers import (GridDPController, SaturatedPD, compile_grid_dp,
                                           dp_box_for, grid_counts_for_budget)
from cell_tables.models import Pendulum
from cell_tables.optimum import rest_to_rest_optimum
from cell_tables.tasksets import RestToRestTask, random_tasks

MODEL = Pendulum()
TASKS = [RestToRestTask(-1.2, 0.9), RestToRestTask(0.6, -0.3), RestToRestTask(1.0, 1.1)]
SHORT = LoopSettings(window_s=1.5)


class NeverArrives:
    """A gross-motion controller that never hands off and asks for twice the limit."""

    has_handoff = True
    handoff_time_s = None

    def reset(self, target_state):
        pass

    def effort(self, t_s, state):
        return np.array([30.0 if state[0] < 0 else -30.0])


def test_pd_never_exceeds_the_limit_and_settles():
    outcomes = run_tasks(lambda: SaturatedPD(MODEL, 90.0, 16.0), MODEL, TASKS, SHORT)
    for o in outcomes:
        assert o.peak_effort <= MODEL.effort_limit_nm
        assert np.all(np.abs(o.efforts) <= MODEL.effort_limit_nm)
        assert o.settled and o.arrival_time_s <= o.settled_time_s
        assert np.allclose(o.states[-1], o.target_state, atol=0.03)


def test_batch_and_per_task_paths_agree():
    per_task = run_tasks(lambda: SaturatedPD(MODEL, 90.0, 16.0), MODEL, TASKS, SHORT)
    batch = run_tasks(SaturatedPD(MODEL, 90.0, 16.0), MODEL, TASKS, SHORT)
    for a, b in zip(per_task, batch):
        assert np.array_equal(a.states, b.states)
        assert a.settled_time_s == b.settled_time_s


def test_a_controller_that_never_arrives_is_not_settled():
    outcomes = run_tasks(NeverArrives, MODEL, TASKS, SHORT)
    assert all(o.arrival_time_s is None and o.settled_time_s is None for o in outcomes)
    # Its commands beyond the limit are reported as commanded, not hidden.
    assert max(o.peak_effort for o in outcomes) == 30.0
    summary = RatioSummary.of([None] * len(outcomes))
    assert summary.count == 0 and summary.median == float("inf")


def test_noise_is_seeded():
    noisy = LoopSettings(window_s=0.5, noise_position_std_rad=0.005, noise_seed=3)
    first = run_tasks(lambda: SaturatedPD(MODEL, 90.0, 16.0), MODEL, TASKS, noisy)
    again = run_tasks(lambda: SaturatedPD(MODEL, 90.0, 16.0), MODEL, TASKS, noisy)
    quiet = run_tasks(lambda: SaturatedPD(MODEL, 90.0, 16.0), MODEL, TASKS,
                      LoopSettings(window_s=0.5))
    assert all(np.array_equal(a.states, b.states) for a, b in zip(first, again))
    assert not all(np.array_equal(a.states, b.states) for a, b in zip(first, quiet))


def test_settle_times_for_good():
    settings = LoopSettings()
    times = np.arange(6) * 0.01
    states = np.array([[0.5, 0], [0.99, 0], [1.0, 0], [1.2, 0], [1.0, 0], [1.0, 0]])
    entry, settled = settle_times(times, states, (1.0, 0.0), settings)
    assert entry == 0.01 and settled == 0.04          # it left the box at 0.03
    entry, settled = settle_times(times, states[:4], (1.0, 0.0), settings)
    assert settled is None


def test_grid_budget():
    assert grid_counts_for_budget(1301, 1) == 101     # 101² bits = 1276 bytes
    assert grid_counts_for_budget(4 * 1301 * 8, 8) == 203
    assert grid_counts_for_budget(10, 1) == 7         # 49 ≤ 80 bits
    assert grid_counts_for_budget(2, 1) == 5          # never below 5²


def test_coarse_grid_dp_reaches_every_target():
    tasks = list(random_tasks(6, 11, position_range_rad=(-1.2, 1.2)))
    targets = np.unique([t.target_rad for t in tasks])
    box = dp_box_for(MODEL, (-1.2, 1.2))
    policy = compile_grid_dp(MODEL, targets, nodes_per_axis=101, box=box)
    assert policy.table_bytes == targets.size * ((101 * 101 + 7) // 8)
    outcomes = run_tasks(lambda: GridDPController(policy), MODEL, tasks,
                         LoopSettings(window_s=2.0))
    for task, o in zip(tasks, outcomes):
        optimum = rest_to_rest_optimum(MODEL, task.start_rad, task.target_rad).total_time_s
        assert o.settled, task
        assert o.settled_time_s >= optimum - 0.01     # no controller beats T* (10 ms grid)
        assert o.peak_effort <= MODEL.effort_limit_nm
    # The value function: 0 at the target at rest, unreachable outside its range.
    slot = 0
    assert policy.value_s[slot].min() == 0.0


def test_grid_dp_rejects_an_uncompiled_target():
    from cell_tables.errors import ConfigError
    policy = compile_grid_dp(MODEL, [0.3], nodes_per_axis=21, box=dp_box_for(MODEL, (-1, 1)))
    with pytest.raises(ConfigError):
        GridDPController(policy).reset((0.4, 0.0))


def test_cell_mapping_loop_on_the_default_tables(default_tables):
    from cell_controller.offline.closed_loop import cell_mapping_factory
    tables = default_tables[0]
    outcomes = run_tasks(cell_mapping_factory(tables, "generalized"), tables.model, TASKS[:2],
                         LoopSettings(window_s=2.5))
    for o in outcomes:
        assert o.peak_effort <= tables.model.effort_limits[0]
        assert o.arrival_time_s is not None
        assert o.settled_time_s is None or o.settled_time_s >= o.arrival_time_s


def test_cell_mapping_loop_is_the_nodes_handoff(default_tables):
    """The benchmark's loop is the node's Supervisor: decisions until ``arrived``, then fine
    motion commands that very state (one command per state, the protocol's handoff)."""
    from cell_controller.offline.closed_loop import CellMappingLoop

    tables = default_tables[0]
    loop = CellMappingLoop(tables, "generalized")
    [outcome] = run_tasks(lambda: loop, tables.model, TASKS[:1], LoopSettings(window_s=1.5))
    k = int(round(outcome.arrival_time_s / 0.01))
    assert loop.events[-1] == "arrived" and "arrived" not in loop.events[:-1]
    assert len(loop.events) == k + 1                   # Δt = the period: one decision each
    # Up to the arrival: the compiled move's law, step by step (cell_tables.pipeline.moves).
    move = tables.moves.find(tables.grid.cell_of(TASKS[0].start_state),
                             tables.slot_for_target(TASKS[0].target_state))
    np.testing.assert_array_equal(outcome.efforts[:k],
                                  tables.moves.efforts_nm(move, tables.model.effort_limits))
    assert loop.nodes.handoffs == [("cell_controller", -1),
                                   ("fine_motion", (k - 1) * 10_000_000)]
    # Every state commanded exactly once, by whichever side owned it.
    stamps = [stamp for stamp, _ in loop.nodes.commands]
    assert stamps == sorted(set(stamps)) and len(stamps) == len(outcome.efforts)


def test_rejected_target_is_held_where_it_is(default_tables):
    from cell_controller.offline.closed_loop import CellMappingLoop

    tables = default_tables[0]
    loop = CellMappingLoop(tables, "generalized")
    outside = RestToRestTask(-1.2, 9.0)                 # far outside the swath: rejected
    [outcome] = run_tasks(lambda: loop, tables.model, [outside], LoopSettings(window_s=0.5))
    assert loop.nodes.statuses[-1]["event"] == "rejected"
    assert outcome.arrival_time_s is None and not outcome.settled
    assert np.allclose(outcome.states[:, 0], -1.2, atol=1e-6)   # fine motion held on


def test_one_task_sequence_is_the_harness_run(default_tables):
    """run_sequence (bringup's lockstep, planner rule) and run_tasks agree on one task that
    takes effect at once."""
    from cell_controller.offline.closed_loop import (PlannerSettings, cell_mapping_factory,
                                                     run_sequence)

    tables = default_tables[0]
    task = TASKS[0]
    sequence = run_sequence(tables, tables.model, task.start_state, [task.target_state],
                            planner=PlannerSettings(first_activation_s=0.0,
                                                    activation_lead_s=0.0))
    [run] = sequence.tasks
    # Sent after the first state (fine motion held it), "at once" takes the next one.
    assert run.status == "succeeded" and run.activation_ns == 0
    assert run.started_ns == 10_000_000
    trip = type("Trip", (), {"start_state": tuple(sequence.states[1]),
                             "target_state": task.target_state})()
    # One period more than the sequence ran: the harness decides at a state only once it
    # steps past it, and the sequence ended on the arrival's state.
    window_s = round((sequence.stamps_ns[-1] - run.started_ns) * 1e-9, 9) + 0.01
    [outcome] = run_tasks(cell_mapping_factory(tables, "generalized"), tables.model, [trip],
                          LoopSettings(window_s=window_s))
    assert np.array_equal(outcome.states[:-1], sequence.states[1:])
    assert int(round(outcome.arrival_time_s * 1e9)) == run.arrival_ns - run.started_ns


@pytest.mark.slow
def test_side_by_side_smoke():
    """The benchmark's side-by-side run on a tiny random set: every controller reported on
    both task sets and plants, nothing beyond the limit, the Markdown table complete."""
    from conftest import DEFAULT_CONFIG

    from cell_controller.offline.node_benchmarks import side_by_side, side_by_side_markdown

    out = side_by_side(DEFAULT_CONFIG, seed=5, n_random=4, log=lambda _: None)
    sets = {r["task_set"] for r in out["results"]}
    assert sets == {"default_trips", "random_5"}
    kinds = {r["controller"].split(",")[0].split(" (")[0] for r in out["results"]}
    assert {"cell mapping", "saturated PD + gravity", "grid DP"} <= kinds
    for r in out["results"]:
        assert r["peak_effort_nm"] <= r["effort_limit_nm"]
        assert len(r["per_task"]) == r["n_tasks"]
        assert r["plant"] in ("model", "mismatch")
    pd = [r for r in out["results"] if r["controller"].startswith("saturated PD")]
    assert all(r["settled"]["count"] == r["n_tasks"] for r in pd)
    table = side_by_side_markdown(out)
    assert table.count("\n| ") == len(out["results"])     # one row each, after the header
