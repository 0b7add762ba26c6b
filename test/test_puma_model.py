"""The PUMA 560 model against an independent implementation of the published model.

The old test checked acc(q, 0, g(q)) = 0, which holds for any parameters. Here the package's
model (Pinocchio) is compared with a from-scratch Lagrangian model written from
/work/shared/reference/puma560.md alone: standard DH kinematics, the consensus link masses,
COMs and inertias, the wrist (links 4–6) as a point mass at the wrist centre, joint armature
G²·Jm with Jm = 200e-6, gravity −9.81 along the base z axis. The mass matrix comes from the
body Jacobians, the Coriolis terms from its Christoffel symbols (finite differences).
"""

import math

import numpy as np
import pytest

from conftest import puma_model

# ----------------------------------------------------------------------------- the reference
# (d, a, alpha) of the standard DH table, joints 1–3, without the base pedestal (d1 = 0).
DH = [(0.0, 0.0, math.pi / 2), (0.0, 0.4318, 0.0), (0.15005, 0.0203, -math.pi / 2)]
MASS = [0.0, 17.4, 4.8]
COM = [(0.0, 0.0, 0.0), (-0.3638, 0.006, 0.2275), (-0.0203, -0.0141, 0.070)]
INERTIA = [(0.0, 0.35, 0.0), (0.13, 0.524, 0.539), (0.066, 0.086, 0.0125)]
WRIST_MASS = 0.82 + 0.34 + 0.09                 # links 4, 5, 6
WRIST_CENTRE = (0.0, 0.0, 0.4318)               # d4 along z3, in link 3's frame
GEAR = (-62.6111, 107.815, -53.7063)
JM = 200e-6
G = np.array([0.0, 0.0, -9.81])


def _dh(theta, d, a, alpha):
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                     [0, sa, ca, d], [0, 0, 0, 1.0]])


def _bodies(q, payload_kg=0.0):
    """[(mass, COM in base, rotation of the body frame, principal inertia, index of link)]
    and the joint axes/origins [(z_{i-1}, o_{i-1})]."""
    frames, T = [], np.eye(4)
    axes = []
    for i, (d, a, alpha) in enumerate(DH):
        axes.append((T[:3, 2].copy(), T[:3, 3].copy()))
        T = T @ _dh(q[i], d, a, alpha)
        frames.append(T.copy())
    bodies = []
    for i in range(3):
        R, o = frames[i][:3, :3], frames[i][:3, 3]
        bodies.append((MASS[i], o + R @ np.array(COM[i]), R, np.diag(INERTIA[i]), i))
    R3, o3 = frames[2][:3, :3], frames[2][:3, 3]
    bodies.append((WRIST_MASS + payload_kg, o3 + R3 @ np.array(WRIST_CENTRE), R3,
                   np.zeros((3, 3)), 2))
    return bodies, axes


def _jacobians(point, link, axes):
    jv, jw = np.zeros((3, 3)), np.zeros((3, 3))
    for j in range(link + 1):
        z, o = axes[j]
        jv[:, j] = np.cross(z, point - o)
        jw[:, j] = z
    return jv, jw


def mass_matrix(q):
    bodies, axes = _bodies(q)
    M = np.diag(np.square(GEAR) * JM)
    for m, p, R, inertia, link in bodies:
        jv, jw = _jacobians(p, link, axes)
        M += m * jv.T @ jv + jw.T @ (R @ inertia @ R.T) @ jw
    return M


def gravity(q):
    bodies, axes = _bodies(q)
    return sum(-m * _jacobians(p, link, axes)[0].T @ G for m, p, _, _, link in bodies)


def coriolis(q, qd, h=1e-6):
    """C(q, q̇) q̇ from the Christoffel symbols of M (central differences)."""
    dM = [(mass_matrix(q + h * e) - mass_matrix(q - h * e)) / (2 * h) for e in np.eye(3)]
    c = np.zeros(3)
    for k in range(3):
        for i in range(3):
            for j in range(3):
                c[k] += 0.5 * (dM[i][k, j] + dM[j][k, i] - dM[k][i, j]) * qd[i] * qd[j]
    return c


def reference_acceleration(q, qd, tau, friction=(0.0, 0.0, 0.0)):
    rhs = tau - coriolis(q, qd) - gravity(q) - np.asarray(friction) * qd
    return np.linalg.solve(mass_matrix(q), rhs)


# ----------------------------------------------------------------------------- the checks
@pytest.fixture(scope="module")
def puma():
    return puma_model()


def _states(n, seed=20261214):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi, math.pi, (n, 3))
    qd = rng.uniform(-2.0, 2.0, (n, 3))
    tau = rng.uniform(-1, 1, (n, 3)) * np.array([97.6, 186.4, 89.4])
    return q, qd, tau


