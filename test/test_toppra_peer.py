"""The TOPP-RA line peer (no ROS): its plan against independent numbers, its loop on the PUMA.

Oracles: the TOPP-RA duration of /work/shared/reference/optimality.md (0.3293 s, computed
outside this package with toppra's own JointTorqueConstraint), the independently checked
minimum time T* = 0.313359 s as a lower bound, the model's inverse dynamics for the torque
limits, finite differences for the time derivatives, toppra's unbatched constraint for the
batched one, and the core computed-torque law for the hold after the trajectory.
"""

import numpy as np
import pytest

from cell_controller.core.computed_torque import ComputedTorqueController, ComputedTorqueGains
from cell_controller.offline.closed_loop import LoopSettings, run_tasks
from cell_controller.offline.toppra_peer import (PlanningError, ToppraLinePeer,
                                                 _batched_torque_constraint, factory,
                                                 plan_straight_line)
from cell_tables.errors import ConfigError, DimensionError
from conftest import puma_model, published_friction

READY_CENTRE = (-0.2, 1.0, -1.2)
PICK_LEFT = (0.6, 0.6, -0.4)
#: ready_centre_to_pick_left: TOPP-RA on the line (reference, 400 intervals, no margin) and T*.
T_TOPPRA_REFERENCE_S = 0.3293
T_STAR_S = 0.313359


@pytest.fixture(scope="module")
def arm():
    return puma_model()


@pytest.fixture(scope="module")
def plan_no_margin(arm):
    return plan_straight_line(arm, READY_CENTRE, PICK_LEFT, torque_margin=0.0,
                              grid_points=401)


# ------------------------------------------------------------------------------ the plan
def test_duration_matches_the_independent_toppra_reference(plan_no_margin):
    assert plan_no_margin.duration_s == pytest.approx(T_TOPPRA_REFERENCE_S, rel=0.01)
    # A line through the same torque limits cannot beat the unconstrained-path optimum.
    assert plan_no_margin.duration_s > T_STAR_S


def test_a_margin_slows_the_move_by_about_its_square_root(arm, plan_no_margin):
    # Scaling every limit by k scales the gravity-free part of the feasible accelerations by
    # k, so the duration grows by about 1/√k; gravity takes a fixed share, so a bit more.
    margin = 0.2
    slower = plan_straight_line(arm, READY_CENTRE, PICK_LEFT, torque_margin=margin)
    ratio = slower.duration_s / plan_no_margin.duration_s
    assert 1.0 / np.sqrt(1.0 - margin) - 0.01 < ratio < 1.0 / (1.0 - margin)


@pytest.mark.parametrize("margin", [0.0, 0.2])
def test_torques_along_the_plan_stay_within_the_scaled_limits(arm, margin):
    plan = plan_straight_line(arm, READY_CENTRE, PICK_LEFT, torque_margin=margin,
                              grid_points=201)
    limit = (1.0 - margin) * arm.effort_limits
    # At the grid points (where TOPP-RA imposes the constraint): both ends of each interval.
    t_grid = plan.times_s
    q, qd, qdd = plan.evaluate(t_grid[:-1])
    assert np.all(np.abs(arm.inverse_dynamics(q, qd, qdd)) <= limit * (1 + 1e-6))
    # In between (q moves within an interval): a small excess at most.
    t = np.linspace(0.0, plan.duration_s, 5001)
    q, qd, qdd = plan.evaluate(t)
    assert np.max(np.abs(arm.inverse_dynamics(q, qd, qdd)) / limit) <= 1.01
    # Time-optimal: some joint is at its limit somewhere.
    assert np.max(np.abs(arm.inverse_dynamics(q, qd, qdd)) / limit) > 0.99


def test_plan_is_rest_to_rest_on_the_line_and_self_consistent(plan_no_margin):
    plan = plan_no_margin
    start, target = np.array(READY_CENTRE), np.array(PICK_LEFT)
    for t, q_expected in ((0.0, start), (plan.duration_s, target), (-1.0, start),
                          (plan.duration_s + 1.0, target)):
        q, qd, qdd = plan.evaluate(t)
        np.testing.assert_allclose(q, q_expected, atol=1e-12)
        np.testing.assert_array_equal(qd, 0.0)
        if t != 0.0:
            np.testing.assert_array_equal(qdd, 0.0)
    # At t = 0 it is at rest but already accelerating towards the target (the first held
    # effort has to carry the move).
    qdd0 = plan.evaluate(0.0)[2]
    assert np.all(qdd0 * (target - start) > 0.0)
    t = np.linspace(0.0, plan.duration_s, 20001)
    q, qd, qdd = plan.evaluate(t)
    # On the segment: q − start is a non-decreasing fraction s of (target − start).
    s = (q - start) / (target - start)
    np.testing.assert_allclose(s, s[:, :1] * np.ones((1, 3)), atol=1e-12)
    assert np.all(np.diff(s[:, 0]) >= -1e-12) and np.all(qd @ (target - start) >= 0.0)
    # q̇ and q̈ are the time derivatives of q and q̇ (central differences; where q̈ jumps,
    # at a switch of the plan, the difference is off by up to h · |jump| / 4).
    h = t[1] - t[0]
    np.testing.assert_allclose((q[2:] - q[:-2]) / (2 * h), qd[1:-1],
                               atol=h * np.abs(qdd).max())
    velocity_change = qd[-1] - qd[0]
    np.testing.assert_allclose(np.trapezoid(qdd, t, axis=0), velocity_change, atol=1e-3)
    np.testing.assert_allclose(plan.state(t[:3])[:, :3], q[:3])


