"""A closed form of a revolute serial arm's dynamics, generated from its Pinocchio model.

Pinocchio is the source of truth; this is its fast path, *generated from* the model, not
written by hand. For a chain of n revolute joints every entry of M(q) and g(q) is a
trigonometric polynomial of degree ≤ 2 in each joint angle: the kinetic energy is quadratic
in the link poses, each of degree 1 in (cos q_j, sin q_j), and the potential energy is linear
in them. M never depends on q₁ (turning the whole arm about the first axis changes no
inertia), and g drops q₁ only where the first axis is parallel to gravity. So the generator

1. finds which joints M and g depend on (a perturbation of each joint at random states),
2. fits the series in cos/sin(k·q), |k_j| ≤ 2, over those joints on an 8-point grid per joint
   (≥ 2·2 + 1 points resolve the series exactly: the coefficients come out to rounding),
3. differentiates the fitted series term by term for ∂M/∂q_j, so that C(q, q̇)q̇ = Ṁq̇ −
   ½ ∂(q̇ᵀMq̇)/∂q follows exactly (Christoffel symbols),
4. writes one Python source text (:attr:`ClosedFormDynamics.source`: straight-line +, −, ×,
   ÷ and cos/sin, only the non-zero terms, M solved by its adjugate for n ≤ 3 and by an
   unrolled LDLᵀ beyond), and
5. checks M, C(q, q̇)q̇ + g and forward dynamics against Pinocchio at random states, raising
   :class:`~cell_tables.errors.ClosedFormError` above 1e-10 relative: a prismatic joint, say,
   is not a trigonometric series, and cannot silently produce a wrong closed form.

That one text is compiled three ways: under numpy for batches, under numba as a parallel
kernel (optional, ~5× faster), and under CasADi as the symbolic dynamics of the minimum-time
optimal-control problem (:mod:`cell_tables.arm.ocp`; the PyPI ``pin`` has no
``pinocchio.casadi``, so this is the OCP's only symbolic form of a URDF's dynamics).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.util
import itertools
import logging
import math
import os
import re
import sys
from pathlib import Path

import numpy as np

from .errors import ClosedFormError, DimensionError, readonly
from .resources import user_cache_dir

_log = logging.getLogger(__name__)

#: Fourier bandwidth of M and g in each joint angle (see the module docstring for why 2).
_BANDWIDTH = 2
#: Grid points per joint of the fit (≥ 2·bandwidth + 1 resolves the series exactly).
_FIT_GRID = 8
#: At most this many joints in the series: the fit has 8ᵈ grid points and (5ᵈ + 1)/2
#: frequencies (d = 4: 4096 × 313), beyond which Pinocchio itself is the better evaluation.
_MAX_SERIES_JOINTS = 4
#: The generated closed form must match Pinocchio to this (relative) at random states.
_GENERATION_TOLERANCE = 1e-10
#: A joint whose perturbation changes M (g) by less than this times its largest entry is one
#: they do not depend on (the dependence, where there is one, is of order 1).
_DEPENDENCE_RELATIVE = 1e-10
#: Coefficients below this times the largest of M (of g) are exact zeros, dropped.
_PRUNE_RELATIVE = 1e-12
#: States per numpy chunk: keeps the ~100 temporaries of a chunk in cache.
_CHUNK = 8192
#: Below this many states a serial numba kernel is used: starting the threads of a parallel
#: one costs more than a few states' work (the rollout servo's batches are ~10 states).
_PARALLEL_MIN_STATES = 512
#: Where generated numba modules and numba's machine code for them are kept across processes
#: (a plant's one-period RK4 takes ~8 s to compile on the PUMA); "off" keeps nothing on disk.
KERNEL_CACHE_ENV = "CELL_MAPPING_KERNEL_CACHE"


def _pair(a, b, n):
    """The name suffix of entry (a, b) of an n × n matrix: "01", or "0_1" beyond 10 joints."""
    return f"{a}{b}" if n <= 10 else f"{a}_{b}"


@functools.lru_cache(maxsize=None)
def _upper_entries(n):
    """The entries (a, b), a ≤ b, of a symmetric n × n matrix, row by row."""
    return tuple((a, b) for a in range(n) for b in range(a, n))


@functools.lru_cache(maxsize=None)     # on every evaluation's path: built once per n
def _functions(n):
    """The generated functions of an n-joint closed form: name → (arguments, outputs)."""
    q = ", ".join(f"q{i}" for i in range(n))
    qd = ", ".join(f"qd{i}" for i in range(n))
    tau = ", ".join(f"tau{i}" for i in range(n))
    return {
        "mass": (q, tuple(f"m{_pair(a, b, n)}" for a, b in _upper_entries(n))),
        "gravity": (q, tuple(f"g{i}" for i in range(n))),
        "bias": (f"{q}, {qd}", tuple(f"b{i}" for i in range(n))),
        "forward": (f"{q}, {qd}, {tau}", tuple(f"x{i}" for i in range(n))),
    }


@functools.lru_cache(maxsize=None)
def _symmetric_index(n):
    """(n, n) int: the position of entry (a, b) of M among :func:`_upper_entries`."""
    upper = _upper_entries(n)
    return np.array([[upper.index((min(a, b), max(a, b))) for b in range(n)]
                     for a in range(n)])


def _relative_error(value, reference):
    """max over states of ‖value − reference‖∞ / max(‖reference‖∞, 1) (both (N, …))."""
    n = value.shape[0]
    diff = np.abs(value - reference).reshape(n, -1).max(axis=1)
    scale = np.maximum(np.abs(reference).reshape(n, -1).max(axis=1), 1.0)
    return float(np.max(diff / scale))


def _pinocchio_mass(pin, model, data, q):
    """M(q) (n, n), both triangles (CRBA fills the upper one)."""
    upper = pin.crba(model, data, q)
    return np.triu(upper) + np.triu(upper, 1).T


def dependent_joints(model, n_states=4, seed=0) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(joints M depends on, joints g depends on), each ascending (0-based indices).

    Each joint is turned by a random angle at ``n_states`` random configurations; a joint that
    changes M (g) by more than 1e-10 of its largest entry is one it depends on.
    """
    import pinocchio as pin

    rng = np.random.default_rng(seed)
    data = model.createData()
    n = model.nv
    mass_deps, gravity_deps = set(), set()
    for q in rng.uniform(-np.pi, np.pi, (n_states, n)):
        mass = _pinocchio_mass(pin, model, data, q)
        gravity = pin.computeGeneralizedGravity(model, data, q).copy()
        mass_scale = np.abs(mass).max()
        gravity_scale = np.abs(gravity).max()
        for j in range(n):
            turned = q.copy()
            turned[j] += rng.uniform(0.5, 2.5)
            if (np.abs(_pinocchio_mass(pin, model, data, turned) - mass).max()
                    > _DEPENDENCE_RELATIVE * mass_scale):
                mass_deps.add(j)
            if (np.abs(pin.computeGeneralizedGravity(model, data, turned) - gravity).max()
                    > _DEPENDENCE_RELATIVE * max(gravity_scale, 1e-300)):
                gravity_deps.add(j)
    return tuple(sorted(mass_deps)), tuple(sorted(gravity_deps))


