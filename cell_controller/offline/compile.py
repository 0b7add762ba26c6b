"""``compile_tables``: the one compile command, for every robot.

``compile_tables --config FILE [--tasks FILE] [--scheduler ADDRESS] [--out-dir DIR]
[--nice N]`` (default: niceness +10, the compile's batch priority; ``--nice 0`` keeps it)

Every robot compiles through the one sparse, dimension-generic pipeline
(:mod:`cell_tables.pipeline`) into the one table format; the configuration says how its swath
is sampled:

- an arm's (``config/puma560.yaml``: it names a ``tasks_file`` of rest configurations and
  moves) from its tasks' OCP trajectories (:mod:`cell_tables.arm.compile`), on a process
  pool or, with ``--scheduler``, a Dask cluster;
- a one-joint robot's (``config/pendulum.yaml``: a ``task`` section of starts and targets)
  from the one-switch trajectories over its position range (:mod:`cell_tables.compile`), in
  this process.

The hand-over cost of the sparse schedules is the online fine-motion law's closed loop
(:mod:`cell_tables.pipeline.handover`), so the law comes from here, the online package, and is
handed to the offline compiler, which does not import it: ``schedules.handover_fine_motion``
in the compile configuration names the node-parameters file whose ``fine_motion`` section
(law, gains, settle box) the nodes run.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

import numpy as np
import yaml

from cell_controller.core.fine_motion_laws import law_of, make_fine_motion, with_period
from cell_controller.offline.closed_loop import fine_motion_gains_from_nodes_config
from cell_tables import compile as one_joint_compile
from cell_tables.arm import compile as sparse_compile

PROG = "compile_tables"


class _PerStateLaw:
    """A law without a batched evaluation, evaluated state by state."""

    def __init__(self, controller):
        self._controller = controller

    def efforts_many(self, states, target):
        return np.array([self._controller.effort(state, target) for state in states])


def fine_motion_handover(model, nodes_file, dt_cell_s):
    """(law, settle box (rad, rad/s), description) of the ``fine_motion`` section of
    ``nodes_file`` on ``model``, at the tables' period ``dt_cell_s``."""
    gains = with_period(fine_motion_gains_from_nodes_config(nodes_file, model=model),
                        dt_cell_s)
    controller = make_fine_motion(model, gains)
    law = controller if callable(getattr(controller, "efforts_many", None)) \
        else _PerStateLaw(controller)
    box = (gains.settle_position_tol_rad, gains.settle_velocity_tol_rads)
    described = {k: list(v) if isinstance(v, tuple) else v
                 for k, v in dataclasses.asdict(gains).items()}
    return law, box, {"law": law_of(gains), "gains": described,
                      "nodes_file": str(nodes_file.name)}


def is_sparse_config(path) -> bool:
    """Whether the compile configuration at ``path`` is an arm's (it names a ``tasks_file``);
    an unreadable file is left to the pipeline's own loader to report."""
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError):
        return False
    return isinstance(doc, dict) and "tasks_file" in doc


#: How much a compile lowers its own priority (and its workers', who inherit it) by default:
#: it is batch work, and a controller on the same machine must keep its period.
DEFAULT_NICENESS = 10


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    peek = argparse.ArgumentParser(add_help=False)
    peek.add_argument("--config")
    peek.add_argument("--nice", type=int, default=DEFAULT_NICENESS)
    known, argv = peek.parse_known_args(argv)
    if known.config is None and {"-h", "--help"} & set(argv):
        print(f"usage: {PROG} --config FILE [--tasks FILE] [--scheduler ADDRESS] "
              f"[--out-dir DIR] [--nice N]\n\n"
              + __doc__.split("The hand-over cost")[0].strip()
              + "\n\n(with --config FILE, --help lists that pipeline's options)")
        return 0
    if known.config is not None:
        argv = ["--config", known.config, *argv]
    if known.nice:
        os.nice(known.nice)
    if known.config is not None and is_sparse_config(known.config):
        return sparse_compile.main(argv, handover_law=fine_motion_handover, prog=PROG)
    return one_joint_compile.main(argv, prog=PROG)


if __name__ == "__main__":
    sys.exit(main())