def test_the_reference_itself_is_sane():
    """At qz = 0 the holding torques are those Corke's Robotics Toolbox prints for the same
    consensus model (``p560.gravload(qz)``: 0, 37.4837, 0.2489 N·m); none at joint 1, whose
    axis is vertical. M is symmetric positive definite."""
    assert np.allclose(gravity(np.zeros(3)), [0.0, 37.4837, 0.2489], atol=1e-4)
    M = mass_matrix(np.array([0.3, -0.7, 1.1]))
    assert np.allclose(M, M.T) and np.all(np.linalg.eigvalsh(M) > 0)


def test_gravity_matches_the_independent_model(puma):
    q, _, _ = _states(40)
    ours = np.array([gravity(x) for x in q])
    assert np.allclose(puma.gravity_effort(q), ours, rtol=1e-9, atol=1e-9)


def test_acceleration_matches_the_independent_model(puma):
    q, qd, tau = _states(40)
    ours = np.array([reference_acceleration(*x) for x in zip(q, qd, tau)])
    theirs = puma.acceleration(q, qd, tau)
    assert np.allclose(theirs, ours, rtol=1e-6, atol=1e-6), np.max(np.abs(theirs - ours))


def test_mass_matrix_and_coriolis_are_seen_separately(puma):
    """acc(q, 0, e_k) = M⁻¹(e_k − g) gives M column by column; acc(q, q̇, g) gives −M⁻¹ C q̇:
    a wrong inertia cannot hide behind a right gravity term (the old test's blind spot)."""
    q, qd, _ = _states(10, seed=7)
    for x, v in zip(q, qd):
        g = gravity(x)
        columns = [puma.acceleration(x, np.zeros(3), g + e) for e in np.eye(3)]
        assert np.allclose(np.linalg.inv(np.array(columns).T), mass_matrix(x), rtol=1e-6,
                           atol=1e-6)
        assert np.allclose(puma.acceleration(x, v, g),
                           -np.linalg.solve(mass_matrix(x), coriolis(x, v)),
                           rtol=1e-6, atol=1e-6)


def test_friction_is_viscous_at_the_joints():
    rubbed = puma_model().with_params(viscous_friction_nms=(1.0, 2.0, 3.0))
    q, qd, tau = _states(5, seed=3)
    ours = np.array([reference_acceleration(*x, friction=(1.0, 2.0, 3.0))
                     for x in zip(q, qd, tau)])
    assert np.allclose(rubbed.acceleration(q, qd, tau), ours, rtol=1e-6, atol=1e-6)


def test_a_smoothed_coulomb_term_is_tanh_of_the_speed_and_the_plant_keeps_the_step():
    """Oracle: Tc⁺ max(t, 0) + Tc⁻ min(t, 0), t = tanh(q̇ / w), by hand; 0 at rest, within 1 %
    of the step beyond 2.65 w. The smoothing is a controller's: not a parameter of the arm in
    a table file, and a smoothed model simulates through the numpy RK4, not the step's
    compiled period."""
    from cell_tables.errors import ConfigError
    from cell_tables.models import simulate

    coulomb = dict(coulomb_friction_pos_nm=(20.0, 10.0, 5.0),
                   coulomb_friction_neg_nm=(25.0, 8.0, 6.0))
    arm = puma_model(viscous_friction_nms=(1.0, 2.0, 3.0), **coulomb)
    smooth = arm.with_params(coulomb_smoothing_rads=0.05)
    qd = np.array([[0.0, 0.0, 0.0], [0.01, -0.02, 0.04], [-0.2, 0.2, -1.0], [3.0, -3.0, 0.14]])
    t = np.tanh(qd / 0.05)
    expected = (np.array([1.0, 2.0, 3.0]) * qd + np.array([20.0, 10.0, 5.0]) * np.maximum(t, 0)
                + np.array([25.0, 8.0, 6.0]) * np.minimum(t, 0))
    np.testing.assert_allclose(smooth.friction_effort(qd), expected, rtol=1e-14, atol=0.0)
    np.testing.assert_array_equal(smooth.friction_effort(np.zeros(3)), 0.0)
    fast = np.abs(qd) > 2.65 * 0.05
    step = arm.friction_effort(qd)
    np.testing.assert_allclose(smooth.friction_effort(qd)[fast], step[fast], rtol=0.01)
    assert np.any(np.abs(smooth.friction_effort(qd) - step)[~fast] > 1.0)   # not the step
    assert "coulomb_smoothing_rads" not in smooth.params() and smooth.params() == arm.params()
    numba_smooth = smooth.with_params(evaluation="closed_form_numba")
    assert numba_smooth.period_kernel_with("cell_exit", "", "_exit_map") is None
    state, effort = np.array([0.3, 0.9, -1.0, 0.01, -0.02, 0.0]), np.array([30.0, -20.0, 5.0])
    np.testing.assert_allclose(numba_smooth.period_integrator(0.01, 0.001)(state, effort),
                               simulate(smooth, state, effort, 0.01, 0.001), rtol=1e-12)
    for bad in (-0.1, math.nan, math.inf):
        with pytest.raises(ConfigError, match="coulomb_smoothing_rads"):
            arm.with_params(coulomb_smoothing_rads=bad)
