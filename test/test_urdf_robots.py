"""Robots from URDF (:class:`cell_tables.serial_arm.SerialArm`) against the models they replace.

Oracles: the PUMA 560 built joint by joint from its standard-DH table (the construction the
package used before its URDF, kept here as the reference), and the pendulum's closed form
(:class:`cell_tables.models.Pendulum`). The shipped URDFs must give the same M, bias and
forward dynamics to 1e-12 relative at seeded random states. A UR5 nobody here wrote
(vendored from example-robot-data) loads with its wrist locked, its limits from its URDF, and
a closed form equal to Pinocchio; where no closed form exists (a prismatic joint, too many
joints in the series) the model falls back to Pinocchio.
"""

import math
import pickle

import numpy as np
import pytest

from cell_tables.closed_form import ClosedFormDynamics, dependent_joints
from cell_tables.errors import ClosedFormError, ConfigError, DimensionError
from cell_tables.models import (Pendulum, SerialArm, model_from_config, model_from_file,
                                model_overrides_from_file)

pin = pytest.importorskip("pinocchio")

EQUAL = 1e-12                       # the URDF against the model it replaces, relative
GENERATED = 1e-10                   # the generated closed form against Pinocchio
PUMA_GEARS = (-62.6111, 107.815, -53.7063)
PUMA_JOINTS = ("puma_joint_1", "puma_joint_2", "puma_joint_3")
UR5_ARM = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint")
UR5_WRIST = ("wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
UR5_URDF = "robots/ur5/ur5_robot.urdf"


def dh_puma(payload_kg=0.0, payload_com_m=(0.0, 0.0, 0.4318), motor_inertia_kgm2=(200e-6,) * 3):
    """The oracle: the PUMA 560's joints 1–3 from the consensus standard-DH parameters
    (Corke & Armstrong-Hélouvry 1994), wrist and payload point masses in link 3's DH frame,
    armature G²·Jm: the Pinocchio model as the package built it before its URDF."""
    dh = [(0.0, 0.0, math.pi / 2), (0.0, 0.4318, 0.0), (0.15005, 0.0203, -math.pi / 2)]
    mass = [0.0, 17.4, 4.8]
    com = [(0, 0, 0), (-0.3638, 0.006, 0.2275), (-0.0203, -0.0141, 0.070)]
    inertia = [(0, 0.35, 0), (0.13, 0.524, 0.539), (0.066, 0.086, 0.0125)]
    model = pin.Model()
    model.gravity.linear = np.array([0.0, 0.0, -9.81])
    parent, placement = 0, pin.SE3.Identity()
    for i, (d, a, alpha) in enumerate(dh):
        joint = model.addJoint(parent, pin.JointModelRZ(), placement, f"joint_{i + 1}")
        link_frame = (pin.SE3(np.eye(3), np.array([0, 0, d]))
                      * pin.SE3(np.eye(3), np.array([a, 0, 0]))
                      * pin.SE3(pin.utils.rotate("x", alpha), np.zeros(3)))
        body = pin.Inertia(mass[i], np.array(com[i], float), np.diag(inertia[i]))
        model.appendBodyToJoint(joint, body, link_frame)
        if i == 2:
            wrist = pin.Inertia(1.25, np.array([0.0, 0.0, 0.4318]), np.zeros((3, 3)))
            model.appendBodyToJoint(joint, wrist, link_frame)
            if payload_kg:
                payload = pin.Inertia(float(payload_kg), np.asarray(payload_com_m, float),
                                      np.zeros((3, 3)))
                model.appendBodyToJoint(joint, payload, link_frame)
        parent, placement = joint, link_frame
    model.armature = np.asarray(PUMA_GEARS) ** 2 * np.asarray(motor_inertia_kgm2, float)
    return model


def random_states(seed, n, limits):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, (n, len(limits)))
    qd = rng.uniform(-5.0, 5.0, (n, len(limits)))
    tau = rng.uniform(-1.0, 1.0, (n, len(limits))) * np.asarray(limits)
    return q, qd, tau


def relative(value, reference):
    """max over states of ‖value − reference‖∞ / ‖reference‖∞."""
    n = value.shape[0]
    diff = np.abs(value - reference).reshape(n, -1).max(axis=1)
    scale = np.abs(reference).reshape(n, -1).max(axis=1)
    return float(np.max(diff / scale))


