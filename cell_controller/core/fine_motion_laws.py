"""The fine-motion laws by name (no rclpy): which one a robot gets, its gains, its controller.

- ``pd_gravity``: :class:`~cell_controller.core.fine_motion.FineMotionController`, saturated
  PD plus gravity; gains in N·m/rad, N·m·s/rad. Right for one joint (the pendulum).
- ``computed_torque``: :class:`~cell_controller.core.computed_torque.ComputedTorqueController`,
  saturated computed torque through the model's inverse dynamics; gains in 1/s², 1/s. For
  arms: PD plus gravity ignores the coupling between the joints.
- ``time_optimal_servo``:
  :class:`~cell_controller.core.time_optimal_servo.TimeOptimalServoController`, a proximate
  time-optimal servo per joint (the double integrator's switching curve, derated, with a linear
  zone) through the model's inverse dynamics; gains in 1/s², 1/s (the linear zone). For arms,
  where a large error should close at the usable acceleration rather than exponentially.
- ``rollout_servo``: :class:`~cell_controller.core.rollout_servo.RolloutServoController`, the
  time-optimal servo with a one-period rollout over the bang-bang inputs on the model (each
  candidate held for a period, then the servo; the one that settles first). For arms handed
  over while moving, where the servo alone overshoots on the coupling.
- ``auto``: computed torque for a model with more than one joint and inverse dynamics, PD plus
  gravity otherwise.

The node (:mod:`cell_controller.nodes.fine_motion`) and the in-process loop
(:mod:`cell_controller.offline.closed_loop`) both build their law here, so they cannot differ.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cell_controller.core.computed_torque import ComputedTorqueController, ComputedTorqueGains
from cell_controller.core.fine_motion import FineMotionController, FineMotionGains
from cell_controller.core.rollout_servo import RolloutServoController, RolloutServoGains
from cell_controller.core.time_optimal_servo import (TimeOptimalServoController,
                                                     TimeOptimalServoGains)
from cell_tables.errors import ConfigError
from cell_tables.serial_arm import with_smoothed_coulomb

#: law name → (controller class, gains class).
LAWS = {"pd_gravity": (FineMotionController, FineMotionGains),
        "computed_torque": (ComputedTorqueController, ComputedTorqueGains),
        "time_optimal_servo": (TimeOptimalServoController, TimeOptimalServoGains),
        "rollout_servo": (RolloutServoController, RolloutServoGains)}
LAW_CHOICES = ("auto", *LAWS)


def resolve_law(model, law: str = "auto") -> str:
    """The law ``law`` names for ``model`` (``auto`` resolved); an unknown name raises."""
    if law not in LAW_CHOICES:
        raise ConfigError(f"law: expected one of {list(LAW_CHOICES)} instead of {law!r}")
    if law != "auto":
        return law
    coupled = model.n_joints > 1 and callable(getattr(model, "inverse_dynamics", None))
    return "computed_torque" if coupled else "pd_gravity"


def default_gains(law: str):
    """The law's default gains (one value per field; the controllers broadcast per joint)."""
    return LAWS[law][1]()


def make_gains(law: str, **values):
    """Gains of ``law`` with ``values`` (lists become tuples) over its defaults; an unknown
    field raises."""
    cls = LAWS[law][1]
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ConfigError(f"{law} gains: unknown field(s) {unknown}; expected some of "
                          f"{sorted(names)}")
    converted = {k: tuple(float(x) for x in v) if isinstance(v, (list, tuple)) else v
                 for k, v in values.items()}
    return dataclasses.replace(cls(), **converted)


def law_of(gains) -> str:
    """The law whose gains ``gains`` are."""
    for name, (_, gains_cls) in LAWS.items():
        if type(gains) is gains_cls:
            return name
    raise ConfigError(f"gains: expected one of {[g.__name__ for _, g in LAWS.values()]} "
                      f"instead of {type(gains).__name__}")


def with_period(gains, period_s: float):
    """``gains`` for a controller period of ``period_s`` (the tables' Δt): a law that holds
    candidates for a period (a ``period_s`` field) gets it; other gains are returned as
    they are."""
    if not any(f.name == "period_s" for f in dataclasses.fields(gains)):
        return gains
    return dataclasses.replace(gains, period_s=float(period_s))


def handover_mismatch(tables_info, law: str) -> str | None:
    """Why ``law`` does not fit tables whose hand-over cost another law's settle times gave
    (``tables_info["handover"]["law"]``, :mod:`cell_tables.pipeline.handover`), or None if it
    fits or the tables have no hand-over cost."""
    compiled_for = ((tables_info or {}).get("handover") or {}).get("law")
    if compiled_for in (None, law):
        return None
    return (f"the tables' hand-over cost is {compiled_for}'s settle time; this node runs "
            f"{law}, so the cells may hand over where it finishes slower")


def reset_law(law) -> None:
    """Tell a fine-motion law with a history (the time-optimal servo's disturbance observer)
    that the chain of periods it commanded broke (a hand-over to it, a missed state, a period
    it did not command); a law without ``reset`` has none."""
    reset = getattr(law, "reset", None)
    if callable(reset):
        reset()


def controller_model(model):
    """``model`` as the laws hold it: its Coulomb friction smoothed
    (:data:`cell_tables.serial_arm.COULOMB_SMOOTHING_RADS`) where it has any and gives it as
    a step; otherwise ``model`` itself. The plant and the compile's transitions keep the step.

    Fed forward, the step flips the effort by Tc⁺ + Tc⁻ whenever the held arm's q̇ changes
    sign: on the PUMA with its published friction in the model, the time-optimal servo alone
    settled at 5.36 × T* (median) against 1.20 smoothed at 0.05 rad/s (1.23 at 0.2, 1.20 at
    0.5, 1.19 with no Coulomb term at all; 2026-12-25)."""
    return with_smoothed_coulomb(model)


def make_fine_motion(model, gains) -> FineMotionController:
    """The controller of the law ``gains`` belong to, on ``model``
    (:func:`controller_model`), called once and reset before it is returned: a law builds
    some of what it needs at its first call (the model's closed form, 33 ms on the pendulum,
    made every demo's fine motion overrun its first period), and that belongs to the
    start-up."""
    law = LAWS[law_of(gains)][0](controller_model(model), gains)
    rest = np.zeros(2 * model.n_joints)
    law.effort(rest, rest)
    reset_law(law)
    return law


__all__ = ["LAWS", "LAW_CHOICES", "controller_model",
           "default_gains", "handover_mismatch", "law_of", "make_fine_motion", "make_gains",
           "reset_law", "resolve_law", "with_period"]
