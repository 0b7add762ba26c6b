"""Cell-to-cell transition tables: Hsu's simple cell mapping and the generalized mapping.

For every regular cell and every bang-bang input the state is integrated for one interval Δt
(``dt_cell_s``): from the cell centre for the simple (nominal) mapping. The generalized,
probabilistic mapping comes in two kinds (``mapping``):

- ``"samples"``: a sub-grid of sample points per cell; the probabilities are the shares of
  sample points landing in each image cell (the percentages of the paper's Table 1).
- ``"interpolation"``: the centre's image is shared among the cells whose centres surround it,
  with multilinear (barycentric) weights: the Markov-chain approximation of Kushner and
  Dupuis. Its first moment is exact, so a Δt much shorter than a cell's crossing time does not
  get stuck (a centre whose image stays in its own cell still moves in expectation), and it
  costs one integration per cell and input, with 2^d images per row whatever the cell count.
"""

from __future__ import annotations

import csv
import dataclasses
import logging
from pathlib import Path

import numpy as np

from .cells import SINK, CellGrid
from .errors import ConfigError, DimensionError, expect_shape, readonly
from .models import Model, simulate
from .timing import compute_n_steps

_log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, eq=False)
class TransitionTable:
    """One-Δt transitions of every cell under every input.

    Attributes
    ----------
    image : ndarray
        (n_cells + 1, n_inputs) int32: nominal image cell (centre mapped). Row ``SINK`` is all
        ``SINK`` (absorbing).
    nominal_share : ndarray
        (n_cells + 1, n_inputs) float32 in [0, 1]: share of the cell that maps into
        ``image`` (the paper's Table 1 percentage / 100).
    gen_images : ndarray
        (n_cells + 1, n_inputs, k_max) int32: image cells of the generalized mapping, most
        probable first, padded with ``SINK``.
    gen_probs : ndarray
        (n_cells + 1, n_inputs, k_max) float32: their probabilities (padding 0); a row sums to
        1 where computed; a row read from the paper sums to the share it prints, the rest
        unknown (treated as lost, i.e. the sink).
    """

    image: np.ndarray
    nominal_share: np.ndarray
    gen_images: np.ndarray
    gen_probs: np.ndarray

    def __post_init__(self):
        image = readonly(self.image, np.int32)
        if image.ndim != 2:
            raise DimensionError(f"image: expected 2 dimensions instead of {image.ndim}")
        n_rows, n_inputs = image.shape
        if np.any(image < 0) or np.any(image >= n_rows):
            raise DimensionError(f"image: cell ids must lie in 0 … {n_rows - 1}")
        if np.any(image[SINK] != SINK):
            raise DimensionError("image: the sink row must map to the sink")
        share = readonly(self.nominal_share, np.float32)
        expect_shape("nominal_share", share, (n_rows, n_inputs))
        gen_images = readonly(self.gen_images, np.int32)
        expect_shape("gen_images", gen_images, (n_rows, n_inputs, None))
        gen_probs = readonly(self.gen_probs, np.float32)
        expect_shape("gen_probs", gen_probs, gen_images.shape)
        for name, value in (("image", image), ("nominal_share", share),
                            ("gen_images", gen_images), ("gen_probs", gen_probs)):
            object.__setattr__(self, name, value)

    @property
    def n_cells(self) -> int:
        return self.image.shape[0] - 1

    @property
    def n_inputs(self) -> int:
        return self.image.shape[1]

    # ----------------------------------------------------------------- constructors
    @classmethod
    def compute(cls, model: Model, grid: CellGrid, *, dt_cell_s: float,
                integration_step_s: float, samples_per_axis: int = 5,
                mapping: str = "samples") -> "TransitionTable":
        """Integrate every cell under every bang-bang input of ``model`` for ``dt_cell_s``.

        Vectorised over cells, inputs and sample points (one batched RK4 run each for the
        centres and for the samples). ``mapping`` is ``"samples"`` or ``"interpolation"``
        (module docstring); ``samples_per_axis`` is used by ``"samples"`` only.
        """
        if mapping not in MAPPINGS:
            raise ConfigError(f"mapping: expected one of {MAPPINGS} instead of {mapping!r}")
        end = centre_images(model, grid, dt_cell_s=dt_cell_s,
                            integration_step_s=integration_step_s)    # (N, U, d)
        n_inputs = end.shape[1]
        image = np.vstack([np.zeros((1, n_inputs), np.int32), grid.cells_of(end)])
        if mapping == "interpolation":
            gen_images, gen_probs = _interpolation(grid, end)
        else:
            inputs = model.bang_bang_inputs()                      # (U, n)
            samples = grid.sample_points(samples_per_axis)         # (N, M, d)
            end_samples = simulate(model, samples[:, None, :, :], inputs[None, :, None, :],
                                   dt_cell_s, integration_step_s)  # (N, U, M, d)
            sample_cells = grid.cells_of(end_samples)              # (N, U, M)
            gen_images, gen_probs = _distribution(sample_cells, grid.n_cells + 1)
        gen_images = np.concatenate([np.zeros((1,) + gen_images.shape[1:], np.int32),
                                     gen_images])
        gen_probs = np.concatenate([np.zeros((1,) + gen_probs.shape[1:], np.float32),
                                    gen_probs])
        gen_probs[0, :, 0] = 1.0  # the sink maps to itself with certainty
        share = np.where(gen_images == image[:, :, None], gen_probs, 0.0).sum(axis=-1)
        share[SINK] = 1.0
        _log.info("transitions (%s): %d cells × %d inputs, k_max %d", mapping, grid.n_cells,
                  n_inputs, gen_images.shape[-1])
        return cls(image=image, nominal_share=share, gen_images=gen_images,
                   gen_probs=gen_probs)

    @classmethod
    def from_paper_csv(cls, path) -> "TransitionTable":
        """Read a table laid out as ``cell,plus_image,plus_pct,minus_image,minus_pct``.

        Inputs: index 0 = +τ, index 1 = −τ (the package's bang-bang convention). An empty
        field (no transition listed) maps to the sink with share 0; the unlisted rest of a
        cell's share is likewise taken as lost.
        """
        path = Path(path)
        with path.open(newline="") as handle:
            reader = csv.DictReader(handle)
            expected = ["cell", "plus_image", "plus_pct", "minus_image", "minus_pct"]
            if reader.fieldnames != expected:
                raise ConfigError(f"{path}: expected columns {expected} instead of "
                                  f"{reader.fieldnames}")
            rows = list(reader)
        cell_ids = [int(r["cell"]) for r in rows]
        if cell_ids != list(range(1, len(rows) + 1)):
            raise ConfigError(f"{path}: cells must be numbered 1 … {len(rows)} in order")
        n_rows = len(rows) + 1
        image = np.zeros((n_rows, 2), np.int32)
        share = np.zeros((n_rows, 2), np.float32)
        share[SINK] = 1.0
        for r in rows:
            for u, key in enumerate(("plus", "minus")):
                if r[f"{key}_image"].strip():
                    image[int(r["cell"]), u] = int(r[f"{key}_image"])
                    share[int(r["cell"]), u] = float(r[f"{key}_pct"]) / 100.0
        return cls(image=image, nominal_share=share, gen_images=image[:, :, None],
                   gen_probs=share[:, :, None])


