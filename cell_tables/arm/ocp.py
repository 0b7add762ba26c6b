"""The continuous optimum of an arm's rest-to-rest move: a minimum-time OCP through CasADi + IPOPT.

Direct multiple shooting: N equal intervals of length h = T/N with T free, piecewise-constant
joint efforts (one per interval, within the model's effort limits), the state at each node a
decision variable, each interval integrated by ``substeps`` classic RK4 steps, joint positions
within the model's joint limits at every node, rest at both ends; minimise T. Any number n of
active joints (state (2n,): q then q̇; efforts (n,)).

The OCP's dynamics are the model's generated closed form as a CasADi expression
(:meth:`cell_tables.serial_arm.SerialArm.casadi_acceleration`), which :func:`ocp_dynamics_error` checks against
Pinocchio's ABA. The solution is then re-simulated with the Pinocchio evaluation of the same
model under the OCP's own piecewise-constant efforts, with a finer RK4 step
(``resim_substeps`` per interval), and the distance from the target is part of the result.

CasADi is imported lazily (``pip install casadi``); nothing here is needed online.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time

import numpy as np

from ..errors import ConfigError, DimensionError, readonly
from ..models import rk4_step
from ..serial_arm import with_smoothed_coulomb

_log = logging.getLogger(__name__)

#: The NLP as CasADi calls IPOPT with. Not expanded into one SX graph: the intervals stay one
#: mapped SX function whose derivatives CasADi builds once, instead of a Hessian over every
#: interval's copy of the closed form. The same optima (T* to 1e-15 on the long set) at half
#: the compile's OCP time: the expanded graph took ~4.6 s to build per NLP (2026-12-24).
_NLP_OPTIONS = {"expand": False, "print_time": False}

#: Default IPOPT settings: quiet, tight, bounded effort.
_IPOPT = {"print_level": 0, "tol": 1e-9, "acceptable_tol": 1e-7, "max_iter": 3000,
          "sb": "yes"}


def velocity_bounds(model, velocity_limits_rad_s=None, fraction: float = 1.0):
    """(n,) float64 rad/s, or None: the |q̇| bound of the OCPs.

    ``velocity_limits_rad_s`` None: the model's velocity limits (its URDF's ``<limit>`` or
    their override), times ``fraction`` (< 1 keeps a move's law a margin under them). None
    where every bound is infinite (the PUMA's speed limits overridden to none): the NLP then
    has no velocity constraint at all, as before velocity limits were state constraints.
    """
    limits = getattr(model, "velocity_limits", None) if velocity_limits_rad_s is None \
        else velocity_limits_rad_s
    if limits is None:
        return None
    limits = np.broadcast_to(np.asarray(limits, float), (model.n_joints,)) * float(fraction)
    return None if not np.isfinite(limits).any() else limits


def _bound_states(opti, X, lo, hi, velocity_limits, n):
    """Joint positions within ``lo``, ``hi`` and, if not None, |q̇| ≤ ``velocity_limits``
    at all ``n + 1`` nodes (infinite entries bound nothing)."""
    joints = lo.size
    opti.subject_to(opti.bounded(np.tile(lo[:, None], n + 1), X[:joints, :],
                                 np.tile(hi[:, None], n + 1)))
    if velocity_limits is not None:
        v = np.tile(np.asarray(velocity_limits, float)[:, None], n + 1)
        opti.subject_to(opti.bounded(-v, X[joints:, :], v))


def _rk4(f, x, u, duration, substeps):
    """The state after ``duration`` (a number or a CasADi symbol) under the effort ``u`` held,
    by ``substeps`` classic RK4 steps of the CasADi dynamics ``f(x, u)``: the OCPs' interval."""
    step = duration / substeps
    xk = x
    for _ in range(substeps):
        k1 = f(xk, u)
        k2 = f(xk + 0.5 * step * k1, u)
        k3 = f(xk + 0.5 * step * k2, u)
        k4 = f(xk + step * k3, u)
        xk = xk + (step / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return xk


@dataclasses.dataclass(frozen=True, eq=False)   # holds arrays
class MinTimeSolution:
    """A minimum-time rest-to-rest trajectory of the OCP and its re-simulation.

    task_name: the task's name ("" if none).
    final_time_s: T* (s), the OCP's optimal final time.
    time_s: (N + 1,) float64, s: the node times k·T*/N.
    states: (N + 1, 2n) float64, [q (rad), q̇ (rad/s)] at the nodes, as the OCP found them.
    efforts: (N, n) float64, N·m: the effort held on [time_s[k], time_s[k + 1]).
    resim_states: (N + 1, 2n) float64: the nodes re-simulated with the Pinocchio model under
    ``efforts`` (RK4, ``resim_substeps`` steps per interval), from the start state.
    resim_final_error: ‖resim_states[-1] − target state‖∞ (rad and rad/s).
    resim_max_deviation: max over nodes of ‖resim_states − states‖∞.
    lower_bound_s: :func:`min_time_lower_bound` of the move.
    success: IPOPT reported an optimal (or acceptable) point; ``solver_status`` its words.
    iterations, solve_time_s (wall clock), n_intervals, substeps, resim_substeps.
    effort_limits_nm: (n,) float64, the model's effort limits the OCP used.
    n_starts: warm starts tried; n_agreed: how many of them succeeded with this T* (to 1e-6
    relative).
    """

    task_name: str
    final_time_s: float
    time_s: np.ndarray
    states: np.ndarray
    efforts: np.ndarray
    resim_states: np.ndarray
    resim_final_error: float
    resim_max_deviation: float
    lower_bound_s: float
    success: bool
    solver_status: str
    iterations: int
    solve_time_s: float
    n_intervals: int
    substeps: int
    resim_substeps: int
    effort_limits_nm: np.ndarray
    n_starts: int = 1
    n_agreed: int = 1

    @property
    def peak_velocity_rad_s(self) -> np.ndarray:
        """(n,) float64: the largest |q̇| per joint at the nodes."""
        return np.abs(self.states[:, self.states.shape[1] // 2:]).max(axis=0)

    @property
    def peak_effort_fraction(self) -> np.ndarray:
        """(n,) float64: the largest |τ| per joint over its limit (≤ 1 + IPOPT's tolerance)."""
        return np.abs(self.efforts).max(axis=0) / self.effort_limits_nm


def casadi_dynamics(model):
    """The CasADi Function ``f(x (2n,), u (n,)) → ẋ (2n,)`` of ``model`` (SX, closed form),
    its Coulomb friction smoothed (:data:`cell_tables.serial_arm.COULOMB_SMOOTHING_RADS`)
    where the model gives it as a step: IPOPT needs derivatives, and with the step a bang-bang
    seed of the PUMA with its published friction and a 2 kg payload ran out of iterations.
    A frictionless model's dynamics are the same expression as before."""
    import casadi as ca

    model = with_smoothed_coulomb(model)
    n = model.n_joints
    x, u = ca.SX.sym("x", 2 * n), ca.SX.sym("u", n)
    qdd = model.casadi_acceleration(x[:n], x[n:], u)
    return ca.Function("arm_dynamics", [x, u], [ca.vertcat(x[n:], qdd)], ["x", "u"], ["xdot"])


def ocp_dynamics_error(model, n_states=256, seed=1) -> float:
    """Largest relative error of the OCP's q̈ against Pinocchio's ABA at random states.

    States: q ∈ [−π, π]ⁿ, q̇ ∈ [−4, 4]ⁿ rad/s, τ within ± the effort limits, from ``seed``;
    relative to max(‖q̈‖∞, 1).
    """
    rng = np.random.default_rng(seed)
    n = model.n_joints
    q = rng.uniform(-np.pi, np.pi, (n_states, n))
    qd = rng.uniform(-4.0, 4.0, (n_states, n))
    tau = rng.uniform(-1.0, 1.0, (n_states, n)) * model.effort_limits
    f = casadi_dynamics(model).map(n_states)
    ocp = np.asarray(f(np.concatenate([q, qd], 1).T, tau.T)).T[:, n:]
    reference = model.with_params(evaluation="pinocchio").acceleration(q, qd, tau)
    scale = np.maximum(np.abs(reference).max(axis=1), 1.0)
    return float(np.max(np.abs(ocp - reference).max(axis=1) / scale))


def _finite_limits(model):
    """(lo, hi), each (n,) float64 rad: the joint limits, a continuous joint's as ±π."""
    lo, hi = (np.asarray(v, float) for v in model.position_limits_rad)
    return np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)


def varying_joints(model, n_states=4, seed=0) -> tuple:
    """The joints (0-based, ascending) that M(q) or g(q) depend on: turned by a random angle
    at ``n_states`` random configurations, a joint that changes either by more than 1e-10 of
    its largest entry. An arm's first axis, when vertical, is not one (the PUMA's, a UR's)."""
    rng = np.random.default_rng(seed)
    lo, hi = _finite_limits(model)
    q = rng.uniform(lo, hi, (n_states, model.n_joints))
    mass, gravity = model.mass_matrix(q), model.gravity_effort(q)
    varying = []
    for j in range(model.n_joints):
        turned = q.copy()
        turned[:, j] += rng.uniform(0.5, 2.5, n_states)
        if (np.abs(model.mass_matrix(turned) - mass).max() > 1e-10 * np.abs(mass).max()
                or np.abs(model.gravity_effort(turned) - gravity).max()
                > 1e-10 * max(np.abs(gravity).max(), 1e-300)):
            varying.append(j)
    return tuple(varying)


def _configurations(model, joints, grid_points, lo, hi, seed=0) -> np.ndarray:
    """(K, n) configurations: a ``grid_points``-per-axis grid over ``joints`` (at most two)
    within ``lo``…``hi``, the other joints at 0 (or their nearest limit); over more joints,
    ``grid_points``² seeded uniform draws of all of them."""
    n = model.n_joints
    if len(joints) > 2:
        return np.random.default_rng(seed).uniform(lo, hi, (grid_points ** 2, n))
    axes = np.meshgrid(*[np.linspace(lo[j], hi[j], grid_points) for j in joints],
                       indexing="ij")
    q = np.tile(np.clip(0.0, lo, hi), (axes[0].size if axes else 1, 1))
    for j, axis in zip(joints, axes):
        q[:, j] = axis.ravel()
    return q


def max_rest_acceleration(model, grid_points=61) -> np.ndarray:
    """(n,) float64 rad/s²: per joint, the largest |q̈ⱼ| at rest over the joint limits.

    |q̈ⱼ| ≤ Σₖ |(M⁻¹)ⱼₖ| τmaxₖ + |(M⁻¹g)ⱼ| at q̇ = 0, maximised over a ``grid_points``-per-axis
    grid of the joints M and g depend on (:func:`varying_joints`; the PUMA's q₂, q₃) spanning
    the joint limits.
    """
    lo, hi = _finite_limits(model)
    q = _configurations(model, varying_joints(model), grid_points, lo, hi)
    inverse = np.linalg.inv(model.mass_matrix(q))
    bound = (np.abs(inverse) @ model.effort_limits
             + np.abs(np.einsum("nij,nj->ni", inverse, model.gravity_effort(q))))
    return bound.max(axis=0)


def min_time_lower_bound(model, start_rad, target_rad, accel_bound=None,
                         velocity_limits_rad_s=None) -> float:
    """A simple lower bound on T* (s): each joint alone as a double integrator.

    Joint j, from rest to rest over |Δqⱼ| with |q̈ⱼ| ≤ aⱼ, needs at least 2·sqrt(|Δqⱼ|/aⱼ),
    and with |q̇ⱼ| ≤ vⱼ (``velocity_limits_rad_s``, where finite) at least
    |Δqⱼ|/vⱼ + vⱼ/aⱼ once |Δqⱼ| > vⱼ²/aⱼ (accelerate, cruise, brake); ``accel_bound`` (n,)
    defaults to :func:`max_rest_acceleration` (a rest bound: Coriolis terms, which need
    speed, are not in it).
    """
    a = max_rest_acceleration(model) if accel_bound is None else np.asarray(accel_bound)
    travel = np.abs(np.asarray(target_rad, float) - np.asarray(start_rad, float))
    bound = 2.0 * np.sqrt(travel / a)
    if velocity_limits_rad_s is not None:
        v = np.asarray(velocity_limits_rad_s, float)
        cruise = np.where(np.isfinite(v) & (travel > v * v / a), travel / v + v / a, 0.0)
        bound = np.maximum(bound, cruise)
    return float(np.max(bound))


def _path_guess(model, q, duration_s):
    """A warm start from joint positions ``q`` (N + 1, n) rad at equal times over ``duration_s``
    (s): velocities and accelerations by finite differences (rest at both ends), efforts the
    model's inverse dynamics clipped to its limits. Returns (states (N + 1, 2n), efforts (N, n),
    T)."""
    n = q.shape[0] - 1
    times = np.linspace(0.0, duration_s, n + 1)
    qd = np.gradient(q, times, axis=0)
    qd[0] = qd[-1] = 0.0
    qdd = np.gradient(qd, times, axis=0)
    tau = model.saturate(model.inverse_dynamics(q, qd, qdd))
    return np.concatenate([q, qd], 1), tau[:n], float(duration_s)


def _guided_start(states, efforts, duration_s, start, target, n):
    """A warm start (states (n + 1, 2j), efforts (n, j), T) from a known move's ``states``
    (K + 1, 2j) and held ``efforts`` (K, j) over ``duration_s``: the states interpolated at
    the nodes, their positions shifted onto ``start`` and ``target`` (the end errors blended
    out linearly) and at rest at both ends; each node interval the effort held at its
    middle."""
    joints = start.size
    states, efforts = np.asarray(states, float), np.asarray(efforts, float)
    k = efforts.shape[0] if efforts.ndim == 2 else -1
    if k < 1 or efforts.shape[1] != joints or states.shape != (k + 1, 2 * joints):
        raise DimensionError(f"guess: expected states (K + 1, {2 * joints}) and efforts "
                             f"(K, {joints}) instead of {states.shape} and {efforts.shape}")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ConfigError(f"guess: expected a duration > 0 s instead of {duration_s!r}")
    s = np.linspace(0.0, 1.0, n + 1)
    x = np.stack([np.interp(s, np.linspace(0.0, 1.0, k + 1), column) for column in states.T], 1)
    x[:, :joints] += (1 - s)[:, None] * (start - x[0, :joints]) + s[:, None] * (target
                                                                               - x[-1, :joints])
    x[[0, -1], joints:] = 0.0
    held = efforts[np.minimum(((np.arange(n) + 0.5) * k / n).astype(int), k - 1)]
    return x, held, float(duration_s)


#: The random warm starts' bump amplitudes per joint (rad): the PUMA's waist, shoulder and
#: elbow, then 1 rad for any further joint.
_BUMP_RAD = np.concatenate([[0.3, 1.0, 1.5], np.ones(16)])


def _warm_starts(model, start, target, n, lower_bound, n_starts):
    """The first ``n_starts`` warm starts of :func:`solve_min_time`, as (label, guess) pairs.

    In order: the smooth (cubic) straight line in 1.5 × the lower bound (the single start of
    old, so one start reproduces it); each joint on its own bang-bang double-integrator
    profile, its duration in proportion to its own lower bound; a detour of the shoulder and
    elbow through the configuration of least waist inertia they can reach and leave within
    the move's lower bound (long waist moves are faster with the arm folded in); then smooth random
    bumps on the straight line, from fixed seeds, alternating with the straight line at other
    durations. Every guess is clipped to the joint limits.
    """
    lo, hi = (np.asarray(v, float) for v in model.position_limits_rad)
    n_joints = model.n_joints
    s = np.linspace(0.0, 1.0, n + 1)
    blend = 3 * s**2 - 2 * s**3
    travel = target - start
    line = start + blend[:, None] * travel
    accel = max_rest_acceleration(model)
    t_line = 1.5 * lower_bound
    starts = []
    # 0: the straight line, its rate and acceleration exact for the cubic (as it always was).
    qd = ((6 * s - 6 * s**2) / t_line)[:, None] * travel
    qdd = ((6 - 12 * s) / t_line**2)[:, None] * travel
    tau = model.saturate(model.inverse_dynamics(line, qd, qdd))
    starts.append(("line", (np.concatenate([line, qd], 1), tau[:n], t_line)))
    if n_starts > 1:   # 1: per-joint bang-bang, each joint done at its own share of T
        t_bb = 1.3 * lower_bound
        own = 2.0 * np.sqrt(np.abs(travel) / accel)
        share = np.clip(s[:, None] * own.max() / np.maximum(own, 1e-12), 0.0, 1.0)
        profile = np.where(share < 0.5, 2 * share**2, 1 - 2 * (1 - share)**2)
        starts.append(("bang_bang", _path_guess(model, start + profile * travel, t_bb)))
    if n_starts > 2 and 2 <= model.n_joints <= 3:
        # 2: the joints after the first via the reachable pose of least first-joint inertia
        # (the PUMA's shoulder and elbow folding the arm in for its waist)
        grid = 31
        finite_lo, finite_hi = _finite_limits(model)
        via = _configurations(model, tuple(range(1, model.n_joints)), grid, finite_lo + 0.05,
                              finite_hi - 0.05)
        via[:, 0] = 0.0
        # double-integrator time of start → via → target per joint (each leg from rest)
        legs = (2 * np.sqrt(np.abs(via[:, 1:] - start[1:]) / accel[1:])
                + 2 * np.sqrt(np.abs(target[1:] - via[:, 1:]) / accel[1:]))
        reachable = np.all(legs <= lower_bound, axis=1)
        inertia = model.mass_matrix(via)[:, 0, 0]
        best = via[np.argmin(np.where(reachable, inertia, np.inf))] if reachable.any() \
            else 0.5 * (start + target)
        first, second = np.clip(2 * s, 0, 1), np.clip(2 * s - 1, 0, 1)
        q = line.copy()
        q[:, 1:] = (start[1:] + (3 * first**2 - 2 * first**3)[:, None] * (best[1:] - start[1:])
                    + (3 * second**2 - 2 * second**3)[:, None] * (target[1:] - best[1:]))
        starts.append(("detour", _path_guess(model, q, t_line)))
    for k in range(3, n_starts):   # 3, …: seeded random bumps; every third one a line
        if k % 3 == 2:
            factor = (2.0, 1.2, 1.8, 1.0)[(k // 3) % 4]
            starts.append((f"line_{factor}", _path_guess(model, line, factor * lower_bound)))
            continue
        rng = np.random.default_rng(k)
        centre = rng.uniform(0.3, 0.7)
        bump = np.exp(-((s - centre) / 0.25) ** 2)
        bump -= bump[0] * (1 - s) + bump[-1] * s          # zero at both ends
        amplitude = rng.uniform(-1.0, 1.0, n_joints) * _BUMP_RAD[:n_joints]
        q = np.clip(line + bump[:, None] * amplitude, lo, hi)
        starts.append((f"random_{k}", _path_guess(model, q, rng.uniform(1.2, 1.8) * lower_bound)))
    return starts


def solve_min_time(model, start_rad, target_rad, *, n_intervals=40, substeps=2,
                   resim_substeps=8, velocity_limits_rad_s=None, task_name="",
                   ipopt_options=None, n_starts=6, guesses=()) -> MinTimeSolution:
    """Minimum-time rest-to-rest move of ``model`` from ``start_rad`` to ``target_rad`` (n,).

    ``velocity_limits_rad_s`` (n,) bounds |q̇| at the nodes; None (the default): the model's
    velocity limits, state constraints as the tables' (:func:`velocity_bounds`; ``np.inf``
    drops them); ``ipopt_options`` update the defaults. A failed solve is a
    result with ``success`` False, not an exception.

    The OCP is not convex: on long coupled moves one warm start can end in a local optimum.
    It is solved from ``n_starts`` (≥ 1) warm starts (:func:`_warm_starts`: the straight line,
    per-joint bang-bang, a detour through low waist inertia, seeded random bumps), all on
    the same NLP, and the successful solution of least T is returned (the first start's if
    none succeeds). Deterministic: the starts and their order are fixed. ``solve_time_s`` is
    the wall clock of all the IPOPT runs; ``iterations`` and ``solver_status`` are the
    returned start's.

    ``guesses``: further warm starts, tried before those, each ``(label, states, efforts,
    duration_s)`` of a known move between about these ends (a compiled move, the solution
    from a nearby start): ``states`` (K + 1, 2n) [rad, rad/s] and ``efforts`` (K, n) N·m at
    equal times over ``duration_s``, resampled to the nodes (:func:`_guided_start`). The
    efforts matter: on a long coupled move a guess of the optimum's positions and
    velocities alone (efforts by inverse dynamics) ends in the straight line's basin.
    """
    import casadi as ca

    start = np.asarray(start_rad, dtype=float)
    target = np.asarray(target_rad, dtype=float)
    joints = model.n_joints
    for name, value in (("start_rad", start), ("target_rad", target)):
        if value.shape != (joints,):
            raise DimensionError(f"{name}: expected shape ({joints},) instead of {value.shape}")
    if int(n_starts) < 1:
        raise ConfigError(f"n_starts: expected at least 1 instead of {n_starts}")
    n = int(n_intervals)
    limits = model.effort_limits
    lo, hi = (np.asarray(v, float) for v in model.position_limits_rad)
    x0 = np.concatenate([start, np.zeros(joints)])
    xf = np.concatenate([target, np.zeros(joints)])
    velocity_limits = velocity_bounds(model, velocity_limits_rad_s)
    lower_bound = min_time_lower_bound(model, start, target,
                                       velocity_limits_rad_s=velocity_limits)

    f = casadi_dynamics(model)
    x, u, h = ca.SX.sym("x", 2 * joints), ca.SX.sym("u", joints), ca.SX.sym("h")
    interval = ca.Function("interval", [x, u, h], [_rk4(f, x, u, h, substeps)])

    opti = ca.Opti()
    X = opti.variable(2 * joints, n + 1)
    U = opti.variable(joints, n)
    T = opti.variable()
    opti.minimize(T)
    opti.subject_to(X[:, 1:] == interval.map(n)(X[:, :n], U, T / n))
    opti.subject_to(X[:, 0] == x0)
    opti.subject_to(X[:, n] == xf)
    opti.subject_to(opti.bounded(-np.tile(limits[:, None], n), U, np.tile(limits[:, None], n)))
    _bound_states(opti, X, lo, hi, velocity_limits, n)
    opti.subject_to(T >= 0.5 * lower_bound)
    opti.solver("ipopt", _NLP_OPTIONS,
                {**_IPOPT, **(ipopt_options or {})})

    # Every start reuses the one NLP (CasADi builds IPOPT's problem once: most of a single
    # solve's wall time), so an extra start costs only its IPOPT iterations.
    zero_duals = np.zeros(opti.ng)
    outcomes, solve_time = [], 0.0
    starts = [(guess[0], _guided_start(*guess[1:], start, target, n)) for guess in guesses]
    for label, (states0, efforts0, t0) in starts + _warm_starts(model, start, target, n,
                                                                lower_bound, int(n_starts)):
        opti.set_initial(X, states0.T)
        opti.set_initial(U, efforts0.T)
        opti.set_initial(T, t0)
        opti.set_initial(opti.lam_g, zero_duals)   # no start inherits the last one's duals
        started = time.perf_counter()
        try:
            solution = opti.solve()
            values, stats = solution.value, solution.stats()
        except RuntimeError:  # IPOPT did not converge: keep the last iterate as a failure
            values, stats = opti.debug.value, opti.stats()
        solve_time += time.perf_counter() - started
        status = str(stats.get("return_status", "unknown"))
        success = bool(stats.get("success", False)) or status == "Solved_To_Acceptable_Level"
        outcomes.append((label, success, status, int(stats.get("iter_count", -1)),
                         float(values(T)), np.asarray(values(X), dtype=float),
                         np.asarray(values(U), dtype=float)))
        _log.debug("%s: start %s: T = %.6f s (%s)", task_name or "move", label,
                   outcomes[-1][4], status)
    succeeded = [o for o in outcomes if o[1]]
    label, success, status, iterations, final_time, states, efforts = \
        min(succeeded, key=lambda o: o[4]) if succeeded else outcomes[0]
    # starts that found the same optimum (to 1e-6 relative): a confidence measure
    agreed = sum(abs(o[4] - final_time) <= 1e-6 * final_time for o in succeeded)

    states = states.T.reshape(n + 1, 2 * joints)
    efforts = efforts.T.reshape(n, joints)
    resim = resimulate(model, x0, efforts, final_time / n, resim_substeps)
    _log.info("%s: T* = %.4f s from start %s (%s, %d iterations; %d of %d starts agree, "
              "%.2f s), re-simulation error %.2e", task_name or "move", final_time, label,
              status, iterations, agreed, len(outcomes), solve_time,
              np.abs(resim[-1] - xf).max())
    return MinTimeSolution(
        task_name=task_name, final_time_s=final_time,
        time_s=readonly(np.linspace(0.0, final_time, n + 1), np.float64),
        states=readonly(states, np.float64), efforts=readonly(efforts, np.float64),
        resim_states=readonly(resim, np.float64),
        resim_final_error=float(np.abs(resim[-1] - xf).max()),
        resim_max_deviation=float(np.abs(resim - states).max()),
        lower_bound_s=lower_bound, success=success, solver_status=status,
        iterations=iterations, solve_time_s=solve_time,
        n_intervals=n, substeps=int(substeps), resim_substeps=int(resim_substeps),
        effort_limits_nm=readonly(limits, np.float64),
        n_starts=len(outcomes), n_agreed=agreed)


def resimulate(model, initial_state, efforts, interval_s, substeps) -> np.ndarray:
    """(N + 1, 2n) states under piecewise-constant ``efforts`` (N, n), Pinocchio's ABA, RK4.

    Each effort is held for ``interval_s`` (s), integrated in ``substeps`` equal RK4 steps, and
    saturated at the model's limits first (the OCP's solution is within them to IPOPT's
    tolerance).
    """
    reference = model.with_params(evaluation="pinocchio")
    efforts = reference.saturate(np.asarray(efforts, dtype=float))
    states = [np.asarray(initial_state, dtype=float)]
    step = interval_s / substeps
    for effort in efforts:
        state = states[-1]
        for _ in range(substeps):
            state = rk4_step(reference, state, effort, step)
        states.append(state)
    return np.stack(states)


def solve_task(model, task, **options) -> MinTimeSolution:
    """:func:`solve_min_time` for a :class:`cell_tables.arm.tasks.ArmTask`."""
    return solve_min_time(model, task.start_rad, task.target_rad, task_name=task.name,
                          **options)


@dataclasses.dataclass(frozen=True, eq=False)   # holds arrays
class BangBangSeed:
    """A rest-to-rest move held on the controller's Δt grid, pushed towards full effort.

    task_name: the task's name ("" if none).
    interval_s: Δt (s), every effort is held this long (the controller period).
    states: (N + 1, 2n) float64, [q (rad), q̇ (rad/s)] at the steps k·Δt, as the solve found
    them.
    efforts: (N, n) float64, N·m, within the limits.
    final_time_s: N·Δt (s), at least (1 + slack)·T*.
    saturated_share: share of the N·n joint-steps with |τ| ≥ 0.99·τmax.
    success, solver_status: IPOPT's verdict (a failed solve is a result, not an exception).
    """

    task_name: str
    interval_s: float
    states: np.ndarray
    efforts: np.ndarray
    final_time_s: float
    saturated_share: float
    success: bool
    solver_status: str


#: objective of :func:`solve_bang_bang_seed`: what the move on the Δt grid is pushed towards.
GRID_OBJECTIVES = ("bang_bang", "track_optimum")


def solve_bang_bang_seed(model, solution: MinTimeSolution, interval_s: float, *,
                         slack: float = 0.03, substeps: int = 2, objective: str = "bang_bang",
                         velocity_fraction: float = 1.0, ipopt_options=None) -> BangBangSeed:
    """The move of ``solution`` redone with efforts held per ``interval_s`` (the cells' Δt),
    in N = ceil((1 + slack)·T*/Δt) steps.

    ``objective="bang_bang"``: as close to bang-bang as the rest-to-rest ends allow:
    minimises Σ (1 − (τ/τmax)²) over the joint-steps (0 when every joint is at a limit). The
    minimum-time optimum's non-limiting joints use interior torques that no ±τmax input
    holds; a tube around this trajectory is one the cell policy can follow.

    ``objective="track_optimum"``: as close to the minimum-time optimum's own efforts as the
    grid allows: minimises Σ ((τ − τ*(t))/τmax)² with τ*(t) the optimum's effort at the same
    share of the move. It switches where the optimum does (once per switch of τ*, a step at
    an interior torque standing in for a switch between grid times), so it is the move's
    open-loop law on the grid (:mod:`cell_tables.pipeline.moves`); use a small slack.

    Both are subject to the same dynamics, limits and rest ends as :func:`solve_min_time`
    (its velocity limits the model's times ``velocity_fraction``: < 1 keeps a law a margin
    under them, for the plant's finer integration between the grid's nodes), warm started
    from ``solution`` interpolated onto the Δt grid.
    """
    if objective not in GRID_OBJECTIVES:
        raise ConfigError(f"objective: expected one of {list(GRID_OBJECTIVES)} instead of "
                          f"{objective!r}")
    import casadi as ca

    if not (interval_s > 0 and slack >= 0):
        raise ConfigError(f"expected interval_s > 0 and slack ≥ 0 instead of {interval_s}, "
                          f"{slack}")
    n = int(np.ceil((1.0 + slack) * solution.final_time_s / interval_s - 1e-9))
    limits = model.effort_limits
    lo, hi = (np.asarray(v, float) for v in model.position_limits_rad)
    x0 = np.asarray(solution.states[0], float)
    xf = np.asarray(solution.states[-1], float)
    f = casadi_dynamics(model)
    joints = model.n_joints
    x, u = ca.SX.sym("x", 2 * joints), ca.SX.sym("u", joints)
    interval = ca.Function("interval", [x, u], [_rk4(f, x, u, interval_s, substeps)])

    opti = ca.Opti()
    X = opti.variable(2 * joints, n + 1)
    U = opti.variable(joints, n)
    scaled = U / np.tile(limits[:, None], n)
    s_old = np.linspace(0.0, 1.0, solution.n_intervals + 1)
    s_new = np.linspace(0.0, 1.0, n + 1)
    mid = 0.5 * (s_new[1:] + s_new[:-1])
    index = np.minimum((mid * solution.n_intervals).astype(int), solution.n_intervals - 1)
    if objective == "bang_bang":
        opti.minimize(ca.sum1(ca.sum2(1.0 - scaled * scaled)))
    else:
        error = scaled - (solution.efforts[index] / limits).T
        opti.minimize(ca.sum1(ca.sum2(error * error)))
    opti.subject_to(X[:, 1:] == interval.map(n)(X[:, :n], U))
    opti.subject_to(X[:, 0] == x0)
    opti.subject_to(X[:, n] == xf)
    opti.subject_to(opti.bounded(-np.tile(limits[:, None], n), U, np.tile(limits[:, None], n)))
    _bound_states(opti, X, lo, hi, velocity_bounds(model, fraction=velocity_fraction), n)
    # Warm start: the minimum-time solution stretched onto the longer Δt grid, its efforts
    # pushed to the nearer limit for bang-bang (the objective's optimum is at the bounds).
    states = np.stack([np.interp(s_new, s_old, solution.states[:, a])
                       for a in range(2 * joints)], 1)
    states[:, joints:] *= solution.final_time_s / (n * interval_s)
    opti.set_initial(X, states.T)
    opti.set_initial(U, (0.9 * np.sign(solution.efforts[index]) * limits).T
                     if objective == "bang_bang" else solution.efforts[index].T)
    opti.solver("ipopt", _NLP_OPTIONS,
                {**_IPOPT, **(ipopt_options or {})})
    try:
        result = opti.solve()
        values, stats = result.value, result.stats()
    except RuntimeError:
        values, stats = opti.debug.value, opti.stats()
    status = str(stats.get("return_status", "unknown"))
    success = bool(stats.get("success", False)) or status == "Solved_To_Acceptable_Level"
    efforts = np.asarray(values(U), dtype=float).T.reshape(n, joints)
    states = np.asarray(values(X), dtype=float).T.reshape(n + 1, 2 * joints)
    share = float(np.mean(np.abs(efforts) >= 0.99 * limits))
    _log.info("%s: %s on the Δt grid in %d × %.3f s (%.3f T*), %.0f %% of joint-steps "
              "saturated (%s)", solution.task_name or "move", objective, n, interval_s,
              n * interval_s / solution.final_time_s, 100 * share, status)
    return BangBangSeed(task_name=solution.task_name, interval_s=float(interval_s),
                        states=readonly(states, np.float64),
                        efforts=readonly(efforts, np.float64), final_time_s=n * interval_s,
                        saturated_share=share, success=success, solver_status=status)
