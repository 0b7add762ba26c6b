"""The proximate time-optimal servo (no ROS): the double integrator's closed-form minimum time
as the oracle, computed torque in the linear zone, and invariants on the PUMA 560."""

import dataclasses
import itertools
import pickle

import numpy as np
import pytest

from cell_controller.core.computed_torque import ComputedTorqueController, ComputedTorqueGains
from cell_controller.core.fine_motion_laws import law_of, make_fine_motion, make_gains
from cell_controller.core.time_optimal_servo import (TimeOptimalServoController,
                                                     TimeOptimalServoGains)
from cell_controller.offline.closed_loop import LoopSettings, run_tasks
from cell_controller.offline.puma_benchmark import FineMotionOnly, Move
from cell_tables.errors import ConfigError, DimensionError
from cell_tables.models import Model, Pendulum
from conftest import puma_model

PERIOD_S, STEP_S = 0.01, 0.001
BOX = dict(settle_position_tol_rad=0.03, settle_velocity_tol_rads=0.05)


@dataclasses.dataclass(frozen=True)
class UnitMassJoints(Model):
    """n decoupled unit-mass double integrators: q̈ = τ, |τ| ≤ accel_limits (rad/s² = N·m)."""

    accel_limits: tuple = (30.0, 20.0, 45.0)
    kind = "test_unit_mass_joints"

    @property
    def joint_names(self):
        return tuple(f"joint_{i}" for i in range(len(self.accel_limits)))

    @property
    def effort_limits(self):
        return np.asarray(self.accel_limits, float)

    def acceleration(self, q, qd, effort):
        return np.broadcast_to(np.asarray(effort, float), np.shape(q)).copy()

    def gravity_effort(self, q):
        return np.zeros(np.shape(q))

    def inverse_dynamics(self, q, qd, qdd):
        return np.broadcast_to(np.asarray(qdd, float), np.shape(q)).copy()


@pytest.fixture(scope="module")
def arm():
    return puma_model()


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_double_integrator_settles_within_the_bang_bang_time(seed):
    # Oracle: each joint alone from rest needs at least 2·sqrt(|e|/a) to reach the target at
    # rest; the law (braking planned at α = 0.89 of it, the box judged at the 10 ms instants)
    # may take 6 % and one period more (measured: 1.04–1.06 for seeds 0–7).
    plant = UnitMassJoints()
    gains = TimeOptimalServoGains(**BOX)
    rng = np.random.default_rng(seed)
    errors = rng.uniform(0.3, 1.2, 3) * rng.choice([-1.0, 1.0], 3)
    start = (0.0,) * 6
    target = tuple(errors) + (0.0,) * 3
    outcome = run_tasks(lambda: FineMotionOnly(plant, gains), plant,
                        [Move("di", start, target)], LoopSettings(window_s=1.5))[0]
    bang_bang_s = float(np.max(2.0 * np.sqrt(np.abs(errors) / plant.effort_limits)))
    assert outcome.settled_time_s is not None
    assert outcome.settled_time_s <= 1.06 * bang_bang_s + PERIOD_S, (outcome.settled_time_s,
                                                                    bang_bang_s)
    # Not faster than physics allows: the box is entered at most a period before the optimum
    # of the box's own corner (|e| − tol to travel at best).
    corner_s = float(np.max(2.0 * np.sqrt((np.abs(errors) - BOX["settle_position_tol_rad"])
                                          / plant.effort_limits)))
    assert outcome.arrival_time_s >= corner_s - PERIOD_S
    assert np.all(np.abs(outcome.efforts) <= plant.effort_limits + 1e-12)


def test_double_integrator_is_faster_than_computed_torque_from_a_large_error():
    plant = UnitMassJoints()
    move = Move("di", (0.0,) * 6, (1.0, -0.8, 0.6, 0.0, 0.0, 0.0))
    servo = run_tasks(lambda: FineMotionOnly(plant, TimeOptimalServoGains(**BOX)), plant,
                      [move], LoopSettings(window_s=1.5))[0]
    linear = run_tasks(lambda: FineMotionOnly(plant, ComputedTorqueGains(**BOX)), plant,
                       [move], LoopSettings(window_s=1.5))[0]
    assert servo.settled_time_s < 0.8 * linear.settled_time_s


