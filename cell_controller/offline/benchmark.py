"""Benchmark command: the numbers the issues set targets for, measured on this machine.

Usage::

    benchmark [--config config/pendulum.yaml]
              [--only core|controller|optimality|sweep|latency|puma]
              [--puma-tables build/puma/puma560_tables.npz]
              [--seed N] [--n-random N] [--plots DIR] [--json F]
              [--fine-motion-gains nodes|core]

Prints Markdown tables (copy them into docs/benchmarks.md with the machine and the date). Core:
compile time and file size of the default tables, load time, state → cell id single and
batched. Controller: the discrete-event decision per Δt (state → cell → command, core only).
Optimality: side by side in one closed loop (10 ms hold, RK4 at 1 ms) — this package for each
policy, the tuned saturated PD with gravity compensation, the uniform-grid DP at equal and 4×
table bytes — on the 32 default trips and seeded random tasks, plant = model and mismatched
(mass ±20 %, friction 0.3 N·m·s, position noise 0.005 rad): settled/T* and arrival/T*, T*
from ``cell_tables.optimum``. Sweep (only with ``--only sweep``): the ratio against Δt and
the cell count. ``--plots DIR`` writes the PNGs of both.
Latency: JointState → command through rclpy between two processes (loopback-only discovery).
PUMA (only with ``--puma-tables``): the 12 moves of ``config/puma560_tasks.yaml`` side by side
with a tuned saturated computed torque, plant = model and mismatched
(:mod:`cell_controller.offline.puma_benchmark`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shlex
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cell_tables.errors import CellMappingError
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
    from cell_tables.pipeline.tablefile import load_sparse_tables, save_sparse_tables

    config = load_compile_config(config_path)
    compile_best, compile_median = _best_of(lambda: compile_tables(config), 3)
    tables, _ = compile_tables(config)
    rows = [("compile default pendulum tables", f"{compile_best:.3f} s (median "
             f"{compile_median:.3f} s)", "≤ 10 s")]
    # Whichever schedules the tables hold (the nominal ones are optional).
    schedules = next(s for s in (tables.generalized, tables.schedules) if s is not None)
    with tempfile.TemporaryDirectory() as tmp:
        path = save_sparse_tables(tables, Path(tmp) / "tables.npz")
        rows.append(("table file size", f"{path.stat().st_size / 1024:.1f} KiB "
                     f"({tables.grid.n_cells} cells, {schedules.n_targets} targets)",
                     "≤ 64 KiB"))
        load_best, load_median = _best_of(lambda: load_sparse_tables(path), 20)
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
    parser.add_argument("--only", choices=["core", "controller", "optimality", "sweep",
                                           "latency", "puma"], default=None)
    parser.add_argument("--puma-tables", type=Path, default=None,
                        help="PUMA table file (compile_tables --config config/puma560.yaml) for the PUMA section")
    parser.add_argument("--puma-tasks", type=Path, default=None,
                        help="PUMA task file the tables were compiled for (default: the "
                             "shipped config/puma560_tasks.yaml)")
    parser.add_argument("--puma-peers", default="toppra,rollout_servo,time_optimal_servo,"
                        "computed_torque",
                        help="comma-separated PUMA peers beside the cells (default: all of "
                             "toppra, rollout_servo, time_optimal_servo, computed_torque; "
                             "replanned_moves, the nodes' re-planner alone, holding the "
                             "target itself instead of handing it to fine motion, runs only "
                             "when named)")
    parser.add_argument("--puma-plants", choices=["both", "model"], default="both",
                        help="PUMA plants: plant = model and the mismatch (default), or the "
                             "model only")
    parser.add_argument("--seed", type=int, default=None,
                        help="seed of the random task set (default: the fixed benchmark seed)")
    parser.add_argument("--n-random", type=int, default=100,
                        help="number of seeded random rest-to-rest tasks (default 100)")
    parser.add_argument("--plots", type=Path, default=None, help="folder for the PNG plots")
    parser.add_argument("--fine-motion-gains", choices=["nodes", "core"], default="nodes",
                        help="this package's fine-motion gains in the side-by-side run: "
                             "config/nodes.yaml (as the demo, default) or the core's defaults")
    parser.add_argument("--beside", default=None, metavar="COMMAND",
                        help="run COMMAND (e.g. a compile_tables) in the background while "
                             "the sections run, as a load on the machine; stopped at the end")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    details = {}
    if args.config is None:
        args.config = config_dir() / "pendulum.yaml"
    sections = {"core": lambda: bench_core(args.config)}
    try:
        from cell_controller.offline import node_benchmarks
    except ImportError:
        node_benchmarks = None
    if node_benchmarks is not None:
        sections["controller"] = lambda: node_benchmarks.bench_controller(args.config)
        sections["optimality"] = lambda: node_benchmarks.bench_optimality(
            args.config, seed=args.seed, n_random=args.n_random, plots_dir=args.plots,
            json_out=details.setdefault("optimality", {}),
            fine_motion_gains=args.fine_motion_gains)
        sections["sweep"] = lambda: _sweep_rows(node_benchmarks, args, details)
        sections["latency"] = node_benchmarks.bench_latency
    if args.puma_tables is not None:
        from cell_controller.offline.puma_benchmark import bench_puma
        peers = tuple(p for p in args.puma_peers.split(",") if p)
        sections["puma"] = lambda: bench_puma(args.puma_tables, tasks_file=args.puma_tasks,
                                              json_out=details.setdefault("puma", {}),
                                              peers=peers,
                                              mismatch=args.puma_plants == "both")
    elif args.only == "puma":
        parser.error("--only puma needs --puma-tables (compile_tables --config config/puma560.yaml writes them)")
    rows = []
    with _Beside(args.beside) as beside:
        for name, fn in sections.items():
            # The sweep compiles a dozen tables: only when asked for.
            if args.only == name or (args.only is None and name != "sweep"):
                try:
                    rows.extend(fn())
                except CellMappingError as exc:   # bad tables, tasks or config: no traceback
                    print(f"benchmark: {exc}", file=sys.stderr)
                    return 2
    print(f"Machine: {_machine()}; date {time.strftime('%Y-%m-%d')}"
          + (f"; beside it: {beside.description}" if args.beside else ""))
    print("| measurement | result | target |\n|---|---|---|")
    for what, result, target in rows:
        print(f"| {what} | {result} | {target} |")
    if args.json:
        # Strict JSON: a non-finite ratio (a task that did not settle) is written as null.
        args.json.write_text(json.dumps(_finite_or_null({
            "machine": _machine(), "date": time.strftime("%Y-%m-%d"), "rows": rows,
            **details}), indent=1, default=_jsonable, allow_nan=False))
    return 0


class _Beside:
    """A command run in the background for the duration of a ``with`` block (a load on the
    machine, e.g. a compile beside the controller); None runs nothing. Its own process group,
    so that the pool workers of a compile stop with it."""

    def __init__(self, command):
        self.command, self.process, self.description = command, None, ""

    def __enter__(self):
        if self.command:
            self.process = subprocess.Popen(shlex.split(self.command), stdout=subprocess.DEVNULL,
                                            stderr=subprocess.DEVNULL, start_new_session=True)
        return self

    def __exit__(self, *exc):
        if self.process is None:
            return False
        code = self.process.poll()
        if code is None:
            os.killpg(self.process.pid, signal.SIGTERM)
            self.process.wait()
            how = "still running at the end (stopped)"
        else:
            how = f"ended during the run (exit {code})"
        self.description = f"`{self.command}`, {how}"
        return False


def _sweep_rows(node_benchmarks, args, details):
    out = node_benchmarks.sweep(args.config, plots_dir=args.plots,
                                fine_motion_gains=args.fine_motion_gains)
    details["sweep"] = out
    rows = []
    for p in out["points"]:
        what = f"sweep Δt {p['dt_cell_s']} s, cell spacings × {p['spacing_scale']}"
        if "error" in p:
            rows.append((what, f"compile failed: {p['error']}", ""))
        else:
            rows.append((what, f"{p['n_cells']} cells, {p['table_bytes'] / 1024:.0f} KiB; "
                         f"settled/T* median {p['settled']['median']:.3f}, arrival/T* median "
                         f"{p['arrival']['median']:.3f}", ""))
    return rows


def _machine():
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {_cpu_count()} cores, Python {platform.python_version()}"


def _finite_or_null(value):
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_or_null(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_null(v) for v in value]
    return value


def _jsonable(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def _cpu_count():
    return os.cpu_count()


if __name__ == "__main__":
    sys.exit(main())
