"""The disturbance observer (no ROS): a constant unknown torque on a double integrator and on
the PUMA 560 as the oracle, the closed loop with it against without it, and its wiring (off by
default, reset at a hand-over, refused where a law cannot use it)."""

import dataclasses

import numpy as np
import pytest

from cell_controller.core.disturbance_observer import (DisturbanceObserver,
                                                       DisturbanceObserverSettings)
from cell_controller.core.fine_motion_laws import make_fine_motion, make_gains, reset_law
from cell_controller.core.time_optimal_servo import TimeOptimalServoGains
from cell_controller.offline.closed_loop import LoopSettings, run_tasks
from cell_controller.offline.puma_benchmark import FineMotionOnly, Move
from cell_tables.errors import ConfigError, DimensionError
from cell_tables.models import Model
from conftest import puma_model

PERIOD_S = 0.01


@dataclasses.dataclass(frozen=True)
class PushedJoints(Model):
    """n decoupled double integrators of inertia ``inertia`` (kg·m²) with an external torque
    ``push_nm`` (N·m) the controller's model (``push_nm`` = 0) does not know:
    inertia · q̈ = τ + push, |τ| ≤ ``limits``."""

    inertia: tuple = (2.0, 0.5, 1.0)
    limits: tuple = (60.0, 20.0, 45.0)
    push_nm: tuple = (0.0, 0.0, 0.0)
    kind = "test_pushed_joints"

    @property
    def joint_names(self):
        return tuple(f"joint_{i}" for i in range(len(self.inertia)))

    @property
    def effort_limits(self):
        return np.asarray(self.limits, float)

    def acceleration(self, q, qd, effort):
        total = np.asarray(effort, float) + np.asarray(self.push_nm, float)
        return np.broadcast_to(total / np.asarray(self.inertia, float), np.shape(q)).copy()

    def gravity_effort(self, q):
        return np.zeros(np.shape(q))

    def inverse_dynamics(self, q, qd, qdd):
        return np.broadcast_to(np.asarray(self.inertia, float) * np.asarray(qdd, float),
                               np.shape(q)).copy()


@pytest.mark.parametrize("n_joints", [1, 3])
@pytest.mark.parametrize("seed", [0, 1])
def test_a_constant_torque_on_a_double_integrator_is_estimated(n_joints, seed):
    # Oracle: under a zero-order hold the velocity of m q̈ = τ + d changes by (τ + d) Δt / m
    # exactly, so the raw estimate is d itself and the low-pass converges to it
    # geometrically: (1 − β)^k with β = Δt / (T_f + Δt) = 1/3 here, 1e-9 after 60 periods.
    rng = np.random.default_rng(seed)
    inertia = rng.uniform(0.3, 3.0, n_joints)
    push = rng.uniform(-20.0, 20.0, n_joints)
    observer = DisturbanceObserver(n_joints, DisturbanceObserverSettings(
        period_s=PERIOD_S, time_constant_s=0.02))
    mass, bias = np.diag(inertia), np.zeros(n_joints)
    velocity = rng.uniform(-1.0, 1.0, n_joints)
    np.testing.assert_array_equal(observer.update(velocity, mass, bias), 0.0)
    for _ in range(60):
        effort = rng.uniform(-50.0, 50.0, n_joints)       # any effort: d is what is left
        observer.commanded(effort)
        velocity = velocity + (effort + push) * PERIOD_S / inertia
        estimate = observer.update(velocity, mass, bias)
    np.testing.assert_allclose(estimate, push, rtol=0.0, atol=1e-9)


def test_the_estimate_is_zero_after_a_reset_and_without_a_commanded_period():
    observer = DisturbanceObserver(1, DisturbanceObserverSettings(time_constant_s=0.0))
    mass, bias = np.eye(1), np.zeros(1)
    observer.update([0.0], mass, bias)
    observer.commanded([1.0])
    assert observer.update([0.02], mass, bias)[0] == pytest.approx(1.0)   # m Δv/Δt − τ = 1
    observer.reset()
    np.testing.assert_array_equal(observer.estimate, 0.0)
    observer.update([0.0], mass, bias)
    # No commanded effort since the last state (another controller held the period): no
    # estimate from it.
    np.testing.assert_array_equal(observer.update([5.0], mass, bias), 0.0)