def test_in_the_linear_zone_it_is_computed_torque_with_the_same_gains(arm):
    rng = np.random.default_rng(5)
    gains = TimeOptimalServoGains()
    servo = TimeOptimalServoController(arm, gains)
    linear = ComputedTorqueController(arm, ComputedTorqueGains(kp=gains.kp, kd=gains.kd))
    for _ in range(10):
        q = rng.uniform(-0.5, 0.5, 3)
        state = np.concatenate([q, rng.uniform(-0.002, 0.002, 3)])
        target = np.concatenate([q + rng.uniform(-5e-4, 5e-4, 3), np.zeros(3)])
        np.testing.assert_allclose(servo.effort(state, target), linear.effort(state, target),
                                   rtol=1e-9, atol=1e-9)


def test_at_the_target_it_applies_gravity_and_is_settled(arm):
    q = np.array([0.3, -0.4, 0.7])
    state = np.concatenate([q, np.zeros(3)])
    servo = TimeOptimalServoController(arm)
    np.testing.assert_allclose(servo.effort(state, state), arm.gravity_effort(q), rtol=1e-9,
                               atol=1e-9)
    assert servo.settled(state, state)


def test_settled_is_the_tolerance_box_of_errors(arm):
    rng = np.random.default_rng(6)
    servo = TimeOptimalServoController(arm, TimeOptimalServoGains(**BOX))
    for _ in range(200):
        target = rng.uniform(-1, 1, 6)
        state = target + rng.uniform(-0.06, 0.06, 6)
        position_error, velocity_error = servo.errors(state, target)
        assert position_error == pytest.approx(np.max(np.abs(state[:3] - target[:3])))
        assert servo.settled(state, target) == (position_error <= 0.03
                                                and velocity_error <= 0.05)


@pytest.mark.parametrize("coupling_bound", ["none", "worst_case"])
def test_effort_is_finite_and_within_the_limits_for_any_state(arm, coupling_bound):
    rng = np.random.default_rng(7)
    servo = TimeOptimalServoController(arm, TimeOptimalServoGains(coupling_bound=coupling_bound))
    scales = [(3.0, 3.0), (3.0, 30.0), (50.0, 1e3), (1e3, 1e5)]   # (rad, rad/s) extremes
    for position_scale, velocity_scale in scales:
        for _ in range(25):
            scale = np.repeat([position_scale, velocity_scale], 3)
            state, target = rng.uniform(-1, 1, 6) * scale, rng.uniform(-1, 1, 6) * scale
            effort = servo.effort(state, target)
            assert np.all(np.isfinite(effort))
            assert np.all(np.abs(effort) <= arm.effort_limits)


def test_worst_case_accelerations_keep_every_box_vertex_within_the_limits(arm):
    # The worst_case estimate's promise: any mix of the planned accelerations is feasible.
    rng = np.random.default_rng(8)
    servo = TimeOptimalServoController(arm, TimeOptimalServoGains(coupling_bound="worst_case"))
    for _ in range(30):
        q, qd = rng.uniform(-1.5, 1.5, 3), rng.uniform(-2, 2, 3)
        mass, bias = servo.dynamics_at(q, qd)
        np.testing.assert_allclose(mass @ np.ones(3) + bias,
                                   arm.inverse_dynamics(q, qd, np.ones(3)), rtol=1e-9,
                                   atol=1e-9)
        up, down = servo.usable_accelerations(mass, bias)
        for corner in itertools.product(*zip(up, -down)):
            tau = mass @ np.asarray(corner) + bias
            assert np.all(np.abs(tau) <= arm.effort_limits * (1 + 1e-9))


