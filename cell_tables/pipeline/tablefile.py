"""The table file: cells by box key, the expected-time policy and the anticipated cells.

Format ``cell_mapping_sparse_tables`` version 6: a deflate-compressed NumPy ``.npz`` (readable
without this package) with the member ``meta`` (UTF-8 JSON: format, version, model kind and
parameters, joint names, Δt, integration step, inputs, counts, compile facts, and a SHA-256
checksum over the metadata and every array).

Members: ``edges_<axis>``; ``key_steps`` (int64: the first swath box key, then the steps
between sorted keys, which compress to ~1 byte a cell); ``target_members``, ``target_states``;
``policy_delta_bits`` (bit planes per target: reachable, then the input index bits, each target's XOR the previous target's: neighbouring rest targets'
policies differ in few cells, so the pendulum's 121 targets' planes compress 26 → 17 KB;
version 4 on, ``policy_bits`` before); ``image_steps`` (int32: anticipated cell id − own
id, :data:`NOT_STORED` for the
sink and for every input no target's schedule applies in that cell; version 3 on);
with compiled moves (:mod:`cell_tables.pipeline.moves`, version 2 on) ``move_start_cells``,
``move_target_slots``, ``move_n_steps``, ``move_effort_ticks``, ``move_anticipated_cells``,
and (version 6 on, optional) ``move_reference_ticks``, each step's reference state;
with the simple cell mapping's minimum-time schedules (the paper's "nominal" ones, version 5
on) ``nominal_image_steps``, ``nominal_steps_to_go``, ``nominal_best_input``,
``nominal_forbidden`` (bit-packed) and, in ``meta``, ``nominal_max_switches``. A file of another version is refused, naming its version and the command that rebuilds it.

The file keeps the anticipated cell only where a decision can read it: under the input a
schedule applies (:meth:`~cell_tables.pipeline.schedules.ExpectedTimeScheduleTable.lookup`); the other
entries load as ``SINK``. That is ~1/4 of the 8 inputs' images on the PUMA, and one constant
for the rest, so the member inflates in a third of the time (load is bounded by inflating it).

Loading returns a :class:`~cell_tables.pipeline.tables.CellMapTables` whose grid is a
:class:`SparseCellGrid` and whose ``generalized`` schedules are an
:class:`~cell_tables.pipeline.schedules.ExpectedTimeScheduleTable`, so the online controller
takes it. :func:`open_tables` is the one entry point for every robot's file.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import zipfile
from pathlib import Path

import numpy as np

from ..errors import CellMappingError, TableFileError
from ..models import model_from_config
from .cells import SINK, SparseCellGrid
from .moves import moves_arrays, moves_from_arrays
from .schedules import ExpectedTimeScheduleTable, ScheduleTable
from .tables import CellMapTables

_log = logging.getLogger(__name__)

FORMAT_NAME = "cell_mapping_sparse_tables"
FORMAT_VERSION = 6
#: ``image_steps`` of an entry not stored (the sink, or an input no schedule applies there).
NOT_STORED = np.iinfo(np.int32).min
#: The retired dense pipeline's format, refused by name.
RETIRED_FORMAT_NAME = "cell_mapping_tables"
#: What rebuilds a file of another version (named in the refusal).
REBUILD_COMMAND = ("compile_tables --config CONFIG --out-dir DIR (CONFIG: the robot's, e.g. "
                   "config/pendulum.yaml or config/puma560.yaml)")


def _pack_policy(table: ExpectedTimeScheduleTable) -> np.ndarray:
    """(n_targets, planes, ceil(rows / 8)) uint8 bit planes: reachable, then input bits."""
    best = table.best_input.astype(np.int16)
    n_bits = max(1, int(np.ceil(np.log2(max(table.n_inputs, 2)))))
    planes = [best >= 0] + [(np.maximum(best, 0) >> b) & 1 for b in range(n_bits)]
    return np.packbits(np.stack(planes, axis=1).astype(np.uint8), axis=-1)


def _unpack_policy(bits: np.ndarray, n_rows: int) -> np.ndarray:
    """(n_targets, rows) int8 best inputs (−1 unreachable) of :func:`_pack_policy`'s planes,
    in uint8 throughout (the int16 round trip took half of a 121-target table's load)."""
    planes = np.unpackbits(bits, axis=-1, count=n_rows)          # (T, planes, rows) uint8
    best = planes[:, 1].copy()
    for b in range(2, planes.shape[1]):
        best |= planes[:, b] << np.uint8(b - 1)
    best = best.view(np.int8)
    best[planes[:, 0] == 0] = -1
    return best


def _checksum(meta: dict, arrays: dict) -> str:
    digest = hashlib.sha256(json.dumps(meta, sort_keys=True).encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        digest.update(a.reshape(-1).view(np.uint8))   # the array's bytes, without a copy
    return digest.hexdigest()


def write_checked_archive(path: Path, meta: dict, arrays: dict) -> Path:
    """Write ``arrays`` and ``meta`` (JSON, with a SHA-256 over both) as a deflated ``.npz``,
    atomically (a temporary file, then a rename). Shared by every table format."""
    meta["checksum_sha256"] = _checksum(meta, arrays)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
                        **arrays)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buffer.getvalue())
    tmp.replace(path)
    _log.info("wrote %s (%d bytes)", path, path.stat().st_size)
    return path