def test_the_estimate_is_clipped_and_bad_settings_or_shapes_are_refused():
    observer = DisturbanceObserver(2, DisturbanceObserverSettings(time_constant_s=0.0,
                                                                  limit_nm=(3.0, 4.0)))
    observer.update([0.0, 0.0], np.eye(2), np.zeros(2))
    observer.commanded([0.0, 0.0])
    np.testing.assert_allclose(observer.update([1.0, -1.0], np.eye(2), np.zeros(2)),
                               [3.0, -4.0])
    with pytest.raises(ConfigError, match="time_constant_s"):
        DisturbanceObserver(1, DisturbanceObserverSettings(time_constant_s=-0.1))
    with pytest.raises(ConfigError, match="period_s"):
        DisturbanceObserver(1, DisturbanceObserverSettings(period_s=0.0))
    with pytest.raises(DimensionError, match="expected"):
        observer.update([0.0], np.eye(2), np.zeros(2))
    with pytest.raises(DimensionError, match="expected 2 values"):
        observer.commanded([0.0])


def _servo_gains(observer_time_constant_s, tol_rad):
    return make_gains("time_optimal_servo", observer_time_constant_s=observer_time_constant_s,
                      settle_position_tol_rad=tol_rad, settle_velocity_tol_rads=0.01)


def _final_error(outcome):
    n = len(outcome.target_state) // 2
    return np.abs(outcome.states[-1, :n] - np.asarray(outcome.target_state[:n]))


@pytest.mark.parametrize("seed", [0, 1])
def test_with_the_observer_a_pushed_double_integrator_settles_where_without_it_stalls(seed):
    # Without the observer the servo's linear zone holds the push at an offset of
    # push / (m kp) (2–6 mrad here); with it the offset goes to zero, so a box of
    # 0.1 mrad is reached and kept only with it.
    rng = np.random.default_rng(seed)
    model = PushedJoints()                                  # the controller's: no push
    push = rng.uniform(0.2, 0.6, 3) * rng.choice([-1, 1], 3) * np.asarray(model.limits)
    plant = PushedJoints(push_nm=tuple(push))
    target = tuple(rng.uniform(-0.5, 0.5, 3)) + (0.0,) * 3
    moves = [Move("pushed", (0.0,) * 6, target)]
    tol = 1e-4
    settings = LoopSettings(window_s=1.5, settle_position_tol_rad=tol,
                            settle_velocity_tol_rads=0.01)
    without, with_ = (run_tasks(lambda g=_servo_gains(tc, tol): FineMotionOnly(model, g),
                                plant, moves, settings)[0] for tc in (-1.0, 0.02))
    offset = np.abs(plant.push_nm) / (np.asarray(model.inertia) * 6400.0)
    np.testing.assert_allclose(_final_error(without), offset, rtol=0.02)
    assert without.settled_time_s is None
    assert with_.settled_time_s is not None and with_.settled_time_s < 1.0
    assert np.all(_final_error(with_) < 1e-6)
    assert np.all(np.abs(with_.efforts) <= plant.effort_limits)


@pytest.fixture(scope="module")
def arm():
    return puma_model()


def test_an_unknown_payload_at_rest_is_estimated_on_the_puma(arm):
    # Oracle: held at rest, the unmodelled torque is the payload's gravity, which the
    # model with the payload gives exactly: g_payload(q) − g(q).
    plant = arm.with_params(payload_kg=2.0)
    q = np.array([0.3, 0.8, -1.1])
    target = tuple(q) + (0.0,) * 3
    gains = _servo_gains(0.02, 1e-4)
    outcome = run_tasks(lambda: FineMotionOnly(arm, gains), plant,
                        [Move("hold", target, target)], LoopSettings(window_s=1.0))[0]
    servo = make_fine_motion(arm, gains)
    for state in outcome.states[:-1]:          # the same decisions, to read the estimate
        servo.effort(state, np.asarray(target))
    expected = arm.gravity_effort(q) - plant.gravity_effort(q)
    assert np.max(np.abs(expected)) > 5.0                   # a real push (N·m)
    np.testing.assert_allclose(servo.observer.estimate, expected, atol=0.05)
    assert np.all(_final_error(outcome) < 1e-5)


