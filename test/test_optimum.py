"""T* of cell_tables.optimum against its oracles: the reference values, shooting with more
switches, a CasADi OCP, the mirror symmetries and the double integrator's closed form."""

import math

import numpy as np
import pytest

from cell_tables.errors import ConfigError
from cell_tables.models import DoubleIntegrator, Pendulum
from cell_tables.optimum import (OneJointDynamics, optimal_trajectory, rest_to_rest_optimum,
                                 shooting_min_time)

# ../shared/reference/optimality.md: start, target, T*, switch time, switch angle.
REFERENCE = [
    (-1.2, 0.3, 0.556881, 0.216543, -0.643904), (-1.2, 0.6, 0.585889, 0.252257, -0.451394),
    (-1.2, 0.9, 0.615123, 0.287901, -0.234775), (-1.2, 1.2, 0.646011, 0.323006, 0.000000),
    (-0.9, 0.3, 0.501967, 0.210675, -0.409129), (-0.9, 0.6, 0.540979, 0.250028, -0.216618),
    (-0.9, 0.9, 0.577964, 0.288982, 0.000000), (-0.9, 1.2, 0.615123, 0.327221, 0.234775),
    (-0.6, 0.3, 0.442183, 0.202109, -0.192510), (-0.6, 0.6, 0.494249, 0.247124, 0.000000),
    (-0.6, 0.9, 0.540979, 0.290951, 0.216618), (-0.6, 1.2, 0.585889, 0.333633, 0.451394),
    (-0.3, 0.3, 0.371228, 0.185614, 0.000000), (-0.3, 0.6, 0.442183, 0.240073, 0.192510),
    (-0.3, 0.9, 0.501967, 0.291292, 0.409129), (-0.3, 1.2, 0.556881, 0.340338, 0.643904),
]


def test_check_value():
    # A = 2, g/l = 1, (0, 0) → (π, 0): T* = 2.566591 (optimality.md).
    result = rest_to_rest_optimum(OneJointDynamics(2.0, 1.0), 0.0, math.pi)
    assert abs(result.total_time_s - 2.566591) < 1e-6


@pytest.mark.parametrize("start, target, total, switch_time, switch_angle", REFERENCE)
def test_reference_table(start, target, total, switch_time, switch_angle):
    result = rest_to_rest_optimum(Pendulum(), start, target)
    # The table is printed to 6 decimals: agreement to its last digit.
    assert abs(result.total_time_s - total) <= 5e-7 + 1e-12
    assert abs(result.switch_time_s - switch_time) <= 5e-7 + 1e-12
    assert abs(result.switch_angle_rad - switch_angle) <= 5e-7 + 1e-12
    assert result.first_sign == 1


def test_switch_angle_is_the_energy_balance():
    model = Pendulum()
    a_lim, g = model.effort_limit_nm, model.gravity_mps2
    for start, target, *_ in REFERENCE:
        expected = 0.5 * (start + target) + g * (math.cos(start) - math.cos(target)) / (2 * a_lim)
        assert rest_to_rest_optimum(model, start, target).switch_angle_rad == \
            pytest.approx(expected, abs=1e-15)


@pytest.mark.parametrize("seed", [0, 1])
def test_mirror_images_are_bit_identical(seed):
    rng = np.random.default_rng(seed)
    model = Pendulum()
    for a, b in rng.uniform(-1.5, 1.5, size=(20, 2)):
        forward = rest_to_rest_optimum(model, a, b)
        back = rest_to_rest_optimum(model, b, a)
        mirror = rest_to_rest_optimum(model, -a, -b)
        assert forward.total_time_s == back.total_time_s == mirror.total_time_s
        # The reversed trip brakes first for as long as the forward trip drives.
        assert back.switch_time_s == pytest.approx(forward.total_time_s - forward.switch_time_s,
                                                   abs=1e-14)
        assert back.switch_angle_rad == forward.switch_angle_rad
        assert mirror.switch_angle_rad == -forward.switch_angle_rad


def test_double_integrator_limit():
    # a = 0: T* = 2 sqrt(|Δ|/A), the closed form of cell_tables.models.
    from cell_tables.models import double_integrator_min_time
    model = DoubleIntegrator(mass_kg=2.0, effort_limit_nm=3.0)
    for start, target in [(0.0, 1.0), (0.5, -2.0), (-1.0, 0.25)]:
        result = rest_to_rest_optimum(model, start, target)
        closed = float(double_integrator_min_time(start - target, 0.0, 1.5))
        assert result.total_time_s == pytest.approx(closed, rel=1e-12)
        assert result.switch_time_s == pytest.approx(closed / 2, rel=1e-12)
        assert result.switch_angle_rad == pytest.approx(0.5 * (start + target), abs=1e-15)


def test_optimal_trajectory_ends_at_rest_on_target():
    model = Pendulum()
    result = rest_to_rest_optimum(model, -1.2, 0.9)
    t, states = optimal_trajectory(model, result)
    assert t[-1] == result.total_time_s
    assert np.allclose(states[-1], [0.9, 0.0], atol=1e-8)
    assert np.allclose(states[0], [-1.2, 0.0])
    assert np.max(np.abs(states[:, 1])) == pytest.approx(result.peak_speed_rads, rel=1e-3)


def test_misuse_raises():
    with pytest.raises(ConfigError):
        OneJointDynamics(accel_limit=5.0, gravity_ratio=9.81)    # cannot hold every angle
    with pytest.raises(ConfigError):
        rest_to_rest_optimum(Pendulum(viscous_friction_nms=0.3), 0.0, 1.0)
    with pytest.raises(ConfigError):
        rest_to_rest_optimum(Pendulum(), 0.0, math.nan)
    assert rest_to_rest_optimum(Pendulum(), 0.4, 0.4).total_time_s == 0.0


@pytest.mark.parametrize("n_switches", [2, 3])
@pytest.mark.parametrize("start, target", [(-1.2, 0.3), (0.9, -0.6)])
def test_shooting_with_more_switches_confirms_one(n_switches, start, target):
    model = Pendulum()
    reference = rest_to_rest_optimum(model, start, target)
    shot = shooting_min_time(model, start, target, n_switches)
    assert shot.success
    assert shot.total_time_s == pytest.approx(reference.total_time_s, abs=1e-6)
    # Every arc but one drive and one brake shrinks to zero: one switch is optimal.
    arcs = np.array(shot.arc_durations_s)
    drive = arcs[0::2].sum() if shot.first_sign == reference.first_sign else arcs[1::2].sum()
    assert drive == pytest.approx(reference.switch_time_s, abs=1e-5)
    significant = np.flatnonzero(arcs > 1e-5)
    merged = len(significant) - np.count_nonzero(np.diff(significant) == 2) \
        if significant.size else 0
    # Non-zero arcs of the same sign separated only by a zero arc are one arc.
    assert merged <= 2


@pytest.mark.slow
@pytest.mark.parametrize("start, target", [(-1.2, 0.3), (0.6, -0.9)])
def test_casadi_ocp_agrees(start, target):
    pytest.importorskip("casadi")
    from cell_tables.optimum import casadi_min_time
    model = Pendulum()
    reference = rest_to_rest_optimum(model, start, target)
    assert casadi_min_time(model, start, target) == pytest.approx(reference.total_time_s,
                                                                  rel=1e-6)
