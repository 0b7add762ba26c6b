"""The PUMA's minimum-time OCP: its dynamics against Pinocchio, and one small task solved."""

import numpy as np
import pytest
from conftest import puma_model

casadi = pytest.importorskip("casadi")
pytest.importorskip("pinocchio")

from cell_tables.arm.ocp import (max_rest_acceleration, min_time_lower_bound,  # noqa: E402
                                 ocp_dynamics_error, resimulate, solve_min_time)


@pytest.mark.parametrize("params", [
    {}, {"payload_kg": 2.0, "viscous_friction_nms": (5.8, 9.5, 4.0)}])
def test_ocp_dynamics_match_pinocchio(params):
    assert ocp_dynamics_error(puma_model(**params), n_states=300, seed=4) < 1e-9


def test_resimulate_is_the_pinocchio_rk4_of_the_model():
    model = puma_model()
    efforts = np.array([[50.0, 100.0, -40.0], [-50.0, -100.0, 40.0]])
    start = np.array([0.0, 1.0, -1.0, 0.0, 0.0, 0.0])
    states = resimulate(model, start, efforts, 0.05, 5)
    from cell_tables.models import simulate
    step_one = simulate(model, start, efforts[0], 0.05, 0.01)
    np.testing.assert_allclose(states[1], step_one, rtol=0, atol=1e-9)
    assert states.shape == (3, 6)


def test_lower_bound_is_each_joint_a_double_integrator():
    model = puma_model()
    a = max_rest_acceleration(model)
    assert a.shape == (3,) and np.all(a > 0)
    start, target = np.zeros(3), np.array([0.0, 0.9, 0.0])
    assert min_time_lower_bound(model, start, target) == pytest.approx(2 * np.sqrt(0.9 / a[1]))


@pytest.mark.slow
def test_small_task_solved_reaches_target_above_lower_bound():
    model = puma_model()
    start, target = np.array([-0.2, 1.0, -1.2]), np.array([0.2, 1.4, -1.6])
    solution = solve_min_time(model, start, target, n_intervals=20, substeps=2,
                              resim_substeps=8, task_name="small")
    assert solution.success, solution.solver_status
    assert solution.resim_final_error < 1e-4          # rad and rad/s, at T*
    assert solution.resim_max_deviation < 1e-4
    assert solution.final_time_s >= solution.lower_bound_s
    assert solution.lower_bound_s == pytest.approx(min_time_lower_bound(model, start, target))
    assert np.all(solution.peak_effort_fraction <= 1.0 + 1e-6)
    lo, hi = model.position_limits_rad
    assert np.all(solution.states[:, :3] >= np.array(lo) - 1e-9)
    assert np.all(solution.states[:, :3] <= np.array(hi) + 1e-9)
    np.testing.assert_allclose(solution.states[0], np.r_[start, np.zeros(3)], atol=1e-9)
    np.testing.assert_allclose(solution.states[-1], np.r_[target, np.zeros(3)], atol=1e-9)
    assert solution.time_s.shape == (21,) and solution.efforts.shape == (20, 3)
    assert solution.time_s[-1] == pytest.approx(solution.final_time_s)
    # Minimum time with box efforts is bang-bang: most intervals sit at a limit.
    at_limit = np.abs(solution.efforts) >= 0.999 * model.effort_limits
    assert at_limit.mean() > 0.7
    # A slower move is feasible too, so the optimum cannot be beaten by its own tightening.
    slow = solve_min_time(model, start, target, n_intervals=20,
                          velocity_limits_rad_s=(1.0, 1.0, 1.0))
    assert slow.success and slow.final_time_s > solution.final_time_s
    assert np.all(slow.peak_velocity_rad_s <= 1.0 + 1e-6)


@pytest.mark.slow
def test_multi_start_is_deterministic_and_never_worse_than_the_straight_line():
    model = puma_model()
    start, target = np.array([-0.5, 1.8, -0.4]), np.array([1.5, -0.2, -1.8])
    first = solve_min_time(model, start, target, n_intervals=40)
    again = solve_min_time(model, start, target, n_intervals=40)
    assert first.success and again.success
    assert first.n_starts == 6 and 1 <= first.n_agreed <= first.n_starts
    assert abs(first.final_time_s - again.final_time_s) < 1e-9
    np.testing.assert_array_equal(first.efforts, again.efforts)
    single = solve_min_time(model, start, target, n_intervals=40, n_starts=1)
    assert single.n_starts == 1
    assert first.final_time_s <= single.final_time_s + 1e-9
    # The independent OCP's best: 0.5517 s (a seeded random start finds it; the line 0.5551 s).
    assert first.final_time_s <= 0.5517 * 1.002


