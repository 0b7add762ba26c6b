"""Fused numba kernels of the time-optimal servo and of the rollout servo's decision (no rclpy).

The rollout servo (:mod:`cell_controller.core.rollout_servo`) decides by running, for each of
its 2ⁿ + 1 candidates, one held period and then ``horizon_steps`` periods of the base servo
(:mod:`cell_controller.core.time_optimal_servo`) on the model. Through numpy that is some
hundred batched calls per decision, each tens of µs of dispatch, so a decision cost
milliseconds. Here the whole decision is one compiled call: the base servo (PTOS through the
inverse dynamics: the usable-acceleration estimate, the margin, the linear zone, the clip, the
saturation) and the RK4 steps of the forward dynamics, for every candidate.

It exists for 3-joint arms with a closed form numba can compile: a
:class:`cell_tables.serial_arm.SerialArm` of 3 joints (the PUMA 560, the UR5's arm) and its
generated :attr:`~cell_tables.closed_form.ClosedFormDynamics.source`. :func:`fused_kernels`
returns None for any other model, and the controllers keep their numpy path. The servo's
kernel also honours velocity limits as the numpy path does (the reference speed saturated,
the velocity guard, M q̈ scaled as a whole into the effort limits), so a URDF arm's limits
keep it; the rollouts' kernels do not, and the rollout servo keeps numpy on such a model.

The kernels repeat the numpy path's arithmetic operation by operation (the same order of
additions and products, the same generated closed-form statements that the model's numba
kernels compile), so they give its values to rounding and its decisions (tested on seeded
states against the numpy path). Two rearrangements, neither of which changes a value:

- The generated ``forward`` is split (:func:`split_closed_form`) into ``terms`` (its
  statements that compute M(q) and the bias, the same as ``mass`` and ``bias``) and ``solve``
  (the rest: q̈ from M, the bias and τ). The servo's M and bias at a state are then also the
  first RK4 stage's there, computed once instead of twice.
- Two early exits, each of a candidate that cannot win (the lowest index wins ties): its
  settle period is at least one past the latest period at which it is outside the box, so
  once that bound reaches the best settle period of a lower-indexed candidate its rollout is
  abandoned; and a candidate whose saturated input is candidate 0's (the servo saturated on
  every joint) has candidate 0's rollout, so it is skipped.

The kernels' source is ``fused_servo_body.py``, written after the parameters' layout and the
split closed form into one generated module per closed form (:func:`_build`), which the kernel
cache keeps on disk as the closed form's own kernels are
(:func:`cell_tables.closed_form.load_generated`). Each kernel is compiled or loaded once per
closed form and process (:data:`_KERNELS`), when a controller that needs it is built
(:meth:`FusedKernels.compile`): 5–6 s each the first time on the PUMA, then a fraction of a
second from the cache (0.7 s for all three, 2026-12-24).
"""

from __future__ import annotations

import ast
import dataclasses
import logging
import math
import time
from pathlib import Path

import numpy as np

_log = logging.getLogger(__name__)

# Layout of the packed float parameters (one array: a call checks one argument, not ten):
# per-joint blocks of 3, then the settle box (6), then scalars.
_KP, _KD, _K1K2, _TWO_ALPHA, _LIMITS, _FIXED, _VISCOUS, _COULOMB_POS, _COULOMB_NEG = (
    3 * i for i in range(9))
_TOLERANCE = 27
_MARGIN = 33
_MIN_ACCEL = 34
# The velocity limits (rad/s), the guard's share of them, the period (s): the servo only.
_VELOCITY_LIMITS = 35
_GUARD_LIMITS = 38
_PERIOD = 41
# The width (rad/s) of a smoothed Coulomb term (SerialArm.coulomb_smoothing_rads; 0: the step).
_COULOMB_WIDTH = 42
_N_FLOATS = 43
# Layout of the packed integer flags.
_HAS_FIXED, _HAS_VISCOUS, _HAS_COULOMB, _HAS_FRICTION, _HAS_VELOCITY_LIMITS = range(5)
_N_FLAGS = 5
#: The layout's names the kernels read, written into their generated module's text.
_LAYOUT_NAMES = ("_KP", "_KD", "_K1K2", "_TWO_ALPHA", "_LIMITS", "_FIXED", "_VISCOUS",
                 "_COULOMB_POS", "_COULOMB_NEG", "_TOLERANCE", "_MARGIN", "_MIN_ACCEL",
                 "_VELOCITY_LIMITS", "_GUARD_LIMITS", "_PERIOD", "_COULOMB_WIDTH",
                 "_HAS_FIXED", "_HAS_VISCOUS",
                 "_HAS_COULOMB", "_HAS_FRICTION", "_HAS_VELOCITY_LIMITS")
