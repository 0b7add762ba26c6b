"""Computed-torque fine motion (no ROS): oracles from the model's own dynamics."""

import numpy as np
import pytest

from cell_controller.core.computed_torque import ComputedTorqueController, ComputedTorqueGains
from cell_tables.errors import ConfigError
from cell_tables.models import Pendulum
from conftest import puma_model


@pytest.fixture(scope="module")
def arm():
    return puma_model()


def test_at_the_target_it_applies_exactly_gravity(arm):
    q = np.array([0.3, -0.4, 0.7])
    control = ComputedTorqueController(arm)
    state = np.concatenate([q, np.zeros(3)])
    np.testing.assert_allclose(control.effort(state, state), arm.gravity_effort(q),
                               rtol=1e-9, atol=1e-9)
    assert control.settled(state, state)


def test_commanded_acceleration_is_the_pd_law_when_unsaturated(arm):
    rng = np.random.default_rng(3)
    gains = ComputedTorqueGains()
    control = ComputedTorqueController(arm, gains)
    q, qd = rng.uniform(-0.5, 0.5, 3), rng.uniform(-0.2, 0.2, 3)
    target = np.concatenate([q + 0.01, np.zeros(3)])
    tau = control.effort(np.concatenate([q, qd]), target)
    assert np.all(np.abs(tau) < arm.effort_limits)          # small error: not saturated
    expected = np.asarray(gains.kp) * 0.01 - np.asarray(gains.kd) * qd
    np.testing.assert_allclose(arm.acceleration(q, qd, tau), expected, rtol=1e-7, atol=1e-7)


def test_effort_is_within_the_limits_for_any_error(arm):
    rng = np.random.default_rng(4)
    control = ComputedTorqueController(arm)
    for _ in range(50):
        state, target = rng.uniform(-3, 3, 6), rng.uniform(-3, 3, 6)
        assert np.all(np.abs(control.effort(state, target)) <= arm.effort_limits + 1e-12)


def test_a_model_without_inverse_dynamics_is_refused():
    with pytest.raises(ConfigError, match="inverse_dynamics"):
        ComputedTorqueController(Pendulum())
