"""A serial arm from its URDF, through Pinocchio: any robot's joints as a plant model.

The URDF is the robot (``robot_description``): links, joints, inertias and the ``<limit>`` of
every joint. :class:`SerialArm` loads it with ``pin.buildModelFromXML``, locks the joints the
config does not drive at the positions it gives (``pin.buildReducedModel``: a locked joint's
links become part of its parent body), and adds what a URDF does not carry: the motor
inertia as joint armature, a payload on a named link, and friction. Pinocchio is then the
source of truth; its fast path is a closed form generated from it
(:mod:`cell_tables.closed_form`), used where it can be generated and Pinocchio itself
elsewhere.

The URDF is named by path and pinned by its SHA-256: a table file stores both (in
:meth:`SerialArm.params`), and a URDF edited since is refused with both digests in the
message, instead of silently giving other dynamics. A relative ``urdf_file`` is relative to the
package's ``config/`` folder (:func:`cell_tables.resources.config_dir`), so the shipped robots
(``config/robots/``) rebuild from a table file on any install.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import math
import os
from collections.abc import Mapping

import numpy as np

from .closed_form import ClosedFormDynamics
from .errors import ClosedFormError, ConfigError, DimensionError
from .model_base import Model
from .resources import config_path
from .timing import compute_n_steps

_log = logging.getLogger(__name__)

#: Batches below this many states loop over Pinocchio instead of its thread pool.
_PARALLEL_MIN = 64
_EVALUATIONS = ("closed_form", "closed_form_numba", "pinocchio")
#: The width (rad/s) of the Coulomb term's smoothed sign where a step does not do: in the
#: minimum-time OCP (IPOPT needs derivatives; with the PUMA's published friction and a 2 kg
#: payload in the model, a bang-bang seed ran out of iterations on the step) and in fine
#: motion's laws (fed forward, the step flips the held arm's effort by Tc⁺ + Tc⁻ whenever q̇
#: changes sign). Within 1 % of the step beyond 0.13 rad/s; the plant and the compile's
#: transitions keep the step (:attr:`SerialArm.coulomb_smoothing_rads`).
COULOMB_SMOOTHING_RADS = 0.05


def with_smoothed_coulomb(model):
    """``model`` with its Coulomb step smoothed at :data:`COULOMB_SMOOTHING_RADS`, where it
    has one and gives it as a step; otherwise ``model`` itself (any model: one without
    Coulomb friction, or already smoothed, is returned as it is)."""
    if (getattr(model, "has_coulomb", False)
            and getattr(model, "coulomb_smoothing_rads", None) == 0.0):
        return model.with_params(coulomb_smoothing_rads=COULOMB_SMOOTHING_RADS)
    return model
#: Per-joint tuple parameters; ``None`` (limits only) means "the URDF's ``<limit>``".
_PER_JOINT = ("armature_kgm2", "viscous_friction_nms", "coulomb_friction_pos_nm",
              "coulomb_friction_neg_nm", "effort_limits_nm", "velocity_limits_rads",
              "position_lo_rad", "position_hi_rad")


@dataclasses.dataclass(frozen=True)
class SerialArm(Model):
    """A fixed-base arm's active joints, from a URDF, as a :class:`~cell_tables.models.Model`.

    Parameters (SI; tuples are per active joint, in state order):

    - ``urdf_file``: the URDF (absolute, or relative to the package's ``config/``);
      ``urdf_sha256``: its SHA-256 hex digest, filled in from the file when empty and checked
      against it when given (a table file's model is rebuilt only on the URDF it was compiled
      on);
    - ``active_joints``: the joints driven, in the URDF's chain order (the state order; their
      URDF names are the joint names);
    - ``locked_joints``: every other movable joint, name → position (rad or m), held there;
      given as a mapping, stored as ``((name, position), …)``;
    - ``gravity_mps2``: along −z of the URDF's base (9.81);
    - ``armature_kgm2``: reflected motor inertia G²·Jm per joint, added to M's diagonal (a URDF
      has none; 0 by default);
    - ``payload_kg`` at ``payload_com_m`` in the frame of link ``payload_link`` (a point mass;
      < 0 takes that mass away, a lighter link, as long as the body stays physical);
    - ``viscous_friction_nms``, ``coulomb_friction_pos_nm`` (acts for q̇ > 0),
      ``coulomb_friction_neg_nm`` (magnitude, acts for q̇ < 0): 0 by default; a URDF's
      ``<dynamics>`` is not read (friction is a parameter: a plant that has it and a compiler
      model that does not is a model mismatch);
    - ``effort_limits_nm``, ``velocity_limits_rads``, ``position_lo_rad``, ``position_hi_rad``:
      the URDF's ``<limit>`` when ``None`` (resolved at construction, so :meth:`params` shows
      the numbers), else overrides; a velocity limit may be ``inf`` (none);
    - ``coulomb_smoothing_rads``: 0 (the default, the arm itself): the Coulomb term is the
      step in q̇ below. w > 0: a controller's model of it, Tc⁺ max(t, 0) + Tc⁻ min(t, 0) with
      t = tanh(q̇ / w), within 1 % of the step beyond |q̇| > 2.65 w and 0 at rest. A law that
      feeds the step forward flips its effort by Tc⁺ + Tc⁻ whenever the held arm's q̇ changes
      sign, and chatters about the target instead of settling (fine motion takes it,
      :func:`cell_controller.core.fine_motion_laws.controller_model`). Not one of
      :meth:`params` (a controller's approximation, not the arm's); the compiled period
      kernels keep the step, so such a model simulates through :func:`simulate`;
    - ``evaluation``: "closed_form" (the generated closed form under numpy; default),
      "closed_form_numba" (the same source under numba, all cores) or "pinocchio"
      (``pin.abaInParallel`` over a ``pin.ModelPool``). The same dynamics to 1e-10, so it is
      not one of :meth:`params`; where no closed form can be generated (a prismatic joint, M
      and g depending on more than 4 joints) both closed forms fall back to Pinocchio.

    q̈ = M(q)⁻¹ (τ − C(q, q̇)q̇ − g(q) − τ_f(q̇)), τ_f = b q̇ + Tc⁺ [q̇ > 0] − Tc⁻ [q̇ < 0].
    """

    urdf_file: str = ""
    urdf_sha256: str = ""
    active_joints: tuple = ()
    locked_joints: tuple = ()
    gravity_mps2: float = 9.81
    armature_kgm2: tuple = None
    payload_kg: float = 0.0
    payload_link: str = ""
    payload_com_m: tuple = (0.0, 0.0, 0.0)
    viscous_friction_nms: tuple = None
    coulomb_friction_pos_nm: tuple = None
    coulomb_friction_neg_nm: tuple = None
    effort_limits_nm: tuple = None
    velocity_limits_rads: tuple = None
    position_lo_rad: tuple = None
    position_hi_rad: tuple = None
    evaluation: str = "closed_form"
    coulomb_smoothing_rads: float = 0.0

    kind = "serial_arm"

    def __post_init__(self):
        if not self.urdf_file:
            raise ConfigError("SerialArm.urdf_file: a URDF file is required")
        path = config_path(self.urdf_file)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"SerialArm.urdf_file {self.urdf_file!r}: cannot read {path}: "
                              f"{exc}") from None
        self._set_urdf_text(text)
        active = tuple(str(name) for name in self.active_joints)
        if not active:
            raise ConfigError(f"SerialArm.active_joints: expected at least one joint of "
                              f"{self.urdf_file}")
        locked = (self.locked_joints.items() if isinstance(self.locked_joints, Mapping)
                  else self.locked_joints)
        try:
            locked = tuple((str(name), float(position)) for name, position in locked)
        except (TypeError, ValueError):
            raise ConfigError(f"SerialArm.locked_joints: expected name → position, got "
                              f"{self.locked_joints!r}") from None
        object.__setattr__(self, "active_joints", active)
        object.__setattr__(self, "locked_joints", locked)
        n = len(active)
        rigid = self._rigid_model()
        urdf_limits = {"effort_limits_nm": rigid.effortLimit,
                       "velocity_limits_rads": rigid.velocityLimit,
                       "position_lo_rad": rigid.lowerPositionLimit,
                       "position_hi_rad": rigid.upperPositionLimit}
        for name in _PER_JOINT:
            value = getattr(self, name)
            if value is None:
                value = urdf_limits.get(name, np.zeros(n))
            value = tuple(float(x) for x in value)
            if len(value) != n:
                raise DimensionError(f"SerialArm.{name}: expected {n} values (one per active "
                                     f"joint) instead of {len(value)}")
            finite = all(math.isfinite(x) for x in value)
            if not finite and name != "velocity_limits_rads":
                raise ConfigError(f"SerialArm.{name} must be finite, got {value}")
            object.__setattr__(self, name, value)
        com = tuple(float(x) for x in self.payload_com_m)
        if len(com) != 3:
            raise DimensionError(f"SerialArm.payload_com_m: expected 3 values instead of "
                                 f"{len(com)}")
        object.__setattr__(self, "payload_com_m", com)
        for name in ("effort_limits_nm", "velocity_limits_rads"):
            if min(getattr(self, name)) <= 0.0:
                raise ConfigError(f"SerialArm.{name} must be > 0, got {getattr(self, name)} "
                                  f"(a URDF <limit> without it reads as 0: override it)")
        for name in ("armature_kgm2", "viscous_friction_nms", "coulomb_friction_pos_nm",
                     "coulomb_friction_neg_nm"):
            if min(getattr(self, name)) < 0.0:
                raise ConfigError(f"SerialArm.{name} must be ≥ 0, got {getattr(self, name)}")
        if not all(lo < hi for lo, hi in zip(self.position_lo_rad, self.position_hi_rad)):
            raise ConfigError(f"SerialArm: position_lo_rad {self.position_lo_rad} must be "
                              f"below position_hi_rad {self.position_hi_rad} joint by joint")
        smoothing = float(self.coulomb_smoothing_rads)
        if not (math.isfinite(smoothing) and smoothing >= 0.0):
            raise ConfigError(f"SerialArm.coulomb_smoothing_rads must be finite and ≥ 0, got "
                              f"{self.coulomb_smoothing_rads!r}")
        object.__setattr__(self, "coulomb_smoothing_rads", smoothing)
        if not math.isfinite(self.payload_kg):
            raise ConfigError(f"SerialArm.payload_kg must be finite, got {self.payload_kg!r}")
        if (self.payload_kg or self.payload_link) and not rigid.existFrame(self.payload_link):
            raise ConfigError(f"SerialArm.payload_link: expected a link of {self.urdf_file} "
                              f"to carry the payload ({self.payload_kg} kg), got "
                              f"{self.payload_link!r}")
        if self.payload_kg < 0.0:
            self._check_lighter_body()
        if not math.isfinite(self.gravity_mps2):
            raise ConfigError(f"SerialArm.gravity_mps2 must be finite, got "
                              f"{self.gravity_mps2!r}")
        if self.evaluation not in _EVALUATIONS:
            raise ConfigError(f"SerialArm.evaluation: expected one of {_EVALUATIONS}, got "
                              f"{self.evaluation!r}")

    # ------------------------------------------------------------------ construction
    def _check_lighter_body(self):
        """A payload < 0 takes that mass away at ``payload_com_m`` (a lighter link: a model
        mismatch such as a lighter pendulum bob); the body it leaves must stay physical, with
        a positive mass and a positive semi-definite rotational inertia about its centre."""
        model, _ = self.pinocchio_model
        frame = model.frames[model.getFrameId(self.payload_link)]
        body = model.inertias[frame.parentJoint]
        rotational = np.linalg.eigvalsh(body.inertia) if body.mass > 0.0 else np.array([-1.0])
        scale = max(float(np.max(np.abs(body.inertia))), 1.0) * 1e-12
        if not (body.mass > 0.0 and rotational.min() >= -scale):
            raise ConfigError(f"SerialArm.payload_kg = {self.payload_kg}: expected the body "
                              f"of {self.payload_link!r} to keep a positive mass and inertia "
                              f"instead of {body.mass:.6g} kg, principal inertias "
                              f"{np.round(rotational, 9).tolist()} kg·m²")

    def payload_link_mass_kg(self) -> float:
        """The mass (kg) of the rigid body ``payload_link`` belongs to, without the payload
        (its joint's links, the locked joints' folded in)."""
        rigid = self._rigid_model()
        return float(rigid.inertias[rigid.frames[rigid.getFrameId(self.payload_link)]
                                    .parentJoint].mass)

    def _set_urdf_text(self, text):
        digest = hashlib.sha256(text.encode("utf-8")).hexdigest()
        if self.urdf_sha256 and self.urdf_sha256 != digest:
            raise ConfigError(f"SerialArm.urdf_file {self.urdf_file!r}: expected SHA-256 "
                              f"{self.urdf_sha256} instead of {digest} (the URDF changed "
                              f"since this model was configured: recompile the tables)")
        object.__setattr__(self, "urdf_sha256", digest)
        self.__dict__["_urdf_text"] = text

    def _rigid_model(self):
        """The URDF's Pinocchio model with the locked joints folded in: no armature, payload
        or limit override yet (built once per instance)."""
        return self._cached("rigid", self._build_rigid)

    def _build_rigid(self):
        import pinocchio as pin
        try:
            full = pin.buildModelFromXML(self.__dict__["_urdf_text"])
        except (RuntimeError, ValueError) as exc:
            raise ConfigError(f"SerialArm.urdf_file {self.urdf_file!r}: Pinocchio cannot "
                              f"load it: {exc}") from None
        movable = list(full.names)[1:]            # [0] is the universe
        locked = dict(self.locked_joints)
        for name in movable:
            joint = full.joints[full.getJointId(name)]
            if (joint.nq, joint.nv) != (1, 1):
                raise ConfigError(f"SerialArm: joint {name!r} of {self.urdf_file} has nq="
                                  f"{joint.nq}, nv={joint.nv}; expected a one-coordinate "
                                  f"joint (a continuous joint needs limits: make it revolute)")
        unknown = sorted((set(self.active_joints) | set(locked)) - set(movable))
        both = sorted(set(self.active_joints) & set(locked))
        free = [name for name in movable if name not in locked
                and name not in self.active_joints]
        if unknown or both or free:
            raise ConfigError(f"SerialArm: the movable joints of {self.urdf_file} are "
                              f"{movable}; each must be active or locked at a position "
                              f"(unknown {unknown}, both {both}, neither {free})")
        reference = pin.neutral(full)
        for name, position in locked.items():
            reference[full.idx_qs[full.getJointId(name)]] = position
        lock_ids = [full.getJointId(name) for name in locked]
        model = pin.buildReducedModel(full, lock_ids, reference) if lock_ids else full
        order = tuple(list(model.names)[1:])
        if order != self.active_joints:
            raise ConfigError(f"SerialArm.active_joints: expected the chain order {list(order)} "
                              f"instead of {list(self.active_joints)}")
        model.gravity.linear = np.array([0.0, 0.0, -float(self.gravity_mps2)])
        return model

    def _build_pinocchio(self):
        import pinocchio as pin
        model = self._rigid_model().copy()
        model.armature = np.asarray(self.armature_kgm2, float)
        if self.payload_kg:
            frame = model.frames[model.getFrameId(self.payload_link)]
            payload = pin.Inertia(float(self.payload_kg), np.asarray(self.payload_com_m, float),
                                  np.zeros((3, 3)))
            model.appendBodyToJoint(frame.parentJoint, payload, frame.placement)
        model.effortLimit = np.asarray(self.effort_limits_nm, float)
        model.velocityLimit = np.asarray(self.velocity_limits_rads, float)
        model.lowerPositionLimit = np.asarray(self.position_lo_rad, float)
        model.upperPositionLimit = np.asarray(self.position_hi_rad, float)
        return model, model.createData()

    # ------------------------------------------------------------------ Model interface
    @property
    def joint_names(self):
        return self.active_joints

    @property
    def effort_limits(self):
        return np.asarray(self.effort_limits_nm, dtype=float)

    @property
    def velocity_limits(self) -> np.ndarray:
        """(n_joints,) float64, rad/s: the largest speed per joint (``inf``: none)."""
        return np.asarray(self.velocity_limits_rads, dtype=float)

    @property
    def position_limits_rad(self) -> tuple:
        """``(lo, hi)``: joint travel per joint (rad), as tuples."""
        return self.position_lo_rad, self.position_hi_rad

    def params(self) -> dict:
        params = super().params()
        params.pop("evaluation")
        params.pop("coulomb_smoothing_rads")
        params["locked_joints"] = dict(self.locked_joints)
        return params

    def small_batch_model(self) -> "SerialArm":
        """The closed form under numba (serial kernels for small batches) where numba is
        installed and the closed form exists, else this model: the same dynamics."""
        if not self._numba_available():
            return self
        if self.evaluation != "closed_form" or self.closed_form is None:
            return self
        return dataclasses.replace(self, evaluation="closed_form_numba")

    def period_integrator(self, duration_s, integration_step_s):
        """As :meth:`Model.period_integrator`; with the closed form under numba, one compiled
        call per period (the same RK4 to rounding; ~100× the per-stage calls for one state),
        compiled here, not at the first period."""
        step = super().period_integrator(duration_s, integration_step_s)
        closed_form = self._closed_form_in_use
        if closed_form is None or not self._numba_available() or self._smooth_coulomb:
            return step
        kernel = closed_form.period_kernel()
        n_steps = compute_n_steps(duration_s, integration_step_s,
                                  what="duration_s / integration_step_s")
        h = duration_s / n_steps
        friction = self._friction_rows()
        size = 2 * self.n_joints

        def compiled_step(state, effort):
            state = np.asarray(state, dtype=float)
            if state.shape != (size,):
                raise DimensionError(f"state: expected ({size},) instead of {state.shape}")
            out = np.empty(size)
            kernel(state, self.saturate(np.asarray(effort, dtype=float)), friction, n_steps, h,
                   out)
            return out

        compiled_step(np.zeros(size), np.zeros(self.n_joints))     # compile now
        return compiled_step

    def period_kernel_with(self, stem, functions, name):
        # Only where the closed form already runs under numba: its scalar code is the batched
        # kernels' (numpy's closed form, or Pinocchio, would round differently).
        closed_form = self._closed_form_in_use
        if (not self._numba or closed_form is None or not self._numba_available()
                or self._smooth_coulomb):
            return None
        return closed_form.period_kernel_with(stem, functions, name), self._friction_rows()

    def _friction_rows(self) -> np.ndarray:
        """(3, n) float64: the viscous, Coulomb + and Coulomb − rows of the period kernel."""
        return np.array([self.viscous_friction_nms, self.coulomb_friction_pos_nm,
                         self.coulomb_friction_neg_nm], dtype=float)

    @staticmethod
    def _numba_available() -> bool:
        try:
            import numba  # noqa: F401
        except ImportError:
            return False
        return True

    def acceleration(self, q, qd, effort):
        q, qd, effort = (np.asarray(a, dtype=float) for a in (q, qd, effort))
        net = effort - self.friction_effort(qd) if self.has_friction else effort
        closed_form = self._closed_form_in_use
        if closed_form is None:
            return self._in_parallel("aba", q, qd, net)
        return closed_form.forward(q, qd, net, numba=self._numba)

    def gravity_effort(self, q):
        q = np.asarray(q, dtype=float)
        closed_form = self._closed_form_in_use
        if closed_form is None:
            zeros = np.zeros_like(q)
            return self._in_parallel("rnea", q, zeros, zeros)
        return closed_form.gravity_effort(q, numba=self._numba)

    # ------------------------------------------------------------------ beyond Model
    @property
    def has_friction(self) -> bool:
        """Whether any friction parameter is non-zero."""
        # Cached: every derivative asks (the parameters of a frozen instance never change).
        return self._cached("has_friction", lambda: any(any(getattr(self, name)) for name in (
            "viscous_friction_nms", "coulomb_friction_pos_nm", "coulomb_friction_neg_nm")))

    def derivative(self, state, effort):
        # As Model.derivative, written into one array (the compiler's hot path).
        n = self.n_joints
        state = np.asarray(state, dtype=float)
        if state.shape[-1:] != (2 * n,):
            raise DimensionError(f"state: expected last axis {2 * n} instead of shape "
                                 f"{state.shape}")
        accel = self.acceleration(state[..., :n], state[..., n:], effort)
        out = np.empty(accel.shape[:-1] + (2 * n,))
        out[..., :n] = state[..., n:]
        out[..., n:] = accel
        return out

    def friction_effort(self, qd) -> np.ndarray:
        """τ_f(q̇) (..., n) N·m: the effort friction absorbs (along the motion; 0 at rest)."""
        qd = np.asarray(qd, dtype=float)
        friction = np.zeros_like(qd)
        if any(self.viscous_friction_nms):
            friction += np.asarray(self.viscous_friction_nms) * qd
        if self.has_coulomb:
            if self._smooth_coulomb:
                sign = np.tanh(qd / self.coulomb_smoothing_rads)
                friction += np.asarray(self.coulomb_friction_pos_nm) * np.maximum(sign, 0.0)
                friction += np.asarray(self.coulomb_friction_neg_nm) * np.minimum(sign, 0.0)
            else:
                friction += np.where(qd > 0.0, self.coulomb_friction_pos_nm, 0.0)
                friction -= np.where(qd < 0.0, self.coulomb_friction_neg_nm, 0.0)
        return friction

    @property
    def has_coulomb(self) -> bool:
        """Whether either Coulomb friction parameter is non-zero."""
        return self._cached("has_coulomb", lambda: any(self.coulomb_friction_pos_nm)
                            or any(self.coulomb_friction_neg_nm))

    @property
    def _smooth_coulomb(self) -> bool:
        return self.coulomb_smoothing_rads > 0.0 and self.has_coulomb

    def mass_matrix(self, q) -> np.ndarray:
        """M(q) (..., n, n) kg·m², armature included."""
        q = np.asarray(q, dtype=float)
        closed_form = self._closed_form_in_use
        if closed_form is not None:
            return closed_form.mass_matrix(q, numba=self._numba)
        import pinocchio as pin
        n = self.n_joints
        model, data = self.pinocchio_model
        flat = q.reshape(-1, n)
        out = np.empty((flat.shape[0], n, n))
        for i, qi in enumerate(flat):
            upper = pin.crba(model, data, qi)       # upper triangle is the defined part
            out[i] = np.triu(upper) + np.triu(upper, 1).T
        return out.reshape(q.shape + (n,))

    def bias_effort(self, q, qd) -> np.ndarray:
        """C(q, q̇)q̇ + g(q) (..., n) N·m (rigid body only, no friction)."""
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        closed_form = self._closed_form_in_use
        if closed_form is None:
            return self._in_parallel("rnea", q, qd, np.zeros_like(qd))
        return closed_form.bias_effort(q, qd, numba=self._numba)

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """τ (..., n) N·m that gives ``qdd`` at (``q``, ``qd``): M q̈ + C q̇ + g + τ_f(q̇).

        The inverse of :meth:`acceleration` (friction included), for computed-torque control.
        """
        q, qd, qdd = (np.asarray(a, dtype=float) for a in (q, qd, qdd))
        if self._closed_form_in_use is None:
            rigid = self._in_parallel("rnea", q, qd, qdd)
        else:
            rigid = (np.einsum("...ij,...j->...i", self.mass_matrix(q), qdd)
                     + self.bias_effort(q, qd))
        return rigid + self.friction_effort(qd)

    def casadi_acceleration(self, q, qd, effort):
        """q̈ as a CasADi (n, 1) expression, the same generated closed form and friction.

        Coulomb friction enters as a step in q̇ (non-smooth), or smoothed where
        ``coulomb_smoothing_rads`` > 0.
        Raises :class:`ClosedFormError` without a closed form (the PyPI ``pin`` has no
        ``pinocchio.casadi`` to fall back on).
        """
        import casadi as ca
        if self.closed_form is None:
            raise ClosedFormError(f"{self.urdf_file}: no closed form, so no CasADi dynamics "
                                  f"(see the warning logged when it was generated)")
        if self._smooth_coulomb:
            sign = ca.tanh(qd / self.coulomb_smoothing_rads)
            coulomb = (ca.DM(self.coulomb_friction_pos_nm) * ca.fmax(sign, 0)
                       + ca.DM(self.coulomb_friction_neg_nm) * ca.fmin(sign, 0))
        else:
            coulomb = (ca.DM(self.coulomb_friction_pos_nm) * (qd > 0)
                       - ca.DM(self.coulomb_friction_neg_nm) * (qd < 0))
        friction = ca.DM(self.viscous_friction_nms) * qd + coulomb
        return self.closed_form.casadi_forward(q, qd, effort - friction)

    @property
    def pinocchio_model(self):
        """``(model, data)``: the Pinocchio model, built once per parameter set."""
        return self._cached("pinocchio", self._build_pinocchio)

    @property
    def closed_form(self):
        """The :class:`ClosedFormDynamics` generated from (and checked against)
        :attr:`pinocchio_model`, or None where it cannot be generated (logged once)."""
        return self._cached("closed_form", self._generate_closed_form)

    # ------------------------------------------------------------------ internals
    def _generate_closed_form(self):
        try:
            return ClosedFormDynamics.from_pinocchio(self.pinocchio_model[0])
        except ClosedFormError as exc:
            _log.warning("%s: no closed form, Pinocchio evaluates it: %s", self.urdf_file, exc)
            return None

    @property
    def _numba(self):
        return self.evaluation == "closed_form_numba"

    @property
    def _closed_form_in_use(self):
        return None if self.evaluation == "pinocchio" else self.closed_form

    def _cached(self, key, build):
        # Cached on the frozen instance: a parameter change (with_params) is a new instance.
        cache = self.__dict__.setdefault("_cache", {})
        if key not in cache:
            cache[key] = build()
        return cache[key]

    def _in_parallel(self, name, *arrays):
        """Pinocchio's ``aba``/``rnea`` (``name``) on any batch shape.

        Batches of at least ``_PARALLEL_MIN`` states go to ``<name>InParallel`` over a
        ModelPool on all cores; smaller ones (a simulated plant's single state) loop, since
        waking the thread pool costs more than they do.
        """
        import pinocchio as pin
        n = self.n_joints
        shape = np.broadcast_shapes(*(a.shape for a in arrays))
        if shape[-1:] != (n,):
            raise DimensionError(f"expected last axis {n} instead of shape {shape}")
        flat = [np.broadcast_to(a, shape).reshape(-1, n) for a in arrays]
        count = flat[0].shape[0]
        model, data = self.pinocchio_model
        if count < _PARALLEL_MIN:
            function = getattr(pin, name)
            out = np.empty((count, n))
            for i in range(count):
                out[i] = function(model, data, *(f[i] for f in flat))
            return out.reshape(shape)
        threads = max(1, min(os.cpu_count() or 1, 8))
        pool = self._cached("pool", lambda: pin.ModelPool(model, threads))
        columns = [np.ascontiguousarray(f.T) for f in flat]
        out = np.empty_like(columns[0])
        getattr(pin, f"{name}InParallel")(threads, pool, *columns, out)
        return out.T.reshape(shape)

    def __getstate__(self):
        # The URDF text travels with the pickle (a worker process need not find the file);
        # Pinocchio objects and the generated closed form are rebuilt after unpickling.
        state = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        state["_urdf_text"] = self.__dict__["_urdf_text"]
        return state

    def __setstate__(self, state):
        state = dict(state)
        text = state.pop("_urdf_text")
        for name, value in state.items():
            object.__setattr__(self, name, value)
        self._set_urdf_text(text)
