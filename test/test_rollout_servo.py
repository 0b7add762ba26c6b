"""The rollout servo (no ROS): policy improvement over its base servo on the PUMA, the double
integrator's bang-bang time as a lower bound, effort limits, and its period from the tables."""

import pickle

import numpy as np
import pytest

from cell_controller.core.fine_motion_laws import (law_of, make_fine_motion, make_gains,
                                                    with_period)
from cell_controller.core.rollout_servo import RolloutServoController, RolloutServoGains
from cell_controller.offline.closed_loop import LoopSettings, run_tasks
from cell_controller.offline.puma_benchmark import FineMotionOnly, Move
from cell_tables.errors import CellMappingError
from test_time_optimal_servo import UnitMassJoints
from conftest import puma_model

BOX = dict(settle_position_tol_rad=0.03, settle_velocity_tol_rads=0.05)
TARGET = np.array([0.0, 1.2, -1.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def arm():
    return puma_model()


def _settled_times(plant, law, moves, window_s=1.0):
    gains = make_gains(law, **BOX)
    outcomes = run_tasks(lambda: FineMotionOnly(plant, gains), plant, moves,
                         LoopSettings(window_s=window_s))
    return np.array([np.inf if o.settled_time_s is None else o.settled_time_s
                     for o in outcomes])


def _moving_starts(seed, n):
    """Seeded states of a PUMA handoff: within a cell and a half of the target, moving."""
    rng = np.random.default_rng(seed)
    return [Move(f"start_{k}", tuple(TARGET + np.concatenate(
        [rng.uniform(-0.15, 0.15, 3), rng.uniform(-1.5, 1.5, 3)])), tuple(TARGET))
        for k in range(n)]


@pytest.mark.parametrize("seed", [0, 1])
def test_never_slower_than_its_base_servo_from_moving_states(arm, seed):
    # Policy improvement: the base servo's own effort is a candidate, so on the model the
    # rollout settles no later than the base (up to a period: its rollouts take 10 ms RK4
    # steps, the plant 1 ms), and where the base overshoots on the coupling it is faster.
    moves = _moving_starts(seed, 8)
    base = _settled_times(arm, "time_optimal_servo", moves)
    rollout = _settled_times(arm, "rollout_servo", moves)
    assert np.all(np.isfinite(base)) and np.all(np.isfinite(rollout))
    assert np.all(rollout <= base + 0.01 + 1e-9), (rollout, base)
    assert np.sum(rollout < base - 1e-9) >= len(moves) // 2, (rollout, base)


@pytest.mark.parametrize("seed", [0, 1])
def test_double_integrator_no_faster_than_bang_bang(seed):
    # Oracle (a lower bound no law can beat): joint j from rest must cover |e| − 0.03 rad and
    # end below 0.05 rad/s; at ±a that takes at least 2·sqrt((|e| − 0.03)/a) − 0.05/a.
    # The rollout is no slower than the base servo there either.
    plant = UnitMassJoints()
    rng = np.random.default_rng(seed)
    error = rng.uniform(0.05, 0.4, 3) * rng.choice([-1.0, 1.0], 3)
    move = Move("di", tuple(np.zeros(6)), tuple(np.concatenate([error, np.zeros(3)])))
    accel = np.asarray(plant.accel_limits, float)
    lower_bound_s = float(np.max(2.0 * np.sqrt((np.abs(error) - BOX["settle_position_tol_rad"])
                                               / accel)
                                 - BOX["settle_velocity_tol_rads"] / accel))
    rollout = _settled_times(plant, "rollout_servo", [move])[0]
    base = _settled_times(plant, "time_optimal_servo", [move])[0]
    assert lower_bound_s - 0.01 <= rollout <= base + 0.01     # 0.01: the 10 ms instants


def test_efforts_within_limits_and_the_base_effort_once_settled(arm):
    controller = make_fine_motion(arm, make_gains("rollout_servo", **BOX))
    assert isinstance(controller, RolloutServoController)
    assert law_of(controller.gains) == "rollout_servo"
    rng = np.random.default_rng(4)
    lo, hi = (np.asarray(v) for v in arm.position_limits_rad)
    for _ in range(20):
        state = np.concatenate([rng.uniform(lo, hi), rng.uniform(-8.0, 8.0, 3)])
        effort = controller.effort(state, TARGET)
        assert np.all(np.isfinite(effort))
        assert np.all(np.abs(effort) <= arm.effort_limits + 1e-9)
    near = TARGET + np.array([0.01, -0.01, 0.005, 0.02, 0.0, -0.02])
    base = make_fine_motion(arm, make_gains("time_optimal_servo", **BOX))
    np.testing.assert_allclose(controller.effort(near, TARGET), base.effort(near, TARGET),
                               atol=1e-9)


@pytest.mark.parametrize("bad, match", [
    (dict(horizon_steps=0), "horizon_steps"),
    (dict(horizon_steps=2.5), "horizon_steps"),
    (dict(rollout_step_s=0.003), "period_s / rollout_step_s"),
    (dict(coupling_bound="worst_case"), "coupling_bound"),
])
def test_bad_gains_are_refused(arm, bad, match):
    with pytest.raises(CellMappingError, match=match):
        RolloutServoController(arm, RolloutServoGains(**bad))


def test_the_period_comes_from_the_tables(arm):
    plain = make_gains("computed_torque")
    assert with_period(plain, 0.02) is plain                  # no period: unchanged
    # The time-optimal servo takes it too: its disturbance observer's Δt.
    assert with_period(make_gains("time_optimal_servo"), 0.02).period_s == 0.02
    gains = with_period(make_gains("rollout_servo"), 0.02)
    assert gains.period_s == 0.02 and gains.rollout_step_s == 0.01
    assert make_fine_motion(arm, gains).gains.period_s == 0.02   # built (and warmed up)


# --------------------------------------------------------------------------- the fused kernel
FRICTION = dict(viscous_friction_nms=(4.0, 3.0, 2.0), coulomb_friction_pos_nm=(5.0, 4.0, 3.0),
                coulomb_friction_neg_nm=(6.0, 2.0, 3.0))


def _equality_states(seed, n):
    """Seeded states around TARGET: a handoff's (a cell and a half, moving; half of them),
    far ones (anywhere in the travel, up to 4 rad/s; a third) and settled ones (in the box)."""
    rng = np.random.default_rng(seed)
    lo, hi = (np.asarray(v) for v in puma_model().position_limits_rad)
    tolerance = np.repeat([BOX["settle_position_tol_rad"], BOX["settle_velocity_tol_rads"]], 3)
    states = []
    for k in range(n):
        kind = k % 6
        if kind < 3:
            offset = np.concatenate([rng.uniform(-0.15, 0.15, 3), rng.uniform(-1.5, 1.5, 3)])
            states.append(TARGET + offset)
        elif kind < 5:
            states.append(np.concatenate([rng.uniform(lo, hi), rng.uniform(-4.0, 4.0, 3)]))
        else:
            states.append(TARGET + rng.uniform(-0.9, 0.9, 6) * tolerance)
    return np.array(states)


@pytest.fixture(scope="module")
def fused_and_numpy(arm):
    gains = RolloutServoGains(**BOX)
    return (RolloutServoController(arm, gains),
            RolloutServoController(arm, gains, fused=False))


def test_fused_batched_decisions_are_the_numpy_paths(fused_and_numpy):
    # Oracle: the numpy path (fused=False): the same candidate, its effort to 1e-9.
    fused, numpy_path = fused_and_numpy
    assert fused.fused and not numpy_path.fused
    states = _equality_states(11, 240)
    efforts, index = fused.decisions(states, TARGET)
    expected, expected_index = numpy_path.decisions(states, TARGET)
    np.testing.assert_array_equal(index, expected_index)
    np.testing.assert_allclose(efforts, expected, rtol=0.0, atol=1e-9)
    np.testing.assert_array_equal(fused.efforts_many(states, TARGET), efforts)
    # The states exercise the law's branches: the base servo's own effort and bang-bang ones.
    assert np.sum(index == 0) >= 40 and np.sum(index > 0) >= 20, np.bincount(index)


def test_fused_single_state_efforts_are_the_numpy_paths(fused_and_numpy):
    fused, numpy_path = fused_and_numpy
    states = _equality_states(12, 210)
    expected, expected_index = numpy_path.decisions(states, TARGET)
    for k, state in enumerate(states):
        effort = fused.effort(state, TARGET)
        efforts, index = fused.decisions(state[None], TARGET)
        assert index[0] == expected_index[k], k
        np.testing.assert_array_equal(effort, efforts[0])
        np.testing.assert_allclose(effort, expected[k], rtol=0.0, atol=1e-9)
        if k % 10 == 0:                                 # the numpy single-state path itself
            np.testing.assert_allclose(effort, numpy_path.effort(state, TARGET), rtol=0.0,
                                       atol=1e-9)
    assert np.sum(expected_index > 0) >= 20


@pytest.mark.parametrize("plant_params, fields", [
    (FRICTION, {}),                                          # friction in the law's model
    ({}, dict(usable_acceleration_rads2=(40.0, 30.0, 60.0))),
    ({}, dict(rollout_step_s=0.005))])                        # 2 RK4 steps a period
def test_fused_decisions_are_the_numpy_paths_for_other_models_and_gains(arm, plant_params,
                                                                         fields):
    plant = arm.with_params(**plant_params)
    gains = RolloutServoGains(**{**BOX, **fields})
    fused = RolloutServoController(plant, gains)
    numpy_path = RolloutServoController(plant, gains, fused=False)
    assert fused.fused
    states = _equality_states(13, 120)
    efforts, index = fused.decisions(states, TARGET)
    expected, expected_index = numpy_path.decisions(states, TARGET)
    np.testing.assert_array_equal(index, expected_index)
    np.testing.assert_allclose(efforts, expected, rtol=0.0, atol=1e-9)
    assert np.any(index > 0)


def test_fused_best_candidates_are_the_numpy_paths(fused_and_numpy, arm):
    fused, numpy_path = fused_and_numpy
    rng = np.random.default_rng(14)
    states = _equality_states(15, 30)
    candidates = rng.uniform(-1.2, 1.2, (30, 5, 3)) * arm.effort_limits   # some saturate
    best = fused.best_candidates(states, TARGET, candidates)
    np.testing.assert_array_equal(best, numpy_path.best_candidates(states, TARGET, candidates))
    assert len(set(best.tolist())) > 1


def test_without_a_fused_kernel_it_keeps_the_numpy_path_and_fused_pickles(arm):
    controller = RolloutServoController(UnitMassJoints(), RolloutServoGains(**BOX))
    assert not controller.fused
    assert np.all(np.isfinite(controller.effort(np.full(6, 0.1), np.zeros(6))))
    with pytest.raises(CellMappingError, match="fused"):
        RolloutServoController(UnitMassJoints(), RolloutServoGains(**BOX), fused=True)
    fused = RolloutServoController(arm)
    with pytest.raises(CellMappingError, match="expected states"):
        fused.efforts_many(np.zeros((2, 5)), TARGET)
    copy = pickle.loads(pickle.dumps(fused))                  # the kernels are rebuilt
    state = TARGET + np.array([0.1, -0.1, 0.05, 1.0, -1.0, 0.5])
    assert copy.fused
    np.testing.assert_array_equal(copy.effort(state, TARGET), fused.effort(state, TARGET))


_KERNEL_PROBE = """
import json, sys
sys.path.insert(0, sys.argv[1])
from conftest import puma_model
from test_rollout_servo import BOX, TARGET, _equality_states
from cell_controller.core.rollout_servo import RolloutServoController, RolloutServoGains
fused = RolloutServoController(puma_model(), RolloutServoGains(**BOX))
efforts, index = fused.decisions(_equality_states(16, 60), TARGET)
kernels = (fused._kernels.decide_many,)   # the one kernel a decision runs
print(json.dumps({"efforts": efforts.tolist(), "index": index.tolist(),
                  "hits": sum(sum(k.stats.cache_hits.values()) for k in kernels),
                  "misses": sum(sum(k.stats.cache_misses.values()) for k in kernels)}))
"""


@pytest.mark.slow
def test_fused_kernels_are_kept_on_disk_and_reloaded_unchanged(tmp_path, fused_and_numpy):
    """The fused kernels go through the kernel cache as the closed form's own do: a first
    process compiles and stores them (cache misses), the next loads their machine code
    (hits, no compile), and both decide as the numpy path does."""
    from conftest import REPO, kernel_probe

    cache = tmp_path / "kernels"
    first, second = (kernel_probe(_KERNEL_PROBE, cache, tmp_path, REPO / "test")
                     for _ in range(2))
    assert first["misses"] == 1 and first["hits"] == 0           # compiled, then stored
    assert second["hits"] == 1 and second["misses"] == 0          # loaded, not compiled
    assert first["efforts"] == second["efforts"] and first["index"] == second["index"]
    assert len(list(cache.glob("fused_servo_*.py"))) == 1
    # Oracle: the numpy path, in this process.
    expected, expected_index = fused_and_numpy[1].decisions(_equality_states(16, 60), TARGET)
    np.testing.assert_array_equal(second["index"], expected_index)
    np.testing.assert_allclose(second["efforts"], expected, rtol=0.0, atol=1e-9)
