"""One entry point for every table file: :func:`open_tables` reads the format a file names.

The dense format (:mod:`cell_tables.tablefile`, the pendulum's) and the sparse one
(:mod:`cell_tables.sparse.tablefile`, the PUMA's) both load into a
:class:`cell_tables.tablefile.CellMapTables` that the online controller takes as it is, so the
nodes and tools open a file without knowing which robot or format it holds. This module sits
above both formats (each knows nothing of the other).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from . import tablefile as dense
from .errors import TableFileError
from .sparse import tablefile as sparse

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
    name = table_format(path)
    loader = LOADERS.get(name)
    if loader is None:
        raise TableFileError(f"{path}: expected a format in {sorted(LOADERS)} instead of "
                             f"{name!r}")
    return loader(path)


__all__ = ["LOADERS", "open_tables", "table_format", "table_meta"]
