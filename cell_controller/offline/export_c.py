"""export_c: a table file as C source for the dependency-free C runtime (issue 18).

``export_c --tables FILE --out DIR [--name NAME]`` writes

- ``cmc_tables_<name>.c/.h``: the tables as ``const`` arrays in one ``cmc_tables`` struct
  (:data:`cell_controller.c_runtime.TABLES_HEADER` declares its layout): the grid's edges and
  sorted box keys, each target's policy bit planes, the anticipated cell of every
  (cell, input) a schedule applies, the target sets and compiled target states, the
  bang-bang inputs, the compiled moves with their anticipated cells, the halo, the
  controller's constants and the supervisor's plausible box and effort limits;
- ``cmc_runtime.c/.h`` and ``cmc_example_update.cpp``: the fixed hand-written runtime and its
  C++ example, copied from the package.

Everything the Python decision path reads (:meth:`CellController.decide`) is read here from
the loaded tables and the controller's class constants, so the C decides from the same
numbers. Doubles are written as C99 hexadecimal literals: exact, whatever the printing.
Integer arrays take the narrowest type that holds them (the flash bytes ``size`` reports).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import re
import shutil
import sys
from pathlib import Path

import numpy as np

from cell_controller.c_runtime import RUNTIME_FILES, runtime_source_dir
from cell_controller.core.controller import CellController
from cell_controller.core.limits import StateLimits
from cell_tables.errors import CellMappingError, ConfigError, TableFileError
from cell_tables.pipeline.moves import EFFORT_TICKS

_log = logging.getLogger(__name__)

#: The compiled moves' arrays, in cmc_tables order (CompiledMoves, plus the step offsets).
_MOVE_ARRAYS = (("int32_t", "move_start_cells"), ("int32_t", "move_target_slots"),
                ("int32_t", "move_n_steps"), ("int32_t", "move_step_offsets"),
                ("int16_t", "move_effort_ticks"), ("int32_t", "move_anticipated_cells"),
                ("double", "move_start_states"))
#: Values per line in the generated arrays (keeps the .c file diff- and editor-friendly).
_PER_LINE = 16


@dataclasses.dataclass(frozen=True)
class ExportedFiles:
    """What :func:`export_c` wrote: ``name`` (the C identifier suffix), ``tables_c`` and
    ``tables_h`` (the generated tables), ``runtime`` (the copied runtime files),
    ``array_bytes`` (each generated array's bytes, by C name)."""

    name: str
    tables_c: Path
    tables_h: Path
    runtime: tuple
    array_bytes: dict


def c_identifier(text: str) -> str:
    """``text`` as a lower-case C identifier suffix (``puma560`` → ``puma560``)."""
    name = re.sub(r"[^0-9a-zA-Z_]+", "_", str(text)).strip("_").lower()
    if not name:
        raise ConfigError(f"name: expected letters or digits instead of {text!r}")
    return name if not name[0].isdigit() else "t_" + name


def _double(x: float) -> str:
    value = float(x)
    if not np.isfinite(value):
        raise TableFileError(f"export_c: expected finite doubles instead of {value!r}")
    return value.hex()


_C_TYPE_BYTES = {"double": 8, "int64_t": 8, "int32_t": 4, "uint32_t": 4, "int16_t": 2,
                 "uint16_t": 2, "int8_t": 1, "uint8_t": 1}


def _array(c_type: str, name: str, values, sizes=None) -> str:
    """A ``static const`` C array of ``values`` (any shape, C order; doubles as exact hex
    literals); its bytes are added to ``sizes[name]`` if given."""
    formatter = _double if c_type == "double" else str
    values = np.asarray(values).ravel().tolist()
    if not values:                          # C forbids empty arrays: one unused element
        values = [0]
    if sizes is not None:
        sizes[name] = len(values) * _C_TYPE_BYTES[c_type]
    lines = [", ".join(formatter(v) for v in values[i:i + _PER_LINE])
             for i in range(0, len(values), _PER_LINE)]
    return (f"static const {c_type} {name}[{len(values)}] = {{\n    "
            + ",\n    ".join(lines) + "\n};\n")


def _narrowest_unsigned(max_value: int) -> tuple:
    for c_type, n_bytes, limit in (("uint16_t", 2, 2 ** 16), ("uint32_t", 4, 2 ** 32)):
        if max_value < limit:
            return c_type, n_bytes
    return "int64_t", 8


def _narrowest_signed(values: np.ndarray) -> tuple:
    """(C type, bytes, sink marker) of the narrowest signed type that holds ``values`` with
    its minimum value kept free for the marker of a sink image."""
    low, high = (int(values.min()), int(values.max())) if values.size else (0, 0)
    for c_type, n_bytes in (("int8_t", 1), ("int16_t", 2), ("int32_t", 4)):
        bound = 2 ** (8 * n_bytes - 1)
        if -bound < low and high < bound:
            return c_type, n_bytes, -bound
    raise TableFileError(f"export_c: image steps {low}…{high} exceed int32")


def _policy_planes(best_input: np.ndarray, n_inputs: int) -> np.ndarray:
    """(T, planes, bytes) uint8: plane 0 "reachable" (best ≥ 0), then the input index bits,
    least significant first, each packed MSB first (np.packbits, as cmc_runtime reads them)."""
    best = best_input.astype(np.int16)
    n_bits = max(1, int(np.ceil(np.log2(max(n_inputs, 2)))))
    planes = [best >= 0] + [(np.maximum(best, 0) >> b) & 1 for b in range(n_bits)]
    return np.packbits(np.stack(planes, axis=1).astype(np.uint8), axis=-1)


def _image_steps(schedules, n_inputs: int):
    """(C type, bytes, steps, applied mask or None, block offsets or None) of the
    anticipated cells: the step (anticipated cell − own id) of each (cell, input) a
    schedule applies, the sink as the type's minimum. Dense ((rows · n_inputs,), 0 where
    never read) or, with at most 8 inputs and where that is smaller, sparse: the applied
    entries only, a bit mask per cell and the entries' offset every 8 cells
    (``cmc_tables.image_applied``)."""
    image = np.asarray(schedules.image, np.int64)
    rows = np.arange(image.shape[0])[:, None]
    applied = np.zeros(image.shape, bool)
    for best in schedules.best_input:
        cells = np.flatnonzero(best >= 0)
        applied[cells, best[cells]] = True
    inside = applied & (image != 0)
    steps = np.where(inside, image - rows, 0)
    c_type, n_bytes, sink = _narrowest_signed(steps[inside])
    steps[applied & (image == 0)] = sink
    n_rows = image.shape[0]
    sparse_bytes = n_rows + 4 * -(-n_rows // 8) + n_bytes * int(applied.sum())
    if n_inputs > 8 or sparse_bytes >= n_bytes * steps.size:
        return c_type, n_bytes, steps.ravel(), None, None
    mask = (applied.astype(np.uint32) << np.arange(n_inputs, dtype=np.uint32)).sum(axis=1)
    starts = np.concatenate([[0], np.cumsum(applied.sum(axis=1))])[:-1]
    return c_type, n_bytes, steps[applied], mask.astype(np.uint8), starts[::8]


def _halo_scale(grid) -> np.ndarray:
    """The unit of :meth:`SparseCellGrid.nearest_cells`: the median cell side per axis."""
    if grid.n_cells == 0:
        return np.ones(grid.n_dims)
    return np.median(grid.widths()[1:], axis=0)


def tables_source(tables, name: str, checksum: str = "", sizes=None) -> tuple:
    """(header text, source text) of ``tables`` (:class:`CellMapTables`, sparse) as the
    ``const cmc_tables cmc_tables_<name>``; ``sizes`` (a dict), if given, gets each array's
    bytes by its C name."""
    grid, schedules, model = tables.grid, tables.generalized, tables.model
    if not hasattr(grid, "keys") or schedules is None or not hasattr(schedules, "image"):
        raise TableFileError("export_c: expected sparse tables with expected-time schedules "
                             "(format cell_mapping_sparse_tables)")
    n_joints, n_dims = model.n_joints, grid.n_dims
    inputs = np.asarray(model.bang_bang_inputs(), float)
    n_inputs = inputs.shape[0]
    planes = _policy_planes(np.asarray(schedules.best_input), n_inputs)
    image_type, image_bytes, image_steps, image_applied, image_blocks = _image_steps(
        schedules, n_inputs)
    keys = np.asarray(grid.keys, np.int64)
    n_box = math.prod(int(c) for c in grid.counts)
    key_type, key_bytes = _narrowest_unsigned(max(n_box - 1, 0))
    # Each set's cells ascending, the padding (SINK) after them: the runtime bisects.
    members = np.asarray(tables.target_members, np.int32)
    set_sizes = np.count_nonzero(members, axis=1).astype(np.int32)
    padding = np.iinfo(np.int32).max
    members = np.sort(np.where(members == 0, padding, members), axis=1)
    members[members == padding] = 0
    limits = StateLimits.from_tables(tables)
    effort_limits = np.asarray(model.effort_limits, float)
    halo = CellController._halo_of(tables)
    n = n_joints
    tolerance = CellController.MOVE_START_TOLERANCE
    start_tolerance = [tolerance[0]] * n + [tolerance[1]] * n

    moves = tables.moves
    if moves is not None:
        offsets = np.concatenate([[0], np.cumsum(moves.n_steps)[:-1]]).astype(np.int64)
        move_arrays = (moves.start_cells, moves.target_slots, moves.n_steps, offsets,
                       moves.effort_ticks, moves.anticipated_cells, moves.start_states)
        n_moves = moves.n_moves
    else:
        move_arrays, n_moves = ([],) * len(_MOVE_ARRAYS), 0
    # As CompiledMoves.efforts_nm: ticks × (limits / EFFORT_TICKS), the factor in float64.
    tick_nm = effort_limits / EFFORT_TICKS

    p = f"cmc_{name}_"
    sparse_image = (f"{p}image_applied, {p}image_block_offsets" if image_applied is not None
                    else "NULL, NULL")
    edges = np.concatenate([np.asarray(e, float) for e in grid.edges])
    edge_offsets = np.concatenate([[0], np.cumsum([len(e) for e in grid.edges])])
    arrays = [
        ("double", "edges", edges), ("int32_t", "edge_offsets", edge_offsets),
        ("int32_t", "counts", grid.counts), ("int64_t", "strides", grid.strides),
        (key_type, "keys", keys), (image_type, "image_steps", image_steps),
        *((("uint8_t", "image_applied", image_applied),
           ("uint32_t", "image_block_offsets", image_blocks))
          if image_applied is not None else ()),
        ("uint8_t", "policy_bits", planes), ("int32_t", "target_members", members),
        ("int32_t", "target_set_sizes", set_sizes),
        ("double", "target_states", tables.target_states), ("double", "inputs_nm", inputs),
        *((c_type, array_name, values)
          for (c_type, array_name), values in zip(_MOVE_ARRAYS, move_arrays)),
        ("double", "tick_nm", tick_nm), ("double", "move_start_tolerance", start_tolerance),
        ("double", "halo_scale", _halo_scale(grid)),
        ("double", "plausible_lo", limits.plausible_lo),
        ("double", "plausible_hi", limits.plausible_hi),
        ("double", "plausible_velocity_abs", limits.plausible_velocity_abs),
        ("double", "effort_limits_nm", effort_limits)]
    body = [
        f"/* Generated by export_c from a table file (sha256 {checksum or 'unknown'}): do not\n"
        f" * edit; regenerate with export_c --tables FILE --out DIR. */\n",
        f'#include "cmc_tables_{name}.h"\n\n',
        *(_array(c_type, p + array_name, values, sizes)
          for c_type, array_name, values in arrays),
        f"\nconst cmc_tables cmc_tables_{name} = {{\n"
        f'    "{name}", "{checksum}",\n'
        f"    {n_joints}, {n_dims}, {n_inputs}, {grid.n_cells}, {members.shape[0]}, "
        f"{members.shape[1]}, {n_moves},\n"
        f"    {planes.shape[1]}, {planes.shape[2]},\n"
        f"    {_double(tables.dt_cell_s)},\n"
        f"    {p}edges, {p}edge_offsets, {p}counts, {p}strides,\n"
        f"    {key_bytes}, {p}keys,\n"
        f"    {image_bytes}, {p}image_steps, {sparse_image},\n"
        f"    {p}policy_bits, {p}target_members, {p}target_set_sizes, {p}target_states, "
        f"{p}inputs_nm,\n"
        f"    {p}move_start_cells, {p}move_target_slots, {p}move_n_steps, "
        f"{p}move_step_offsets,\n"
        f"    {p}move_effort_ticks, {p}move_anticipated_cells, {p}move_start_states, "
        f"{p}tick_nm,\n"
        f"    {CellController.MOVE_RESYNC_STEPS}, {p}move_start_tolerance, "
        f"{_double(CellController.APPROACH_TOLERANCE_RAD)},\n"
        f"    {_double(halo)}, {p}halo_scale,\n"
        f"    {p}plausible_lo, {p}plausible_hi, {p}plausible_velocity_abs, "
        f"{p}effort_limits_nm\n"
        f"}};\n",
    ]
    guard = f"CMC_TABLES_{name.upper()}_H"
    header = (f"/* Generated by export_c: the {name} tables ({grid.n_cells} cells, "
              f"{members.shape[0]} targets, {n_moves} compiled moves). */\n"
              f"#ifndef {guard}\n#define {guard}\n\n#include \"cmc_runtime.h\"\n\n"
              f"#ifdef __cplusplus\nextern \"C\" {{\n#endif\n\n"
              f"extern const cmc_tables cmc_tables_{name};\n\n"
              f"#ifdef __cplusplus\n}}\n#endif\n#endif /* {guard} */\n")
    return header, "".join(body)


def robot_c_name(tables) -> str:
    """The C name of ``tables``' robot: its URDF's stem (``pendulum``, ``puma560``), else
    its model kind (:func:`cell_tables.resources.robot_name`)."""
    from cell_tables.resources import robot_name
    return c_identifier(robot_name(tables.model.kind, tables.model.params()))


def export_c(tables, out_dir, name: str | None = None, checksum: str = "") -> ExportedFiles:
    """Write ``cmc_tables_<name>.c/.h`` of ``tables`` and the runtime into ``out_dir``
    (created); ``name`` defaults to the robot's (:func:`robot_c_name`)."""
    name = c_identifier(name) if name else robot_c_name(tables)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sizes = {}
    header, source = tables_source(tables, name, checksum, sizes)
    tables_h, tables_c = out / f"cmc_tables_{name}.h", out / f"cmc_tables_{name}.c"
    tables_h.write_text(header)
    tables_c.write_text(source)
    runtime = tuple(Path(shutil.copyfile(runtime_source_dir() / f, out / f))
                    for f in RUNTIME_FILES)
    _log.info("wrote %s, %s and the runtime to %s", tables_c.name, tables_h.name, out)
    return ExportedFiles(name, tables_c, tables_h, runtime, sizes)


def main(argv=None) -> int:
    from cell_tables.pipeline.tablefile import open_tables, table_meta

    parser = argparse.ArgumentParser(prog="export_c", description=__doc__.split("\n\n")[0])
    parser.add_argument("--tables", required=True, help="a table file (.npz, sparse format)")
    parser.add_argument("--out", required=True, help="folder for the C sources (created)")
    parser.add_argument("--name", default=None,
                        help="C identifier suffix (default: the robot's name, e.g. puma560)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        tables = open_tables(args.tables)
        files = export_c(tables, args.out, args.name,
                         table_meta(args.tables).get("checksum_sha256", ""))
    except CellMappingError as exc:
        print(f"export_c: error: {exc}", file=sys.stderr)
        return 2
    print(f"{files.tables_c}\n{files.tables_h}\n" + "\n".join(str(f) for f in files.runtime))
    return 0


if __name__ == "__main__":
    sys.exit(main())