MAPPINGS = ("samples", "interpolation")


def centre_images(model: Model, grid: CellGrid, *, dt_cell_s: float,
                  integration_step_s: float) -> np.ndarray:
    """(n_cells, n_inputs, d) float64: every cell centre after ``dt_cell_s`` under each input."""
    compute_n_steps(dt_cell_s, integration_step_s, what="dt_cell_s / integration_step_s")
    if grid.n_dims != 2 * model.n_joints:
        raise DimensionError(f"grid: expected {2 * model.n_joints} axes for "
                             f"{model.n_joints} joints instead of {grid.n_dims}")
    inputs = model.bang_bang_inputs()                                  # (U, n)
    centres = grid.centres()[1:]                                       # (N, d)
    return simulate(model, centres[:, None, :], inputs[None, :, :], dt_cell_s,
                    integration_step_s)


def _interpolation(grid: CellGrid, end):
    """Multilinear weights of image points ``end`` (N, U, d) over the surrounding centres.

    On each axis the point lies between two adjacent box-cell centres (clamped at the box's
    outer centres); the 2^d corner cells get the product weights. A corner outside the swath
    or an image outside the box is the sink. Returns (images, probs), each (N+1, U, 2^d)
    without the sink row (added by the caller), most probable first.
    """
    n_cells, n_inputs, n_dims = end.shape
    flat = end.reshape(-1, n_dims)
    lower_idx, frac = [], []
    for axis, edges in enumerate(grid.edges):
        centres = 0.5 * (edges[1:] + edges[:-1])
        x = flat[:, axis]
        if centres.size == 1:
            lower_idx.append(np.zeros(x.shape, np.int64))
            frac.append(np.zeros(x.shape))
            continue
        k = np.clip(np.searchsorted(centres, x, side="right") - 1, 0, centres.size - 2)
        lower_idx.append(k)
        frac.append(np.clip((x - centres[k]) / (centres[k + 1] - centres[k]), 0.0, 1.0))
    with np.errstate(invalid="ignore"):
        outside = ~np.all([(flat[:, a] >= e[0]) & (flat[:, a] < e[-1])
                           for a, e in enumerate(grid.edges)], axis=0)
    corners = np.array(list(np.ndindex(*(2,) * n_dims)))              # (2^d, d)
    images = np.empty((flat.shape[0], corners.shape[0]), np.int32)
    probs = np.empty((flat.shape[0], corners.shape[0]), np.float64)
    for c, corner in enumerate(corners):
        box = np.zeros(flat.shape[0], np.int64)
        weight = np.ones(flat.shape[0])
        for axis in range(n_dims):
            idx = np.minimum(lower_idx[axis] + corner[axis], grid.counts[axis] - 1)
            box += idx * grid.strides[axis]
            weight *= frac[axis] if corner[axis] else 1.0 - frac[axis]
        images[:, c] = np.where(outside, SINK, grid.box_to_cell[box])
        probs[:, c] = weight
    # Merge duplicates (clamped corners, several corners in the sink) via the sample path.
    rows = np.repeat(np.arange(flat.shape[0]), corners.shape[0])
    n_rows = grid.n_cells + 1
    keys = rows * n_rows + images.ravel().astype(np.int64)
    uniq, inverse = np.unique(keys, return_inverse=True)
    mass = np.bincount(inverse, weights=probs.ravel())
    key_row, key_cell = uniq // n_rows, uniq % n_rows
    keep = mass > 1e-9
    key_row, key_cell, mass = key_row[keep], key_cell[keep], mass[keep]
    order = np.lexsort((key_cell, -mass, key_row))
    key_row, key_cell, mass = key_row[order], key_cell[order], mass[order]
    starts = np.searchsorted(key_row, np.arange(flat.shape[0]))
    rank = np.arange(key_row.size) - starts[key_row]
    k_max = int(rank.max()) + 1
    out_images = np.zeros((flat.shape[0], k_max), np.int32)
    out_probs = np.zeros((flat.shape[0], k_max), np.float32)
    out_images[key_row, rank] = key_cell
    out_probs[key_row, rank] = mass
    return (out_images.reshape(n_cells, n_inputs, k_max),
            out_probs.reshape(n_cells, n_inputs, k_max))


def _distribution(sample_cells, n_rows):
    """Per (cell, input) row: distinct image cells by falling count, and their shares."""
    n_cells, n_inputs, n_samples = sample_cells.shape
    flat = sample_cells.reshape(-1, n_samples).astype(np.int64)
    row = np.repeat(np.arange(flat.shape[0]), n_samples)
    keys, counts = np.unique(row * n_rows + flat.ravel(), return_counts=True)
    key_row, key_cell = keys // n_rows, keys % n_rows
    # Order inside each row: most samples first, then lower cell id (deterministic).
    order = np.lexsort((key_cell, -counts, key_row))
    key_row, key_cell, counts = key_row[order], key_cell[order], counts[order]
    starts = np.searchsorted(key_row, np.arange(flat.shape[0]))
    rank = np.arange(key_row.size) - starts[key_row]
    k_max = int(rank.max()) + 1
    images = np.zeros((flat.shape[0], k_max), np.int32)
    probs = np.zeros((flat.shape[0], k_max), np.float32)
    images[key_row, rank] = key_cell
    probs[key_row, rank] = counts / n_samples
    return (images.reshape(n_cells, n_inputs, k_max), probs.reshape(n_cells, n_inputs, k_max))