def pinocchio_dynamics(model, q, qd, tau):
    """(M, C q̇ + g, q̈) of a Pinocchio model, state by state."""
    data = model.createData()
    mass = np.array([np.triu(pin.crba(model, data, x)) + np.triu(pin.crba(model, data, x), 1).T
                     for x in q])
    bias = np.array([pin.rnea(model, data, x, v, np.zeros_like(v)) for x, v in zip(q, qd)])
    accel = np.array([pin.aba(model, data, x, v, t) for x, v, t in zip(q, qd, tau)])
    return mass, bias, accel


def puma(**overrides):
    return model_from_file("puma560.yaml").with_params(evaluation="closed_form", **overrides)


def ur5(**overrides):
    return model_from_file("robots/ur5.yaml").with_params(**overrides)


# ----------------------------------------------------------------------------- the PUMA 560
#: name → (SerialArm overrides, the DH oracle's arguments).
PUMA_CASES = {
    "consensus": ({}, {}),
    "payload_offset": ({"payload_kg": 2.0, "payload_com_m": (0.02, -0.01, 0.50)},
                       {"payload_kg": 2.0, "payload_com_m": (0.02, -0.01, 0.50)}),
    "akb86_motors": ({"armature_kgm2": tuple(g * g * jm for g, jm in
                                             zip(PUMA_GEARS, (291e-6, 409e-6, 299e-6)))},
                     {"motor_inertia_kgm2": (291e-6, 409e-6, 299e-6)}),
}


@pytest.mark.parametrize("case", sorted(PUMA_CASES))
def test_puma_urdf_equals_the_dh_model(case):
    overrides, oracle = PUMA_CASES[case]
    model = puma(**overrides)
    q, qd, tau = random_states(17, 300, model.effort_limits)
    mass, bias, accel = pinocchio_dynamics(dh_puma(**oracle), q, qd, tau)
    errors = {"M (closed form)": relative(model.mass_matrix(q), mass),
              "bias (closed form)": relative(model.bias_effort(q, qd), bias),
              "forward (closed form)": relative(model.acceleration(q, qd, tau), accel)}
    urdf_mass, urdf_bias, urdf_accel = pinocchio_dynamics(model.pinocchio_model[0], q, qd, tau)
    errors.update({"M (Pinocchio)": relative(urdf_mass, mass),
                   "bias (Pinocchio)": relative(urdf_bias, bias),
                   "forward (Pinocchio)": relative(urdf_accel, accel)})
    assert max(errors.values()) < EQUAL, errors


def test_puma_limits_come_from_the_urdf_with_the_speed_override():
    model = puma()
    assert model.joint_names == PUMA_JOINTS
    np.testing.assert_array_equal(model.effort_limits, [97.6, 186.4, 89.4])
    lo, hi = model.position_limits_rad
    assert lo == tuple(math.radians(x) for x in (-160.0, -45.0, -225.0))
    assert hi == tuple(math.radians(x) for x in (160.0, 225.0, 45.0))
    # The URDF carries the published speed limits; the shipped config overrides them (none),
    # so the tables and T* stay those of the model without one.
    urdf_only = SerialArm(urdf_file=model.urdf_file, active_joints=PUMA_JOINTS)
    np.testing.assert_array_equal(urdf_only.velocity_limits, [1.92, 1.51, 2.40])
    assert np.all(np.isinf(model.velocity_limits))


def test_puma_published_friction_is_the_motor_side_values_joint_referred():
    friction = model_overrides_from_file("robots/puma560_published_friction.yaml")
    gears = np.abs(PUMA_GEARS)
    np.testing.assert_allclose(friction["viscous_friction_nms"],
                               gears ** 2 * [1.48e-3, 0.817e-3, 1.38e-3], rtol=1e-15)
    np.testing.assert_allclose(friction["coulomb_friction_pos_nm"],
                               gears * [0.395, 0.126, 0.132], rtol=1e-15)
    np.testing.assert_allclose(friction["coulomb_friction_neg_nm"],
                               gears * [0.435, 0.071, 0.105], rtol=1e-15)
    assert puma(**friction).has_friction


