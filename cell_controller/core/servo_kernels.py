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

Each kernel is compiled once per closed-form source and process (:data:`_KERNELS`), when a
controller that needs it is built (:meth:`FusedKernels.compile`; a few seconds each). numba's
on-disk cache is not used here yet: these kernels are closures over the generated source
(``exec``), which it can neither locate nor key by content. The closed form's own kernels
are kept on disk (:func:`cell_tables.closed_form.kernel_cache_dir`: a content-named module
file); the same would take these kernels written out as one such module per closed form.
"""

from __future__ import annotations

import ast
import dataclasses
import logging
import math
import time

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
_N_FLOATS = 42
# Layout of the packed integer flags.
_HAS_FIXED, _HAS_VISCOUS, _HAS_COULOMB, _HAS_FRICTION, _HAS_VELOCITY_LIMITS = range(5)
_N_FLAGS = 5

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
        """Compile the kernels ``names`` now (each once: a later call is a warm call of a few
        µs), for the argument types the controllers pass; returns ``self``."""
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
            _log.info("fused kernel %s compiled in %.1f s", name, time.perf_counter() - started)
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
            terms, solve = split_closed_form(source)
        except ValueError as exc:
            # A generator change this module does not know: the numpy path stays right.
            _log.warning("no fused servo kernel (the numpy path is used): %s", exc)
            _KERNELS[source] = None
        else:
            _KERNELS[source] = _build(terms, solve)
    return _KERNELS[source]


def pack_parameters(model, gains, kp, kd, alpha, fixed_acceleration, min_acceleration,
                    velocity_limits=None, guard_limits=None):
    """(floats (42,), flags (5,) int64): the servo's gains and the model's limits and friction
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

    module = ast.fix_missing_locations(ast.Module(body=[
        function("terms", state_args, terms_body.values(), _MASS_OUTPUTS + _BIAS_OUTPUTS),
        function("solve", _MASS_OUTPUTS + _BIAS_OUTPUTS + effort_args, solve_body,
                 forward_out)], type_ignores=[]))
    namespace = {"cos": math.cos, "sin": math.sin}
    exec(compile(module, "<closed form, split>", "exec"), namespace)  # noqa: S102
    return namespace["terms"], namespace["solve"]


