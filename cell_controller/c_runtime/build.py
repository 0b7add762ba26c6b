"""Compile the C runtime and a robot's generated tables with the system C compiler.

:func:`build_shared_library` exports a table file's tables (:mod:`cell_controller.offline.
export_c`) and compiles them with the runtime into a shared library, in a cache folder keyed
by the tables' checksum and the sources, so a node restarted on the same tables loads it
again without compiling.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from cell_tables.errors import CellMappingError
from cell_tables.resources import user_cache_dir

from . import BATCH_FILE, runtime_source_dir

_log = logging.getLogger(__name__)

#: The flags the issue asks the runtime to build with (ISO C99, every warning an error).
#: ISO C mode also keeps gcc from contracting a*b+c into an FMA (-ffp-contract=off), which
#: would change the bits of a distance.
C_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")
#: The same for the C++ example.
CXX_FLAGS = ("-std=c++17", "-Wall", "-Wextra", "-Werror", "-pedantic")


class CBuildError(CellMappingError):
    """The C compiler is missing or refused the sources (its output in the message)."""


def compiler(name: str = "gcc") -> str:
    """The path of the C (or C++) compiler ``name`` (``$CC`` overrides the default gcc)."""
    found = shutil.which(os.environ.get("CC", name) if name == "gcc" else name)
    if found is None:
        raise CBuildError(f"no C compiler {name!r} on PATH: the C backend needs one")
    return found


def run_compiler(command) -> None:
    """Run a compiler command; raise :class:`CBuildError` with its output if it fails."""
    result = subprocess.run([str(c) for c in command], capture_output=True, text=True,
                            check=False)
    if result.returncode != 0:
        raise CBuildError(f"{' '.join(map(str, command))} failed "
                          f"(exit {result.returncode}):\n{result.stderr[-4000:]}")


def compile_shared(sources, library: Path, *, optimisation: str = "-O2",
                   include_dirs=()) -> Path:
    """``sources`` into the shared library ``library`` with :data:`C_FLAGS`."""
    library = Path(library)
    includes = [f"-I{d}" for d in include_dirs]
    run_compiler([compiler(), *C_FLAGS, optimisation, "-fPIC", "-shared", *includes,
                  *sources, "-o", library])
    return library


def _sources_digest() -> str:
    digest = hashlib.sha256()
    for path in sorted(runtime_source_dir().glob("*.[ch]")):
        digest.update(path.name.encode() + path.read_bytes())
    return digest.hexdigest()[:16]


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/cell_mapping_control/c_runtime`` (``~/.cache`` by default)."""
    return user_cache_dir("c_runtime")


def build_shared_library(tables, checksum: str, cache_dir=None) -> tuple:
    """(library path, C name) of ``tables`` compiled with the runtime and the batch helper.

    ``checksum``: the table file's SHA-256 (its ``meta``), which with the sources' digest
    names the cache entry; an entry is written in a temporary folder and renamed into place,
    so concurrent builds of the same tables do not see each other's half-written files."""
    from cell_controller.offline.export_c import export_c, robot_c_name

    name = robot_c_name(tables)
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    entry = cache / f"{name}-{(checksum or 'unknown')[:16]}-{_sources_digest()}"
    library = entry / f"libcmc_{name}.so"
    if library.is_file():
        return library, name
    cache.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=entry.name + ".", dir=cache))
    try:
        files = export_c(tables, work, name, checksum)
        compile_shared([files.tables_c, work / "cmc_runtime.c",
                        runtime_source_dir() / BATCH_FILE], work / library.name,
                       include_dirs=[work])
        try:
            work.rename(entry)
        except OSError:              # another process built it meanwhile: use theirs
            if not library.is_file():
                raise
    finally:
        if work.exists():
            shutil.rmtree(work, ignore_errors=True)
    _log.info("built %s", library)
    return library, name


__all__ = ["CBuildError", "CXX_FLAGS", "C_FLAGS", "build_shared_library", "compile_shared",
           "compiler", "default_cache_dir", "run_compiler"]