def test_with_the_observer_the_puma_settles_into_a_tight_box_where_without_it_stalls(arm):
    plant = arm.with_params(payload_kg=2.0)
    start, target = (0.2, 0.6, -0.8, 0.0, 0.0, 0.0), (0.5, 0.9, -1.2, 0.0, 0.0, 0.0)
    tol = 1e-4
    settings = LoopSettings(window_s=1.5, settle_position_tol_rad=tol,
                            settle_velocity_tol_rads=0.01)
    without, with_ = (run_tasks(lambda g=_servo_gains(tc, tol): FineMotionOnly(arm, g),
                                plant, [Move("m", start, target)], settings)[0]
                      for tc in (-1.0, 0.02))
    assert without.settled_time_s is None and np.max(_final_error(without)) > 2 * tol
    assert with_.settled_time_s is not None
    assert np.all(np.abs(with_.efforts) <= np.asarray(arm.effort_limits))


def test_off_by_default_and_the_observed_law_is_the_law_without_a_disturbance(arm):
    assert TimeOptimalServoGains().observer_time_constant_s < 0.0
    assert make_fine_motion(arm, TimeOptimalServoGains()).observer is None
    # With an observer and plant = model the estimate is only the trapezoid rule's error over
    # a 10 ms period (measured: < 0.1 N·m while the arm moves at up to 4 rad/s), so the
    # effort is the law's own (the fused path) to that.
    plain = make_fine_motion(arm, TimeOptimalServoGains())
    observed = make_fine_motion(arm, dataclasses.replace(TimeOptimalServoGains(),
                                                         observer_time_constant_s=0.02))
    target = np.array([0.1, 0.7, -0.9, 0.0, 0.0, 0.0])
    state = np.array([-0.2, 0.9, -0.6, 0.0, 0.0, 0.0])
    from cell_tables.models import simulate
    for _ in range(30):
        effort = observed.effort(state, target)
        np.testing.assert_allclose(effort, plain.effort(state, target), atol=0.5)
        state = simulate(arm, state, effort, PERIOD_S, 0.001)
        assert np.max(np.abs(observed.observer.estimate)) < 0.5


def test_reset_law_forgets_and_the_rollout_servo_refuses_an_observer(arm):
    servo = make_fine_motion(arm, dataclasses.replace(TimeOptimalServoGains(),
                                                      observer_time_constant_s=0.0))
    target = np.zeros(6)
    servo.effort(np.full(6, 0.1), target)
    servo.effort(np.full(6, 0.1), target)        # Δq̇ = 0 under an effort: d̂ ≠ 0
    assert np.max(np.abs(servo.observer.estimate)) > 0.0
    reset_law(servo)
    np.testing.assert_array_equal(servo.observer.estimate, 0.0)
    reset_law(make_fine_motion(arm, make_gains("computed_torque")))     # no history: no-op
    with pytest.raises(ConfigError, match="observer"):
        make_fine_motion(arm, make_gains("rollout_servo", observer_time_constant_s=0.02))


@pytest.mark.ros
@pytest.mark.slow
def test_the_node_takes_the_observer_from_its_parameters(harness, ros_context,
                                                         small_puma_tables):
    from rclpy.parameter import Parameter

    from cell_controller.nodes.fine_motion import FineMotionNode

    path, _ = small_puma_tables
    node = harness.add(FineMotionNode(context=ros_context, parameter_overrides=[
        Parameter("tables_file", value=str(path)),
        Parameter("law", value="time_optimal_servo"),
        Parameter("observer_time_constant_s", value=0.02),
        Parameter("observer_zone_rad", value=0.05)]))
    assert node.controller.observer is not None
    assert node.controller.observer.settings.period_s == pytest.approx(0.01)  # the tables' Δt
    assert node.controller.gains.observer_zone_rad == 0.05
    # A live gain change keeps the observer (read-only, start-up only); it cannot be changed.
    assert node.set_parameters([Parameter("kp", value=[4900.0] * 3)])[0].successful
    assert node.controller.observer is not None
    result = node.set_parameters([Parameter("observer_time_constant_s", value=-1.0)])[0]
    assert not result.successful and "read-only" in result.reason
    default = harness.add(FineMotionNode(context=ros_context, parameter_overrides=[
        Parameter("tables_file", value=str(path)), Parameter("law", value="time_optimal_servo")]))
    assert default.controller.observer is None
