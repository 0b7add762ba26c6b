"""The online controller as a dependency-free C99 library (issue 18).

The hand-written sources live here as package data: ``cmc_runtime.h/.c`` (the runtime
:func:`cell_controller.offline.export_c.export_c` copies beside the generated tables),
``cmc_example_update.cpp`` (a ros2_control-style ``update()`` loop for C++ users) and
``cmc_batch.c`` (host-side helpers: many decisions per call, struct sizes, for bindings,
tests and benchmarks). :mod:`.build` compiles them with the system C compiler;
:mod:`.binding` drives the result through ctypes.
"""

from pathlib import Path

#: The files export_c copies beside the generated tables.
RUNTIME_FILES = ("cmc_runtime.h", "cmc_runtime.c", "cmc_example_update.cpp")
#: The host-side helper compiled into the shared library the bindings load.
BATCH_FILE = "cmc_batch.c"


def runtime_source_dir() -> Path:
    """The folder holding the hand-written C sources (installed with the package)."""
    return Path(__file__).resolve().parent


__all__ = ["BATCH_FILE", "RUNTIME_FILES", "runtime_source_dir"]
