"""The re-planner's fused kernels' module body: text, not a module to import.

:func:`cell_controller.core.replan_kernels.replan_kernels` writes one generated module per pair
of closed forms: a header (``math``, ``numpy as np``, ``numba``, ``_CACHE``), the model's
closed form split into ``terms`` and ``solve``, the same model's with 1 kg more at its payload
point as ``terms_unit`` (:func:`~cell_controller.core.servo_kernels.split_closed_form`), then
this text. Every name that decides the machine code is in that module's text, so numba's
on-disk cache, keyed by the file (named by the text's hash), never loads another model's code.
States, efforts and the estimate pass between the compiled functions as tuples: arrays would
cost reference counting on every call, more than the arithmetic.

The estimate ``theta`` is (payload kg, viscous N·m·s/rad × 3, Coulomb N·m forward × 3 and
backward × 3), as :meth:`~cell_controller.core.move_replanning.PlantEstimate.vector` gives
it, and ``width`` (rad/s) is the Coulomb term's smoothing, tanh(q̇ / width).
"""
# The names below that are not defined here (numba, math, np, _CACHE, LIMIT_WEIGHT, terms,
# terms_unit, solve) are the generated module's, defined before this text.

njit = numba.njit(nogil=True, error_model="numpy", cache=_CACHE)
terms, terms_unit, solve = njit(terms), njit(terms_unit), njit(solve)


@njit
def derivative(x, u, theta, width):
    """ParametricArm.acceleration as a state derivative: M = M₀ + m (M₁ − M₀), h = h₀ +
    m (h₁ − h₀) (M₁, h₁: 1 kg more at the payload point; a point mass enters both
    linearly), less b q̇ + c⁺ max(s, 0) + c⁻ min(s, 0), s = tanh(q̇ / width), through
    forward's own solve."""
    m00, m01, m02, m11, m12, m22, b0, b1, b2 = terms(x[0], x[1], x[2], x[3], x[4], x[5])
    n00, n01, n02, n11, n12, n22, c0, c1, c2 = terms_unit(x[0], x[1], x[2], x[3], x[4], x[5])
    m = theta[0]
    s0, s1, s2 = math.tanh(x[3] / width), math.tanh(x[4] / width), math.tanh(x[5] / width)
    f0 = theta[1] * x[3] + theta[4] * max(s0, 0.0) + theta[7] * min(s0, 0.0)
    f1 = theta[2] * x[4] + theta[5] * max(s1, 0.0) + theta[8] * min(s1, 0.0)
    f2 = theta[3] * x[5] + theta[6] * max(s2, 0.0) + theta[9] * min(s2, 0.0)
    a0, a1, a2 = solve(m00 + m * (n00 - m00), m01 + m * (n01 - m01), m02 + m * (n02 - m02),
                       m11 + m * (n11 - m11), m12 + m * (n12 - m12), m22 + m * (n22 - m22),
                       b0 + m * (c0 - b0), b1 + m * (c1 - b1), b2 + m * (c2 - b2),
                       u[0] - f0, u[1] - f1, u[2] - f2)
    return (x[3], x[4], x[5], a0, a1, a2)


@njit
def rk4(x, u, h, theta, width):
    """One classic RK4 step of ``h`` s, the effort held (cell_tables.models.rk4_step)."""
    half = 0.5 * h
    k1 = derivative(x, u, theta, width)
    y = (x[0] + half * k1[0], x[1] + half * k1[1], x[2] + half * k1[2],
         x[3] + half * k1[3], x[4] + half * k1[4], x[5] + half * k1[5])
    k2 = derivative(y, u, theta, width)
    y = (x[0] + half * k2[0], x[1] + half * k2[1], x[2] + half * k2[2],
         x[3] + half * k2[3], x[4] + half * k2[4], x[5] + half * k2[5])
    k3 = derivative(y, u, theta, width)
    y = (x[0] + h * k3[0], x[1] + h * k3[1], x[2] + h * k3[2],
         x[3] + h * k3[3], x[4] + h * k3[4], x[5] + h * k3[5])
    k4 = derivative(y, u, theta, width)
    sixth = h / 6.0
    return (x[0] + sixth * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
            x[1] + sixth * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            x[2] + sixth * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
            x[3] + sixth * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
            x[4] + sixth * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
            x[5] + sixth * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]))


@njit
def period(x, u, n_substeps, h, theta, width):
    for _ in range(n_substeps):
        x = rk4(x, u, h, theta, width)
    return x


@njit
def periods(states, efforts, n_substeps, h, theta, width, out):
    """Each state (P, 6) one period on under its effort (P, 3), into ``out`` (P, 6)."""
    for p in range(states.shape[0]):
        x = period((states[p, 0], states[p, 1], states[p, 2], states[p, 3], states[p, 4],
                    states[p, 5]), (efforts[p, 0], efforts[p, 1], efforts[p, 2]),
                   n_substeps, h, theta, width)
        for i in range(6):
            out[p, i] = x[i]


