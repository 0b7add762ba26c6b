"""Sparse, dimension-generic offline pipeline (no rclpy): cells keyed by box index, not a box.

- :mod:`.cells`: :class:`SparseCellGrid`, nonuniform per-axis edges and only the swath's box
  cells numbered (a sorted array of linear box keys; nothing is allocated over the box).
- :mod:`.design`: swath cells from sampled trajectories, dilated by a margin, refined per axis.
- :mod:`.transitions`: one Δt under every bang-bang input, centre and a fixed scrambled Sobol
  set per cell (the sample count does not grow with the dimension), computed in chunks.
- :mod:`.growth`: closed-loop growth, the compiled policy rolled out and the cells it visits
  added to the swath.
- :mod:`.executor`: where the chunks run (a local process pool, or a Dask cluster).
- :mod:`.tablefile`: the sparse table file (versioned, checksummed, compressed).
"""

from .cells import SparseCellGrid

__all__ = ["SparseCellGrid"]
