"""The sparse table file: cells by box key, the expected-time policy and the anticipated cells.

Format ``cell_mapping_sparse_tables`` version 4: a deflate-compressed NumPy ``.npz`` (readable
without this package) with the member ``meta`` (UTF-8 JSON: format, version, model kind and
parameters, joint names, Δt, integration step, inputs, counts, compile facts, and a SHA-256
checksum over the metadata and every array, computed as in :mod:`cell_tables.tablefile`).

Members: ``edges_<axis>``; ``key_steps`` (int64: the first swath box key, then the steps
between sorted keys, which compress to ~1 byte a cell); ``target_members``, ``target_states``;
``policy_delta_bits`` (bit planes per target: reachable, then the input index bits, as the
dense format packs them, each target's XOR the previous target's: neighbouring rest targets'
policies differ in few cells, so the pendulum's 121 targets' planes compress 26 → 17 KB;
version 4 on, ``policy_bits`` before); ``image_steps`` (int32: anticipated cell id − own
id, :data:`NOT_STORED` for the
sink and for every input no target's schedule applies in that cell; version 3 on);
with compiled moves (:mod:`cell_tables.moves`, version 2 on) ``move_start_cells``,
``move_target_slots``, ``move_n_steps``, ``move_effort_ticks``, ``move_anticipated_cells``.
A file of another version is refused, naming its version and the command that rebuilds it.

The file keeps the anticipated cell only where a decision can read it: under the input a
schedule applies (:meth:`~cell_tables.schedules.ExpectedTimeScheduleTable.lookup`); the other
entries load as ``SINK``. That is ~1/4 of the 8 inputs' images on the PUMA, and one constant
for the rest, so the member inflates in a third of the time (load is bounded by inflating it).

Loading returns a :class:`cell_tables.tablefile.CellMapTables` whose grid is a
:class:`SparseCellGrid` and whose ``generalized`` schedules are an
:class:`cell_tables.schedules.ExpectedTimeScheduleTable`, so the online controller takes it.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..cells import SINK
from ..errors import CellMappingError, TableFileError
from ..models import model_from_config
from ..moves import moves_arrays, moves_from_arrays
from ..schedules import ExpectedTimeScheduleTable
from ..tablefile import (CellMapTables, _pack_policy, _unpack_policy, read_checked_archive,
                         write_checked_archive)
from .cells import SparseCellGrid

_log = logging.getLogger(__name__)

FORMAT_NAME = "cell_mapping_sparse_tables"
FORMAT_VERSION = 4
#: ``image_steps`` of an entry not stored (the sink, or an input no schedule applies there).
NOT_STORED = np.iinfo(np.int32).min
#: What rebuilds a file of another version (named in the refusal).
REBUILD_COMMAND = ("compile_tables --config CONFIG --out-dir DIR (CONFIG: the robot's, e.g. "
                   "config/pendulum.yaml or config/puma560.yaml)")


def _arrays(tables: CellMapTables) -> dict:
    grid = tables.grid
    if not isinstance(grid, SparseCellGrid):
        raise TableFileError(f"sparse table file: expected a SparseCellGrid instead of "
                             f"{type(grid).__name__}")
    if not isinstance(tables.generalized, ExpectedTimeScheduleTable):
        raise TableFileError("sparse table file: expected expected-time schedules")
    keys = grid.keys
    key_steps = np.concatenate([keys[:1], np.diff(keys)]) if keys.size else keys
    schedules = tables.generalized
    image = schedules.image.astype(np.int64)
    rows = np.arange(image.shape[0])[:, None]
    applied = np.zeros(image.shape, dtype=bool)
    for best in schedules.best_input:
        cells = np.flatnonzero(best >= 0)
        applied[cells, best[cells]] = True
    steps = np.where(applied & (image != SINK), image - rows, NOT_STORED)
    arrays = {f"edges_{axis}": e for axis, e in enumerate(grid.edges)}
    arrays.update(key_steps=key_steps.astype(np.int64),
                  target_members=tables.target_members,
                  target_states=tables.target_states,
                  policy_delta_bits=_xor_delta(_pack_policy(tables.generalized)),
                  image_steps=steps.astype(np.int32))
    if tables.moves is not None:
        arrays.update(moves_arrays(tables.moves))
    return arrays


def _xor_delta(bits: np.ndarray) -> np.ndarray:
    """(T, planes, bytes) uint8: target 0's planes, then each target's XOR the previous one's
    (undone by ``np.bitwise_xor.accumulate`` along axis 0)."""
    delta = bits.copy()
    delta[1:] ^= bits[:-1]
    return delta


def save_sparse_tables(tables: CellMapTables, path) -> Path:
    """Write ``tables`` to ``path`` (atomically: a temporary file renamed into place)."""
    path = Path(path)
    arrays = _arrays(tables)
    inputs = tables.model.bang_bang_inputs()
    meta = {
        "format": FORMAT_NAME, "version": FORMAT_VERSION,
        "model": {"kind": tables.model.kind, "params": tables.model.params()},
        "joint_names": list(tables.joint_names),
        "dt_cell_s": tables.dt_cell_s, "integration_step_s": tables.integration_step_s,
        "inputs_nm": inputs.tolist(), "n_dims": tables.grid.n_dims,
        "n_cells": tables.grid.n_cells, "n_inputs": int(inputs.shape[0]),
        "info": tables.info,
        "move_names": [] if tables.moves is None else list(tables.moves.names),
    }
    return write_checked_archive(path, meta, arrays)


def load_sparse_tables(path) -> CellMapTables:
    """Read and validate a sparse table file; a bad one raises :class:`TableFileError`."""
    path = Path(path)
    meta, contents = read_checked_archive(path, FORMAT_NAME, FORMAT_VERSION,
                                          rebuild=REBUILD_COMMAND)
    try:
        model = model_from_config(meta["model"]["kind"], meta["model"]["params"])
        edges = tuple(contents[f"edges_{a}"] for a in range(meta["n_dims"]))
        grid = SparseCellGrid(edges=edges, keys=np.cumsum(contents["key_steps"]))
        if grid.n_cells != meta["n_cells"]:
            raise TableFileError(f"{path}: swath has {grid.n_cells} cells, metadata "
                                 f"{meta['n_cells']}")
        n_rows = grid.n_cells + 1
        steps = contents["image_steps"]
        if steps.dtype != np.int32 or steps.ndim != 2 or steps.shape[0] != n_rows:
            raise TableFileError(f"{path}: image_steps: expected int32 ({n_rows}, n_inputs) "
                                 f"instead of {steps.dtype} {steps.shape}")
        image = steps + np.arange(n_rows, dtype=np.int32)[:, None]
        image[steps == NOT_STORED] = SINK
        generalized = ExpectedTimeScheduleTable(
            best_input=_unpack_policy(
                np.bitwise_xor.accumulate(contents["policy_delta_bits"], axis=0), n_rows),
            image=image,
            target_members=contents["target_members"])
        tables = CellMapTables(model=model, dt_cell_s=meta["dt_cell_s"],
                               integration_step_s=meta["integration_step_s"], grid=grid,
                               transitions=None, schedules=None, generalized=generalized,
                               info=meta["info"], target_states=contents["target_states"],
                               store_transitions=False,
                               moves=moves_from_arrays(contents, meta.get("move_names")))
    except (KeyError, TypeError) as exc:
        raise TableFileError(f"{path}: incomplete table file: missing {exc}") from exc
    except TableFileError:
        raise
    except CellMappingError as exc:
        raise TableFileError(f"{path}: inconsistent tables: {exc}") from exc
    return tables
