"""Model.period_integrator: the simulated plant's one call per period.

The oracle is :func:`cell_tables.models.simulate` (RK4 through the model's batched
derivative): the arm's compiled period kernel must give its states to rounding, with payload
and friction, and saturate the effort as it does.
"""

import numpy as np
import pytest

from cell_tables.errors import DimensionError, TimingError
from cell_tables.models import Pendulum, simulate
from conftest import published_friction, puma_model

pytest.importorskip("numba")


@pytest.mark.parametrize("overrides", [{}, {"payload_kg": 2.0, **published_friction()}],
                         ids=["nominal", "payload_and_friction"])
def test_the_arm_period_kernel_gives_the_rk4_states(overrides):
    model = puma_model(**overrides)
    step = model.small_batch_model().period_integrator(0.01, 0.001)
    rng = np.random.default_rng(20261221)
    limits = model.effort_limits
    for _ in range(100):
        state = np.concatenate([rng.uniform(-1.5, 1.5, 3), rng.uniform(-4.0, 4.0, 3)])
        effort = rng.uniform(-1.5, 1.5, 3) * limits          # beyond the limits too
        expected = simulate(model, state, effort, 0.01, 0.001)
        np.testing.assert_allclose(step(state, effort), expected, rtol=1e-12, atol=1e-12)
    # Coulomb friction switches on the sign of q̇: at rest it is zero, as in the oracle.
    rest = np.array([0.3, 0.9, -1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(step(rest, np.zeros(3)),
                               simulate(model, rest, np.zeros(3), 0.01, 0.001), atol=1e-12)


def test_the_default_integrator_is_simulate_and_checks_the_timing():
    model = Pendulum()
    step = model.period_integrator(0.01, 0.001)
    state, effort = np.array([0.4, -1.0]), np.array([20.0])
    np.testing.assert_array_equal(step(state, effort), simulate(model, state, effort, 0.01, 0.001))
    with pytest.raises(TimingError, match="0.003"):
        model.period_integrator(0.01, 0.003)


def test_a_wrong_state_is_refused():
    step = puma_model().small_batch_model().period_integrator(0.01, 0.001)
    with pytest.raises(DimensionError, match=r"expected \(6,\)"):
        step(np.zeros(4), np.zeros(3))