# --------------------------------------------------------------------------- code generation
def _harmonic(joint, k):
    """(cos, sin) source of k·q_joint for k ≠ 0, from the harmonic names ch/sh."""
    cos_name, sin_name = f"ch{joint}_{abs(k)}", f"sh{joint}_{abs(k)}"
    return cos_name, (sin_name if k > 0 else f"-{sin_name}")


def _term_name(kind, frequency):
    return f"{kind}f_" + "_".join(f"{'m' if k < 0 else ''}{abs(k)}" for k in frequency)


def _trig_definitions(series_joints, frequencies):
    """(name, expression) of cos/sin of every θ_f = Σ k_j q_j from cos/sin of each q_j.

    Harmonics by the angle-addition recurrence; a frequency of several joints by adding one
    joint's harmonic at a time to its prefix (itself defined, so prefixes are shared).
    """
    defs = []
    for joint in series_joints:
        defs += [(f"c{joint}", f"cos(q{joint})"), (f"s{joint}", f"sin(q{joint})")]
    for joint in series_joints:
        defs += [(f"ch{joint}_1", f"c{joint}"), (f"sh{joint}_1", f"s{joint}")]
    for joint in series_joints:
        for k in range(2, _BANDWIDTH + 1):
            c, s = f"c{joint}", f"s{joint}"
            prev_c, prev_s = f"ch{joint}_{k - 1}", f"sh{joint}_{k - 1}"
            defs.append((f"ch{joint}_{k}", f"{c} * {prev_c} - {s} * {prev_s}"))
            defs.append((f"sh{joint}_{k}", f"{s} * {prev_c} + {c} * {prev_s}"))
    defined = {name for name, _ in defs}
    for frequency in frequencies.tolist():
        components = [(i, k) for i, k in enumerate(frequency) if k]
        if not components:
            continue
        i, k = components[0]
        cos_expr, sin_expr = _harmonic(series_joints[i], k)
        prefix = [0] * len(frequency)
        prefix[i] = k
        for i, k in components[1:]:
            a_c, a_s = cos_expr, sin_expr
            b_c, b_s = f"ch{series_joints[i]}_{abs(k)}", f"sh{series_joints[i]}_{abs(k)}"
            sign_c, sign_s = ("+", "-") if k < 0 else ("-", "+")
            cos_expr = f"{a_c} * {b_c} {sign_c} {a_s} * {b_s}"
            sin_expr = f"{a_s} * {b_c} {sign_s} {a_c} * {b_s}"
            prefix[i] = k
            if prefix != frequency:      # a shared prefix of a longer frequency: name it
                name_c, name_s = _term_name("c", prefix), _term_name("s", prefix)
                if name_c not in defined:
                    defs += [(name_c, cos_expr), (name_s, sin_expr)]
                    defined |= {name_c, name_s}
                cos_expr, sin_expr = name_c, name_s
        name_c, name_s = _term_name("c", frequency), _term_name("s", frequency)
        if name_c not in defined:
            defs += [(name_c, cos_expr), (name_s, sin_expr)]
            defined |= {name_c, name_s}
    return defs


