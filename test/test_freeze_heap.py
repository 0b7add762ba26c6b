"""freeze_heap: the tables' rows, once a target is taken up, are out of the collector's reach.

A full collection traverses every tracked container; frozen ones (``gc.freeze``) are no longer
in ``gc.get_objects()``, which lists exactly what a collection would traverse.
"""

import gc

import numpy as np

from cell_controller.core.controller import CellController
from cell_controller.core.period_budget import freeze_heap
from cell_tables.pipeline.tablefile import open_tables


def _traversed_ids():
    return {id(o) for o in gc.get_objects()}


def test_a_targets_schedule_rows_are_frozen_once_it_is_taken_up(small_puma_tables):
    # A table of its own: the session's may have built (and another test frozen) its rows.
    tables = open_tables(small_puma_tables[0])
    controller = CellController(tables)
    controller.set_target(tables.target_states[1])
    rows = [lists for lists in tables.generalized._slot_lists.values()]
    assert rows, "taking up a target builds its schedule rows"
    assert all(id(r) in _traversed_ids() for pair in rows for r in pair)
    try:
        freeze_heap()
        traversed = _traversed_ids()
        assert not any(id(r) in traversed for pair in rows for r in pair)
        # New objects are traversed again (only what existed is frozen).
        fresh = [np.zeros(1)]
        assert id(fresh) in _traversed_ids()
    finally:
        gc.unfreeze()          # the rest of the session collects as before
