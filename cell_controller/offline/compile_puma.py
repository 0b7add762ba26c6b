"""``compile_puma_tables``: the PUMA compile (:mod:`cell_tables.puma.compile`), with the
fine-motion law of the node parameters for the hand-over cost.

The schedules value each target cell by how long fine motion takes to settle from it
(:mod:`cell_tables.sparse.handover`). That is the online law's closed loop, so the law comes
from here (the online package) and is handed to the offline compiler, which does not import
it: ``schedules.handover_fine_motion`` in the compile configuration names the node-parameters
file whose ``fine_motion`` section (law, gains, settle box) the nodes run.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from cell_controller.core.fine_motion_laws import law_of, make_fine_motion, with_period
from cell_controller.offline.closed_loop import fine_motion_gains_from_nodes_config
from cell_tables.puma import compile as puma_compile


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


def main(argv=None) -> int:
    return puma_compile.main(argv, handover_law=fine_motion_handover)


if __name__ == "__main__":
    sys.exit(main())
