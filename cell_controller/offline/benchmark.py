"""Benchmark command: the numbers the issues set targets for, measured on this machine.

Usage::

    benchmark [--config config/pendulum.yaml] [--only core|controller|optimality|latency]
              [--json F]

Prints a Markdown table (copy it into the README with the machine and the date). Core:
compile time and file size of the default tables, load time, state → cell id single and
batched. Controller: the discrete-event decision per Δt (state → cell → command, core only).
Optimality: compiled and closed-loop times against the continuous time-optimal trajectories,
both policies, with the plant equal to the model and mismatched.
Latency: JointState → command through rclpy between two processes (loopback-only discovery).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cell_tables.resources import config_dir




def _best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


def bench_core(config_path) -> list[tuple[str, str, str]]:
    from cell_tables.compile import compile_tables
    from cell_tables.config import load_compile_config
    from cell_tables.tablefile import load_tables, save_tables

    config = load_compile_config(config_path)
    compile_best, compile_median = _best_of(lambda: compile_tables(config), 3)
    tables, _ = compile_tables(config)
    rows = [("compile default pendulum tables", f"{compile_best:.3f} s (median "
             f"{compile_median:.3f} s)", "< 2 s")]
    with tempfile.TemporaryDirectory() as tmp:
        path = save_tables(tables, Path(tmp) / "tables.npz")
        rows.append(("table file size", f"{path.stat().st_size / 1024:.0f} KiB "
                     f"({tables.grid.n_cells} cells, {tables.schedules.n_targets} targets)", ""))
        load_best, load_median = _best_of(lambda: load_tables(path), 20)
        rows.append(("load table file (validated, checksum)",
                     f"{load_best * 1e3:.2f} ms (median {load_median * 1e3:.2f} ms)", "< 10 ms"))
    grid = tables.grid
    rng = np.random.default_rng(0)
    lo = np.array([e[0] for e in grid.edges])
    hi = np.array([e[-1] for e in grid.edges])
    states = rng.uniform(lo, hi, size=(1_000_000, grid.n_dims))
    single = [tuple(s) for s in states[:100_000].tolist()]
    cell_of = grid.cell_of

    def run_single():
        for s in single:
            cell_of(s)

    best, _ = _best_of(run_single, 5)
    rows.append(("state → cell id, one state (Python)", f"{best / len(single) * 1e6:.2f} µs",
                 "≤ 2 µs"))
    best, _ = _best_of(lambda: grid.cells_of(states), 5)
    rows.append(("state → cell id, batched (1e6 states)", f"{states.shape[0] / best / 1e6:.1f} "
                 f"× 10⁶ states/s", "≥ 10 × 10⁶/s"))
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="benchmark", description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path, default=None,
                        help="compile configuration (default: the shipped pendulum.yaml)")
    parser.add_argument("--only", choices=["core", "controller", "optimality", "latency"],
                        default=None)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.config is None:
        args.config = config_dir() / "pendulum.yaml"
    sections = {"core": lambda: bench_core(args.config)}
    try:
        from cell_controller.offline import node_benchmarks
    except ImportError:
        node_benchmarks = None
    if node_benchmarks is not None:
        sections["controller"] = lambda: node_benchmarks.bench_controller(args.config)
        sections["optimality"] = lambda: node_benchmarks.bench_optimality(args.config)
        sections["latency"] = node_benchmarks.bench_latency
    rows = []
    for name, fn in sections.items():
        if args.only in (None, name):
            rows.extend(fn())
    print(f"Machine: {platform.machine()}, {platform.processor() or 'cpu'}, "
          f"{_cpu_count()} cores, Python {platform.python_version()}; "
          f"date {time.strftime('%Y-%m-%d')}")
    print("| measurement | result | target |\n|---|---|---|")
    for what, result, target in rows:
        print(f"| {what} | {result} | {target} |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


def _cpu_count():
    import os
    return os.cpu_count()


if __name__ == "__main__":
    sys.exit(main())