#: The kernels' source, the text after the layout and the split closed form.
_BODY = Path(__file__).with_name("fused_servo_body.py")

#: Closed-form source → :class:`FusedKernels`, or None where the source does not split
#: (compiled once per process and parameter set).
_KERNELS = {}


@dataclasses.dataclass(frozen=True)
class FusedKernels:
    """The compiled kernels of one closed form (numba dispatchers; 3 joints, state (6,)).

    ``servo(state (6,), target (6,), floats, flags, out (3,))``: the base servo's effort
    (N·m) into ``out``.
    ``decide_many(states (P, 6), target, candidates (C, 3), floats, flags, horizon,
    n_substeps, h, out (P, 3), index (P,))``: per state, the index of the candidate (row 0
    replaced by the servo's own effort) whose rollout settles first, lowest on ties, and its
    effort (N·m) in ``out``; index 0 and the servo's effort, without a rollout, where the
    state is already in the settle box.
    ``choose_many(states (P, 6), target, candidates (P, C, 3), floats, flags, horizon,
    n_substeps, h, index (P,))``: the rollout comparison alone, over given candidates.
    ``floats``, ``flags``: :func:`pack_parameters`; ``horizon`` (periods), ``n_substeps``
    (RK4 steps per period) int, ``h`` (s) the RK4 step.
    """

    servo: object
    decide_many: object
    choose_many: object

    def compile(self, *names):
        """Compile the kernels ``names`` now, or load them from the kernel cache (each once: a
        later call is a warm call of a few µs), for the argument types the controllers pass;
        returns ``self``."""
        floats, flags = np.zeros(_N_FLOATS), np.zeros(_N_FLAGS, np.int64)
        floats[_KP:_LIMITS + 3] = 1.0
        state, target = np.full((1, 6), 0.1), np.zeros(6)
        candidates = np.zeros((2, 3))
        calls = {
            "servo": lambda: self.servo(state[0], target, floats, flags, np.empty(3)),
            "decide_many": lambda: self.decide_many(state, target, candidates, floats, flags,
                                                    1, 1, 0.01, np.empty((1, 3)),
                                                    np.empty(1, np.int64)),
            "choose_many": lambda: self.choose_many(state, target, candidates[None], floats,
                                                    flags, 1, 1, 0.01, np.empty(1, np.int64)),
        }
        for name in names:
            if getattr(self, name).signatures:
                continue                            # compiled already, in this process
            started = time.perf_counter()
            calls[name]()
            _log.info("fused kernel %s ready in %.1f s (compiled, or loaded from the kernel "
                      "cache)", name, time.perf_counter() - started)
        return self


def fused_kernels(model):
    """The :class:`FusedKernels` of ``model``, or None where it has no fused evaluation.

    Fused: a 3-joint :class:`~cell_tables.serial_arm.SerialArm` evaluated by its closed form
    (``evaluation`` "closed_form" or "closed_form_numba"; Pinocchio's differs from it by
    rounding at 1e-10, so it keeps its own path; none where no closed form was generated),
    with numba installed.
    """
    try:
        import numba  # noqa: F401
    except ImportError:
        return None
    from cell_tables.serial_arm import SerialArm
    # The exact class: a subclass may change the dynamics the kernels repeat. The kernels are
    # written for 3 joints (state (6,)).
    if (type(model) is not SerialArm or model.n_joints != 3
            or model.evaluation not in ("closed_form", "closed_form_numba")
            or model.closed_form is None):
        return None
    source = model.closed_form.source
    if source not in _KERNELS:
        try:
            split = _split_module(source)
        except ValueError as exc:
            # A generator change this module does not know: the numpy path stays right.
            _log.warning("no fused servo kernel (the numpy path is used): %s", exc)
            _KERNELS[source] = None
        else:
            _KERNELS[source] = _build(split)
    return _KERNELS[source]