def test_the_puma_settles_from_seeded_starts_within_the_limits(arm):
    rng = np.random.default_rng(9)
    lo, hi = (np.asarray(v) for v in arm.position_limits_rad)
    moves = []
    for i in range(4):
        start = rng.uniform(lo + 0.8, hi - 0.8)
        target = start + rng.uniform(-0.8, 0.8, 3)
        moves.append(Move(f"m{i}", tuple(start) + (0.0,) * 3, tuple(target) + (0.0,) * 3))
    gains = TimeOptimalServoGains(**BOX)
    outcomes = run_tasks(lambda: FineMotionOnly(arm, gains), arm, moves,
                         LoopSettings(window_s=1.0))
    for outcome in outcomes:
        assert outcome.settled_time_s is not None and outcome.settled_time_s < 0.7
        assert np.all(np.abs(outcome.efforts) <= arm.effort_limits)
        assert np.all(np.isfinite(outcome.states))


def test_registered_by_name():
    gains = make_gains("time_optimal_servo", kp=[4900, 4900, 4900], kd=[105, 105, 105])
    assert isinstance(gains, TimeOptimalServoGains) and gains.kp == (4900.0,) * 3
    assert law_of(gains) == "time_optimal_servo"
    assert isinstance(make_fine_motion(puma_model(), gains), TimeOptimalServoController)


@pytest.mark.parametrize("fields, match", [
    (dict(kp=(900.0,), kd=(30.0,)), "α = 2 kp / kd²"),
    (dict(kp=(0.0,)), "must be > 0"),
    (dict(acceleration_margin=1.5), "acceleration_margin"),
    (dict(coupling_bound="box"), "coupling_bound"),
    (dict(usable_acceleration_rads2=(10.0, -1.0, 5.0)), "usable_acceleration_rads2")])
def test_bad_gains_are_refused(arm, fields, match):
    with pytest.raises(ConfigError, match=match):
        TimeOptimalServoController(arm, TimeOptimalServoGains(**fields))


def test_a_model_without_inverse_dynamics_is_refused():
    with pytest.raises(ConfigError, match="inverse_dynamics"):
        TimeOptimalServoController(Pendulum())


def test_fixed_usable_accelerations_are_used_as_given():
    plant = UnitMassJoints()
    servo = TimeOptimalServoController(
        plant, TimeOptimalServoGains(usable_acceleration_rads2=(5.0, 5.0, 5.0)))
    effort = servo.effort(np.zeros(6), np.array([1.0, -1.0, 0.5, 0, 0, 0]))
    np.testing.assert_allclose(effort, [5.0, -5.0, 5.0])


def test_the_models_own_terms_equal_its_inverse_dynamics(arm):
    # Oracle: M q̈ + h from the PUMA's own M(q), bias and friction (the servo's fast path)
    # equals its inverse dynamics, batched, with friction on.
    plant = arm.with_params(viscous_friction_nms=(4.0, 3.0, 2.0),
                            coulomb_friction_pos_nm=(5.0, 4.0, 3.0),
                            coulomb_friction_neg_nm=(5.0, 4.0, 3.0))
    controller = TimeOptimalServoController(plant, TimeOptimalServoGains())
    assert controller._split_dynamics
    rng = np.random.default_rng(5)
    q, qd, qdd = (rng.uniform(-2.0, 2.0, (7, 3)) for _ in range(3))
    mass, bias = controller.dynamics_at(q, qd)
    np.testing.assert_allclose(np.einsum("bij,bj->bi", mass, qdd) + bias,
                               plant.inverse_dynamics(q, qd, qdd), rtol=1e-12, atol=1e-9)


# --------------------------------------------------------------------------- the fused kernel
FRICTION = dict(viscous_friction_nms=(4.0, 3.0, 2.0), coulomb_friction_pos_nm=(5.0, 4.0, 3.0),
                coulomb_friction_neg_nm=(6.0, 2.0, 3.0))


