"""analyse_run's ratios to the continuous optimum, on a hand-made run (no ROS)."""

import numpy as np
import pytest

from cell_controller.offline.analysis import RunData, analyse
from cell_tables.models import Pendulum
from cell_tables.optimum import optimal_trajectory, rest_to_rest_optimum


def _run_along_the_optimum(model, start, target, hold_s=0.5, period_s=0.01):
    """States every 10 ms: rest at ``start`` for 0.1 s, the optimal move, then rest."""
    opt = rest_to_rest_optimum(model, start, target)
    n_move = int(np.ceil(opt.total_time_s / period_s))
    t_move, states = optimal_trajectory(model, opt, n_move + 1)
    pre = np.tile([start, 0.0], (10, 1))
    post = np.tile([target, 0.0], (int(hold_s / period_s), 1))
    path = np.vstack([pre, states, post])
    time_s = 1.0 + np.concatenate([np.arange(10) * period_s, 0.1 + t_move,
                                   0.1 + t_move[-1] + (1 + np.arange(post.shape[0]))
                                   * period_s])
    started_ns = int(round((1.0 + 0.1) * 1e9))
    arrived_ns = int(round((1.0 + 0.1 + t_move[-1]) * 1e9))
    statuses = [{"target_id": "t0", "event": "planned", "phase": "moving",
                 "stamp_ns": started_ns, "target_started_ns": started_ns},
                {"target_id": "t0", "event": "arrived", "phase": "arrived",
                 "stamp_ns": arrived_ns, "target_started_ns": started_ns}]
    run = RunData(joint_names=["pendulum_joint"], time_s=time_s, position=path[:, :1],
                  velocity=path[:, 1:], applied_effort=np.zeros((path.shape[0], 1)),
                  commands=np.zeros((0, 1)), statuses=statuses, fine_statuses=[],
                  targets=[("t0", [target], [0.0])], handoffs=[], results=[])
    return run, opt


def test_ratios_are_one_along_the_optimum():
    model = Pendulum()
    run, opt = _run_along_the_optimum(model, -0.9, 0.6)
    report = analyse(run, [15.0], model=model)
    task = report.tasks[0]
    assert task.optimum_s == opt.total_time_s
    assert task.start_state == pytest.approx([-0.9, 0.0])
    assert task.arrival_ratio == pytest.approx(1.0, abs=0.01 / opt.total_time_s)
    # Settled counts from the handoff on: at the first sample after it.
    assert task.arrival_ratio <= task.settled_ratio <= task.arrival_ratio + 0.02 / opt.total_time_s
    assert report.ratio_medians() == (task.arrival_ratio, task.settled_ratio)
    text = report.summary_text()
    header = text.splitlines()[0].split()
    assert header[:8] == ["task", "outcome", "T*", "arrival", "settled", "arr/T*", "set/T*",
                          "replans"]
    median = next(line for line in text.splitlines() if line.startswith("median"))
    worst = next(line for line in text.splitlines() if line.startswith("worst"))
    assert median.split()[-2:] == [f"{task.arrival_ratio:.3f}", f"{task.settled_ratio:.3f}"]
    assert worst.split()[-2:] == median.split()[-2:]       # one task: the median is the worst
    assert report.ratio_worsts() == report.ratio_medians()


def _two_targets(run, leave_at_s, second_activation_s):
    """``run`` with a second target stated to take effect at ``second_activation_s``, and the
    state pushed out of the first target's tolerance at the sample nearest ``leave_at_s``."""
    k = int(np.argmin(np.abs(run.time_s - leave_at_s)))
    run.position[k] += 0.1
    run.targets.append(("t1", [run.targets[0][1][0]], [0.0]))
    run.target_activation_s = [0.0, second_activation_s]
    started_ns = int(round(second_activation_s * 1e9))
    run.statuses.append({"target_id": "t1", "event": "planned", "phase": "moving",
                         "stamp_ns": started_ns, "target_started_ns": started_ns})
    return run, run.time_s[k]


def test_settled_means_inside_for_good_until_the_next_target_takes_effect():
    model = Pendulum()
    run, _ = _run_along_the_optimum(model, -0.9, 0.6)
    alone = analyse(run, [15.0]).tasks[0].settle_time_s
    end_s = run.time_s[-1]
    # Out of the tolerance once after the second target took effect: not the first's business.
    run, _ = _two_targets(_run_along_the_optimum(model, -0.9, 0.6)[0], end_s - 0.1,
                          round(end_s - 0.2, 2))
    first = analyse(run, [15.0]).tasks[0]
    assert first.settle_time_s == alone
    # Out once before it: settled from the sample after that.
    run, left_s = _two_targets(_run_along_the_optimum(model, -0.9, 0.6)[0], end_s - 0.3,
                               round(end_s - 0.2, 2))
    first = analyse(run, [15.0]).tasks[0]
    assert first.settle_time_s == pytest.approx(left_s + 0.01 - first.start_s)


def test_no_model_no_ratios():
    model = Pendulum()
    run, _ = _run_along_the_optimum(model, 0.3, -0.3)
    task = analyse(run, [15.0]).tasks[0]
    assert task.optimum_s is None and task.settled_ratio is None
    assert task.settle_time_s is not None