def pack_parameters(model, gains, kp, kd, alpha, fixed_acceleration, min_acceleration,
                    velocity_limits=None, guard_limits=None):
    """(floats (43,), flags (5,) int64): the servo's gains and the model's limits and friction
    as the kernels read them.

    ``kp`` (1/s²), ``kd`` (1/s), ``alpha`` (dimensionless): per joint, as the controller
    holds them; ``fixed_acceleration`` (rad/s², per joint) or None (estimated per state);
    ``min_acceleration`` (rad/s²): the floor of the estimate. ``velocity_limits`` (rad/s, per
    joint, inf where none) or None (no joint has one) and ``guard_limits`` (rad/s: the share
    of them the velocity guard keeps, as the controller forms it): the servo's reference
    speed saturates at the limits and one period at its acceleration stays within the guard
    (the rollouts do not read them: :class:`RolloutServoController` keeps its numpy path
    where there are limits).
    """
    floats = np.zeros(_N_FLOATS)
    floats[_KP:_KP + 3] = kp
    floats[_KD:_KD + 3] = kd
    # The numpy path forms k₁/k₂ and 2α before it multiplies: the same products here.
    floats[_K1K2:_K1K2 + 3] = kp / kd
    floats[_TWO_ALPHA:_TWO_ALPHA + 3] = 2.0 * alpha
    floats[_LIMITS:_LIMITS + 3] = np.asarray(model.effort_limits, float)
    if fixed_acceleration is not None:
        floats[_FIXED:_FIXED + 3] = fixed_acceleration
    floats[_VISCOUS:_VISCOUS + 3] = model.viscous_friction_nms
    floats[_COULOMB_POS:_COULOMB_POS + 3] = model.coulomb_friction_pos_nm
    floats[_COULOMB_NEG:_COULOMB_NEG + 3] = model.coulomb_friction_neg_nm
    floats[_COULOMB_WIDTH] = getattr(model, "coulomb_smoothing_rads", 0.0)
    floats[_TOLERANCE:_TOLERANCE + 3] = gains.settle_position_tol_rad
    floats[_TOLERANCE + 3:_TOLERANCE + 6] = gains.settle_velocity_tol_rads
    floats[_MARGIN] = gains.acceleration_margin
    floats[_MIN_ACCEL] = min_acceleration
    floats[_PERIOD] = gains.period_s
    if velocity_limits is not None:
        floats[_VELOCITY_LIMITS:_VELOCITY_LIMITS + 3] = velocity_limits
        floats[_GUARD_LIMITS:_GUARD_LIMITS + 3] = guard_limits
    flags = np.zeros(_N_FLAGS, np.int64)
    flags[_HAS_VELOCITY_LIMITS] = velocity_limits is not None
    flags[_HAS_FIXED] = fixed_acceleration is not None
    # As SerialArm.friction_effort: each term only where its parameters are non-zero.
    flags[_HAS_VISCOUS] = any(model.viscous_friction_nms)
    flags[_HAS_COULOMB] = any(model.coulomb_friction_pos_nm) or any(
        model.coulomb_friction_neg_nm)
    flags[_HAS_FRICTION] = model.has_friction
    return floats, flags


# --------------------------------------------------------------------------- the closed form
_MASS_OUTPUTS = ("m00", "m01", "m02", "m11", "m12", "m22")
_BIAS_OUTPUTS = ("b0", "b1", "b2")


def split_closed_form(source):
    """(terms, solve): Python functions split from the generated ``mass``, ``bias`` and
    ``forward`` of ``source``, with ``forward(q, q̇, τ) = solve(*terms(q, q̇), τ)`` statement
    for statement.

    ``terms(q0, q1, q2, qd0, qd1, qd2)`` → (M₀₀ M₀₁ M₀₂ M₁₁ M₁₂ M₂₂ kg·m², bias₀₋₂ N·m): the
    statements of ``mass`` and ``bias``; ``solve(m00, …, m22, b0, b1, b2, tau0, tau1, tau2)``
    → q̈ (rad/s²): ``forward``'s statements that are not theirs. Raises ValueError where the
    source does not split so (a statement of ``forward`` that differs from theirs under the
    same name, a name ``solve`` would read and not have, other arguments or outputs).
    """
    namespace = {"cos": math.cos, "sin": math.sin}
    exec(compile(_split_module(source), "<closed form, split>", "exec"), namespace)  # noqa: S102
    return namespace["terms"], namespace["solve"]