def _seeded_states_and_targets(seed, n):
    """Seeded (state, target) pairs near (a cell and a half) and far (anywhere in the travel,
    up to 4 rad/s) from targets in the travel, and some with zero errors (sign(0))."""
    rng = np.random.default_rng(seed)
    lo, hi = (np.asarray(v) for v in puma_model().position_limits_rad)
    pairs = []
    for k in range(n):
        target = np.concatenate([rng.uniform(lo + 0.5, hi - 0.5), np.zeros(3)])
        if k % 3 == 0:
            state = np.concatenate([rng.uniform(lo, hi), rng.uniform(-4.0, 4.0, 3)])
        else:
            state = target + np.concatenate([rng.uniform(-0.15, 0.15, 3),
                                             rng.uniform(-1.5, 1.5, 3)])
        if k % 10 == 1:
            joint = rng.integers(3)
            state[joint], state[3 + joint] = target[joint], 0.0
        pairs.append((state, target))
    return pairs


@pytest.mark.parametrize("plant_params, fields", [
    ({}, {}),
    (FRICTION, {}),                                         # τ_f in h: the kernel carries it
    (dict(FRICTION, coulomb_smoothing_rads=0.05), {}),     # … its Coulomb term smoothed
    ({}, dict(usable_acceleration_rads2=(30.0, 20.0, 45.0))),
    ({}, dict(acceleration_margin=0.7, kp=(2500.0, 4900.0, 6400.0), kd=(80.0, 100.0, 120.0)))])
def test_the_fused_single_state_effort_is_the_numpy_path(arm, plant_params, fields):
    _assert_fused_is_the_numpy_path(arm.with_params(**plant_params),
                                    TimeOptimalServoGains(**fields), seed=21, n_states=300)


def _assert_fused_is_the_numpy_path(plant, gains, *, seed, n_states):
    # Oracle: the numpy path (fused=False), batched over all the states at once.
    fused = TimeOptimalServoController(plant, gains)
    numpy_path = TimeOptimalServoController(plant, gains, fused=False)
    assert fused.fused and not numpy_path.fused
    pairs = _seeded_states_and_targets(seed, n_states)
    states, targets = (np.array(a) for a in zip(*pairs))
    expected = numpy_path.efforts((states[:, :3], states[:, 3:]),
                                  (targets[:, :3], targets[:, 3:]))
    efforts = np.array([fused.effort(state, target) for state, target in pairs])
    np.testing.assert_allclose(efforts, expected, rtol=0.0, atol=1e-9)
    # Both branches of the law occur: saturated somewhere, and inside the limits.
    saturated = np.isclose(np.abs(efforts), plant.effort_limits)
    assert saturated.any() and (~saturated).any()


@pytest.mark.parametrize("velocity_limits", [None, (np.inf,) * 3, (3.15, np.inf, 2.0)])
def test_the_fused_kernel_serves_any_three_joint_arm(velocity_limits):
    # The UR5 (its vendored URDF, the wrist locked): a closed form nobody here wrote, fused
    # the same way; oracle as above, the numpy path. With its URDF's velocity limits
    # (3.15 rad/s, None), none, and some joints without: the seeded states reach 4 rad/s, so
    # the reference speed's saturation, the velocity guard and the scaled saturation all act.
    from cell_tables.models import model_from_file
    overrides = {} if velocity_limits is None else {"velocity_limits_rads": velocity_limits}
    ur5 = model_from_file("robots/ur5.yaml").with_params(**FRICTION, **overrides)
    _assert_fused_is_the_numpy_path(ur5, TimeOptimalServoGains(), seed=22, n_states=300)


