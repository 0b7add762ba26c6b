"""One entry point for every table file: :func:`open_tables` reads the format a file names.

Every robot's tables are compiled into the one format, the sparse one
(:mod:`cell_tables.pipeline.tablefile`), which loads into a
:class:`cell_tables.tablefile.CellMapTables` that the online controller takes as it is, so the
nodes and tools open a file without knowing which robot it holds.

The dense format (:mod:`cell_tables.tablefile`) is the retired pipeline's. It is still read
for what only it can hold, the paper's simple-cell-mapping (``nominal``) schedules (the
double-integrator lattice of the tests); any other dense file holds tables the one pipeline
now compiles, and is refused naming its version and the command that rebuilds it.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from . import tablefile as dense
from .errors import TableFileError
from .pipeline import tablefile as sparse

#: format name (the ``meta`` member's ``format``) → its loader.
LOADERS = {dense.FORMAT_NAME: dense.load_tables, sparse.FORMAT_NAME: sparse.load_sparse_tables}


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


def open_tables(path) -> dense.CellMapTables:
    """Load a dense or sparse table file, checked (format, version, checksum, consistency);
    anything else raises :class:`TableFileError` saying why."""
    meta = table_meta(path)
    name = meta.get("format")
    if name == dense.FORMAT_NAME and not meta.get("nominal"):
        raise TableFileError(f"{path}: format {name!r} version {meta.get('version')!r} is the "
                             f"retired dense pipeline's; rebuild it in format "
                             f"{sparse.FORMAT_NAME!r} version {sparse.FORMAT_VERSION} with "
                             f"{dense.REBUILD_COMMAND}")
    loader = LOADERS.get(name)
    if loader is None:
        raise TableFileError(f"{path}: expected a format in {sorted(LOADERS)} instead of "
                             f"{name!r}")
    return loader(path)


__all__ = ["LOADERS", "open_tables", "table_format", "table_meta"]