def _split_module(source):
    """The module of :func:`split_closed_form`'s two functions (an ``ast.Module``; its
    ValueError where ``source`` does not split)."""
    functions = {node.name: node for node in ast.parse(source).body
                 if isinstance(node, ast.FunctionDef)}
    try:
        mass, bias, forward = functions["mass"], functions["bias"], functions["forward"]
    except KeyError as exc:
        raise ValueError(f"closed form without {exc.args[0]!r}") from None

    def arguments(node):
        return tuple(a.arg for a in node.args.args)

    def body(node):
        """{target: statement} in order, and the returned names."""
        *statements, returned = node.body
        if not (isinstance(returned, ast.Return) and isinstance(returned.value, ast.Tuple)
                and all(isinstance(e, ast.Name) for e in returned.value.elts)):
            raise ValueError(f"{node.name}: expected a return of a tuple of names")
        out = {}
        for statement in statements:
            if not (isinstance(statement, ast.Assign) and len(statement.targets) == 1
                    and isinstance(statement.targets[0], ast.Name)):
                raise ValueError(f"{node.name}: expected single-name assignments only")
            out[statement.targets[0].id] = statement
        return out, tuple(e.id for e in returned.value.elts)

    mass_body, mass_out = body(mass)
    bias_body, bias_out = body(bias)
    forward_body, forward_out = body(forward)
    if (mass_out, bias_out) != (_MASS_OUTPUTS, _BIAS_OUTPUTS) or len(forward_out) != 3:
        raise ValueError(f"unexpected outputs {mass_out}, {bias_out}, {forward_out}")
    state_args = arguments(bias)
    if arguments(mass) != state_args[:3] or arguments(forward)[:6] != state_args:
        raise ValueError("mass, bias and forward do not share the state arguments")
    effort_args = arguments(forward)[6:]
    terms_body = dict(mass_body)
    for name, statement in bias_body.items():
        if name in terms_body and ast.dump(terms_body[name]) != ast.dump(statement):
            raise ValueError(f"mass and bias define {name} differently")
        terms_body.setdefault(name, statement)
    solve_body = []
    for name, statement in forward_body.items():
        if name in terms_body:
            if ast.dump(terms_body[name]) != ast.dump(statement):
                raise ValueError(f"forward defines {name} unlike mass/bias")
        else:
            solve_body.append(statement)
    # solve may read only its arguments and its own earlier statements.
    known = set(_MASS_OUTPUTS + _BIAS_OUTPUTS + effort_args)
    for statement in solve_body:
        read = {n.id for n in ast.walk(statement.value) if isinstance(n, ast.Name)}
        if not read <= known:
            raise ValueError(f"forward's {statement.targets[0].id} reads "
                             f"{sorted(read - known)} beyond M, the bias and τ")
        known.add(statement.targets[0].id)

    def function(name, args, statements, outputs):
        returned = ast.Return(ast.Tuple([ast.Name(n, ast.Load()) for n in outputs],
                                        ast.Load()))
        return ast.FunctionDef(name=name, args=ast.arguments(
            posonlyargs=[], args=[ast.arg(a) for a in args], kwonlyargs=[], kw_defaults=[],
            defaults=[]), body=list(statements) + [returned], decorator_list=[],
            type_params=[])

    return ast.fix_missing_locations(ast.Module(body=[
        function("terms", state_args, terms_body.values(), _MASS_OUTPUTS + _BIAS_OUTPUTS),
        function("solve", _MASS_OUTPUTS + _BIAS_OUTPUTS + effort_args, solve_body,
                 forward_out)], type_ignores=[]))


# --------------------------------------------------------------------------- the kernels
def _module_body(split):
    """The generated module's text after its header: the parameters' layout, the closed form
    split (``split``: :func:`_split_module`'s), then the kernels (``fused_servo_body.py``)."""
    layout = "".join(f"{name} = {globals()[name]!r}\n" for name in _LAYOUT_NAMES)
    return f"{layout}\n\n{ast.unparse(split)}\n\n\n{_BODY.read_text()}"


def _build(split):
    """The kernels of a closed form split by :func:`_split_module`, compiled on first call (a
    few seconds each) or loaded from the kernel cache
    (:func:`cell_tables.closed_form.load_generated`)."""
    from cell_tables.closed_form import load_generated

    header = ("# Generated by cell_controller.core.servo_kernels: the fused servo kernels of a "
              "closed form.\nimport math\nfrom math import cos, sin\n\nimport numba\n")
    namespace = load_generated("fused_servo", header, _module_body(split))
    return FusedKernels(servo=namespace["servo"], decide_many=namespace["decide_many"],
                        choose_many=namespace["choose_many"])


__all__ = ["FusedKernels", "fused_kernels", "pack_parameters", "split_closed_form"]