# ----------------------------------------------------------------------------- the pendulum
@pytest.mark.parametrize("friction", [0.0, 0.4])
def test_pendulum_urdf_equals_the_closed_form(friction):
    arm = SerialArm(urdf_file="robots/pendulum.urdf", active_joints=("pendulum_joint",),
                    viscous_friction_nms=(friction,))
    pendulum = Pendulum(viscous_friction_nms=friction)
    assert arm.joint_names == pendulum.joint_names
    np.testing.assert_array_equal(arm.effort_limits, pendulum.effort_limits)
    q, qd, tau = random_states(18, 300, pendulum.effort_limits)
    inertia = pendulum.mass_kg * pendulum.length_m ** 2
    bias = pendulum.gravity_effort(q)           # one joint: no Coriolis term
    errors = {"M": relative(arm.mass_matrix(q), np.full((300, 1, 1), inertia)),
              "bias": relative(arm.bias_effort(q, qd), bias),
              "gravity": relative(arm.gravity_effort(q), bias),
              "forward": relative(arm.acceleration(q, qd, tau),
                                  pendulum.acceleration(q, qd, tau))}
    assert max(errors.values()) < EQUAL, errors


@pytest.mark.parametrize("mass_factor", [0.8, 1.0, 1.2])
def test_the_shipped_pendulum_config_with_a_payload_is_the_pendulum_of_that_mass(mass_factor):
    """config/pendulum.yaml's model is the URDF; a payload at its bob (< 0: lighter) is the
    closed-form pendulum of that mass (the node benchmark's mismatch)."""
    arm = model_from_file("pendulum.yaml")
    assert isinstance(arm, SerialArm) and arm.payload_link_mass_kg() == 1.0
    lighter = arm.with_params(payload_kg=mass_factor - 1.0)
    pendulum = Pendulum(mass_kg=mass_factor)
    q, qd, tau = random_states(19, 300, pendulum.effort_limits)
    assert relative(lighter.acceleration(q, qd, tau),
                    pendulum.acceleration(q, qd, tau)) < EQUAL


@pytest.mark.parametrize("payload_kg", [-1.0, -1.5])
def test_a_payload_that_leaves_no_mass_is_refused(payload_kg):
    with pytest.raises(ConfigError, match="positive mass"):
        model_from_file("pendulum.yaml").with_params(payload_kg=payload_kg)


def test_the_one_switch_optimum_reads_the_urdf_pendulum_and_refuses_other_forms():
    from cell_tables.optimum import OneJointDynamics
    arm = model_from_file("pendulum.yaml")
    exact = OneJointDynamics.from_model(Pendulum())
    measured = OneJointDynamics.from_model(arm)
    assert measured.accel_limit == pytest.approx(exact.accel_limit, rel=1e-12)
    assert measured.gravity_ratio == pytest.approx(exact.gravity_ratio, rel=1e-12)
    with pytest.raises(ConfigError, match="no friction"):
        OneJointDynamics.from_model(arm.with_params(viscous_friction_nms=(0.3,)))
    with pytest.raises(DimensionError, match="one-joint"):
        OneJointDynamics.from_model(puma())


@pytest.mark.parametrize("config", ["pendulum.yaml", "puma560.yaml", "ur5.yaml"])
def test_every_shipped_robot_is_a_urdf(config):
    """A robot is data: each shipped compile config's model is a URDF's joints."""
    model = model_from_file(config)
    assert isinstance(model, SerialArm) and model.urdf_file.startswith("robots/")


# ----------------------------------------------------------------------------- the UR5
def test_ur5_loads_with_its_wrist_locked_and_its_urdf_limits():
    model = ur5()
    assert model.joint_names == UR5_ARM
    assert tuple(name for name, _ in model.locked_joints) == UR5_WRIST
    np.testing.assert_array_equal(model.effort_limits, [150.0, 150.0, 150.0])
    np.testing.assert_array_equal(model.velocity_limits, [3.15, 3.15, 3.15])
    assert model.position_limits_rad == ((-6.28318530718, -6.28318530718, -3.14159265359),
                                         (6.28318530718, 6.28318530718, 3.14159265359))
    pin_model, _ = model.pinocchio_model
    # The forearm body carries the locked wrist: 2.275 + 1.219 + 1.219 + 0.1879 kg.
    assert [round(body.mass, 6) for body in pin_model.inertias[1:]] == [3.7, 8.393, 4.9009]


def test_ur5_closed_form_is_generated_and_equals_pinocchio():
    model = ur5()
    closed = model.closed_form
    assert closed is not None and (closed.series_joints, closed.mass_joints) == ((1, 2), (1, 2))
    q, qd, tau = random_states(19, 300, model.effort_limits)
    mass, bias, accel = pinocchio_dynamics(model.pinocchio_model[0], q, qd, tau)
    assert relative(model.mass_matrix(q), mass) < GENERATED
    assert relative(model.bias_effort(q, qd), bias) < GENERATED
    assert relative(model.acceleration(q, qd, tau), accel) < GENERATED
    reference = model.with_params(evaluation="pinocchio")
    assert relative(reference.acceleration(q, qd, tau), accel) < 1e-14


