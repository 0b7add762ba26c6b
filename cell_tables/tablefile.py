"""The table file: integer online tables plus the metadata that makes them checkable.

Format ``cell_mapping_tables`` version 3: a deflate-compressed NumPy ``.npz`` archive
(readable without this package) whose member ``meta`` holds UTF-8 JSON: format, version,
model kind and parameters, joint names, Δt, integration step, inputs, target sets, compile
options, which parts are present, and a SHA-256 checksum over the metadata and every array.

Members: ``edges_<axis>``, ``swath_mask`` (the box cells in the swath, bit-packed; the cell
numbering is rebuilt from it), ``target_members``, ``target_states``, ``forbidden``; then,
when compiled: the nominal schedules (``steps_to_go``, ``best_input``), the discounted
generalized schedules (``generalized_value``, ``generalized_best_input``) or the expected-time
schedules (``policy_bits``: per target, bit planes over the cells — plane 0 "reachable", then
the input index bits — packed with ``np.packbits``; the two input regions of a target compress
to a few hundred bytes), and the transitions (``image``, ``nominal_share``, ``gen_images``,
``gen_probs``) when stored; without them only the nominal image (the anticipated cell), as
per-axis box-index steps ``image_box_delta`` (int8, −128 on axis 0: the sink) or, if a step
does not fit, as ``nominal_image``; with compiled moves (:mod:`cell_tables.moves`, version 3
on) their ``move_*`` members. A file of another version is refused, naming its version and
the command that rebuilds it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import logging
import math
import zipfile
from pathlib import Path

import numpy as np

from .cells import CellGrid
from .errors import CellMappingError, DimensionError, TableFileError, expect_shape, readonly
from .models import Model, model_from_config
from .moves import CompiledMoves, moves_arrays, moves_from_arrays
from .schedules import ExpectedTimeScheduleTable, GeneralizedScheduleTable, ScheduleTable
from .timing import compute_n_steps
from .transitions import TransitionTable

_log = logging.getLogger(__name__)

FORMAT_NAME = "cell_mapping_tables"
FORMAT_VERSION = 3
#: What rebuilds a file of another version (named in the refusal).
REBUILD_COMMAND = "compile_tables --config config/pendulum.yaml --out-dir DIR"


@dataclasses.dataclass(frozen=True, eq=False)
class CellMapTables:
    """Everything the online controller needs, and what it was compiled from.

    Attributes
    ----------
    model : Model
        The compiler's plant model (kind and parameters are stored).
    dt_cell_s, integration_step_s : float
        The cell-map interval Δt and the RK4 step it was integrated with (s).
    grid, transitions, schedules : CellGrid, TransitionTable, ScheduleTable
    generalized : GeneralizedScheduleTable or None
        The generalized-mapping schedules (expected discounted arrival), if compiled.
    info : dict
        JSON-able compile facts (task starts/targets, sample count, options).
    moves : CompiledMoves or None
        Each compiled task's open-loop law on the Δt grid (:mod:`cell_tables.moves`), which
        the controller follows while the measured cell is the anticipated one.
    """

    model: Model
    dt_cell_s: float
    integration_step_s: float
    grid: CellGrid
    transitions: TransitionTable | None
    schedules: ScheduleTable | None
    generalized: GeneralizedScheduleTable | ExpectedTimeScheduleTable | None = None
    info: dict = dataclasses.field(default_factory=dict)
    target_states: np.ndarray | None = None
    store_transitions: bool = True
    moves: "CompiledMoves | None" = None

    def __post_init__(self):
        compute_n_steps(self.dt_cell_s, self.integration_step_s,
                        what="dt_cell_s / integration_step_s")
        tables = [t for t in (self.schedules, self.generalized) if t is not None]
        if not tables:
            raise TableFileError("tables without any schedules: compile nominal or "
                                 "generalized schedules")
        members = tables[0].target_members
        if any(not np.array_equal(t.target_members, members) for t in tables[1:]):
            raise DimensionError("nominal and generalized schedules must have the same "
                                 "target sets")
        if self.target_states is None:
            first = members[:, 0]
            states = self.grid.centres()[first]
        else:
            states = np.asarray(self.target_states, dtype=np.float64)
        expect_shape("target_states", states, (members.shape[0], self.grid.n_dims))
        object.__setattr__(self, "target_states", readonly(states, np.float64))
        slots_of_cell = {}
        for slot, row in enumerate(members.tolist()):
            for cell in row:
                if cell:
                    slots_of_cell.setdefault(cell, []).append(slot)
        object.__setattr__(self, "_slots_of_cell", slots_of_cell)
        object.__setattr__(self, "_target_list", states.tolist())
        if self.moves is not None:
            self.moves.check_matches(self.grid.n_cells, members.shape[0], self.model.n_joints)

    @property
    def target_members(self) -> np.ndarray:
        """(n_targets, k_max) int32: the cells of each target set, padded with ``SINK``."""
        return (self.generalized or self.schedules).target_members

    @property
    def n_targets(self) -> int:
        return self.target_members.shape[0]

    def slot_for_target(self, target_state, approach_from=None, tolerance_rad: float = 0.0):
        """The target set serving ``target_state`` (None if no set holds its cell).

        Among the sets holding its cell: without ``approach_from``, the one whose compiled
        target state is nearest. With ``approach_from`` (the state the move starts from, q
        then q̇), the directional rule: the nearest of those whose compiled target lies at or
        beyond the target in the direction of approach on every joint (short of it by at most
        ``tolerance_rad``), else the nearest. A set's near side is then within about half a
        set of the target, so the arm arrives short of the target by less than the set's
        half-width and fine motion finishes forward (on the pendulum's every-cell tables,
        worst settled/T* on 100 random targets 1.33 → 1.11). Where one set holds the cell
        (compiled targets far apart, as on the PUMA) that set serves, whatever the rule.
        """
        slots = self._slots_of_cell.get(self.grid.cell_of(target_state))
        if not slots:
            return None
        if len(slots) == 1:
            return slots[0]
        targets = self._target_list
        if approach_from is None:
            return min(slots, key=lambda s: sum((a - b) ** 2 for a, b in
                                                zip(targets[s], target_state)))
        n = len(target_state) // 2
        direction = [math.copysign(1.0, t - a) if t != a else 0.0
                     for t, a in zip(target_state[:n], approach_from[:n])]

        def key(slot):
            beyond = [(c - t) * d for c, t, d in zip(targets[slot][:n], target_state[:n],
                                                     direction)]
            short = any(x < -tolerance_rad - 1e-9 for x in beyond)
            return (short, sum((a - b) ** 2 for a, b in zip(targets[slot], target_state)))

        return min(slots, key=key)

    @property
    def joint_names(self):
        return self.model.joint_names

    def check_matches(self, *, joint_names=None, model: Model | None = None,
                      controller_period_s: float | None = None) -> int:
        """Refuse tables made for other joints, another model or an incompatible period.

        Returns the number of controller periods per Δt (1 if no period is given).
        """
        if joint_names is not None and tuple(joint_names) != tuple(self.joint_names):
            raise TableFileError(f"table joints {list(self.joint_names)} do not match the "
                                 f"controller's joints {list(joint_names)}")
        if model is not None and (model.kind != self.model.kind
                                  or model.params() != self.model.params()):
            raise TableFileError(f"table model {self.model.kind} {self.model.params()} does not "
                                 f"match {model.kind} {model.params()}")
        if controller_period_s is None:
            return 1
        return compute_n_steps(self.dt_cell_s, controller_period_s,
                               what="table dt_cell_s / controller_period_s")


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


#: ``image_box_delta`` marks an image in the sink with this value on axis 0.
_SINK_DELTA = -128


def _pack_image(grid: CellGrid, image: np.ndarray) -> dict:
    """The nominal image as per-axis box-index steps (int8: they compress to ~1 byte per
    cell), or the plain int32 image when some step does not fit."""
    rows = np.arange(image.shape[0])
    here = np.zeros((image.shape[0], grid.n_dims), np.int64)
    here[1:] = grid.box_indices(rows[1:])
    delta = np.zeros(image.shape + (grid.n_dims,), np.int64)
    for u in range(image.shape[1]):
        inside = image[:, u] != 0
        delta[inside, u] = grid.box_indices(image[inside, u]) - here[inside]
        delta[~inside, u, 0] = _SINK_DELTA
    inside = image != 0
    if np.all(np.abs(delta[inside]) <= 127):
        return {"image_box_delta": delta.astype(np.int8)}
    return {"nominal_image": image}


def _unpack_image(grid: CellGrid, contents: dict) -> np.ndarray:
    if "nominal_image" in contents:
        return contents["nominal_image"]
    delta = contents["image_box_delta"].astype(np.int64)
    n_rows, n_inputs, _ = delta.shape
    here = np.zeros((n_rows, grid.n_dims), np.int64)
    here[1:] = grid.box_indices(np.arange(1, n_rows))
    image = np.zeros((n_rows, n_inputs), np.int32)
    for u in range(n_inputs):
        inside = delta[:, u, 0] != _SINK_DELTA
        inside[0] = False
        box = np.ravel_multi_index(tuple((here[inside] + delta[inside, u]).T), grid.counts)
        image[inside, u] = grid.box_to_cell[box]
    return image


def _arrays(tables: CellMapTables) -> dict:
    grid = tables.grid
    arrays = {f"edges_{axis}": e for axis, e in enumerate(grid.edges)}
    arrays.update(swath_mask=np.packbits(grid.box_to_cell != 0),
                  target_members=tables.target_members,
                  target_states=tables.target_states)
    forbidden = np.zeros(grid.n_cells + 1, bool)
    forbidden[0] = True
    if tables.schedules is not None:
        forbidden = tables.schedules.forbidden
        arrays.update(steps_to_go=tables.schedules.steps_to_go,
                      best_input=tables.schedules.best_input)
    arrays["forbidden"] = np.packbits(forbidden)
    if tables.store_transitions and tables.transitions is not None:
        arrays.update(image=tables.transitions.image,
                      nominal_share=tables.transitions.nominal_share,
                      gen_images=tables.transitions.gen_images,
                      gen_probs=tables.transitions.gen_probs)
    else:
        # Only the anticipated cells: the nominal image (the discounted generalized table's
        # most probable image when it is the only schedule).
        image = (tables.schedules.image if tables.schedules is not None
                 else getattr(tables.generalized, "image", None))
        if image is None:
            image = tables.generalized.most_probable_image
        arrays.update(_pack_image(grid, image))
    if isinstance(tables.generalized, GeneralizedScheduleTable):
        arrays.update(generalized_value=tables.generalized.arrival_value,
                      generalized_best_input=tables.generalized.best_input)
    elif isinstance(tables.generalized, ExpectedTimeScheduleTable):
        arrays["policy_bits"] = _pack_policy(tables.generalized)
    if tables.moves is not None:
        arrays.update(moves_arrays(tables.moves))
    return arrays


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


def save_tables(tables: CellMapTables, path) -> Path:
    """Write ``tables`` to ``path`` (atomically: a temporary file renamed into place)."""
    path = Path(path)
    arrays = _arrays(tables)
    meta = {
        "format": FORMAT_NAME, "version": FORMAT_VERSION,
        "model": {"kind": tables.model.kind, "params": tables.model.params()},
        "joint_names": list(tables.joint_names),
        "dt_cell_s": tables.dt_cell_s, "integration_step_s": tables.integration_step_s,
        "inputs_nm": tables.model.bang_bang_inputs().tolist(),
        "n_dims": tables.grid.n_dims,
        "n_cells": tables.grid.n_cells,
        "n_inputs": int(tables.model.bang_bang_inputs().shape[0]),
        "nominal": tables.schedules is not None,
        "max_switches": None if tables.schedules is None else tables.schedules.max_switches,
        "generalized": (None if tables.generalized is None else
                        "discounted_arrival" if isinstance(tables.generalized,
                                                           GeneralizedScheduleTable)
                        else "expected_time"),
        "generalized_discount": getattr(tables.generalized, "discount", None),
        "transitions_stored": "image" in arrays,
        "info": tables.info,
        "move_names": [] if tables.moves is None else list(tables.moves.names),
    }
    return write_checked_archive(path, meta, arrays)


def load_tables(path) -> CellMapTables:
    """Read and validate a table file; a bad one raises :class:`TableFileError` saying why."""
    path = Path(path)
    meta, contents = read_checked_archive(path, FORMAT_NAME, FORMAT_VERSION,
                                          rebuild=REBUILD_COMMAND)
    try:
        model = model_from_config(meta["model"]["kind"], meta["model"]["params"])
        edges = tuple(contents[f"edges_{a}"] for a in range(meta["n_dims"]))
        counts = tuple(e.size - 1 for e in edges)
        mask = np.unpackbits(contents["swath_mask"], count=int(np.prod(counts))).astype(bool)
        grid = CellGrid.from_edges(edges, swath_mask=mask.reshape(counts))
        n_rows = grid.n_cells + 1
        if grid.n_cells != meta["n_cells"]:
            raise TableFileError(f"{path}: swath has {grid.n_cells} cells, metadata "
                                 f"{meta['n_cells']}")
        forbidden = np.unpackbits(contents["forbidden"], count=n_rows).astype(bool)
        members = contents["target_members"]
        transitions = None
        if meta["transitions_stored"]:
            transitions = TransitionTable(image=contents["image"],
                                          nominal_share=contents["nominal_share"],
                                          gen_images=contents["gen_images"],
                                          gen_probs=contents["gen_probs"])
            image = transitions.image
        else:
            image = _unpack_image(grid, contents)
        schedules = None
        if meta["nominal"]:
            schedules = ScheduleTable(image=image, target_members=members,
                                      steps_to_go=contents["steps_to_go"],
                                      best_input=contents["best_input"],
                                      max_switches=meta["max_switches"], forbidden=forbidden)
        generalized = None
        if meta["generalized"] == "discounted_arrival":
            most_probable = (transitions.gen_images[:, :, 0] if transitions is not None
                             else image)
            generalized = GeneralizedScheduleTable(
                arrival_value=contents["generalized_value"],
                best_input=contents["generalized_best_input"],
                most_probable_image=most_probable, target_members=members,
                discount=meta["generalized_discount"])
        elif meta["generalized"] == "expected_time":
            generalized = ExpectedTimeScheduleTable(
                best_input=_unpack_policy(contents["policy_bits"], n_rows), image=image,
                target_members=members)
        tables = CellMapTables(model=model, dt_cell_s=meta["dt_cell_s"],
                               integration_step_s=meta["integration_step_s"], grid=grid,
                               transitions=transitions, schedules=schedules,
                               generalized=generalized, info=meta["info"],
                               target_states=contents["target_states"],
                               store_transitions=transitions is not None,
                               moves=moves_from_arrays(contents, meta.get("move_names")))
    except (KeyError, TypeError) as exc:
        raise TableFileError(f"{path}: incomplete table file: missing {exc}") from exc
    except TableFileError:
        raise
    except CellMappingError as exc:
        raise TableFileError(f"{path}: inconsistent tables: {exc}") from exc
    if transitions is not None and grid.n_cells != transitions.n_cells:
        raise TableFileError(f"{path}: grid has {grid.n_cells} cells, transitions "
                             f"{transitions.n_cells}")
    return tables
