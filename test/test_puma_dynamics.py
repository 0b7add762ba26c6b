"""The PUMA 560 (its URDF as a SerialArm): the generated closed form against Pinocchio, and the
model's parameters. (A model outside the closed form's structure: test_urdf_robots.)"""

import math
import pickle
import types

import numpy as np
import pytest

from cell_tables.errors import ConfigError, DimensionError
from cell_tables.models import rk4_step, simulate
from conftest import published_friction, puma_model

pin = pytest.importorskip("pinocchio")

TOLERANCE = 1e-9
G = 9.81
A2, A3, D4 = 0.4318, 0.0203, 0.4318      # standard DH of the consensus model (m)

#: Parameter sets the closed form is regenerated for and checked under.
PARAMETER_SETS = {
    "consensus": {},
    "payload_offset": {"payload_kg": 2.0, "payload_com_m": (0.02, -0.01, 0.50)},
    # AKB86's motor inertias as armature G²·Jm.
    "akb86_motors": {"armature_kgm2": tuple(g * g * jm for g, jm in zip(
        (-62.6111, 107.815, -53.7063), (291e-6, 409e-6, 299e-6)))},
}


def random_states(seed, n=300):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-2 * np.pi, 2 * np.pi, (n, 3))
    qd = rng.uniform(-6.0, 6.0, (n, 3))
    tau = rng.uniform(-1.0, 1.0, (n, 3)) * np.array([97.6, 186.4, 89.4])
    return q, qd, tau


def relative(value, reference):
    n = value.shape[0]
    diff = np.abs(value - reference).reshape(n, -1).max(axis=1)
    scale = np.maximum(np.abs(reference).reshape(n, -1).max(axis=1), 1.0)
    return float(np.max(diff / scale))


def pinocchio_reference(model, q, qd, tau):
    """M, C·q̇ + g, g and q̈ from Pinocchio's CRBA, RNEA and ABA, state by state."""
    pin_model, _ = model.pinocchio_model
    data = pin_model.createData()
    n = q.shape[0]
    mass, bias, gravity, accel = (np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3)),
                                  np.empty((n, 3)))
    for i in range(n):
        upper = pin.crba(pin_model, data, q[i])
        mass[i] = np.triu(upper) + np.triu(upper, 1).T
        bias[i] = pin.rnea(pin_model, data, q[i], qd[i], np.zeros(3))
        gravity[i] = pin.computeGeneralizedGravity(pin_model, data, q[i])
        accel[i] = pin.aba(pin_model, data, q[i], qd[i], tau[i])
    return mass, bias, gravity, accel


@pytest.mark.parametrize("name", sorted(PARAMETER_SETS))
def test_closed_form_matches_pinocchio(name):
    model = puma_model(**PARAMETER_SETS[name])
    q, qd, tau = random_states(seed=11)
    mass, bias, gravity, accel = pinocchio_reference(model, q, qd, tau)
    closed = model.closed_form
    assert relative(closed.mass_matrix(q), mass) < TOLERANCE
    assert relative(closed.bias_effort(q, qd), bias) < TOLERANCE
    assert relative(closed.gravity_effort(q), gravity) < TOLERANCE
    assert relative(closed.forward(q, qd, tau), accel) < TOLERANCE
    assert relative(model.acceleration(q, qd, tau), accel) < TOLERANCE
    assert max(e for _, e in closed.generation_errors) < TOLERANCE


@pytest.mark.slow     # numba compiles four kernels (~1.5 s each)
def test_numba_path_matches_pinocchio():
    pytest.importorskip("numba")
    model = puma_model(evaluation="closed_form_numba")
    q, qd, tau = random_states(seed=12)
    mass, bias, gravity, accel = pinocchio_reference(model, q, qd, tau)
    assert relative(model.mass_matrix(q), mass) < TOLERANCE
    assert relative(model.bias_effort(q, qd), bias) < TOLERANCE
    assert relative(model.gravity_effort(q), gravity) < TOLERANCE
    assert relative(model.acceleration(q, qd, tau), accel) < TOLERANCE