def test_ur5_casadi_dynamics_is_the_closed_form():
    ca = pytest.importorskip("casadi")
    model = ur5(viscous_friction_nms=(1.0, 2.0, 3.0))
    q, qd, tau = (ca.MX.sym(name, 3) for name in ("q", "qd", "tau"))
    function = ca.Function("f", [q, qd, tau], [model.casadi_acceleration(q, qd, tau)])
    states = random_states(20, 5, model.effort_limits)
    for x, v, t in zip(*states):
        np.testing.assert_allclose(np.asarray(function(x, v, t)).ravel(),
                                   model.acceleration(x, v, t), rtol=1e-12, atol=1e-12)


def test_four_joints_take_the_ldl_solve_and_a_three_joint_series():
    model = SerialArm(urdf_file=UR5_URDF, active_joints=UR5_ARM + ("wrist_1_joint",),
                      locked_joints={"wrist_2_joint": 0.3, "wrist_3_joint": 0.0},
                      armature_kgm2=(0.1,) * 4)
    closed = model.closed_form
    assert closed.series_joints == (1, 2, 3) and "dd3" in closed.source
    q, qd, tau = random_states(21, 200, model.effort_limits)
    _, bias, accel = pinocchio_dynamics(model.pinocchio_model[0], q, qd, tau)
    assert relative(model.acceleration(q, qd, tau), accel) < GENERATED
    assert relative(model.bias_effort(q, qd), bias) < GENERATED


def test_first_axis_off_vertical_puts_it_in_the_gravity_series():
    # Gravity along the base's −z; UR5's first axis is z: q1 drops out. Tilt gravity by
    # locking nothing differently: a PUMA whose base is turned on its side instead.
    text = (SerialArm(urdf_file="robots/puma560.urdf", active_joints=PUMA_JOINTS)
            .__dict__["_urdf_text"])
    model = pin.buildModelFromXML(text)
    model.gravity.linear = np.array([9.81, 0.0, 0.0])
    mass_joints, gravity_joints = dependent_joints(model)
    assert mass_joints == (1, 2) and gravity_joints == (0, 1, 2)
    closed = ClosedFormDynamics.from_pinocchio(model)
    assert closed.series_joints == (0, 1, 2)
    assert max(e for _, e in closed.generation_errors) < GENERATED


# ----------------------------------------------------------------------------- fall-backs
def _prismatic_urdf(tmp_path):
    path = tmp_path / "slider.urdf"
    path.write_text(
        '<robot name="slider"><link name="base"/>'
        '<joint name="turn" type="revolute"><parent link="base"/><child link="arm"/>'
        '<axis xyz="0 0 1"/><limit effort="10" velocity="2" lower="-3" upper="3"/></joint>'
        '<link name="arm"><inertial><origin xyz="0.3 0 0"/><mass value="1"/>'
        '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>'
        '<joint name="slide" type="prismatic"><parent link="arm"/><child link="carriage"/>'
        '<axis xyz="1 0 0"/><limit effort="50" velocity="1" lower="0" upper="0.5"/></joint>'
        '<link name="carriage"><inertial><origin xyz="0 0 0"/><mass value="2"/>'
        '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>'
        '</link></robot>')
    return path


def test_prismatic_joint_has_no_closed_form_and_falls_back_to_pinocchio(tmp_path):
    model = SerialArm(urdf_file=str(_prismatic_urdf(tmp_path)), active_joints=("turn", "slide"))
    with pytest.raises(ClosedFormError, match="differs from Pinocchio"):
        ClosedFormDynamics.from_pinocchio(model.pinocchio_model[0])
    assert model.closed_form is None and model.small_batch_model() is model
    q, qd, tau = random_states(22, 100, model.effort_limits)
    q[:, 1] = np.abs(q[:, 1]) / 10
    _, bias, accel = pinocchio_dynamics(model.pinocchio_model[0], q, qd, tau)
    assert relative(model.acceleration(q, qd, tau), accel) < 1e-14
    assert relative(model.bias_effort(q, qd), bias) < 1e-14