def test_batched_constraint_equals_toppras_own(arm):
    import toppra
    import toppra.constraint

    path = toppra.SplineInterpolator([0.0, 1.0], np.stack([READY_CENTRE, PICK_LEFT]))
    grid = np.linspace(0.0, 1.0, 21)
    limits = np.stack([-arm.effort_limits, arm.effort_limits], axis=1)
    fs = np.array([1.0, 2.0, 3.0])
    scheme = toppra.constraint.DiscretizationType.Interpolation
    ours = _batched_torque_constraint()(arm.inverse_dynamics, limits, fs, scheme)
    theirs = toppra.constraint.JointTorqueConstraint(arm.inverse_dynamics, limits, fs, scheme)
    for mine, reference in zip(ours.compute_constraint_params(path, grid),
                               theirs.compute_constraint_params(path, grid)):
        if reference is None:
            assert mine is None
        else:
            np.testing.assert_allclose(mine, reference, rtol=1e-10, atol=1e-9)


def test_a_zero_move_is_a_hold(arm):
    plan = plan_straight_line(arm, READY_CENTRE, READY_CENTRE)
    assert plan.duration_s == 0.0
    q, qd, _ = plan.evaluate([0.0, 0.5])
    np.testing.assert_allclose(q, [READY_CENTRE] * 2)
    np.testing.assert_array_equal(qd, 0.0)


# ------------------------------------------------------------------------------ the loop
@pytest.fixture(scope="module")
def one_move():
    from cell_controller.offline.puma_benchmark import Move

    return [Move("ready_centre_to_pick_left", READY_CENTRE + (0.0,) * 3,
                 PICK_LEFT + (0.0,) * 3)]


def test_the_peer_settles_a_move_on_plant_equal_model_within_the_limits(arm, one_move):
    peers = []

    def make():
        peers.append(ToppraLinePeer(arm))
        return peers[-1]

    outcome, = run_tasks(make, arm, one_move, LoopSettings(window_s=1.5))
    peer, = peers
    # Tracking is nearly exact on plant = model: settled within a few periods of the plan's
    # end (measured with the defaults: 0.40 s = 1.28 × T*, the plan 0.394 s).
    assert outcome.settled_time_s is not None
    assert outcome.settled_time_s <= peer.trajectory.duration_s + 0.05
    assert outcome.settled_time_s <= 1.4 * T_STAR_S
    assert np.all(np.abs(outcome.efforts) <= arm.effort_limits * (1 + 1e-12))
    assert peer.plan_time_s is not None and peer.plan_time_s > 0.0
    np.testing.assert_allclose(outcome.states[-1], one_move[0].target_state, atol=1e-4)


def test_after_the_plan_the_peer_is_core_computed_torque(arm):
    omega = 25.0
    peer = ToppraLinePeer(arm, omega=omega)
    target = np.array(PICK_LEFT + (0.0,) * 3)
    peer.reset(target)
    peer.effort(0.0, np.array(READY_CENTRE + (0.0,) * 3))
    core = ComputedTorqueController(arm, ComputedTorqueGains(kp=(omega ** 2,) * 3,
                                                             kd=(2 * omega,) * 3))
    rng = np.random.default_rng(11)
    after = peer.trajectory.duration_s + 0.01
    for _ in range(5):
        state = target + rng.normal(0.0, [0.05] * 3 + [0.3] * 3)
        np.testing.assert_allclose(peer.effort(after, state), core.effort(state, target),
                                   rtol=1e-12, atol=1e-9)