def test_evaluation_paths_agree_with_friction_and_any_batch_shape():
    friction = published_friction()
    q, qd, tau = random_states(seed=13, n=240)
    q, qd, tau = (a.reshape(4, 60, 3) for a in (q, qd, tau))      # ≥ the parallel threshold
    closed = puma_model(payload_kg=1.5, **friction)
    reference = closed.with_params(evaluation="pinocchio")
    out = closed.acceleration(q, qd, tau)
    assert out.shape == (4, 60, 3)
    assert relative(out.reshape(-1, 3), reference.acceleration(q, qd, tau).reshape(-1, 3)) \
        < TOLERANCE
    one = reference.acceleration(q[0, 0], qd[0, 0], tau[0, 0])      # the looping small batch
    assert relative(out[0, 0][None], one[None]) < TOLERANCE
    for method in ("gravity_effort", "mass_matrix"):
        a, b = getattr(closed, method)(q[0]), getattr(reference, method)(q[0])
        assert relative(a, b) < TOLERANCE
    assert relative(closed.bias_effort(q[0], qd[0]), reference.bias_effort(q[0], qd[0])) \
        < TOLERANCE
    assert relative(closed.inverse_dynamics(q[0], qd[0], tau[0] / 10),
                    reference.inverse_dynamics(q[0], qd[0], tau[0] / 10)) < TOLERANCE


def test_inverse_dynamics_inverts_acceleration():
    model = puma_model(payload_kg=2.0, **published_friction())
    q, qd, tau = random_states(seed=15)
    qdd = model.acceleration(q, qd, tau)
    assert np.max(np.abs(model.inverse_dynamics(q, qd, qdd) - tau)) < 1e-9 * 200


@pytest.mark.parametrize("q, expected", [
    ((0.0, 0.0, 0.0), (0.0, G * (A2 + A3), G * A3)),                 # L-shape: forearm up
    ((0.7, 0.0, -math.pi / 2), (0.0, G * (A2 + D4), G * D4)),         # stretched, horizontal
])
def test_payload_changes_gravity_by_m_g_r(q, expected):
    mass = 2.0
    q = np.array(q)
    delta = puma_model(payload_kg=mass).gravity_effort(q) - puma_model().gravity_effort(q)
    np.testing.assert_allclose(delta, mass * np.array(expected), rtol=1e-12, atol=1e-12)


def test_payload_adds_inertia_about_joint_1():
    q = np.array([0.0, 0.0, -math.pi / 2])             # stretched: wrist at r = a2 + d4 ...
    delta = puma_model(payload_kg=2.0).mass_matrix(q)[0, 0] - puma_model().mass_matrix(q)[0, 0]
    offset = 0.15005                                   # ... and d3 off the axis of joint 1
    assert delta == pytest.approx(2.0 * ((A2 + D4) ** 2 + offset ** 2), rel=1e-12)


def test_friction_overrides_change_net_effort_only():
    base = puma_model()
    published = published_friction()
    assert published["coulomb_friction_pos_nm"][0] == pytest.approx(0.395 * 62.6111)
    assert published["viscous_friction_nms"][1] == pytest.approx(107.815 ** 2 * 0.817e-3)
    rough = base.with_params(**published)
    q, qd, tau = random_states(seed=16)
    qd[:10, 1] = 0.0                                   # a joint at rest: no Coulomb term
    expected_loss = (np.array(published["viscous_friction_nms"]) * qd
                     + np.where(qd > 0, published["coulomb_friction_pos_nm"], 0.0)
                     - np.where(qd < 0, published["coulomb_friction_neg_nm"], 0.0))
    np.testing.assert_array_equal(rough.friction_effort(qd), expected_loss)
    assert np.all(rough.friction_effort(qd)[:10, 1] == 0.0)
    np.testing.assert_allclose(rough.acceleration(q, qd, tau),
                               base.acceleration(q, qd, tau - expected_loss), rtol=0, atol=1e-9)
    # Friction always opposes motion: it dissipates power.
    assert np.all(rough.friction_effort(qd) * qd >= 0.0)
    assert np.array_equal(rough.gravity_effort(q), base.gravity_effort(q))


