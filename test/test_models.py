import math

import numpy as np
import pytest

from cell_tables import DoubleIntegrator, Pendulum, TimingError, simulate
from cell_tables.errors import ConfigError
from cell_tables.models import double_integrator_min_time, model_from_config
from cell_tables.timing import compute_n_steps
from conftest import puma_model


def test_bang_bang_input_convention():
    assert Pendulum(effort_limit_nm=3.0).bang_bang_inputs().tolist() == [[3.0], [-3.0]]
    inputs = puma_model().bang_bang_inputs()
    assert inputs.shape == (8, 3)
    assert np.all(inputs[0] > 0) and np.all(inputs[7] < 0)
    assert inputs[2].tolist() == [97.6, -186.4, 89.4]     # bit 1 set: joint 2 negative


def test_rk4_exact_on_double_integrator():
    model = DoubleIntegrator(effort_limit_nm=2.0)
    end = simulate(model, np.array([[0.5, -1.0]]), np.array([[2.0]]), 0.3, 0.01)
    assert end[0, 0] == pytest.approx(0.5 - 0.3 + 0.5 * 2.0 * 0.09, abs=1e-12)
    assert end[0, 1] == pytest.approx(-1.0 + 0.6, abs=1e-12)


def test_pendulum_energy_conserved_without_effort():
    model = Pendulum()
    rng = np.random.default_rng(3)
    state = np.stack([rng.uniform(-2, 2, 50), rng.uniform(-3, 3, 50)], axis=-1)

    def energy(s):
        return 0.5 * s[:, 1] ** 2 - model.gravity_mps2 / model.length_m * np.cos(s[:, 0])

    end = simulate(model, state, np.zeros((50, 1)), 1.0, 0.005)
    assert np.max(np.abs(energy(end) - energy(state))) < 1e-6


def test_effort_saturated_at_limits():
    model = Pendulum(effort_limit_nm=5.0)
    a = simulate(model, np.array([0.0, 0.0]), np.array([50.0]), 0.1, 0.01)
    b = simulate(model, np.array([0.0, 0.0]), np.array([5.0]), 0.1, 0.01)
    assert np.array_equal(a, b)


@pytest.mark.parametrize("long, short", [(0.1, 0.03), (0.05, 0.0075), (0.1, 0.0)])
def test_timing_contract_names_both_numbers(long, short):
    with pytest.raises(TimingError, match=str(long)):
        compute_n_steps(long, short)


def test_timing_contract_accepts_float_multiples():
    assert compute_n_steps(0.05, 0.005) == 10
    assert compute_n_steps(0.1, 0.01) == 10
    assert compute_n_steps(0.3, 0.1) == 3


def test_gravity_effort_holds_pendulum_and_puma_at_rest():
    pendulum = Pendulum()
    q = np.linspace(-1.5, 1.5, 7)[:, None]
    assert np.allclose(pendulum.acceleration(q, 0 * q, pendulum.gravity_effort(q)), 0, atol=1e-12)
    puma = puma_model()
    rng = np.random.default_rng(0)
    q3 = rng.uniform(-1, 1, (5, 3))
    acc = puma.acceleration(q3, 0 * q3, puma.gravity_effort(q3))
    assert np.allclose(acc, 0, atol=1e-9)
    # Joint 1 axis is vertical: gravity does no work on it.
    assert np.allclose(puma.gravity_effort(q3)[:, 0], 0, atol=1e-9)


def test_model_mismatch_is_a_parameter_and_unknown_names_raise():
    heavy = Pendulum().with_params(mass_kg=1.2, viscous_friction_nms=0.1)
    assert heavy.params()["mass_kg"] == 1.2
    with pytest.raises(ConfigError, match="masss_kg"):
        Pendulum().with_params(masss_kg=1.0)
    with pytest.raises(ConfigError, match="unknown model kind"):
        model_from_config("pendulumm", {})


def test_double_integrator_min_time_closed_form_cases():
    # From rest at distance d: T = 2 sqrt(d / a).
    assert double_integrator_min_time(1.0, 0.0, 1.0) == pytest.approx(2.0)
    assert double_integrator_min_time(-4.0, 0.0, 4.0) == pytest.approx(2.0)
    # On the switching curve: just brake, T = |v| / a.
    assert double_integrator_min_time(-0.5, 1.0, 1.0) == pytest.approx(1.0)
    assert double_integrator_min_time(0.0, 0.0, 1.0) == 0.0
    assert not math.isnan(double_integrator_min_time(0.3, -2.0, 1.0))