def _series(cos_row, sin_row, frequencies):
    """Source text of Σ a·cos θ_f + b·sin θ_f for one output row ("0.0" if all are 0)."""
    terms = []
    for a, b, frequency in zip(cos_row.tolist(), sin_row.tolist(), frequencies.tolist()):
        if not any(frequency):
            if a:
                terms.append(repr(a))
            continue
        if a:
            terms.append(f"{a!r} * {_term_name('c', frequency)}")
        if b:
            terms.append(f"{b!r} * {_term_name('s', frequency)}")
    return " + ".join(terms) if terms else "0.0"


def _bias_statements(n, mass_joints):
    """C(q, q̇)q̇ + g = Ṁq̇ − ½ ∂(q̇ᵀMq̇)/∂q + g, with Ṁ = Σ_j ∂M/∂q_j·q̇_j over the joints M
    depends on (the rows d{j}_ab), as (name, expression)."""
    entries = _upper_entries(n)
    statements = []
    if mass_joints:
        for a, b in entries:
            p = _pair(a, b, n)
            statements.append((f"md{p}", " + ".join(f"d{j}_{p} * qd{j}" for j in mass_joints)))
        for j in mass_joints:
            diagonal = " + ".join(f"d{j}_{_pair(a, a, n)} * qd{a} * qd{a}" for a in range(n))
            off = " + ".join(f"d{j}_{_pair(a, b, n)} * qd{a} * qd{b}"
                             for a, b in entries if a < b)
            statements.append((f"quad{j}", f"({diagonal} + 2.0 * ({off}))" if off
                               else f"({diagonal})"))
    for a in range(n):
        terms = ([f"md{_pair(min(a, b), max(a, b), n)} * qd{b}" for b in range(n)]
                 if mass_joints else [])
        expression = " + ".join(terms)
        if a in mass_joints:
            expression += f" - 0.5 * quad{a}"
        expression = f"{expression} + g{a}" if expression else f"g{a}"
        statements.append((f"b{a}", expression))
    return statements


def _solve_statements(n):
    """x = M⁻¹(τ − b) as (name, expression): the adjugate of the symmetric positive definite M
    for n ≤ 3, an unrolled LDLᵀ (no square roots, so CasADi and numba take it too) beyond."""
    def m(a, b):
        return f"m{_pair(min(a, b), max(a, b), n)}"

    statements = [(f"r{a}", f"tau{a} - b{a}") for a in range(n)]
    if n == 1:
        return statements + [("x0", "r0 / m00")]
    if n == 2:
        return statements + [("inv_det", "1.0 / (m00 * m11 - m01 * m01)"),
                             ("x0", "(m11 * r0 - m01 * r1) * inv_det"),
                             ("x1", "(m00 * r1 - m01 * r0) * inv_det")]
    if n == 3:
        return statements + [
            ("a00", "m11 * m22 - m12 * m12"), ("a01", "m02 * m12 - m01 * m22"),
            ("a02", "m01 * m12 - m02 * m11"), ("a11", "m00 * m22 - m02 * m02"),
            ("a12", "m01 * m02 - m00 * m12"), ("a22", "m00 * m11 - m01 * m01"),
            ("inv_det", "1.0 / (m00 * a00 + m01 * a01 + m02 * a02)"),
            ("x0", "(a00 * r0 + a01 * r1 + a02 * r2) * inv_det"),
            ("x1", "(a01 * r0 + a11 * r1 + a12 * r2) * inv_det"),
            ("x2", "(a02 * r0 + a12 * r1 + a22 * r2) * inv_det")]
    for j in range(n):               # M = L D Lᵀ, L unit lower triangular
        sum_d = "".join(f" - l{j}_{k} * l{j}_{k} * dd{k}" for k in range(j))
        statements.append((f"dd{j}", f"{m(j, j)}{sum_d}"))
        for i in range(j + 1, n):
            sum_l = "".join(f" - l{i}_{k} * l{j}_{k} * dd{k}" for k in range(j))
            statements.append((f"l{i}_{j}", f"({m(i, j)}{sum_l}) / dd{j}"))
    for i in range(n):
        statements.append((f"y{i}", f"r{i}" + "".join(f" - l{i}_{k} * y{k}" for k in range(i))))
    for i in reversed(range(n)):
        statements.append((f"x{i}", f"y{i} / dd{i}"
                           + "".join(f" - l{k}_{i} * x{k}" for k in range(i + 1, n))))
    return statements