# --------------------------------------------------------------------------- the kernels
def _build(terms_py, solve_py):
    """Compile the kernels on the split closed form (see :func:`split_closed_form`).

    The hot path passes scalars and tuples only: arrays passed between compiled functions
    cost reference counting (atomic operations) on every call, more than the arithmetic."""
    import numba

    njit = numba.njit(nogil=True, error_model="numpy")
    terms, solve = njit(terms_py), njit(solve_py)

    @njit
    def unpack(floats, flags):
        """The packed parameters as tuples (static indices below, no array access)."""
        def three(i):
            return (floats[i], floats[i + 1], floats[i + 2])
        tolerance = (floats[_TOLERANCE], floats[_TOLERANCE + 1], floats[_TOLERANCE + 2],
                     floats[_TOLERANCE + 3], floats[_TOLERANCE + 4], floats[_TOLERANCE + 5])
        params = (three(_KP), three(_KD), three(_K1K2), three(_TWO_ALPHA), three(_LIMITS),
                  three(_FIXED), three(_VISCOUS), three(_COULOMB_POS), three(_COULOMB_NEG),
                  tolerance, floats[_MARGIN], floats[_MIN_ACCEL], three(_VELOCITY_LIMITS),
                  three(_GUARD_LIMITS), floats[_PERIOD])
        switches = (flags[_HAS_FIXED] != 0, flags[_HAS_VISCOUS] != 0,
                    flags[_HAS_COULOMB] != 0, flags[_HAS_FRICTION] != 0,
                    flags[_HAS_VELOCITY_LIMITS] != 0)
        return params, switches

    @njit
    def six(a):
        return (a[0], a[1], a[2], a[3], a[4], a[5])

    @njit
    def friction(qd, viscous, coulomb_pos, coulomb_neg, has_viscous, has_coulomb):
        # SerialArm.friction_effort, term by term in its order (0 + b q̇ + Tc⁺ − Tc⁻).
        f = 0.0
        if has_viscous:
            f += viscous * qd
        if has_coulomb:
            f += coulomb_pos if qd > 0.0 else 0.0
            f -= coulomb_neg if qd < 0.0 else 0.0
        return f

    @njit
    def frictions(x, params, switches):
        v, p, n, hv, hc = params[6], params[7], params[8], switches[1], switches[2]
        return (friction(x[3], v[0], p[0], n[0], hv, hc),
                friction(x[4], v[1], p[1], n[1], hv, hc),
                friction(x[5], v[2], p[2], n[2], hv, hc))

    @njit
    def joint_acceleration(error, velocity, h, diagonal, kp, kd, k1k2, two_alpha, limit,
                           fixed, margin, min_accel, has_fixed, speed, speed_limit, guard,
                           period, has_speed_limits):
        """q̈_des of one joint (rad/s²): usable_accelerations, desired_acceleration, then
        (``has_speed_limits``) limit_velocity at the joint's speed q̇ ``speed``."""
        if has_fixed:
            up = fixed
            down = fixed
        else:
            # (τmax ∓ h) / Mⱼⱼ, times the margin, floored.
            d = max(diagonal, 1e-12)
            up = max(limit - h, 0.0) / d
            down = max(limit + h, 0.0) / d
            up = max(margin * up, min_accel)
            down = max(margin * down, min_accel)
        # PTOS on the derated braking curve, the linear zone near the target.
        braking = down if error >= 0.0 else up
        magnitude = abs(error)
        if magnitude <= braking / kp:
            curve = k1k2 * magnitude
        else:
            curve = math.sqrt(two_alpha * braking * magnitude) - braking / kd
        sign = 1.0 if error > 0.0 else (-1.0 if error < 0.0 else 0.0)
        reference = sign * curve
        if has_speed_limits:
            # The reference speed saturated at the limit (np.clip: max, then min).
            reference = min(max(reference, -speed_limit), speed_limit)
        qdd = min(max(kd * (reference - velocity), -down), up)
        if has_speed_limits:
            # One period at q̈ keeps |q̇| within the guard.
            qdd = min(max(qdd, (-guard - speed) / period), (guard - speed) / period)
        return qdd

    @njit
    def room(push, bias, limit):
        """The largest scale of ``push`` (M q̈) within ±``limit`` over ``bias`` (h), or inf."""
        if push > 0.0:
            return (limit - bias) / push
        if push < 0.0:
            return (-limit - bias) / push
        return math.inf

    @njit
    def saturate(u, limits):
        return (min(max(u[0], -limits[0]), limits[0]), min(max(u[1], -limits[1]), limits[1]),
                min(max(u[2], -limits[2]), limits[2]))

    @njit
    def servo_effort(x, r, t, params, switches):
        """TimeOptimalServoController.efforts at state ``x`` whose M and bias are ``t``
        (:func:`terms`): τ = sat(M q̈_des + h) (N·m)."""
        m00, m01, m02, m11, m12, m22, b0, b1, b2 = t
        f0, f1, f2 = frictions(x, params, switches)
        h0, h1, h2 = b0 + f0, b1 + f1, b2 + f2      # dynamics_at: bias + τ_f
        kp, kd, k1k2, two_alpha, limits, fixed = (params[0], params[1], params[2], params[3],
                                                  params[4], params[5])
        margin, min_accel, has_fixed = params[10], params[11], switches[0]
        speeds, guards, period, has_speeds = params[12], params[13], params[14], switches[4]
        a0 = joint_acceleration(r[0] - x[0], x[3] - r[3], h0, m00, kp[0], kd[0], k1k2[0],
                                two_alpha[0], limits[0], fixed[0], margin, min_accel,
                                has_fixed, x[3], speeds[0], guards[0], period, has_speeds)
        a1 = joint_acceleration(r[1] - x[1], x[4] - r[4], h1, m11, kp[1], kd[1], k1k2[1],
                                two_alpha[1], limits[1], fixed[1], margin, min_accel,
                                has_fixed, x[4], speeds[1], guards[1], period, has_speeds)
        a2 = joint_acceleration(r[2] - x[2], x[5] - r[5], h2, m22, kp[2], kd[2], k1k2[2],
                                two_alpha[2], limits[2], fixed[2], margin, min_accel,
                                has_fixed, x[5], speeds[2], guards[2], period, has_speeds)
        # The products summed in einsum's order, then h.
        p0 = m00 * a0 + m01 * a1 + m02 * a2
        p1 = m01 * a0 + m11 * a1 + m12 * a2
        p2 = m02 * a0 + m12 * a1 + m22 * a2
        if not has_speeds:
            return saturate((p0 + h0, p1 + h1, p2 + h2), limits)
        # TimeOptimalServoController._saturated with velocity limits: M q̈ scaled as a whole
        # into the limits (a joint clipped alone would move the others through M).
        scale = min(room(p0, h0, limits[0]), room(p1, h1, limits[1]), room(p2, h2, limits[2]))
        scale = min(max(scale, 0.0), 1.0)
        return saturate((h0 + scale * p0, h1 + scale * p1, h2 + scale * p2), limits)

    @njit
    def derivative(x, t, u, params, switches):
        """SerialArm.derivative at ``x`` (M and bias ``t``) for the effort ``u``: the net effort
        (friction subtracted where the model has any) through forward's own statements."""
        if switches[3]:
            f0, f1, f2 = frictions(x, params, switches)
            u = (u[0] - f0, u[1] - f1, u[2] - f2)
        m00, m01, m02, m11, m12, m22, b0, b1, b2 = t
        a0, a1, a2 = solve(m00, m01, m02, m11, m12, m22, b0, b1, b2, u[0], u[1], u[2])
        return (x[3], x[4], x[5], a0, a1, a2)

    @njit
    def at(x):
        return terms(x[0], x[1], x[2], x[3], x[4], x[5])

    @njit
    def rk4(x, t, u, h, params, switches):
        """cell_tables.models.rk4_step from ``x`` (M and bias ``t``), element by element in
        its order."""
        half = 0.5 * h
        k1 = derivative(x, t, u, params, switches)
        y = (x[0] + half * k1[0], x[1] + half * k1[1], x[2] + half * k1[2],
             x[3] + half * k1[3], x[4] + half * k1[4], x[5] + half * k1[5])
        k2 = derivative(y, at(y), u, params, switches)
        y = (x[0] + half * k2[0], x[1] + half * k2[1], x[2] + half * k2[2],
             x[3] + half * k2[3], x[4] + half * k2[4], x[5] + half * k2[5])
        k3 = derivative(y, at(y), u, params, switches)
        y = (x[0] + h * k3[0], x[1] + h * k3[1], x[2] + h * k3[2],
             x[3] + h * k3[3], x[4] + h * k3[4], x[5] + h * k3[5])
        k4 = derivative(y, at(y), u, params, switches)
        sixth = h / 6.0
        return (x[0] + sixth * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
                x[1] + sixth * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
                x[2] + sixth * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
                x[3] + sixth * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
                x[4] + sixth * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
                x[5] + sixth * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]))

    @njit
    def simulate(x, t, u, n_substeps, h, params, switches):
        """cell_tables.models.simulate from ``x`` (M and bias ``t``): the effort saturated,
        then ``n_substeps`` RK4 steps."""
        u = saturate(u, params[4])
        x = rk4(x, t, u, h, params, switches)
        for _ in range(n_substeps - 1):
            x = rk4(x, at(x), u, h, params, switches)
        return x

    @njit
    def inside(x, r, tolerance):
        return (abs(x[0] - r[0]) <= tolerance[0] and abs(x[1] - r[1]) <= tolerance[1]
                and abs(x[2] - r[2]) <= tolerance[2] and abs(x[3] - r[3]) <= tolerance[3]
                and abs(x[4] - r[4]) <= tolerance[4] and abs(x[5] - r[5]) <= tolerance[5])

    @njit
    def settle_period(x, r, horizon, n_substeps, h, params, switches, give_up):
        """The settle period (0 … horizon + 1) of the base servo's rollout from ``x`` (the
        state after the candidate's period), or ``give_up`` once it cannot be below it."""
        settle = 0
        for k in range(horizon + 1):
            if not inside(x, r, params[9]):
                settle = k + 1
                if settle >= give_up:
                    return give_up
            if k < horizon:
                t = at(x)
                # The servo's M and bias at x are also the first RK4 stage's.
                x = simulate(x, t, servo_effort(x, r, t, params, switches), n_substeps, h,
                             params, switches)
        return settle

    @njit
    def rollouts(x0, r, t0, own, use_own, candidates, horizon, n_substeps, h, params,
                 switches):
        """RolloutServoController.best_candidates for one state ``x0`` (M and bias ``t0``):
        candidate 0 is ``own`` (N·m) if ``use_own``, else ``candidates[0]``."""
        best, best_settle = 0, horizon + 2        # beyond any settle period (≤ horizon + 1)
        limits = params[4]
        first = saturate(own if use_own else (candidates[0, 0], candidates[0, 1],
                                              candidates[0, 2]), limits)
        for c in range(candidates.shape[0]):
            if c == 0 and use_own:
                u = own
            else:
                u = (candidates[c, 0], candidates[c, 1], candidates[c, 2])
            if c > 0 and saturate(u, limits) == first:
                # The same input as candidate 0 (the servo saturated on every joint, far
                # from the target): the same rollout, a tie at best, which index 0 wins.
                continue
            x = simulate(x0, t0, u, n_substeps, h, params, switches)
            # A candidate that ties a lower index loses: give up at the best so far.
            settle = settle_period(x, r, horizon, n_substeps, h, params, switches,
                                   best_settle)
            if settle < best_settle:
                best, best_settle = c, settle
        return best

    @njit
    def servo(state, target, floats, flags, out):
        params, switches = unpack(floats, flags)
        x = six(state)
        out[0], out[1], out[2] = servo_effort(x, six(target), at(x), params, switches)

    @njit
    def decide_many(states, target, candidates, floats, flags, horizon, n_substeps, h, out,
                    index):
        params, switches = unpack(floats, flags)
        r = six(target)
        for p in range(states.shape[0]):
            x0 = six(states[p])
            t0 = at(x0)
            own = servo_effort(x0, r, t0, params, switches)
            best = 0
            if not inside(x0, r, params[9]):      # settled: the base servo, no rollout
                best = rollouts(x0, r, t0, own, True, candidates, horizon, n_substeps, h,
                                params, switches)
            index[p] = best
            if best == 0:
                out[p, 0], out[p, 1], out[p, 2] = own
            else:
                for j in range(3):
                    out[p, j] = candidates[best, j]

    @njit
    def choose_many(states, target, candidates, floats, flags, horizon, n_substeps, h,
                    index):
        params, switches = unpack(floats, flags)
        r = six(target)
        for p in range(states.shape[0]):
            x0 = six(states[p])
            index[p] = rollouts(x0, r, at(x0), (0.0, 0.0, 0.0), False, candidates[p],
                                horizon, n_substeps, h, params, switches)

    return FusedKernels(servo=servo, decide_many=decide_many, choose_many=choose_many)


__all__ = ["FusedKernels", "fused_kernels", "pack_parameters", "split_closed_form"]