def test_joint_limits_carried_by_model_and_used_by_state_limits():
    from cell_controller.core.limits import StateLimits
    model = puma_model()
    lo, hi = model.position_limits_rad
    np.testing.assert_allclose(np.degrees(lo), [-160, -45, -225])
    np.testing.assert_allclose(np.degrees(hi), [160, 225, 45])
    pin_model, _ = model.pinocchio_model
    np.testing.assert_array_equal(pin_model.lowerPositionLimit, lo)
    np.testing.assert_array_equal(pin_model.upperPositionLimit, hi)
    edges = [np.array([-0.5, 0.5])] * 3 + [np.array([-2.0, 2.0])] * 3
    tables = types.SimpleNamespace(model=model, grid=types.SimpleNamespace(edges=edges))
    limits = StateLimits.from_tables(tables)
    from cell_controller.core.limits import JOINT_LIMIT_TOLERANCE_RAD as tolerance
    np.testing.assert_allclose(limits.plausible_lo, np.asarray(lo) - tolerance)
    np.testing.assert_allclose(limits.plausible_hi, np.asarray(hi) + tolerance)
    assert limits.implausible((0.0, 3.5, 0.0, 0, 0, 0)) is None        # inside travel
    # A move riding the elbow's limit passes it by a few µrad: plausible; 0.02 rad: not.
    assert limits.implausible((0.0, 0.0, hi[2] + 1e-5, 0, 0, 0)) is None
    assert "outside the plausible range" in limits.implausible((0.0, 0.0, hi[2] + 0.02,
                                                                 0, 0, 0))
    assert "outside the plausible range" in limits.implausible((0.0, 4.0, 0.0, 0, 0, 0))


def test_model_interface_simulate_and_rk4_unchanged():
    model = puma_model()
    reference = model.with_params(evaluation="pinocchio")
    state = np.array([[0.1, 0.8, -1.0, 0.0, 0.0, 0.0], [0.3, 0.2, -0.5, 1.0, -1.0, 0.5]])
    effort = model.bang_bang_inputs()[[2, 5]]
    fast = simulate(model, state, effort, 0.05, 0.005)
    slow = simulate(reference, state, effort, 0.05, 0.005)
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rk4_step(model, state, effort, 0.01),
                               rk4_step(reference, state, effort, 0.01), rtol=0, atol=1e-12)
    assert model.bang_bang_inputs().shape == (8, 3)
    assert model.joint_names == ("puma_joint_1", "puma_joint_2", "puma_joint_3")
    np.testing.assert_array_equal(model.effort_limits, [97.6, 186.4, 89.4])
    rest = np.array([0.2, 1.0, -1.2])
    np.testing.assert_allclose(model.acceleration(rest, np.zeros(3), model.gravity_effort(rest)),
                               0.0, atol=1e-12)


def test_params_round_trip_and_overrides():
    model = puma_model(payload_kg=2.0, evaluation="pinocchio")
    params = model.params()
    assert "evaluation" not in params and params["payload_kg"] == 2.0
    assert puma_model(**{k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}) \
        == model.with_params(evaluation="closed_form")
    with pytest.raises(ConfigError, match="payload"):
        model.with_params(payload=1.0)
    with pytest.raises(ConfigError, match="≥ 0"):
        puma_model(viscous_friction_nms=(-1.0, 0.0, 0.0))
    with pytest.raises(DimensionError, match="expected 3"):
        puma_model(effort_limits_nm=(1.0, 2.0))
    with pytest.raises(ConfigError, match="evaluation"):
        puma_model(evaluation="fast")


def test_pickles_without_its_caches():
    model = puma_model(payload_kg=1.0)
    q = np.array([[0.1, 0.2, 0.3]])
    before = model.gravity_effort(q)
    copy = pickle.loads(pickle.dumps(model))
    assert copy == model
    np.testing.assert_array_equal(copy.gravity_effort(q), before)


def test_generated_source_is_plain_arithmetic():
    source = puma_model().closed_form.source
    compile(source, "<generated>", "exec")
    names = set(__import__("re").findall(r"\b(cos|sin|exp|sqrt|tan|abs)\(", source))
    assert names == {"cos", "sin"}
