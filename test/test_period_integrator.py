"""Model.period_integrator: the simulated plant's one call per period.

The oracle is :func:`cell_tables.models.simulate` (RK4 through the model's batched
derivative): the arm's compiled period kernel must give its states to rounding, with payload
and friction, and saturate the effort as it does.
"""

import numpy as np
import pytest

from cell_tables.errors import DimensionError, TimingError
from cell_tables.models import Pendulum, simulate
from conftest import published_friction, puma_model

pytest.importorskip("numba")


@pytest.mark.parametrize("overrides", [{}, {"payload_kg": 2.0, **published_friction()}],
                         ids=["nominal", "payload_and_friction"])
def test_the_arm_period_kernel_gives_the_rk4_states(overrides):
    model = puma_model(**overrides)
    step = model.small_batch_model().period_integrator(0.01, 0.001)
    rng = np.random.default_rng(20261221)
    limits = model.effort_limits
    for _ in range(100):
        state = np.concatenate([rng.uniform(-1.5, 1.5, 3), rng.uniform(-4.0, 4.0, 3)])
        effort = rng.uniform(-1.5, 1.5, 3) * limits          # beyond the limits too
        expected = simulate(model, state, effort, 0.01, 0.001)
        np.testing.assert_allclose(step(state, effort), expected, rtol=1e-12, atol=1e-12)
    # Coulomb friction switches on the sign of q̇: at rest it is zero, as in the oracle.
    rest = np.array([0.3, 0.9, -1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(step(rest, np.zeros(3)),
                               simulate(model, rest, np.zeros(3), 0.01, 0.001), atol=1e-12)


def test_the_default_integrator_is_simulate_and_checks_the_timing():
    model = Pendulum()
    step = model.period_integrator(0.01, 0.001)
    state, effort = np.array([0.4, -1.0]), np.array([20.0])
    np.testing.assert_array_equal(step(state, effort), simulate(model, state, effort, 0.01, 0.001))
    with pytest.raises(TimingError, match="0.003"):
        model.period_integrator(0.01, 0.003)


def test_a_wrong_state_is_refused():
    step = puma_model().small_batch_model().period_integrator(0.01, 0.001)
    with pytest.raises(DimensionError, match=r"expected \(6,\)"):
        step(np.zeros(4), np.zeros(3))


_KERNEL_PROBE = """
import json, sys
import numpy as np
from cell_tables import closed_form
from cell_tables.models import model_from_file
model = model_from_file("pendulum.yaml").small_batch_model()
step = model.period_integrator(0.01, 0.001)
out = step(np.array([0.4, -1.0]), np.array([7.5])).tolist()
mass = model.closed_form.mass_matrix(np.linspace(-3, 3, 1000)[:, None], numba=True)
stats = [k.stats for k in closed_form._NUMBA_KERNELS.values()]
print(json.dumps({"out": out, "mass": float(mass.sum()),
                  "hits": sum(sum(s.cache_hits.values()) for s in stats),
                  "misses": sum(sum(s.cache_misses.values()) for s in stats)}))
"""


@pytest.mark.slow
def test_generated_kernels_are_kept_on_disk_and_reloaded_unchanged(tmp_path):
    """A process compiles the generated kernels once and keeps them in the kernel cache; the
    next one loads numba's machine code from there (cache hits, no compile), and both give
    the results of kernels compiled with no cache at all, to the bit."""
    from conftest import kernel_probe

    def probe(cache):
        return kernel_probe(_KERNEL_PROBE, cache, tmp_path)

    first, second = probe(tmp_path / "kernels"), probe(tmp_path / "kernels")
    alone = probe("off")
    assert first["misses"] >= 2 and first["hits"] == 0          # compiled, then stored
    assert second["hits"] >= 2 and second["misses"] == 0         # loaded, not compiled
    assert alone["hits"] == 0                                    # no cache: plain JIT
    assert first["out"] == second["out"] == alone["out"]
    assert first["mass"] == second["mass"] == alone["mass"]
    stored = sorted(p.name for p in (tmp_path / "kernels").glob("*.py"))
    assert len(stored) == 2 and all(n.startswith(("period_rk4_1_", "mass_1")) for n in stored)


def test_a_kernel_cache_that_cannot_be_written_falls_back_to_compiling(tmp_path, monkeypatch):
    """A full disk (say) under the kernel cache: the kernel is compiled in this process
    instead, and nothing is left behind."""
    from cell_tables import closed_form

    def refuse(self, *args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setenv(closed_form.KERNEL_CACHE_ENV, str(tmp_path))
    monkeypatch.setattr(closed_form.Path, "write_text", refuse)
    namespace = closed_form.load_generated(
        "probe", "import numba\n",
        "@numba.njit(cache=_CACHE)\ndef twice(x):\n    return 2.0 * x\n")
    assert namespace["twice"](1.5) == 3.0
    assert list(tmp_path.iterdir()) == []
