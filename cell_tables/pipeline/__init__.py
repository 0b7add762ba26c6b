"""The one offline pipeline (no rclpy), dimension-generic: every robot's tables go through it.

The stages, in the order the data flows (:func:`.pipeline.compile_sparse_tables` runs them):

- :mod:`.cells`: :class:`SparseCellGrid`, nonuniform per-axis edges and only the swath's box
  cells numbered (a sorted array of linear box keys; nothing is allocated over the box), and
  the sink convention.
- :mod:`.design`: swath cells from sampled trajectories, dilated by a margin, refined per
  axis; :mod:`.growth`: closed-loop growth, the compiled policy rolled out and the cells it
  visits added to the swath.
- :mod:`.transitions`: the simple and generalized cell mappings, one Δt (or until the cell is
  left) under every bang-bang input, centre and a fixed scrambled Sobol set per cell, in
  chunks that :mod:`.executor` runs on a local process pool or a Dask cluster.
- :mod:`.schedules`: minimum-time (simple mapping) and minimum expected-time (generalized
  mapping, with the swath's exit cost) schedules per target set.
- :mod:`.handover`: the hand-over cost of each target cell, fine motion's settling time.
- :mod:`.moves`: each task's open-loop law on the Δt grid with its anticipated cells.
- :mod:`.tables`: :class:`~.tables.CellMapTables`, what the online controller reads;
  :mod:`.tablefile`: the one table format (versioned, checksummed, compressed) and
  :func:`~.tablefile.open_tables`.
"""

from .cells import SINK, SparseCellGrid

__all__ = ["SINK", "SparseCellGrid"]