def _generate_source(n, series_joints, mass_joints, frequencies, cos_coef, sin_coef):
    """Python source of ``mass``, ``gravity``, ``bias`` and ``forward`` (scalar or array args).

    Only +, −, ×, ÷ and the names ``cos``, ``sin`` occur, so the one text runs under numpy
    (arrays), numba (scalars) and CasADi (symbols), each binding ``cos``/``sin`` its own way.
    """
    suffixes = [_pair(a, b, n) for a, b in _upper_entries(n)]
    rows = ([f"m{s}" for s in suffixes]
            + [f"d{j}_{s}" for j in mass_joints for s in suffixes]
            + [f"g{a}" for a in range(n)])
    definitions = _trig_definitions(series_joints, frequencies)
    definitions += [(name, _series(cos_coef[r], sin_coef[r], frequencies))
                    for r, name in enumerate(rows)]
    definitions += _bias_statements(n, mass_joints) + _solve_statements(n)
    chunks = ["# Generated from a Pinocchio model by cell_tables.closed_form: do not edit.\n"]
    for function, (arguments, outputs) in _functions(n).items():
        # Keep only the definitions the outputs depend on, in order.
        needed, kept = set(outputs), []
        for name, expression in reversed(definitions):
            if name in needed:
                kept.append((name, expression))
                needed.update(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", expression))
        body = "".join(f"    {name} = {expression}\n" for name, expression in reversed(kept))
        chunks.append(f"def {function}({arguments}):\n{body}"
                      f"    return ({', '.join(outputs)},)\n")
    return "\n\n".join(chunks)


def _compile_source(source, n, cos, sin):
    namespace = {"cos": cos, "sin": sin}
    exec(compile(source, "<generated closed form>", "exec"), namespace)  # noqa: S102
    return {name: namespace[name] for name in _functions(n)}


#: (closed-form source, function, parallel) → numba kernel: models with the same parameters
#: share one JIT compile (about 1 s each; later processes load it from the kernel cache)
#: within a process. Unlocked: two threads may both compile a kernel once, and either result
#: is the same function.
_NUMBA_KERNELS = {}


def _numba_kernel(source, n, function, parallel=True):
    """A numba kernel ``kernel(inputs (N, k), out (N, n_out))`` of the closed form
    ``source``'s ``function``, over all cores (prange) if ``parallel``; kept on disk
    (:func:`load_generated`)."""
    arguments, outputs = _functions(n)[function]
    call = ", ".join(f"inputs[i, {j}]" for j in range(len(arguments.split(","))))
    stores = "".join(f"        out[i, {j}] = result[{j}]\n" for j in range(len(outputs)))

    body = (f"{source}\n\nscalar = numba.njit(cache=_CACHE)({function})\n\n\n"
            f"@numba.njit(parallel={bool(parallel)}, cache=_CACHE)\n"
            f"def kernel(inputs, out):\n    for i in prange(inputs.shape[0]):\n"
            f"        result = scalar({call})\n{stores}")
    return load_generated(f"{function}_{n}{'_parallel' if parallel else ''}",
                          "# Generated by cell_tables.closed_form: a batch kernel of a closed "
                          "form.\nimport numba\nfrom math import cos, sin\nfrom numba import "
                          "prange\n", body)["kernel"]


def kernel_cache_dir() -> Path | None:
    """The folder of cached generated kernels: ``$CELL_MAPPING_KERNEL_CACHE``, else
    ``$XDG_CACHE_HOME/cell_mapping_control/kernels`` (``~/.cache`` without it); None if it is
    "off" or cannot be created (the kernels are then compiled in every process)."""
    setting = os.environ.get(KERNEL_CACHE_ENV, "")
    if setting.lower() == "off":
        return None
    folder = Path(setting) if setting else user_cache_dir("kernels")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _log.info("no kernel cache (%s): compiling in this process", exc)
        return None
    return folder if os.access(folder, os.W_OK) else None


def load_generated(stem: str, header: str, body: str) -> dict:
    """The namespace of a generated numba module: ``header`` (a comment, the imports), then
    ``_CACHE = True`` or ``False``, then ``body``, whose ``numba.njit`` calls pass
    ``cache=_CACHE``. With a kernel cache folder (:func:`kernel_cache_dir`) the module is a
    file there named ``stem`` and its text's hash, so numba can locate it and key its machine
    code by it (an ``exec``'d text it can do neither); without one, the text is ``exec``'d
    with the cache off. Every name that decides the compiled code must be in the text."""
    def text_of(cache):
        return f"{header}\n_CACHE = {cache}\n\n{body}"

    folder = kernel_cache_dir()
    text = text_of(True)
    name = f"{stem}_{hashlib.sha256(text.encode()).hexdigest()[:24]}"
    path = None if folder is None else folder / f"{name}.py"
    if path is not None and not path.is_file():
        partial = folder / f"{name}.{os.getpid()}.tmp"
        try:
            partial.write_text(text)
            os.replace(partial, path)   # atomic: a concurrent process sees all of it or none
        except OSError as exc:          # a full disk, say: a cache is never a reason to fail
            _log.info("kernel cache not written (%s): compiling in this process", exc)
            partial.unlink(missing_ok=True)
            path = None
    if path is None:
        namespace = {}
        exec(compile(text_of(False), f"<generated {stem}>", "exec"), namespace)  # noqa: S102
        return namespace
    module_name = f"cell_mapping_kernel_{name}"
    if module_name not in sys.modules:
        spec = importlib.util.spec_from_file_location(module_name, path)
        module = importlib.util.module_from_spec(spec)
        # Registered before it runs: numba's cached code re-imports its module by name.
        sys.modules[module_name] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[module_name]
            raise
    return vars(sys.modules[module_name])


#: The one-period RK4 after the generated ``derivative`` (module text of :func:`_period_kernel`):
#: ``integrate`` allocates its stages, ``rk4_in_place`` (x (2n,) advanced in place) takes them
#: (``stages`` (5, 2n)), for callers that integrate many states in one call.
_PERIOD_INTEGRATE = """
@numba.njit(cache=_CACHE)
def rk4_in_place(x, tau, friction, n_steps, h, stages):
    size = x.shape[0]
    k1, k2, k3, k4, stage = stages[0], stages[1], stages[2], stages[3], stages[4]
    for _ in range(n_steps):
        derivative(x, tau, friction, k1)
        for i in range(size):
            stage[i] = x[i] + 0.5 * h * k1[i]
        derivative(stage, tau, friction, k2)
        for i in range(size):
            stage[i] = x[i] + 0.5 * h * k2[i]
        derivative(stage, tau, friction, k3)
        for i in range(size):
            stage[i] = x[i] + h * k3[i]
        derivative(stage, tau, friction, k4)
        for i in range(size):
            x[i] = x[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@numba.njit(cache=_CACHE)
def integrate(x0, tau, friction, n_steps, h, out):
    out[:] = x0
    rk4_in_place(out, tau, friction, n_steps, h, np.empty((5, x0.shape[0])))
"""

_PERIOD_HEADER = ("# Generated by cell_tables.closed_form: one period's RK4 of a closed form.\n"
                  "import numba\nimport numpy as np\nfrom math import cos, sin\n")


def _period_body(source, n):
    """The module text of the numba function ``integrate(x0 (2n,), tau (n,), friction (3, n),
    n_steps, h, out (2n,))``: classic RK4, ``n_steps`` steps of ``h`` s, of
    q̈ = forward(q, q̇, τ − τ_f(q̇)) with τ_f = b q̇ + Tc⁺ [q̇ > 0] − Tc⁻ [q̇ < 0] (``friction``
    rows b, Tc⁺, Tc⁻), in the order of operations of :func:`cell_tables.model_base.rk4_step`
    (one simulated period in one call), and of ``rk4_in_place`` (:data:`_PERIOD_INTEGRATE`).
    ``source`` is the closed form's."""
    nets = "".join(f"    net{i} = tau[{i}] - (friction[0, {i}] * x[{n + i}]"
                   f" + (friction[1, {i}] if x[{n + i}] > 0.0 else 0.0)"
                   f" - (friction[2, {i}] if x[{n + i}] < 0.0 else 0.0))\n" for i in range(n))
    arguments = ", ".join([f"x[{i}]" for i in range(2 * n)] + [f"net{i}" for i in range(n)])
    stores = "".join(f"    k[{i}] = x[{n + i}]\n    k[{n + i}] = a[{i}]\n" for i in range(n))

    return (f"{source}\n\nforward_jit = numba.njit(cache=_CACHE)(forward)\n\n\n"
            f"@numba.njit(cache=_CACHE)\ndef derivative(x, tau, friction, k):\n{nets}"
            f"    a = forward_jit({arguments})\n{stores}\n{_PERIOD_INTEGRATE}")


def _period_kernel(source, n):
    """``integrate`` of :func:`_period_body`; the module is kept on disk
    (:func:`load_generated`)."""
    return load_generated(f"period_rk4_{n}", _PERIOD_HEADER, _period_body(source, n))["integrate"]


@dataclasses.dataclass(frozen=True, eq=False)   # arrays: compare .source instead
class ClosedFormDynamics:
    """M(q), C(q, q̇)q̇ and g(q) of an n-joint revolute arm as generated trigonometric series.

    Each output ``r`` (rows: the n(n+1)/2 entries M_ab, a ≤ b, row by row; then the same of
    ∂M/∂q_j for each j of ``mass_joints``; then g₀ … g_{n−1}) is ``Σ_f cos_coef[r, f]·cos θ_f
    + sin_coef[r, f]·sin θ_f`` with ``θ_f = Σ_i frequencies[f, i]·q_{series_joints[i]}``.

    n_joints: n.
    series_joints: the joints (0-based, ascending) M or g depends on; the others drop out.
    mass_joints: the joints M depends on (a subset of ``series_joints``).
    frequencies: (n_freq, len(series_joints)) int64, the multi-indices that occur (the first
    non-zero entry positive).
    cos_coef, sin_coef: (n_rows, n_freq) float64, kg·m² for M rows, kg·m²/rad for ∂M, N·m
    for g.
    source: the generated Python source of the scalar/array functions ``mass``, ``gravity``,
    ``bias``, ``forward`` (coefficients printed exactly, by ``repr``).
    fit_residual: largest residual of the fit (same units), ~1e-14 when the structure is exact.
    generation_errors: largest relative errors against Pinocchio at the check states, as
    ``(("mass_matrix", e), ("bias", e), ("forward", e))``.
    """

    n_joints: int
    series_joints: tuple
    mass_joints: tuple
    frequencies: np.ndarray
    cos_coef: np.ndarray
    sin_coef: np.ndarray
    source: str
    fit_residual: float
    generation_errors: tuple

    @classmethod
    def from_pinocchio(cls, model, seed=0) -> "ClosedFormDynamics":
        """Fit the series to Pinocchio's CRBA and gravity, then check it.

        Raises :class:`ClosedFormError` where the model is not such a series (a prismatic or
        multi-DOF joint), depends on more than 4 joints, or the check fails.
        """
        import pinocchio as pin

        n = model.nv
        if model.nq != n or n == 0:
            raise ClosedFormError(f"closed form: expected one coordinate per joint (nq = nv "
                                  f"> 0) instead of nq={model.nq}, nv={n}")
        mass_joints, gravity_joints = dependent_joints(model, seed=seed)
        series_joints = tuple(sorted(set(mass_joints) | set(gravity_joints)))
        d = len(series_joints)
        if d > _MAX_SERIES_JOINTS:
            raise ClosedFormError(f"closed form: M and g depend on {d} joints "
                                  f"{list(series_joints)}; expected at most "
                                  f"{_MAX_SERIES_JOINTS} (the fit would take {_FIT_GRID}^{d} "
                                  f"Pinocchio evaluations)")
        freqs = [f for f in itertools.product(range(-_BANDWIDTH, _BANDWIDTH + 1), repeat=d)
                 if not any(f) or next(k for k in f if k) > 0]
        grid = 2 * np.pi * np.arange(_FIT_GRID) / _FIT_GRID
        points = np.stack([a.ravel() for a in np.meshgrid(*[grid] * d, indexing="ij")],
                          axis=-1).reshape(-1, d)
        theta = points @ np.array(freqs, float).T if d else np.zeros((1, 1))
        # The zero frequency (first) has no sine column; keep its all-zero sine out.
        design = np.concatenate([np.cos(theta), np.sin(theta[:, 1:])], axis=1)
        entries = _upper_entries(n)
        n_m = len(entries)
        data = model.createData()
        targets = np.empty((points.shape[0], n_m + n))
        q = np.zeros(n)
        for i, point in enumerate(points):
            q[list(series_joints)] = point
            mass = pin.crba(model, data, q)
            targets[i, :n_m] = [mass[a, b] for a, b in entries]
            targets[i, n_m:] = pin.computeGeneralizedGravity(model, data, q)
        coef, *_ = np.linalg.lstsq(design, targets, rcond=None)
        fit_residual = float(np.max(np.abs(design @ coef - targets)))
        n_f = len(freqs)
        a = coef[:n_f].T                                         # (n_m + n, n_f) cosine
        b = np.concatenate([np.zeros((n_m + n, 1)), coef[n_f:].T], axis=1)
        # Zeros are judged against the largest coefficient of M (of g): a row that is
        # identically zero (g₀ where axis 1 is vertical) fits to rounding noise, not to zero.
        largest = np.maximum(np.abs(a), np.abs(b))
        scale = np.where(np.arange(n_m + n) < n_m, largest[:n_m].max(),
                         largest[n_m:].max())[:, None]
        a = np.where(np.abs(a) > _PRUNE_RELATIVE * scale, a, 0.0)
        b = np.where(np.abs(b) > _PRUNE_RELATIVE * scale, b, 0.0)
        a_m, b_m = a[:n_m], b[:n_m]
        cos_rows, sin_rows = [a_m], [b_m]
        for j in mass_joints:
            # d/dq_j (a cos θ + b sin θ) = k_j (b cos θ − a sin θ), term by term.
            k = np.array([f[series_joints.index(j)] for f in freqs], float)[None, :]
            cos_rows.append(k * b_m)
            sin_rows.append(-k * a_m)
        cos_coef = np.concatenate(cos_rows + [a[n_m:]])
        sin_coef = np.concatenate(sin_rows + [b[n_m:]])
        used = np.flatnonzero(np.any(cos_coef != 0, axis=0) | np.any(sin_coef != 0, axis=0))
        frequencies = readonly(np.array(freqs, np.int64).reshape(n_f, d)[used], np.int64)
        cos_coef = readonly(cos_coef[:, used], np.float64)
        sin_coef = readonly(sin_coef[:, used], np.float64)
        generated = cls(n_joints=n, series_joints=series_joints, mass_joints=mass_joints,
                        frequencies=frequencies, cos_coef=cos_coef, sin_coef=sin_coef,
                        source=_generate_source(n, series_joints, mass_joints, frequencies,
                                                cos_coef, sin_coef),
                        fit_residual=fit_residual, generation_errors=())
        errors = generated.compare_with_pinocchio(model, seed=seed)
        object.__setattr__(generated, "generation_errors", errors)
        worst = max(e for _, e in errors)
        if not worst <= _GENERATION_TOLERANCE:
            raise ClosedFormError(f"generated closed form differs from Pinocchio: expected "
                                  f"≤ {_GENERATION_TOLERANCE:g} relative, got {dict(errors)} "
                                  f"(fit residual {fit_residual:.3g}); is every joint "
                                  f"revolute?")
        _log.debug("closed form generated: joints %s, %d frequencies, errors %s",
                   series_joints, used.size, errors)
        return generated

    def compare_with_pinocchio(self, model, n_states=256, seed=0, numba=False) -> tuple:
        """Largest relative errors of M, C·q̇ + g and q̈ against Pinocchio at random states.

        States: q ∈ [−π, π]ⁿ, q̇ ∈ [−4, 4]ⁿ rad/s, τ ∈ [−200, 200]ⁿ N·m, from ``seed``.
        ``numba``: check the numba kernels instead of the numpy functions.
        """
        import pinocchio as pin

        n = self.n_joints
        rng = np.random.default_rng(seed)
        q = rng.uniform(-np.pi, np.pi, (n_states, n))
        qd = rng.uniform(-4.0, 4.0, (n_states, n))
        tau = rng.uniform(-200.0, 200.0, (n_states, n))
        data = model.createData()
        mass_ref = np.array([_pinocchio_mass(pin, model, data, qi) for qi in q])
        bias_ref = np.array([pin.rnea(model, data, qi, qdi, np.zeros(n))
                             for qi, qdi in zip(q, qd)])
        accel_ref = np.array([pin.aba(model, data, qi, qdi, ti)
                              for qi, qdi, ti in zip(q, qd, tau)])
        return (("mass_matrix", _relative_error(self.mass_matrix(q, numba=numba), mass_ref)),
                ("bias", _relative_error(self.bias_effort(q, qd, numba=numba), bias_ref)),
                ("forward", _relative_error(self.forward(q, qd, tau, numba=numba), accel_ref)))

    # ------------------------------------------------------------------ compiled forms
    def _compiled(self, key):
        cache = self.__dict__.setdefault("_compiled_cache", {})
        functions = _functions(self.n_joints)
        if key not in cache:
            if key == "numpy":
                cache[key] = _compile_source(self.source, self.n_joints, np.cos, np.sin)
            elif key == "math":
                cache[key] = _compile_source(self.source, self.n_joints, math.cos, math.sin)
            elif isinstance(key, tuple) and key[0] in functions:
                # (function, parallel): compiled on first use (~1 s)
                shared = (self.source, *key)
                if shared not in _NUMBA_KERNELS:
                    _NUMBA_KERNELS[shared] = _numba_kernel(self.source, self.n_joints, *key)
                cache[key] = _NUMBA_KERNELS[shared]
            elif key == "casadi":
                import casadi
                cache[key] = _compile_source(self.source, self.n_joints, casadi.cos,
                                             casadi.sin)
            else:
                raise ValueError(f"compiled form: expected numpy, math, casadi or one of "
                                 f"{sorted(functions)}, got {key!r}")
        return cache[key]

    def __getstate__(self):
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def __setstate__(self, state):
        for name, value in state.items():
            object.__setattr__(self, name, value)

    def _batched(self, function, numba, *arrays):
        n = self.n_joints
        arrays = [np.asarray(a, dtype=float) for a in arrays]
        for name, a in zip(("q", "qd", "tau"), arrays):
            if a.shape[-1:] != (n,):
                raise DimensionError(f"{name}: expected last axis {n} instead of shape "
                                     f"{a.shape}")
        n_out = len(_functions(n)[function][1])
        shape = arrays[0].shape
        if any(a.shape != shape for a in arrays):
            shape = np.broadcast_shapes(*(a.shape for a in arrays))
        count = math.prod(shape[:-1])
        if not numba and count <= _CHUNK:
            # A few states (a controller's, a plant's step, a move's shooting): the generated
            # functions on the columns as they are, the ufuncs broadcasting them; no copies.
            if count == 1 and len(shape) == 1:
                # One state: the scalar form on floats (math's cos and sin), ~10× faster.
                values = self._compiled("math")[function](
                    *(x for a in arrays for x in a.tolist()))
                return np.array(values)
            values = self._compiled("numpy")[function](
                *(a[..., j] for a in arrays for j in range(n)))
            out = np.empty(shape[:-1] + (n_out,))
            for j, value in enumerate(values):
                out[..., j] = value
            return out
        rows = [(a if a.shape == shape else np.broadcast_to(a, shape)).reshape(-1, n)
                for a in arrays]
        out = np.empty((count, n_out))
        if numba:
            self._compiled((function, count >= _PARALLEL_MIN_STATES))(np.concatenate(rows, 1),
                                                                      out)
        else:
            scalar = self._compiled("numpy")[function]
            for start in range(0, count, _CHUNK):
                columns = [column for r in rows
                           for column in np.ascontiguousarray(r[start:start + _CHUNK].T)]
                for j, value in enumerate(scalar(*columns)):
                    out[start:start + _CHUNK, j] = value
        return out.reshape(shape[:-1] + (n_out,))

    def period_kernel(self):
        """The numba one-period RK4 of these dynamics with friction (:func:`_period_kernel`),
        compiled once per source (~8 s on the PUMA), then loaded from the kernel cache
        (:func:`kernel_cache_dir`) in every later process."""
        shared = (self.source, "period")
        if shared not in _NUMBA_KERNELS:
            _NUMBA_KERNELS[shared] = _period_kernel(self.source, self.n_joints)
        return _NUMBA_KERNELS[shared]

    def period_kernel_with(self, stem: str, functions: str, name: str):
        """The numba function ``name`` of ``functions`` (module text whose ``numba.njit``
        calls pass ``cache=_CACHE``), compiled after this closed form's one-period RK4, so
        that it can call ``rk4_in_place`` and ``integrate`` (:func:`_period_body`): a loop over
        many states in one compiled call (the compile's cell-exit mapping). Once per source
        and ``stem``, then from the kernel cache."""
        shared = (self.source, stem, functions, name)
        if shared not in _NUMBA_KERNELS:
            _NUMBA_KERNELS[shared] = load_generated(
                f"{stem}_{self.n_joints}", _PERIOD_HEADER,
                f"{_period_body(self.source, self.n_joints)}\n\n{functions}")[name]
        return _NUMBA_KERNELS[shared]

    def mass_matrix(self, q, numba=False) -> np.ndarray:
        """M(q) (..., n, n) kg·m² (armature included) for ``q`` (..., n) rad."""
        return self._batched("mass", numba, q)[..., _symmetric_index(self.n_joints)]

    def gravity_effort(self, q, numba=False) -> np.ndarray:
        """g(q) (..., n) N·m: the effort that holds ``q`` at rest."""
        return self._batched("gravity", numba, q)

    def bias_effort(self, q, qd, numba=False) -> np.ndarray:
        """C(q, q̇)q̇ + g(q) (..., n) N·m."""
        return self._batched("bias", numba, q, qd)

    def forward(self, q, qd, tau, numba=False) -> np.ndarray:
        """q̈ = M⁻¹(τ − C q̇ − g) (..., n) rad/s² for the net joint effort ``tau`` (N·m).

        ``numba``: run the numba kernel (all cores) instead of chunked numpy.
        """
        return self._batched("forward", numba, q, qd, tau)

    def casadi_forward(self, q, qd, tau):
        """q̈ as a CasADi (n, 1) expression of (n, 1) CasADi ``q``, ``qd``, ``tau``."""
        import casadi
        n = self.n_joints
        forward = self._compiled("casadi")["forward"]
        return casadi.vertcat(*forward(*(v[i] for v in (q, qd, tau) for i in range(n))))