def test_too_many_series_joints_fall_back_to_pinocchio():
    model = SerialArm(urdf_file=UR5_URDF, active_joints=UR5_ARM + UR5_WRIST,
                      armature_kgm2=(0.1,) * 6)
    with pytest.raises(ClosedFormError, match="depend on 5 joints"):
        ClosedFormDynamics.from_pinocchio(model.pinocchio_model[0])
    assert model.closed_form is None
    q, qd, tau = random_states(23, 70, model.effort_limits)      # ≥ 64: the thread pool
    _, _, accel = pinocchio_dynamics(model.pinocchio_model[0], q, qd, tau)
    assert relative(model.acceleration(q, qd, tau), accel) < 1e-14


# ----------------------------------------------------------------------------- parameters
def test_params_rebuild_the_model_and_survive_pickling():
    model = ur5(payload_kg=1.5)
    rebuilt = model_from_config(model.kind, model.params())
    assert rebuilt == model and rebuilt.params() == model.params()
    assert pickle.loads(pickle.dumps(model)) == model
    q, qd, tau = random_states(24, 20, model.effort_limits)
    np.testing.assert_array_equal(rebuilt.acceleration(q, qd, tau),
                                  model.acceleration(q, qd, tau))
    payload = model.gravity_effort(q) - ur5().gravity_effort(q)
    assert np.abs(payload).max() > 1.0          # 1.5 kg at the flange is felt


def test_an_edited_urdf_is_refused_by_its_digest(tmp_path):
    path = tmp_path / "pendulum.urdf"
    path.write_text(SerialArm(urdf_file="robots/pendulum.urdf",
                              active_joints=("pendulum_joint",)).__dict__["_urdf_text"])
    params = SerialArm(urdf_file=str(path), active_joints=("pendulum_joint",)).params()
    path.write_text(path.read_text().replace('<mass value="1"/>', '<mass value="1.1"/>'))
    with pytest.raises(ConfigError, match=f"expected SHA-256 {params['urdf_sha256']}"):
        model_from_config("serial_arm", params)


@pytest.mark.parametrize("overrides, error, match", [
    ({"active_joints": ("elbow_joint", "shoulder_lift_joint", "shoulder_pan_joint")},
     ConfigError, "chain order"),
    ({"locked_joints": {"wrist_1_joint": 0.0}}, ConfigError, "neither"),
    ({"active_joints": UR5_ARM + ("gripper",)}, ConfigError, "unknown"),
    ({"effort_limits_nm": (1.0, 2.0)}, DimensionError, "expected 3 values"),
    ({"position_lo_rad": (0.0, 0.0, 0.0), "position_hi_rad": (0.0, 1.0, 1.0)}, ConfigError,
     "below"),
    ({"viscous_friction_nms": (-1.0, 0.0, 0.0)}, ConfigError, "≥ 0"),
    ({"payload_kg": 1.0, "payload_link": "gripper"}, ConfigError, "payload_link"),
    ({"payload_link": "gripper"}, ConfigError, "payload_link"),          # even without one
    ({"payload_kg": 1.0, "payload_link": ""}, ConfigError, "payload_link"),
    ({"urdf_file": "robots/missing.urdf"}, ConfigError, "cannot read"),
    ({"evaluation": "fast"}, ConfigError, "evaluation"),
])
def test_bad_parameters_are_refused(overrides, error, match):
    with pytest.raises(error, match=match):
        ur5(**overrides)


def test_the_benchmark_mismatch_is_a_payload_and_the_published_friction():
    # Oracle: the published motor-side values of config/robots/puma560_published_friction.yaml
    # (joint 1: |G|²·B = 62.6111² · 1.48e-3, |G|·Tc⁺ = 62.6111 · 0.395), and no mismatch for a
    # robot without one.
    from cell_tables.resources import benchmark_mismatch
    mismatch = benchmark_mismatch("puma560")
    assert mismatch["payload_kg"] == 2.0
    assert mismatch["viscous_friction_nms"][0] == pytest.approx(62.6111 ** 2 * 1.48e-3)
    assert mismatch["coulomb_friction_pos_nm"][0] == pytest.approx(62.6111 * 0.395)
    assert benchmark_mismatch("pendulum") == {}
    assert benchmark_mismatch("ur5_robot") == {}                   # the UR5: none shipped
    assert set(mismatch) == {"payload_kg", "viscous_friction_nms", "coulomb_friction_pos_nm",
                             "coulomb_friction_neg_nm"}
