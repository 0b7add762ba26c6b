"""The fused kernels' module body: text, not a module to import.

:func:`cell_controller.core.servo_kernels.fused_kernels` writes one generated module per closed
form: a header (``math``, ``numba``, ``_CACHE``), the packed parameters' layout (``_KP`` …, as
:mod:`~cell_controller.core.servo_kernels` defines it), the closed form split into ``terms``
and ``solve`` (:func:`~cell_controller.core.servo_kernels.split_closed_form`), then this text.
Every name that decides the machine code is in that module's text, so numba's on-disk cache,
keyed by the file (named by the text's hash), can never load the code of another closed form
or layout. The hot path passes scalars and tuples only: arrays passed between compiled
functions cost reference counting (atomic operations) on every call, more than the arithmetic.
"""
# The names below that are not defined here (numba, math, _CACHE, _KP …, terms, solve) are
# the generated module's, defined before this text.

njit = numba.njit(nogil=True, error_model="numpy", cache=_CACHE)
terms, solve = njit(terms), njit(solve)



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
              three(_GUARD_LIMITS), floats[_PERIOD], floats[_COULOMB_WIDTH])
    switches = (flags[_HAS_FIXED] != 0, flags[_HAS_VISCOUS] != 0,
                flags[_HAS_COULOMB] != 0, flags[_HAS_FRICTION] != 0,
                flags[_HAS_VELOCITY_LIMITS] != 0)
    return params, switches


@njit
def six(a):
    return (a[0], a[1], a[2], a[3], a[4], a[5])


@njit
def friction(qd, viscous, coulomb_pos, coulomb_neg, has_viscous, has_coulomb, width):
    # SerialArm.friction_effort, term by term in its order (0 + b q̇ + Tc⁺ − Tc⁻, or the
    # smoothed Coulomb term where the width is > 0).
    f = 0.0
    if has_viscous:
        f += viscous * qd
    if has_coulomb:
        if width > 0.0:
            sign = math.tanh(qd / width)
            f += coulomb_pos * max(sign, 0.0)
            f += coulomb_neg * min(sign, 0.0)
        else:
            f += coulomb_pos if qd > 0.0 else 0.0
            f -= coulomb_neg if qd < 0.0 else 0.0
    return f


@njit
def frictions(x, params, switches):
    v, p, n, hv, hc, w = params[6], params[7], params[8], switches[1], switches[2], params[15]
    return (friction(x[3], v[0], p[0], n[0], hv, hc, w),
            friction(x[4], v[1], p[1], n[1], hv, hc, w),
            friction(x[5], v[2], p[2], n[2], hv, hc, w))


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