def test_efforts_stay_within_the_limits_on_a_mismatch_plant(arm, one_move):
    plant = arm.with_params(payload_kg=2.0, **published_friction())
    outcome, = run_tasks(factory(arm, torque_margin=0.0), plant, one_move,
                         LoopSettings(window_s=0.6))
    assert np.all(np.abs(outcome.efforts) <= arm.effort_limits * (1 + 1e-12))
    # No margin against an unmodelled payload: the feedback has no torque left, it saturates.
    assert np.any(np.isclose(np.abs(outcome.efforts), arm.effort_limits))


def test_a_model_with_friction_is_planned_without_its_viscous_part_and_tracked_with_it(
        arm, one_move):
    """A user's arm with its friction modelled: the plan leaves out the viscous term, which
    toppra's form cannot hold, and keeps the Coulomb term; the feedback is the whole model's
    inverse dynamics (oracle: the model's own), and the move still settles within the
    limits on that plant."""
    with_friction = arm.with_params(**published_friction())
    peer = ToppraLinePeer(with_friction, torque_margin=0.3)
    np.testing.assert_array_equal(peer.plan_model.viscous_friction_nms, 0.0)
    np.testing.assert_array_equal(peer.plan_model.coulomb_friction_pos_nm,
                                  with_friction.coulomb_friction_pos_nm)
    assert ToppraLinePeer(arm).plan_model is arm                  # nothing to leave out
    outcome, = run_tasks(lambda: ToppraLinePeer(with_friction, torque_margin=0.3),
                         with_friction, one_move, LoopSettings(window_s=1.5))
    assert outcome.settled_time_s is not None
    assert np.all(np.abs(outcome.efforts) <= arm.effort_limits * (1 + 1e-12))
    state = np.array(READY_CENTRE + (0.5, -0.4, 0.3))
    peer.reset(one_move[0].target_state)
    effort = peer.effort(0.0, state)
    q_d, qd_d, qdd_d = peer.trajectory.evaluate(0.0)
    qdd_d = (peer.trajectory.evaluate(peer.hold_s)[1] - qd_d) / peer.hold_s
    qdd_ref = qdd_d + peer._kp * (q_d - state[:3]) + peer._kd * (qd_d - state[3:])
    np.testing.assert_allclose(effort, with_friction.saturate(with_friction.inverse_dynamics(
        state[:3], state[3:], qdd_ref)), rtol=1e-12)


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("kwargs, error, match", [
    (dict(start_q=(0.0, np.nan, 0.0)), ConfigError, "finite"),
    (dict(target_q=(0.0, 0.0)), DimensionError, "expected 3"),
    (dict(start_q=0.1), DimensionError, "expected 3"),
    (dict(torque_margin=-0.1), ConfigError, r"\[0, 1\)"),
    (dict(torque_margin=1.0), ConfigError, r"\[0, 1\)"),
    (dict(torque_margin=float("nan")), ConfigError, r"\[0, 1\)"),
    (dict(grid_points=2), ConfigError, "≥ 3"),
    (dict(grid_points=10.5), ConfigError, "integer"),
])
def test_plan_refuses_bad_input(arm, kwargs, error, match):
    args = dict(start_q=READY_CENTRE, target_q=PICK_LEFT) | kwargs
    with pytest.raises(error, match=match):
        plan_straight_line(arm, args.pop("start_q"), args.pop("target_q"), **args)


def test_plan_refuses_viscous_friction_and_models_without_inverse_dynamics(arm):
    from cell_tables.models import Pendulum

    with pytest.raises(ConfigError, match="viscous"):
        plan_straight_line(arm.with_params(**published_friction()), READY_CENTRE, PICK_LEFT)
    with pytest.raises(ConfigError, match="inverse_dynamics"):
        plan_straight_line(Pendulum(), (0.0,), (1.0,))


def test_an_infeasible_line_is_a_planning_error(arm):
    # 1 % of the limits cannot even hold the arm against gravity at the start.
    with pytest.raises(PlanningError, match="no parameterisation"):
        plan_straight_line(arm, READY_CENTRE, PICK_LEFT, torque_margin=0.99)


def test_peer_refuses_bad_input(arm):
    with pytest.raises(ConfigError, match="omega"):
        ToppraLinePeer(arm, omega=0.0)
    with pytest.raises(ConfigError, match="torque_margin"):
        factory(arm, torque_margin=1.5)
    peer = ToppraLinePeer(arm)
    with pytest.raises(ConfigError, match="before reset"):
        peer.effort(0.0, np.zeros(6))
    with pytest.raises(DimensionError, match="expected 6"):
        peer.reset((0.0,) * 5)
    with pytest.raises(ConfigError, match="rest to rest"):
        peer.reset(PICK_LEFT + (0.1, 0.0, 0.0))
    peer.reset(PICK_LEFT + (0.0,) * 3)
    with pytest.raises(DimensionError, match="expected 6"):
        peer.effort(0.0, np.zeros(3))