@pytest.mark.slow
def test_a_guess_keeps_its_basin_and_a_guide_that_lost_it_runs_the_six_starts():
    """How the run analysis re-solves T* from a compiled move (MoveGuide): from a start
    2e-4 rad away, a guess of the optimum's states and efforts keeps its basin, which the
    line alone misses; a guide into the line's basin is caught against the six starts' T*
    and the six run."""
    from cell_controller.offline.analysis import MoveGuide, continuous_optimum

    model = puma_model()
    start, target = np.array([-0.5, 1.8, -0.4]), np.array([1.5, -0.2, -1.8])
    best = solve_min_time(model, start, target, n_intervals=40)
    line = solve_min_time(model, start, target, n_intervals=40, n_starts=1)
    assert best.final_time_s < line.final_time_s - 1e-3           # two basins
    nearby = start + np.array([2e-4, -2e-4, 1e-4])
    guided = solve_min_time(model, nearby, target, n_intervals=40, n_starts=1,
                            guesses=[("best", best.states, best.efforts, best.final_time_s)])
    assert guided.success and guided.n_starts == 2
    assert guided.final_time_s == pytest.approx(best.final_time_s, rel=1e-3)
    lost = MoveGuide("line", line.states, line.efforts, line.final_time_s, best.final_time_s)
    t_star, _ = continuous_optimum(model, nearby, target, with_switches=True, guide=lost)
    assert t_star == pytest.approx(best.final_time_s, rel=1e-3)   # the six starts ran


def test_n_starts_must_be_positive_and_guesses_well_formed():
    from cell_tables.errors import ConfigError, DimensionError
    with pytest.raises(ConfigError):
        solve_min_time(puma_model(), np.zeros(3), np.ones(3), n_starts=0)
    with pytest.raises(DimensionError, match="guess"):
        solve_min_time(puma_model(), np.zeros(3), np.ones(3),
                       guesses=[("g", np.zeros((5, 6)), np.zeros((5, 3)), 1.0)])
    with pytest.raises(ConfigError, match="duration"):
        solve_min_time(puma_model(), np.zeros(3), np.ones(3),
                       guesses=[("g", np.zeros((5, 6)), np.zeros((4, 3)), 0.0)])


def test_the_ocp_smooths_a_coulomb_step_and_keeps_the_rest():
    """Oracle: the numpy accelerations of the model with its Coulomb term smoothed
    (SerialArm.coulomb_smoothing_rads = COULOMB_SMOOTHING_RADS), which is the step itself
    beyond 2.65 widths: IPOPT gets derivatives, and the frictionless PUMA's dynamics are
    untouched (the test above)."""
    from cell_tables.arm.ocp import casadi_dynamics
    from cell_tables.serial_arm import COULOMB_SMOOTHING_RADS
    from conftest import published_friction

    model = puma_model(payload_kg=2.0, **published_friction())
    rng = np.random.default_rng(5)
    q = rng.uniform(-1.5, 1.5, (200, 3))
    qd = rng.uniform(-0.3, 0.3, (200, 3)) * rng.choice([0.1, 1.0, 20.0], (200, 1))
    tau = rng.uniform(-1.0, 1.0, (200, 3)) * model.effort_limits
    ocp = np.asarray(casadi_dynamics(model).map(200)(np.concatenate([q, qd], 1).T, tau.T)).T
    smooth = model.with_params(coulomb_smoothing_rads=COULOMB_SMOOTHING_RADS)
    np.testing.assert_allclose(ocp[:, 3:], smooth.acceleration(q, qd, tau), rtol=1e-9,
                               atol=1e-9)
    fast = np.all(np.abs(qd) > 2.65 * COULOMB_SMOOTHING_RADS, axis=1)
    assert fast.any() and (~fast).any()
    step = model.acceleration(q, qd, tau)
    np.testing.assert_allclose(ocp[fast, 3:], step[fast], rtol=0.0, atol=0.01 * 30.0)
    assert np.max(np.abs(ocp[~fast, 3:] - step[~fast])) > 1.0          # not the step there
