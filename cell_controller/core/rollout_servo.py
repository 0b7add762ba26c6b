"""Fine motion that looks one period ahead over the bang-bang inputs (no rclpy): a rollout servo.

A rollout policy (one step of policy iteration on a base policy; Bertsekas, *Rollout, Policy
Iteration, and Distributed Reinforcement Learning*, 2020, ch. 2). The base policy is the
proximate time-optimal servo (:mod:`cell_controller.core.time_optimal_servo`). At every
controller period each candidate effort is held for one period on the model:

- the base servo's own effort;
- the 2ⁿ bang-bang inputs (each joint at ±τmax, :meth:`Model.bang_bang_inputs`).

Then the base servo runs on the model for ``horizon_steps`` periods. The candidate whose
rollout settles first is applied. Settled means inside the settle box from that period to the
horizon's end. Ties go to the base servo's own effort.

The base servo brakes each joint on its own, at the acceleration that joint would get alone.
When every joint brakes at once, the coupling takes some of it, so the base overshoots from a
moving state (the typical handoff from a target region). The rollouts see the coupling,
because they run the model. On the rollouts' model (one RK4 step per period) and over the
horizon the rollout policy is never slower than the base, as the base's own effort is a
candidate; on the plant, within about a period (tested). Where no candidate settles within
the horizon (far from the target) it is the base servo.

Cost per decision: (2ⁿ + 1) · horizon_steps servo evaluations and RK4 steps, on the model's
:meth:`~cell_tables.models.Model.small_batch_model`. Where that model has a fused kernel (the
PUMA's closed form, :mod:`cell_controller.core.servo_kernels`) the whole decision is one
compiled call (tens of µs; compiled at construction, not in the first decision), with the
numpy path's decisions (tested); any other model runs the numpy path below, batched over the
candidates. The rollouts use a coarser step (``rollout_step_s``) than the plant: they rank
the candidates, they do not predict to the plant's accuracy.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cell_controller.core.time_optimal_servo import (TimeOptimalServoController,
                                                     TimeOptimalServoGains)
from cell_tables.errors import ConfigError, DimensionError
from cell_tables.models import simulate
from cell_tables.timing import compute_n_steps


@dataclasses.dataclass(frozen=True)
class RolloutServoGains(TimeOptimalServoGains):
    """The base servo's gains (:class:`TimeOptimalServoGains`), and the rollouts'.

    ``horizon_steps`` (periods ≥ 1): how far each rollout runs the base servo.
    ``period_s`` (s): the controller period each candidate is held for: the tables' Δt, which
    the node and the in-process loop set
    (:func:`cell_controller.core.fine_motion_laws.with_period`).
    ``rollout_step_s`` (s): the RK4 step of the rollouts; it must divide ``period_s``.
    """

    horizon_steps: int = 20
    period_s: float = 0.01
    rollout_step_s: float = 0.01


class RolloutServoController(TimeOptimalServoController):
    """The rollout servo on ``model`` (needs ``inverse_dynamics`` and ``bang_bang_inputs``).

    :class:`cell_controller.core.fine_motion.FineMotionController`'s interface.
    ``fused``: as :class:`TimeOptimalServoController`'s, for the whole decision (None: the
    fused kernel where the model's small-batch model has one; False: the numpy path)."""

    #: effort and efforts_many call decide_many; best_candidates compiles choose_many on its
    #: first call (it is no decision of the law's).
    _kernel_entries = ("decide_many",)
    #: The rollouts' kernels have no velocity guard nor the numpy path's rule that a rollout
    #: beyond a limit loses: a model with velocity limits keeps the numpy path.
    _kernels_honour_velocity_limits = False

    def __init__(self, model, gains: RolloutServoGains = RolloutServoGains(), *,
                 fused: bool | None = None):
        if gains.observer_time_constant_s >= 0.0:
            raise ConfigError("rollout servo: observer_time_constant_s: the rollouts have no "
                              "disturbance input; use the time-optimal servo's observer")
        super().__init__(model, gains, fused=fused)
        if gains.coupling_bound != "none":
            raise ConfigError(f"rollout servo: coupling_bound: expected 'none' (the rollouts "
                              f"see the coupling) instead of {gains.coupling_bound!r}")
        if int(gains.horizon_steps) != gains.horizon_steps or gains.horizon_steps < 1:
            raise ConfigError(f"rollout servo: horizon_steps: expected an integer ≥ 1 "
                              f"instead of {gains.horizon_steps!r}")
        self._n_substeps = compute_n_steps(gains.period_s, gains.rollout_step_s,
                                           what="rollout servo: period_s / rollout_step_s")
        self._substep_s = gains.period_s / self._n_substeps    # as simulate() divides it
        self._candidates = np.vstack([np.zeros(self.n_joints), model.bang_bang_inputs()])
        n = self.n_joints
        self._tolerance = np.concatenate([np.full(n, gains.settle_position_tol_rad),
                                          np.full(n, gains.settle_velocity_tol_rads)])
        # The rollouts and the base servo on the fastest evaluation of the same model.
        self._fast = TimeOptimalServoController(model.small_batch_model(), gains, fused=False)
        self._one_index = np.empty(1, np.int64)    # effort's chosen index (written, unread)
        if self._kernels is None:
            rest = np.zeros(2 * self.n_joints)
            self.best_candidate(rest + 0.01, rest, self._candidates)   # compile it now

    def _kernel_model(self):
        # The numpy path runs the servo and the rollouts on the small-batch model.
        return self.model.small_batch_model()

    def _kernel_arguments(self):
        return (self._kernel_floats, self._kernel_flags, int(self.gains.horizon_steps),
                self._n_substeps, self._substep_s)

    def effort(self, state, target) -> np.ndarray:
        """(n_joints,) effort in N·m, within the limits, for ``state`` and ``target``."""
        if self._kernels is not None:
            out = np.empty((1, self.n_joints))
            self._kernels.decide_many(self._kernel_vector(state)[None],
                                      self._kernel_vector(target), self._candidates,
                                      *self._kernel_arguments(), out, self._one_index)
            return out[0]
        self._split(state)                          # shapes checked here, not per batch
        self._split(target)
        return self.efforts_many(np.asarray(state, float)[None], np.asarray(target, float))[0]

    def efforts_many(self, states, target) -> np.ndarray:
        """(P, n_joints) efforts in N·m, within the limits: the law at each of ``states``
        (P, 2n) for one ``target`` (2n,) (for the compile's hand-over cost,
        :func:`cell_tables.pipeline.handover.settle_steps`). Row p is ``effort(states[p])``, to
        rounding (tested to 1e-9)."""
        return self.decisions(states, target)[0]

    def decisions(self, states, target):
        """(efforts (P, n_joints) N·m, index (P,) int): :meth:`efforts_many` and which
        candidate each is (0: the servo's own effort, also where the state is already in the
        settle box; k ≥ 1: bang-bang input k − 1 of :meth:`Model.bang_bang_inputs`)."""
        n = self.n_joints
        if self._kernels is not None:
            states, target = _kernel_array(states), _kernel_array(target)
            # Unchecked on the numpy path; compiled code must not read past the arrays.
            _check_shapes(states, target, n)
            out = np.empty((len(states), n))
            index = np.empty(len(states), np.int64)
            self._kernels.decide_many(states, target, self._candidates,
                                      *self._kernel_arguments(), out, index)
            return out, index
        states = np.asarray(states, float)
        target = np.asarray(target, float)
        own = self._fast.efforts((states[:, :n], states[:, n:]), (target[:n], target[n:]))
        index = np.zeros(len(states), np.int64)
        moving = ~np.all(np.abs(states - target) <= self._tolerance, axis=1)
        if not moving.any():
            return own, index
        candidates = np.broadcast_to(self._candidates, (int(moving.sum()),) +
                                     self._candidates.shape).copy()
        candidates[:, 0] = own[moving]
        best = self.best_candidates(states[moving], target, candidates)
        out = own.copy()
        out[moving] = candidates[np.arange(len(best)), best]
        index[moving] = best
        return out, index

    def best_candidate(self, state, target, candidates) -> int:
        """Index into ``candidates`` (C, n) of the one whose rollout from ``state`` settles
        first (the lowest index on ties)."""
        return int(self.best_candidates(np.asarray(state, float)[None], target,
                                        np.asarray(candidates, float)[None])[0])

    def best_candidates(self, states, target, candidates) -> np.ndarray:
        """(P,) index into each state's ``candidates`` (P, C, n) of the one whose rollout from
        ``states`` (P, 2n) settles first (the lowest index on ties)."""
        n, gains, fast = self.n_joints, self.gains, self._fast
        if self._kernels is not None:
            states, target = _kernel_array(states), _kernel_array(target)
            candidates = _kernel_array(candidates)
            _check_shapes(states, target, n)
            if candidates.ndim != 3 or candidates.shape[::2] != (len(states), n):
                raise DimensionError(f"candidates: expected ({len(states)}, C, {n}) instead "
                                     f"of {candidates.shape}")
            best = np.empty(len(states), np.int64)
            self._kernels.compile("choose_many")     # on the first call only
            self._kernels.choose_many(states, target, candidates, *self._kernel_arguments(),
                                      best)
            return best
        n_states, n_candidates = candidates.shape[:2]
        states = simulate(fast.model, np.repeat(states, n_candidates, axis=0),
                          candidates.reshape(-1, n), gains.period_s, gains.rollout_step_s)
        tolerance = self._tolerance
        limits = self._velocity_limits
        too_fast = np.zeros(len(states), bool)
        inside = []
        for _ in range(int(gains.horizon_steps)):
            inside.append(np.all(np.abs(states - target) <= tolerance, axis=1))
            if limits is not None:
                too_fast |= np.any(np.abs(states[:, n:]) > limits, axis=1)
            effort = fast.efforts((states[:, :n], states[:, n:]), (target[:n], target[n:]))
            states = simulate(fast.model, states, effort, gains.period_s, gains.rollout_step_s)
        inside.append(np.all(np.abs(states - target) <= tolerance, axis=1))
        # Settled at period k: inside from k to the horizon's end.
        stays = np.flip(np.cumprod(np.flip(np.array(inside), 0), 0), 0).astype(bool)
        settle_step = np.where(stays.any(axis=0), np.argmax(stays, axis=0), len(inside))
        # A rollout beyond a velocity limit is never better than any within them.
        settle_step = np.where(too_fast, len(inside) + 1, settle_step)
        return np.argmin(settle_step.reshape(n_states, n_candidates), axis=1)   # first on ties


def _check_shapes(states, target, n):
    """DimensionError unless ``states`` is (P, 2n) and ``target`` (2n,)."""
    if states.ndim != 2 or states.shape[1] != 2 * n or target.shape != (2 * n,):
        raise DimensionError(f"expected states (P, {2 * n}) and target ({2 * n},) instead of "
                             f"{states.shape} and {target.shape}")


def _kernel_array(values):
    """``values`` as float64, C-contiguous and writeable: the one array type the kernels were
    compiled for (another would compile again, in the decision)."""
    array = np.ascontiguousarray(values, dtype=float)
    return array if array.flags.writeable else array.copy()


__all__ = ["RolloutServoController", "RolloutServoGains"]