def test_the_velocity_guard_acts_in_the_fused_kernel():
    """Invariant: from a joint at its velocity limit and driven on by a far target, the fused
    effort keeps one period within the guard (as the numpy path's limit_velocity): the
    next state's speed, on the model, is within the limit."""
    from cell_tables.model_base import simulate
    from cell_tables.models import model_from_file
    ur5 = model_from_file("robots/ur5.yaml")
    servo = TimeOptimalServoController(ur5, TimeOptimalServoGains(period_s=0.01))
    assert servo.fused
    limits = np.asarray(ur5.velocity_limits)
    for joint in range(3):
        state = np.array([0.0, -1.6, 1.3, 0.0, 0.0, 0.0])
        state[3 + joint] = limits[joint]                 # at the limit, the target far ahead
        target = state.copy()
        target[joint] += 2.0
        target[3:] = 0.0
        effort = servo.effort(state, target)
        assert np.all(np.abs(effort) <= np.asarray(ur5.effort_limits) + 1e-9)
        after = simulate(ur5, state[None], effort[None], 0.01, 0.001)[0]   # one held period
        assert np.all(np.abs(after[3:]) <= limits * 1.001), (joint, after[3:], limits)


def test_velocity_limits_keep_the_rollout_servo_on_numpy():
    from cell_tables.models import model_from_file
    from cell_controller.core.rollout_servo import RolloutServoController
    ur5 = model_from_file("robots/ur5.yaml")
    assert TimeOptimalServoController(ur5).fused
    assert not RolloutServoController(ur5).fused
    with pytest.raises(ConfigError, match="velocity limits"):
        RolloutServoController(ur5, fused=True)


def test_only_the_closed_form_with_coupling_none_is_fused(arm):
    assert not TimeOptimalServoController(UnitMassJoints()).fused
    assert not TimeOptimalServoController(arm.with_params(evaluation="pinocchio")).fused
    assert not TimeOptimalServoController(
        arm, TimeOptimalServoGains(coupling_bound="worst_case")).fused
    with pytest.raises(ConfigError, match="fused"):
        TimeOptimalServoController(UnitMassJoints(), fused=True)


def test_a_fused_controller_pickles_and_checks_shapes(arm):
    servo = TimeOptimalServoController(arm)
    copy = pickle.loads(pickle.dumps(servo))
    state, target = np.array([0.1, 1.0, -1.0, 0.5, -0.3, 0.2]), np.array([0, 1.1, -0.9, 0, 0, 0])
    assert copy.fused
    np.testing.assert_array_equal(copy.effort(state, target), servo.effort(state, target))
    with pytest.raises(DimensionError):
        servo.effort(state[:5], target)


@pytest.mark.parametrize("law", ["time_optimal_servo", "rollout_servo"])
def test_fine_motion_settles_an_arm_whose_model_has_coulomb_friction(law):
    """Plant = model, the PUMA with its published friction: the law as fine motion builds it
    (make_fine_motion, the Coulomb term smoothed in its model) settles within 0.3 s from near
    the target, from 0.3 rad out and from moving through it, and stays. Fed forward as the
    step, these laws chatter there: 0.67–1.48 s, or never (measured 2026-12-25)."""
    from cell_controller.core.fine_motion_laws import make_fine_motion, make_gains, with_period
    from cell_controller.offline.closed_loop import LoopSettings, run_tasks
    from cell_controller.offline.puma_benchmark import FineMotionOnly, Move
    from conftest import published_friction

    plant = puma_model(**published_friction())
    gains = with_period(make_gains(law, settle_position_tol_rad=0.03,
                                   settle_velocity_tol_rads=0.05), 0.01)
    assert make_fine_motion(plant, gains).model.coulomb_smoothing_rads > 0.0
    target = (0.6, 0.6, -0.4, 0.0, 0.0, 0.0)
    starts = [(0.65, 0.56, -0.37, 0.0, 0.0, 0.0), (0.3, 0.9, -0.8, 0.0, 0.0, 0.0),
              (0.6, 0.6, -0.4, 1.0, -1.0, 0.5)]
    outcomes = run_tasks(lambda: FineMotionOnly(plant, gains), plant,
                         [Move(f"start_{k}", s, target) for k, s in enumerate(starts)],
                         LoopSettings(window_s=1.0))
    for outcome in outcomes:
        assert outcome.settled_time_s is not None and outcome.settled_time_s <= 0.3
        assert np.all(np.abs(outcome.efforts) <= plant.effort_limits * (1 + 1e-12))
