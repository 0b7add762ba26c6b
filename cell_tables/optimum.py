"""The continuous rest-to-rest minimum time T*: the benchmark's yardstick, apart from the design.

For a one-joint model θ̈ = u·A − a·sin θ with |u| ≤ 1, ``A = τmax/(m l²)`` and ``a = g/l``
(the frictionless :class:`~cell_tables.models.Pendulum` or a pendulum's URDF; ``a = 0`` for
the :class:`~cell_tables.models.DoubleIntegrator`) and ``A > a`` (the actuator holds any angle), the
rest-to-rest minimum-time input is bang-bang with one switch: full effort towards the target,
then full effort against it (``../shared/reference/optimality.md``). The energy balance of the
two arcs gives the switch angle in closed form,

    θs = (θ0 + θ1)/2 + a (cos θ0 − cos θ1) / (2 A)        (upward move, θ1 > θ0),

and each arc's time is ``∫ dθ / θ̇(θ)`` with ``θ̇²/2`` from the same energy balance, by quadrature
after the substitution ``θ = θ_end ± s²`` that removes the singularity at the rest endpoint.
Nothing here uses the cell design's sampled trajectories (:mod:`cell_tables.swath_samples`), which
round the switch to their 2 ms sampling grid.

Independent checks (used by the tests; slower):

- :func:`shooting_min_time`: ODE shooting with 2 or 3 switches (SLSQP over the arc durations);
  every extra arc shrinks to zero and the time equals :func:`rest_to_rest_optimum`'s.
- :func:`casadi_min_time`: a free-final-time OCP, RK4 multiple shooting with a bounded
  piecewise-constant input, solved by IPOPT (casadi is imported only here).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .errors import ConfigError, DimensionError
from .models import DoubleIntegrator, Model, Pendulum

#: Relative tolerance of the arc quadratures (scipy.integrate.quad's epsrel).
_QUAD_EPSREL = 1e-13


@dataclasses.dataclass(frozen=True)
class OneJointDynamics:
    """θ̈ = u·A − a·sin θ, |u| ≤ 1 (per unit: A in rad/s², a = g/l in 1/s²).

    Build it with :meth:`from_model` (frictionless pendulum or double integrator) or directly.
    """

    accel_limit: float          # A = τmax / (m l²), rad/s²
    gravity_ratio: float        # a = g / l, 1/s²

    def __post_init__(self):
        if not (math.isfinite(self.accel_limit) and math.isfinite(self.gravity_ratio)):
            raise ConfigError(f"OneJointDynamics: finite A and g/l required, got "
                              f"{self.accel_limit!r}, {self.gravity_ratio!r}")
        if not self.accel_limit > abs(self.gravity_ratio):
            raise ConfigError(f"OneJointDynamics: the one-switch optimum needs A > g/l; "
                              f"expected A > {abs(self.gravity_ratio)} instead of "
                              f"{self.accel_limit}")

    @classmethod
    def from_model(cls, model: Model) -> "OneJointDynamics":
        """The unit dynamics of a frictionless one-joint model of this form: a
        :class:`Pendulum`, a :class:`DoubleIntegrator` (exactly, from their parameters) or any
        other, e.g. a pendulum's URDF (:class:`~cell_tables.serial_arm.SerialArm`), measured
        through the :class:`Model` interface and checked to have this form (a constant
        A, gravity a·sin θ with θ = 0 hanging down, no friction) to 1e-9."""
        if isinstance(model, Pendulum):
            if model.viscous_friction_nms != 0.0:
                raise ConfigError(f"rest-to-rest optimum: expected a frictionless pendulum "
                                  f"instead of viscous_friction_nms = "
                                  f"{model.viscous_friction_nms}")
            inertia = model.mass_kg * model.length_m ** 2
            return cls(accel_limit=model.effort_limit_nm / inertia,
                       gravity_ratio=model.gravity_mps2 / model.length_m)
        if isinstance(model, DoubleIntegrator):
            return cls(accel_limit=model.effort_limit_nm / model.mass_kg, gravity_ratio=0.0)
        return cls._measured(model)

    @classmethod
    def _measured(cls, model: Model) -> "OneJointDynamics":
        if model.n_joints != 1:
            raise DimensionError(f"rest-to-rest optimum: expected a one-joint model instead "
                                 f"of {model.n_joints} joints ({type(model).__name__})")
        tau_max = float(model.effort_limits[0])
        theta = np.linspace(-math.pi, math.pi, 17)[:, None]
        rest = np.zeros_like(theta)
        free = model.acceleration(theta, rest, rest)[:, 0]
        per_unit = (model.acceleration(theta, rest, rest + tau_max)[:, 0] - free)
        accel_limit = float(np.mean(per_unit))
        gravity_ratio = float(-model.acceleration(np.array([[math.pi / 2]]), np.zeros((1, 1)),
                                                  np.zeros((1, 1)))[0, 0])
        at_zero = np.zeros((2, 1))
        moving = (model.acceleration(at_zero, np.array([[1.0], [-1.0]]), at_zero)
                  - model.acceleration(at_zero, at_zero, at_zero))[:, 0]
        scale = max(abs(accel_limit), abs(gravity_ratio), 1e-300)
        errors = {"A(θ) constant": float(np.max(np.abs(per_unit - accel_limit))),
                  "gravity a·sin θ": float(np.max(np.abs(free + gravity_ratio
                                                         * np.sin(theta[:, 0])))),
                  "no friction": float(np.max(np.abs(moving)))}
        off = {name: error for name, error in errors.items() if error > 1e-9 * scale}
        if off:
            raise ConfigError(f"rest-to-rest optimum: expected θ̈ = u·A − a·sin θ (θ = 0 "
                              f"hanging down, frictionless) instead of a model off it by "
                              f"{off} rad/s² ({type(model).__name__})")
        return cls(accel_limit=accel_limit, gravity_ratio=gravity_ratio)

    def acceleration(self, theta, u):
        return u * self.accel_limit - self.gravity_ratio * np.sin(theta)


@dataclasses.dataclass(frozen=True)
class RestToRestOptimum:
    """The time-optimal rest-to-rest move from ``start_rad`` to ``target_rad``.

    ``first_sign`` is the sign of the first arc's effort (+1 towards larger θ); the second arc
    has the opposite sign. ``peak_speed_rads`` is |θ̇| at the switch. A null move has every
    time 0 and ``first_sign`` 0.
    """

    start_rad: float
    target_rad: float
    total_time_s: float         # T*
    switch_time_s: float        # duration of the first arc
    switch_angle_rad: float     # θ at the switch
    first_sign: int
    peak_speed_rads: float

    def input_sign(self, t_s):
        """(...) float: the optimal effort sign at times ``t_s`` (0 after T*)."""
        t = np.asarray(t_s, dtype=float)
        return np.where(t < self.switch_time_s, float(self.first_sign),
                        np.where(t < self.total_time_s, -float(self.first_sign), 0.0))


def _arc_time(a_lim, g, theta_rest, theta_switch):
    """Time of an arc under +A from rest at ``theta_rest`` up to ``theta_switch`` (≥ rest).

    With θ = θ_rest + s², θ̇²/2 = s²·(A − a sin(θ_rest + s²/2)·sinc(s²/2)) exactly, so the
    integrand 2s / θ̇ is regular at s = 0.
    """
    from scipy.integrate import quad

    span = theta_switch - theta_rest
    if span <= 0.0:
        return 0.0

    def integrand(s):
        h = s * s
        factor = a_lim - g * math.sin(theta_rest + 0.5 * h) * np.sinc(h / (2.0 * math.pi))
        return 2.0 / math.sqrt(2.0 * factor)

    value, _ = quad(integrand, 0.0, math.sqrt(span), epsabs=0.0, epsrel=_QUAD_EPSREL,
                    limit=200)
    return value


def _upward(dyn, theta0, theta1):
    """(T*, t_switch, θ_switch, θ̇_switch) for θ1 > θ0: +A from θ0, then −A into θ1."""
    a_lim, g = dyn.accel_limit, dyn.gravity_ratio
    theta_s = 0.5 * (theta0 + theta1) + g * (math.cos(theta0) - math.cos(theta1)) / (2 * a_lim)
    # Arc 1: +A from rest at θ0. Arc 2 run backwards in time is +A-like from rest at θ1 going
    # down; in the mirror coordinate φ = −θ it is an upward +A arc from rest at −θ1.
    t1 = _arc_time(a_lim, g, theta0, theta_s)
    t2 = _arc_time(a_lim, g, -theta1, -theta_s)
    energy = a_lim * (theta_s - theta0) + g * (math.cos(theta_s) - math.cos(theta0))
    return t1 + t2, t1, theta_s, math.sqrt(max(2.0 * energy, 0.0))


def rest_to_rest_optimum(dynamics, start_rad: float, target_rad: float) -> RestToRestOptimum:
    """T*, the switch time and angle of the rest-to-rest move ``start_rad`` → ``target_rad``.

    ``dynamics`` is a :class:`OneJointDynamics` or a model accepted by
    :meth:`OneJointDynamics.from_model`. The move is mapped to a canonical representative of
    its mirror images (time reversal b → a and reflection −a → −b), so that
    T(a→b) = T(b→a) = T(−a→−b) hold bit for bit.
    """
    dyn = dynamics if isinstance(dynamics, OneJointDynamics) \
        else OneJointDynamics.from_model(dynamics)
    theta0, theta1 = float(start_rad), float(target_rad)
    if not (math.isfinite(theta0) and math.isfinite(theta1)):
        raise ConfigError(f"rest_to_rest_optimum: finite positions required, got "
                          f"{start_rad!r} → {target_rad!r}")
    if theta0 == theta1:
        return RestToRestOptimum(theta0, theta1, 0.0, 0.0, theta0, 0, 0.0)
    # The four images of the move, written as upward moves (lo → hi): (lo, hi) itself (for a
    # downward move, its time reversal) and its reflection (−hi, −lo). Solve the smaller one.
    lo, hi = min(theta0, theta1), max(theta0, theta1)
    reflect = (-hi, -lo) < (lo, hi)
    c0, c1 = (-hi, -lo) if reflect else (lo, hi)
    total, t1, theta_s, speed = _upward(dyn, c0, c1)
    # Back to the asked move: the reflection maps the switch angle θs → −θs and swaps the
    # roles of the arcs (as does the time reversal of a downward move).
    switch_angle = -theta_s if reflect else theta_s
    first_arc = (total - t1) if reflect else t1
    upward = theta1 > theta0
    if not upward:
        first_arc = total - first_arc
    return RestToRestOptimum(start_rad=theta0, target_rad=theta1, total_time_s=total,
                             switch_time_s=first_arc, switch_angle_rad=switch_angle,
                             first_sign=1 if upward else -1, peak_speed_rads=speed)


def optimal_trajectory(dynamics, optimum: RestToRestOptimum, n_samples: int = 400):
    """((n_samples,) t in s, (n_samples, 2) [θ, θ̇]) along the optimal move (for plots).

    Integrated with scipy's DOP853 at tight tolerances through the switch.
    """
    from scipy.integrate import solve_ivp

    dyn = dynamics if isinstance(dynamics, OneJointDynamics) \
        else OneJointDynamics.from_model(dynamics)
    t = np.linspace(0.0, optimum.total_time_s, n_samples)
    if optimum.total_time_s == 0.0:
        return t, np.tile([optimum.start_rad, 0.0], (n_samples, 1))
    states = np.empty((n_samples, 2))
    state = np.array([optimum.start_rad, 0.0])
    bounds = [(0.0, optimum.switch_time_s, optimum.first_sign),
              (optimum.switch_time_s, optimum.total_time_s, -optimum.first_sign)]
    for t_a, t_b, sign in bounds:
        if t_b <= t_a:
            continue
        mask = (t >= t_a) & (t <= t_b)
        sol = solve_ivp(lambda _, x, u=sign: [x[1], dyn.acceleration(x[0], u)], (t_a, t_b),
                        state, method="DOP853", rtol=1e-11, atol=1e-12, dense_output=True)
        if mask.any():
            states[mask] = sol.sol(t[mask]).T
        state = sol.y[:, -1]
    return t, states


# ----------------------------------------------------------------------------------- checks
def _shoot(dyn, theta0, durations, first_sign):
    """[θ, θ̇] after bang-bang arcs of ``durations`` (s), signs alternating from ``first_sign``."""
    from scipy.integrate import solve_ivp

    state = np.array([theta0, 0.0])
    sign = float(first_sign)
    for duration in durations:
        if duration > 0.0:
            sol = solve_ivp(lambda _, x, u=sign: [x[1], dyn.acceleration(x[0], u)],
                            (0.0, float(duration)), state, method="DOP853", rtol=1e-12,
                            atol=1e-12)
            state = sol.y[:, -1]
        sign = -sign
    return state


@dataclasses.dataclass(frozen=True)
class ShootingResult:
    """Minimum time found by shooting over ``len(arc_durations_s)`` bang-bang arcs."""

    total_time_s: float
    arc_durations_s: tuple      # s, signs alternating from first_sign
    first_sign: int
    terminal_error: float       # max |[θ − θ1, θ̇]| at the end
    success: bool


def shooting_min_time(dynamics, start_rad: float, target_rad: float, n_switches: int,
                      initial_durations_s=None) -> ShootingResult:
    """Minimise the sum of ``n_switches + 1`` bang-bang arc durations (SLSQP, durations ≥ 0)
    subject to reaching ``target_rad`` at rest; each arc integrated by DOP853.

    The default initial guess spreads the arcs over 1.3 × the one-switch time with every arc
    non-zero, so an optimum with zero-length extra arcs is found, not assumed.
    """
    from scipy.optimize import minimize

    dyn = dynamics if isinstance(dynamics, OneJointDynamics) \
        else OneJointDynamics.from_model(dynamics)
    if n_switches < 1:
        raise ConfigError(f"shooting_min_time: expected n_switches ≥ 1 instead of {n_switches}")
    reference = rest_to_rest_optimum(dyn, start_rad, target_rad)
    first_sign = reference.first_sign or 1
    n_arcs = n_switches + 1
    if initial_durations_s is None:
        # Alternating arcs: the odd ones (first direction) share 1.3 × t_switch, the even ones
        # 1.3 × the braking time; a small arc of each extra kind keeps them all non-zero.
        up, down = 1.1 * reference.switch_time_s, \
            1.1 * (reference.total_time_s - reference.switch_time_s)
        guess = np.array([(up if k % 2 == 0 else down) / ((n_arcs + 1 - k % 2) // 2)
                          for k in range(n_arcs)])
    else:
        guess = np.asarray(initial_durations_s, float)
        if guess.shape != (n_arcs,):
            raise DimensionError(f"initial_durations_s: expected shape ({n_arcs},) instead of "
                                 f"{guess.shape}")
    target = np.array([float(target_rad), 0.0])

    def terminal(x):
        return _shoot(dyn, float(start_rad), x, first_sign) - target

    result = minimize(lambda x: float(np.sum(x)), guess, jac=lambda x: np.ones_like(x),
                      method="SLSQP", bounds=[(0.0, None)] * n_arcs,
                      constraints=[{"type": "eq", "fun": terminal}],
                      options={"ftol": 1e-14, "maxiter": 500})
    durations = np.maximum(result.x, 0.0)
    error = float(np.max(np.abs(terminal(durations))))
    return ShootingResult(total_time_s=float(np.sum(durations)),
                          arc_durations_s=tuple(float(d) for d in durations),
                          first_sign=first_sign, terminal_error=error,
                          success=bool(result.success) and error < 1e-7)


def casadi_min_time(dynamics, start_rad: float, target_rad: float, *, n_intervals: int = 40,
                    substeps: int = 8) -> float:
    """T* from a minimum-time OCP solved by IPOPT (casadi, imported only here).

    RK4 multiple shooting over ``n_intervals`` intervals, each with its own free duration (in
    [¼, 4] × the mean of a first guess) and a piecewise-constant input free in [−1, 1]: no
    bang-bang structure is assumed, and the free durations let an interval boundary fall on
    the switch. The initial guess is independent of :func:`rest_to_rest_optimum`: the time
    of a double integrator with the weakest acceleration A − g/l, and an input that changes
    sign half-way. Agrees with the quadrature to about 1e-8 (the RK4 error).
    """
    import casadi as ca

    dyn = dynamics if isinstance(dynamics, OneJointDynamics) \
        else OneJointDynamics.from_model(dynamics)
    theta0, theta1 = float(start_rad), float(target_rad)
    guess_s = 2.0 * math.sqrt(abs(theta1 - theta0)
                              / (dyn.accel_limit - abs(dyn.gravity_ratio)))
    if guess_s == 0.0:
        return 0.0
    opti = ca.Opti()
    x = opti.variable(2, n_intervals + 1)
    u = opti.variable(1, n_intervals)
    durations = opti.variable(1, n_intervals)

    def f(state, effort):
        return ca.vertcat(state[1], effort * dyn.accel_limit
                          - dyn.gravity_ratio * ca.sin(state[0]))

    for k in range(n_intervals):
        state, h = x[:, k], durations[k] / substeps
        for _ in range(substeps):
            k1 = f(state, u[k])
            k2 = f(state + 0.5 * h * k1, u[k])
            k3 = f(state + 0.5 * h * k2, u[k])
            k4 = f(state + h * k3, u[k])
            state = state + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        opti.subject_to(x[:, k + 1] == state)
    mean_s = guess_s / n_intervals
    opti.subject_to(opti.bounded(-1.0, u, 1.0))
    opti.subject_to(opti.bounded(0.25 * mean_s, durations, 4.0 * mean_s))
    opti.subject_to(x[:, 0] == ca.DM([theta0, 0.0]))
    opti.subject_to(x[:, -1] == ca.DM([theta1, 0.0]))
    opti.minimize(ca.sum2(durations))
    direction = 1.0 if theta1 > theta0 else -1.0
    opti.set_initial(durations, mean_s)
    opti.set_initial(x[0, :], np.linspace(theta0, theta1, n_intervals + 1))
    opti.set_initial(u, direction * np.where(np.arange(n_intervals) < n_intervals / 2,
                                             1.0, -1.0)[None, :])
    opti.solver("ipopt", {"print_time": False},
                {"print_level": 0, "sb": "yes", "tol": 1e-12, "max_iter": 1000})
    solution = opti.solve()
    return float(np.sum(solution.value(durations)))
