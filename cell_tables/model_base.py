"""The plant-model interface (:class:`Model`), apart from the models themselves.

Its own module so that a model defined elsewhere (:class:`cell_tables.serial_arm.SerialArm`)
and the registry of model kinds (:mod:`cell_tables.models`) both import it without an import
circle.
"""

from __future__ import annotations

import abc
import dataclasses

import numpy as np

from .errors import ConfigError, DimensionError
from .timing import compute_n_steps


class Model(abc.ABC):
    """Interface of a rigid-body plant with box effort limits."""

    #: Registry key, stored in table files.
    kind: str = ""

    @property
    @abc.abstractmethod
    def joint_names(self) -> tuple[str, ...]:
        """Joint names, in state order."""

    @property
    @abc.abstractmethod
    def effort_limits(self) -> np.ndarray:
        """(n_joints,) float64, N·m: the largest effort magnitude per joint."""

    @abc.abstractmethod
    def acceleration(self, q: np.ndarray, qd: np.ndarray, effort: np.ndarray) -> np.ndarray:
        """q̈ (rad/s²) for ``q``, ``qd``, ``effort`` of shape (..., n_joints)."""

    @abc.abstractmethod
    def gravity_effort(self, q: np.ndarray) -> np.ndarray:
        """Effort (N·m) that holds ``q`` at rest, shape (..., n_joints)."""

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def params(self) -> dict:
        """The parameters as plain numbers (stored in table files, compared at load)."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def with_params(self, **overrides) -> "Model":
        """A copy with some parameters changed (model mismatch); unknown names raise."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ConfigError(f"{type(self).__name__} has no parameter(s) {unknown}; "
                              f"expected some of {sorted(names)}")
        return dataclasses.replace(self, **overrides)

    def saturate(self, effort: np.ndarray) -> np.ndarray:
        """Clip ``effort`` (..., n_joints) to ± :attr:`effort_limits`."""
        limits = self.effort_limits
        return np.clip(effort, -limits, limits)

    def small_batch_model(self) -> "Model":
        """The same model, evaluated the fastest way for many calls on a few states each (a
        controller's model rollouts); by default the model itself."""
        return self

    def bang_bang_inputs(self) -> np.ndarray:
        """(2**n_joints, n_joints) float64, N·m: every joint at +τmax or −τmax.

        Input index convention: bit ``j`` of the index set means joint ``j`` at −τmax, so
        index 0 is "all joints at +τmax" and, for one joint, index 1 is −τmax.
        """
        n = self.n_joints
        index = np.arange(2 ** n)[:, None]
        signs = np.where((index >> np.arange(n)[None, :]) & 1, -1.0, 1.0)
        return signs * self.effort_limits[None, :]

    def period_integrator(self, duration_s: float, integration_step_s: float):
        """``step(state, effort) -> state``: one state (2n,) float64 (rad, rad/s) integrated
        for ``duration_s`` under ``effort`` (n,) N·m held, saturated at the limits, by RK4 at
        ``integration_step_s`` (:func:`simulate`; the step must divide the duration, checked
        here once, both numbers in the error). A simulated plant calls it every period; a
        model with a compiled form returns one compiled call instead (the same RK4)."""
        compute_n_steps(duration_s, integration_step_s, what="duration_s / integration_step_s")

        def step(state, effort):
            return simulate(self, state, effort, duration_s, integration_step_s)
        return step

    def period_kernel_with(self, stem: str, functions: str, name: str):
        """``(kernel, friction)``: the numba function ``name`` of the module text ``functions``
        compiled after this model's one-period RK4 (``rk4_in_place(x, tau, friction,
        n_steps, h, stages)``, the same RK4 as :func:`simulate`, bit for bit), and the
        ``friction`` (3, n) it takes; None where the model has none (then :func:`simulate`)."""
        return None

    def derivative(self, state: np.ndarray, effort: np.ndarray) -> np.ndarray:
        """d(state)/dt for ``state`` (..., 2n) and ``effort`` (..., n)."""
        n = self.n_joints
        q, qd = state[..., :n], state[..., n:]
        return np.concatenate([qd, self.acceleration(q, qd, effort)], axis=-1)


def _plain(value):
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


def simulate(model: Model, state: np.ndarray, effort: np.ndarray, duration_s: float,
             integration_step_s: float) -> np.ndarray:
    """Integrate ``state`` (..., 2n) for ``duration_s`` under constant ``effort`` (..., n).

    Classic fixed-step RK4; ``integration_step_s`` must divide ``duration_s`` (checked, both
    numbers in the error). The effort is saturated at the model's limits first.
    """
    n_steps = compute_n_steps(duration_s, integration_step_s,
                              what="duration_s / integration_step_s")
    state = np.asarray(state, dtype=float)
    if state.shape[-1] != 2 * model.n_joints:
        raise DimensionError(f"state: expected last axis {2 * model.n_joints} "
                             f"instead of {state.shape[-1]}")
    effort = model.saturate(np.asarray(effort, dtype=float))
    batch = np.broadcast_shapes(state.shape[:-1], effort.shape[:-1])
    state = np.broadcast_to(state, batch + state.shape[-1:])
    h = duration_s / n_steps
    for _ in range(n_steps):
        state = rk4_step(model, state, effort, h)
    return state


def rk4_step(model: Model, state: np.ndarray, effort: np.ndarray, h: float) -> np.ndarray:
    """One classic RK4 step of length ``h`` (s); a negative ``h`` integrates backwards."""
    k1 = model.derivative(state, effort)
    k2 = model.derivative(state + 0.5 * h * k1, effort)
    k3 = model.derivative(state + 0.5 * h * k2, effort)
    k4 = model.derivative(state + h * k3, effort)
    return state + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