@njit
def plan_efforts(vector, signs, n_arcs, n_fixed, n_free, limits, out):
    """GridBangBangPlan.efforts of the plan whose parameters are ``vector`` (each joint's
    switch times in steps, then the free steps' efforts as fractions of τmax), ``signs``
    (3, A) each joint's arcs' signs (``n_arcs`` (3,) of them), into ``out``
    (n_fixed + n_free, 3) N·m: step i < n_fixed holds each joint's time-weighted mean sign
    over [i, i + 1)."""
    k = 0
    for j in range(3):
        n_switches = n_arcs[j] - 1
        times = np.empty(n_switches)
        for s in range(n_switches):
            times[s] = min(max(vector[k + s], 0.0), float(n_fixed))
        times.sort()
        k += n_switches
        for i in range(n_fixed):
            value = 0.0
            for arc in range(n_arcs[j]):
                low = -math.inf if arc == 0 else times[arc - 1]
                high = math.inf if arc == n_switches else times[arc]
                inside = min(i + 1.0, high) - max(float(i), low)
                value += signs[j, arc] * min(max(inside, 0.0), 1.0)
            out[i, j] = value * limits[j]
    for r in range(n_free):
        for j in range(3):
            out[n_fixed + r, j] = min(max(vector[k + 3 * r + j], -1.0), 1.0) * limits[j]


@njit
def end_error(state, target, scale, efforts, n_substeps, h, theta, width, q_low, q_high,
              out):
    """Into ``out`` (7,): (end state − target) × scale (6,) after the efforts' steps, then
    the largest excursion (rad) past the joints' position limits at a period's end, times
    LIMIT_WEIGHT (0 within them)."""
    x = (state[0], state[1], state[2], state[3], state[4], state[5])
    excursion = 0.0
    for k in range(efforts.shape[0]):
        x = period(x, (efforts[k, 0], efforts[k, 1], efforts[k, 2]), n_substeps, h, theta,
                   width)
        for j in range(3):
            excursion = max(excursion, x[j] - q_high[j], q_low[j] - x[j])
    for i in range(6):
        out[i] = (x[i] - target[i]) * scale[i]
    out[6] = LIMIT_WEIGHT * excursion


@njit
def solve_plan(state, target, scale, vector, lower, upper, signs, n_arcs, n_fixed, n_free,
               limits, n_substeps, h, theta, width, q_low, q_high, tolerance, iterations,
               best):
    """move_replanning.solve_plan's Levenberg–Marquardt, whole: the best vector seen into
    ``best`` (P,), and its largest |end error| (the limit excursion's among them) returned.
    Each iteration integrates the plan; its P perturbations (forward differences, inward at
    a bound) only where the step is accepted and the target not yet met (the values are the
    numpy loop's, which integrates them always and then does not use them)."""
    size = vector.size
    efforts = np.empty((n_fixed + n_free, 3))
    errors = np.empty((size + 1, 7))
    delta = np.empty(size)
    vector = vector.copy()
    base = vector.copy()
    accepted_vector = vector.copy()
    accepted_residual = np.zeros(7)
    jacobian = np.zeros((7, size))
    accepted_cost = math.inf
    damping = 1e-2
    best_worst = math.inf
    for iteration in range(iterations + 1):
        plan_efforts(vector, signs, n_arcs, n_fixed, n_free, limits, efforts)
        end_error(state, target, scale, efforts, n_substeps, h, theta, width, q_low, q_high,
                  errors[0])
        cost = 0.0
        for i in range(7):
            cost += errors[0, i] * errors[0, i]
        if iteration > 0 and not cost < accepted_cost:
            damping *= 10.0                     # rejected: back, with more damping
            base[:] = accepted_vector
        else:
            damping = max(damping / 3.0, 1e-6)
            base[:] = vector
            worst = 0.0
            for i in range(7):
                worst = max(worst, abs(errors[0, i]))
            if worst < best_worst:
                best_worst = worst
                best[:] = vector
            accepted_vector[:] = vector
            accepted_residual[:] = errors[0]
            accepted_cost = cost
            if best_worst <= tolerance or iteration == iterations:
                break
            trial = np.empty(size)
            for p in range(size):
                delta[p] = -1e-3 if vector[p] + 1e-3 > upper[p] else 1e-3
                trial[:] = vector
                trial[p] += delta[p]
                plan_efforts(trial, signs, n_arcs, n_fixed, n_free, limits, efforts)
                end_error(state, target, scale, efforts, n_substeps, h, theta, width, q_low,
                          q_high, errors[p + 1])
                for i in range(7):
                    jacobian[i, p] = (errors[p + 1, i] - errors[0, i]) / delta[p]
        if iteration == iterations:
            break
        normal = jacobian.T @ jacobian + damping * np.eye(size)
        step = np.linalg.solve(normal, -(jacobian.T @ accepted_residual))
        for p in range(size):
            vector[p] = min(max(base[p] + step[p], lower[p]), upper[p])
    return best_worst
