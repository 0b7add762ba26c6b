"""c_benchmark: the C runtime against the Python core, and its flash bytes (issue 18).

``c_benchmark --tables FILE [--tables FILE ...] [--states N] [--work-dir DIR]`` for each
table file: the nanoseconds per decision of the C runtime (``cmc_decide`` in a C loop, the
library built with -O2) and of :meth:`CellController.decide` (a Python loop), over the same
seeded states inside the swath with a target in effect (the hot path: the cell look-up, the
schedule's input or a compiled move's step); then the flash bytes of the generated tables
and of the runtime (.text + .rodata of each object, ``size -A``, built with -Os for a
microcontroller's flash) and whether they fit a 64 KiB and a 2 MiB part.

A measurement, not a test: run it on a quiet machine; docs/benchmarks.md has the numbers.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cell_tables.errors import CellMappingError

_log = logging.getLogger(__name__)

#: Flash sizes of the microcontrollers the issue asks about.
FLASH_BYTES = {"64 KiB": 64 * 1024, "2 MiB": 2 * 1024 * 1024}
#: Sections that end up in flash on a microcontroller (read-only data and code).
_FLASH_SECTIONS = (".text", ".rodata")


@dataclasses.dataclass(frozen=True)
class RuntimeBenchmark:
    """One table file's numbers: ns per decision (medians of repeats), flash bytes."""

    name: str
    n_cells: int
    n_targets: int
    n_moves: int
    c_ns: float
    python_ns: float
    tables_flash_bytes: int
    runtime_flash_bytes: int

    @property
    def flash_bytes(self) -> int:
        return self.tables_flash_bytes + self.runtime_flash_bytes


def flash_bytes(obj: Path) -> int:
    """.text + .rodata bytes (every ``.text*`` / ``.rodata*`` section) of an object file."""
    out = subprocess.run(["size", "-A", str(obj)], capture_output=True, text=True,
                         check=True).stdout
    total = 0
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(_FLASH_SECTIONS) and parts[1].isdigit():
            total += int(parts[1])
    return total


def _states_inside(tables, rng, n):
    """(n, d) states in random cells' interiors (all inside the swath)."""
    grid = tables.grid
    lower, upper = grid.lower_upper(rng.integers(1, grid.n_cells + 1, n))
    return lower + rng.random(lower.shape) * (upper - lower)


def benchmark_tables(tables, name, work_dir: Path, n_states: int, seed: int = 0,
                     repeats: int = 5) -> RuntimeBenchmark:
    from cell_controller.c_runtime import BATCH_FILE, runtime_source_dir
    from cell_controller.c_runtime.binding import CRuntime
    from cell_controller.c_runtime.build import C_FLAGS, compile_shared, compiler, run_compiler
    from cell_controller.core.controller import CellController
    from cell_controller.offline.export_c import export_c

    files = export_c(tables, work_dir, name)
    library = compile_shared([files.tables_c, work_dir / "cmc_runtime.c",
                              runtime_source_dir() / BATCH_FILE],
                             work_dir / f"libcmc_{files.name}.so", include_dirs=[work_dir])
    flash = []
    for source in (files.tables_c, work_dir / "cmc_runtime.c"):
        obj = work_dir / (source.stem + ".o")
        run_compiler([compiler(), *C_FLAGS, "-Os", "-c", source, f"-I{work_dir}", "-o", obj])
        flash.append(flash_bytes(obj))
    runtime = CRuntime(library, files.name)
    rng = np.random.default_rng(seed)
    states = _states_inside(tables, rng, n_states)
    target = tables.target_states[int(rng.integers(tables.n_targets))]

    def c_ns():
        ctrl = runtime.new_controller()
        runtime.set_target(ctrl, target)
        started = time.perf_counter_ns()
        runtime.time_batch(ctrl, states)
        return (time.perf_counter_ns() - started) / n_states

    n_python = min(n_states, 20_000)
    python_states = states[:n_python].tolist()

    def python_ns():
        core = CellController(tables)
        core.set_target(target)
        decide = core.decide
        started = time.perf_counter_ns()
        for state in python_states:
            decide(state)
        return (time.perf_counter_ns() - started) / n_python

    moves = tables.moves.n_moves if tables.moves is not None else 0
    return RuntimeBenchmark(files.name, tables.grid.n_cells, tables.n_targets, moves,
                            float(np.median([c_ns() for _ in range(repeats)])),
                            float(np.median([python_ns() for _ in range(repeats)])),
                            flash[0], flash[1])


def report(results) -> str:
    lines = [f"machine: {platform.processor() or platform.machine()}, {platform.system()} "
             f"{platform.release()}, Python {platform.python_version()}, "
             f"{_compiler_version()}",
             f"{'tables':<12}{'cells':>8}{'targets':>8}{'moves':>6}{'C ns':>9}{'Py ns':>10}"
             f"{'×':>6}{'tables B':>11}{'runtime B':>11}{'fits':>16}"]
    for r in results:
        fits = ", ".join(f"{label}: {'yes' if r.flash_bytes <= size else 'no'}"
                         for label, size in FLASH_BYTES.items())
        lines.append(f"{r.name:<12}{r.n_cells:>8}{r.n_targets:>8}{r.n_moves:>6}"
                     f"{r.c_ns:>9.0f}{r.python_ns:>10.0f}{r.python_ns / r.c_ns:>6.0f}"
                     f"{r.tables_flash_bytes:>11}{r.runtime_flash_bytes:>11}  {fits}")
    return "\n".join(lines)


def _compiler_version() -> str:
    from cell_controller.c_runtime.build import compiler
    out = subprocess.run([compiler(), "--version"], capture_output=True, text=True, check=False)
    return out.stdout.splitlines()[0] if out.returncode == 0 and out.stdout else "gcc ?"


def main(argv=None) -> int:
    from cell_controller.offline.export_c import robot_c_name
    from cell_tables.pipeline.tablefile import open_tables

    parser = argparse.ArgumentParser(prog="c_benchmark", description=__doc__.split("\n\n")[0])
    parser.add_argument("--tables", action="append", required=True,
                        help="a table file (sparse format); repeat for several robots")
    parser.add_argument("--name", action="append", default=None,
                        help="C name of each --tables, in order (default: the robot's, e.g. puma560)")
    parser.add_argument("--states", type=int, default=200_000,
                        help="seeded states per timing run (C; Python takes ≤ 20 000)")
    parser.add_argument("--work-dir", default=None, help="for the C builds (default: temp)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    names = args.name or [None] * len(args.tables)
    if len(names) != len(args.tables):
        parser.error(f"--name: expected {len(args.tables)} instead of {len(names)}")
    results = []
    try:
        with tempfile.TemporaryDirectory(prefix="c_benchmark.") as tmp:
            base = Path(args.work_dir or tmp)
            for i, (path, name) in enumerate(zip(args.tables, names)):
                tables = open_tables(path)
                results.append(benchmark_tables(tables, name or robot_c_name(tables),
                                                base / f"robot{i}", args.states))
    except (CellMappingError, subprocess.CalledProcessError) as exc:
        print(f"c_benchmark: error: {exc}", file=sys.stderr)
        return 2
    print(report(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
