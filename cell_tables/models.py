"""Plant models: one implementation serves the offline compiler and the simulated plant.

Every model maps batched joint positions, velocities and efforts to accelerations. The state
vector of an ``n``-joint model is ``[q_1 … q_n, q̇_1 … q̇_n]`` (rad, rad/s); arrays may carry
any leading batch shape. A model mismatch (for robustness tests) is the same class with other
parameters (:meth:`Model.with_params`), never a second copy of the equations.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np

from .errors import ConfigError
from .model_base import Model, rk4_step, simulate  # noqa: F401  (public here)
from .serial_arm import SerialArm

_log = logging.getLogger(__name__)


class _OneJoint:
    """Joint name and effort limit of a one-joint model (fields joint_name, effort_limit_nm)."""

    @property
    def joint_names(self):
        return (self.joint_name,)

    @property
    def effort_limits(self):
        return np.array([self.effort_limit_nm])


@dataclasses.dataclass(frozen=True)
class Pendulum(_OneJoint, Model):
    """The driven pendulum of the paper: θ̈ = (τ − b θ̇)/(m l²) − (g/l) sin θ.

    θ = 0 hangs straight down. The default actuator (τmax = 15 N·m > m g l = 9.81 N·m) can hold
    any angle, as in the paper's swath. ``viscous_friction_nms`` (b) is 0 in the compiler's
    model; a plant with b > 0 is a model mismatch.
    """

    mass_kg: float = 1.0
    length_m: float = 1.0
    gravity_mps2: float = 9.81
    effort_limit_nm: float = 15.0
    viscous_friction_nms: float = 0.0
    joint_name: str = "pendulum_joint"

    kind = "pendulum"

    def __post_init__(self):
        for name in ("mass_kg", "length_m", "effort_limit_nm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"Pendulum.{name} must be finite and > 0, got {value!r}")

    def acceleration(self, q, qd, effort):
        inertia = self.mass_kg * self.length_m ** 2
        return ((effort - self.viscous_friction_nms * qd) / inertia
                - (self.gravity_mps2 / self.length_m) * np.sin(q))

    def gravity_effort(self, q):
        return self.mass_kg * self.gravity_mps2 * self.length_m * np.sin(q)


@dataclasses.dataclass(frozen=True)
class DoubleIntegrator(_OneJoint, Model):
    """q̈ = τ / m: the test oracle (closed-form minimum time, :func:`double_integrator_min_time`)."""

    mass_kg: float = 1.0
    effort_limit_nm: float = 1.0
    joint_name: str = "x"

    kind = "double_integrator"

    def acceleration(self, q, qd, effort):
        return effort / self.mass_kg + 0.0 * q

    def gravity_effort(self, q):
        return np.zeros_like(q)


def double_integrator_min_time(position, velocity, accel_limit):
    """Closed-form minimum time (s) from (position, velocity) to rest at 0 for |q̈| ≤ a.

    Standard bang-bang result: with the switching curve q = −q̇|q̇|/(2a), the time is
    T = (σ q̇ + 2 sqrt(σ q a + q̇²/2)) / a, σ = +1 above the curve (decelerate first) else −1.
    """
    q = np.asarray(position, dtype=float)
    v = np.asarray(velocity, dtype=float)
    a = float(accel_limit)
    sigma = np.where(q + v * np.abs(v) / (2 * a) > 0, 1.0, -1.0)
    return (sigma * v + 2.0 * np.sqrt(np.maximum(sigma * q * a + 0.5 * v ** 2, 0.0))) / a


#: Registry of model kinds, for config files and table metadata.
MODEL_KINDS = {cls.kind: cls for cls in (Pendulum, DoubleIntegrator, SerialArm)}


def model_from_config(kind: str, params: dict) -> Model:
    """Build a model from its kind and parameters; unknown kinds or keys raise ConfigError."""
    try:
        cls = MODEL_KINDS[kind]
    except KeyError:
        raise ConfigError(f"unknown model kind {kind!r}; expected one of "
                          f"{sorted(MODEL_KINDS)}") from None
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(params) - names)
    if unknown:
        raise ConfigError(f"model {kind!r} has no parameter(s) {unknown}; "
                          f"expected some of {sorted(names)}")
    converted = {k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}
    return cls(**converted)


def _read_yaml_mapping(path, what):
    """(path, mapping) of a YAML file of ``what``; a relative ``path`` is relative to the
    package's ``config/`` folder."""
    from .resources import config_path, read_yaml_mapping
    path = config_path(path)
    return path, read_yaml_mapping(path, what)


def model_from_section(section, where) -> Model:
    """The model of a config file's ``model`` section: ``kind``, ``params`` and optionally
    ``evaluation`` (how a ``serial_arm`` is evaluated; the same dynamics). ``where`` (the file)
    prefixes every error."""
    if not isinstance(section, dict) or not {"kind", "params"} <= set(section) \
            or not set(section) <= {"kind", "params", "evaluation"}:
        raise ConfigError(f"{where}: model: expected the keys kind, params and optionally "
                          f"evaluation instead of {section!r}")
    if not isinstance(section["params"] or {}, dict):
        raise ConfigError(f"{where}: model.params: expected a mapping instead of "
                          f"{section['params']!r}")
    params = dict(section["params"] or {})
    if "evaluation" in section:
        params["evaluation"] = section["evaluation"]
    try:
        return model_from_config(section["kind"], params)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def model_from_file(path) -> Model:
    """The model of a config file's ``model`` section (:func:`model_from_section`), e.g. a
    compile config: ``model_from_file("puma560.yaml")``.

    A relative ``path`` is relative to the package's ``config/`` folder.
    """
    path, doc = _read_yaml_mapping(path, "a model section")
    return model_from_section(doc.get("model"), path)


def model_overrides_from_file(path) -> dict:
    """Parameter overrides (name → value, for :meth:`Model.with_params`) from a YAML mapping,
    e.g. a robot's published friction; a relative ``path`` is relative to ``config/``."""
    _, doc = _read_yaml_mapping(path, "model parameters")
    return {k: tuple(v) if isinstance(v, list) else v for k, v in doc.items()}