def read_checked_archive(path: Path, format_name: str, format_version: int, *,
                         rebuild: str | None = None):
    """(meta, arrays) of a file :func:`write_checked_archive` wrote, after checking that it
    exists, unpacks, is of ``format_name`` at ``format_version`` and matches its checksum;
    anything else raises :class:`TableFileError` saying which (for another version, with
    ``rebuild``: the command that writes the current one)."""
    if not path.is_file():
        raise TableFileError(f"{path}: no such table file")
    try:
        with np.load(path, allow_pickle=False) as archive:
            contents = {name: archive[name] for name in archive.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as exc:
        raise TableFileError(f"{path}: not a readable table file "
                             f"(truncated or corrupted?): {exc}") from exc
    try:
        meta = json.loads(contents.pop("meta").tobytes().decode())
    except (KeyError, ValueError) as exc:
        raise TableFileError(f"{path}: missing or unreadable metadata: {exc}") from exc
    if meta.get("format") != format_name:
        raise TableFileError(f"{path}: expected format {format_name!r} instead of "
                             f"{meta.get('format')!r}")
    if meta.get("version") != format_version:
        raise TableFileError(f"{path}: expected format version {format_version} instead of "
                             f"{meta.get('version')!r}"
                             + (f": rebuild it with {rebuild}" if rebuild else ""))
    stored = meta.pop("checksum_sha256", None)
    actual = _checksum(meta, contents)
    if stored != actual:
        raise TableFileError(f"{path}: checksum mismatch (expected {stored}, computed "
                             f"{actual}): the file is corrupted or was edited")
    return meta, contents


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
    if tables.schedules is not None:
        arrays.update(_nominal_arrays(tables.schedules))
    return arrays


def _nominal_arrays(schedules: ScheduleTable) -> dict:
    """The simple cell mapping's schedules, whole: every input's image is a decision's
    anticipated cell under the switch bookkeeping, so none is left out."""
    rows = np.arange(schedules.image.shape[0], dtype=np.int32)[:, None]
    return {"nominal_image_steps": (schedules.image - rows).astype(np.int32),
            "nominal_steps_to_go": schedules.steps_to_go,
            "nominal_best_input": schedules.best_input,
            "nominal_forbidden": np.packbits(schedules.forbidden)}


def _nominal_from(contents: dict, meta: dict, n_rows: int) -> ScheduleTable | None:
    if "nominal_best_input" not in contents:
        return None
    image = contents["nominal_image_steps"] + np.arange(n_rows, dtype=np.int32)[:, None]
    return ScheduleTable(image=image, target_members=contents["target_members"],
                         steps_to_go=contents["nominal_steps_to_go"],
                         best_input=contents["nominal_best_input"],
                         max_switches=meta["nominal_max_switches"],
                         forbidden=np.unpackbits(contents["nominal_forbidden"],
                                                 count=n_rows).astype(bool))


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
        "nominal_max_switches": (None if tables.schedules is None
                                 else tables.schedules.max_switches),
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
                               transitions=None, schedules=_nominal_from(contents, meta, n_rows),
                               generalized=generalized,
                               info=meta["info"], target_states=contents["target_states"],
                               moves=moves_from_arrays(contents, meta.get("move_names")))
    except (KeyError, TypeError) as exc:
        raise TableFileError(f"{path}: incomplete table file: missing {exc}") from exc
    except TableFileError:
        raise
    except CellMappingError as exc:
        raise TableFileError(f"{path}: inconsistent tables: {exc}") from exc
    return tables


def table_format(path) -> str:
    """The format a table file names in its metadata (only that member is read)."""
    return table_meta(path).get("format")


def table_meta(path) -> dict:
    """A table file's metadata (format, model kind and parameters, Δt, …), unchecked: only
    that member is read (:func:`open_tables` checks everything)."""
    path = Path(path)
    if not path.is_file():
        raise TableFileError(f"{path}: no such table file")
    try:
        with np.load(path, allow_pickle=False) as archive:
            meta = json.loads(archive["meta"].tobytes().decode())
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as exc:
        raise TableFileError(f"{path}: not a readable table file (truncated or corrupted?): "
                             f"{exc}") from exc
    if not isinstance(meta, dict):
        raise TableFileError(f"{path}: expected metadata as a mapping instead of {meta!r}")
    return meta


def open_tables(path) -> CellMapTables:
    """Load a table file of any robot, checked (format, version, checksum, consistency);
    anything else raises :class:`TableFileError` saying why (a file of the retired dense
    pipeline or an older version: which, and the command that rebuilds it)."""
    meta = table_meta(path)
    if meta.get("format") == RETIRED_FORMAT_NAME:
        raise TableFileError(f"{path}: format {RETIRED_FORMAT_NAME!r} version "
                             f"{meta.get('version')!r} is the retired dense pipeline's; rebuild "
                             f"it in format {FORMAT_NAME!r} version {FORMAT_VERSION} with "
                             f"{REBUILD_COMMAND}")
    return load_sparse_tables(path)
