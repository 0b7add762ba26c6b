"""Fused numba kernels of the move re-planner (no rclpy).

:func:`cell_controller.core.move_replanning.solve_plan` integrates a plan and its
perturbations on the estimated plant a few times a period. Through numpy around the closed
form's numba kernels that is hundreds of batched calls, each tens of µs of dispatch, so a
period's re-plan cost tens of ms to seconds against a 10 ms period. Here the whole
Levenberg–Marquardt solve is one compiled call, which releases the GIL (``nogil``) so that a
worker thread can run it beside the control loop.

The estimated plant is the model plus the estimate, M = M₀ + m (M₁ − M₀), h = h₀ + m (h₁ −
h₀) + the viscous and the two Coulomb terms, with M₁, h₁ the model's with 1 kg more at its
payload point, as :class:`~cell_controller.core.move_replanning.ParametricArm` has it. Both
closed forms are split as the servo's kernels split theirs
(:func:`cell_controller.core.servo_kernels.split_closed_form`), into ``terms`` (M and the
bias) and ``solve``, and written into one generated module with ``replan_body.py``
(:func:`cell_tables.closed_form.load_generated` keeps it and numba's machine code on disk).
The kernels compute what the numpy path does to rounding (≤ 1e-9 on seeded states and
plans, tested), not operation by operation: the blended M and bias go into forward's solve
together.

They exist for a 3-joint :class:`cell_tables.serial_arm.SerialArm` evaluated by its closed
form, with numba installed; :func:`replan_kernels` returns None for any other model and the
re-planner keeps its numpy path.
"""

from __future__ import annotations

import ast
import dataclasses
import logging
import time
from pathlib import Path

import numpy as np

from cell_controller.core.servo_kernels import _split_module

_log = logging.getLogger(__name__)

#: An excursion past a joint's position limit counts this many times an end-position error
#: (rad) in a plan's error: a plan within tolerance keeps the arm within tolerance /
#: LIMIT_WEIGHT of its limits (the numpy path and the kernels' text both read it).
LIMIT_WEIGHT = 10.0

#: The kernels' source, the text after the two split closed forms.
_BODY = Path(__file__).with_name("replan_body.py")

#: (model source, unit source) → :class:`ReplanKernels`, or None where a source does not
#: split (compiled once per process and pair).
_KERNELS = {}


@dataclasses.dataclass(frozen=True)
class ReplanKernels:
    """The compiled kernels of one model and its 1 kg-heavier twin (numba dispatchers).

    ``periods(states (P, 6), efforts (P, 3), n_substeps, h, theta (10-tuple), width, out
    (P, 6))``: each state one period (``n_substeps`` RK4 steps of ``h`` s) on.
    ``solve_plan(state (6,), target (6,), scale (6,), vector (V,), lower (V,), upper (V,),
    signs (3, A), n_arcs (3,) int64, n_fixed, n_free, limits (3,), n_substeps, h, theta,
    width, q_low (3,), q_high (3,), tolerance, iterations, best (V,))`` → the best plan's
    largest |end error|, its vector in ``best`` (the arguments as
    :func:`move_replanning.solve_plan` forms them).
    """

    periods: object
    solve_plan: object

    def compile(self):
        """Compile both now, or load them from the kernel cache (a later call is warm)."""
        if self.solve_plan.signatures:
            return self
        started = time.perf_counter()
        theta = (0.0,) * 10
        self.periods(np.zeros((1, 6)), np.zeros((1, 3)), 1, 0.01, theta, 0.05,
                     np.empty((1, 6)))
        vector = np.array([1.0, 0.0, 0.0, 0.0])
        self.solve_plan(np.zeros(6), np.zeros(6), np.ones(6), vector, np.zeros(4),
                        np.full(4, 2.0), np.ones((3, 2)), np.array([2, 1, 1]), 2, 1,
                        np.ones(3), 1, 0.01, theta, 0.05, np.full(3, -1.0), np.ones(3), 1e-3,
                        1, np.empty(4))
        _log.info("re-planner kernels ready in %.1f s (compiled, or loaded from the kernel "
                  "cache)", time.perf_counter() - started)
        return self


def replan_kernels(model, unit_model):
    """The :class:`ReplanKernels` of ``model`` (M₀, h₀) and ``unit_model`` (the same with
    1 kg more at the payload point), compiled, or None where they have none (see the module
    docstring)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return None
    from cell_tables.serial_arm import SerialArm
    pair = []
    for arm in (model, unit_model):
        if (type(arm) is not SerialArm or arm.n_joints != 3
                or arm.evaluation not in ("closed_form", "closed_form_numba")
                or arm.closed_form is None):
            return None
        pair.append(arm.closed_form.source)
    key = tuple(pair)
    if key not in _KERNELS:
        try:
            text = _module_text(*key)
        except ValueError as exc:
            _log.warning("no fused re-planner kernel (the numpy path is used): %s", exc)
            _KERNELS[key] = None
        else:
            from cell_tables.closed_form import load_generated
            header = ("# Generated by cell_controller.core.replan_kernels: the re-planner's "
                      "kernels of a model and its 1 kg-heavier twin.\nimport math\n"
                      "from math import cos, sin\n\nimport numba\nimport numpy as np\n")
            namespace = load_generated("fused_replan", header, text)
            _KERNELS[key] = ReplanKernels(periods=namespace["periods"],
                                          solve_plan=namespace["solve_plan"]).compile()
    return _KERNELS[key]


def _module_text(model_source, unit_source):
    """The generated module's text after its header: ``terms`` and ``solve`` of the model,
    ``terms_unit`` of its twin (whose ``solve`` must be the model's: the same statements of
    M, the bias and τ), then ``replan_body.py``. ValueError where they do not split so."""
    model_split, unit_split = _split_module(model_source), _split_module(unit_source)
    (model_terms, model_solve), (unit_terms, unit_solve) = model_split.body, unit_split.body
    if ast.dump(model_solve) != ast.dump(unit_solve):
        raise ValueError("the model's and its twin's solve differ")
    unit_terms.name = "terms_unit"
    module = ast.Module(body=[model_terms, model_solve, unit_terms], type_ignores=[])
    return f"LIMIT_WEIGHT = {LIMIT_WEIGHT!r}\n\n{ast.unparse(module)}\n\n\n{_BODY.read_text()}"


__all__ = ["ReplanKernels", "replan_kernels"]
