"""PNG plots of the side-by-side benchmark (matplotlib imported lazily, Agg backend).

- ``settled_ratio_per_task.png``: settled/T* per task for every controller (plant = model);
- ``phase_plane_tasks.png``: a few tasks in the (θ, θ̇) plane, the optimal trajectory (from
  :mod:`cell_tables.optimum`) beside the closed-loop ones;
- ``sweep_dt_cells.png``: median settled/T* against Δt and against the cell count.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _short(label):
    return label.split(" (")[0] if label.startswith("saturated PD") else label


def write_side_by_side_plots(out: dict, trajectories: dict, task_sets, model, plots_dir):
    """Write the per-task and phase-plane plots; returns their paths."""
    from cell_tables.optimum import optimal_trajectory, rest_to_rest_optimum

    plt = _pyplot()
    plots_dir = Path(plots_dir)
    plots_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    fig, axes = plt.subplots(len(task_sets), 1, figsize=(12, 4 * len(task_sets)), dpi=110,
                             squeeze=False)
    for ax, ts in zip(axes[:, 0], task_sets):
        for r in out["results"]:
            if r["task_set"] != ts.name or r["plant"] != "model":
                continue
            ratio = [np.nan if p["settled_ratio"] is None else p["settled_ratio"]
                     for p in r["per_task"]]
            ax.plot(np.arange(len(ratio)), ratio, marker=".", linewidth=0.7,
                    label=_short(r["controller"]))
        ax.axhline(1.0, color="black", linewidth=0.6)
        ax.axhline(1.10, color="grey", linewidth=0.6, linestyle="--")
        ax.set_ylabel("settled / T*")
        ax.set_xlabel(f"task ({ts.name}); missing points: not settled in the window")
        ax.set_title(f"settled time over the continuous optimum, {ts.name}, plant = model")
        ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    path = plots_dir / "settled_ratio_per_task.png"
    fig.savefig(path)
    plt.close(fig)
    paths.append(path)

    trips = task_sets[0]
    picks = sorted({0, len(trips) // 3, len(trips) // 2, len(trips) - 1})
    fig, axes = plt.subplots(1, len(picks), figsize=(4.5 * len(picks), 4.5), dpi=110,
                             squeeze=False)
    for ax, index in zip(axes[0], picks):
        task = trips.tasks[index]
        opt = rest_to_rest_optimum(model, task.start_rad, task.target_rad)
        _, states = optimal_trajectory(model, opt)
        ax.plot(states[:, 0], states[:, 1], color="black", linewidth=2.2, alpha=0.5,
                label=f"optimal, T* {opt.total_time_s:.3f} s")
        for (controller, name), outcomes in trajectories.items():
            if name != trips.name:
                continue
            o = outcomes[index]
            ax.plot(o.states[:, 0], o.states[:, 1], linewidth=0.9, label=_short(controller))
        ax.plot([task.target_rad], [0.0], "x", color="#c0392b")
        ax.set_title(f"{task.start_rad:+.1f} → {task.target_rad:+.1f} rad")
        ax.set_xlabel("θ (rad)")
        ax.set_ylabel("θ̇ (rad/s)")
    axes[0, 0].legend(fontsize=6, loc="best")
    fig.tight_layout()
    path = plots_dir / "phase_plane_tasks.png"
    fig.savefig(path)
    plt.close(fig)
    paths.append(path)
    return paths


def write_sweep_plot(sweep: dict, plots_dir):
    """Median settled/T* against Δt (one line per position spacing) and the cell count."""
    plt = _pyplot()
    plots_dir = Path(plots_dir)
    plots_dir.mkdir(parents=True, exist_ok=True)
    fig, (ax_dt, ax_cells) = plt.subplots(1, 2, figsize=(12, 4.5), dpi=110)
    scales = sorted({p["spacing_scale"] for p in sweep["points"]}, reverse=True)
    for scale in scales:
        pts = [p for p in sweep["points"] if p["spacing_scale"] == scale
               and "settled" in p and math.isfinite(p["settled"]["median"])]
        if not pts:
            continue
        ax_dt.plot([p["dt_cell_s"] for p in pts], [p["settled"]["median"] for p in pts],
                   marker="o", label=f"cell spacings × {scale}")
        ax_dt.plot([p["dt_cell_s"] for p in pts], [p["arrival"]["median"] for p in pts],
                   marker=".", linestyle=":", color=ax_dt.lines[-1].get_color())
    dts = sorted({p["dt_cell_s"] for p in sweep["points"]})
    for dt in dts:
        pts = [p for p in sweep["points"] if p["dt_cell_s"] == dt and "settled" in p
               and math.isfinite(p["settled"]["median"])]
        if pts:
            ax_cells.plot([p["n_cells"] for p in pts], [p["settled"]["median"] for p in pts],
                          marker="o", label=f"Δt {dt} s")
    for ax in (ax_dt, ax_cells):
        ax.axhline(1.0, color="black", linewidth=0.6)
        ax.set_ylabel("median over the default trips / T*")
        ax.legend(fontsize=7)
    ax_dt.set_xlabel("Δt (s); solid: settled, dotted: arrival")
    ax_cells.set_xlabel("cell count (settled)")
    ax_cells.set_xscale("log")
    fig.suptitle(f"{sweep['policy']} policy, plant = model; missing points: compile failed "
                 f"or fewer than half the trips settled")
    fig.tight_layout()
    path = plots_dir / "sweep_dt_cells.png"
    fig.savefig(path)
    plt.close(fig)
    return path
