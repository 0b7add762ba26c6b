"""The table file: integer online tables plus the metadata that makes them checkable.

Format ``cell_mapping_tables`` version 1: an uncompressed NumPy ``.npz`` archive (loads in
milliseconds, memory-friendly, readable without this package) whose member ``meta`` holds UTF-8
JSON: format, version, model kind and parameters, joint names, Δt, integration step, inputs,
target sets, compile options and a SHA-256 checksum over the metadata and every array.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import logging
import zipfile
from pathlib import Path

import numpy as np

from .cells import CellGrid
from .errors import CellMappingError, TableFileError
from .models import Model, model_from_config
from .schedules import GeneralizedScheduleTable, ScheduleTable
from .timing import compute_n_steps
from .transitions import TransitionTable

_log = logging.getLogger(__name__)

FORMAT_NAME = "cell_mapping_tables"
FORMAT_VERSION = 1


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
    """

    model: Model
    dt_cell_s: float
    integration_step_s: float
    grid: CellGrid
    transitions: TransitionTable
    schedules: ScheduleTable
    generalized: GeneralizedScheduleTable | None = None
    info: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        compute_n_steps(self.dt_cell_s, self.integration_step_s,
                        what="dt_cell_s / integration_step_s")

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


def _arrays(tables: CellMapTables) -> dict:
    arrays = {f"edges_{axis}": e for axis, e in enumerate(tables.grid.edges)}
    arrays.update(box_to_cell=tables.grid.box_to_cell, image=tables.transitions.image,
                  nominal_share=tables.transitions.nominal_share,
                  gen_images=tables.transitions.gen_images,
                  gen_probs=tables.transitions.gen_probs,
                  target_members=tables.schedules.target_members,
                  steps_to_go=tables.schedules.steps_to_go,
                  best_input=tables.schedules.best_input,
                  forbidden=tables.schedules.forbidden)
    if tables.generalized is not None:
        arrays.update(generalized_value=tables.generalized.arrival_value,
                      generalized_best_input=tables.generalized.best_input)
    return arrays


def _checksum(meta: dict, arrays: dict) -> str:
    digest = hashlib.sha256(json.dumps(meta, sort_keys=True).encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        digest.update(a.tobytes())
    return digest.hexdigest()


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
        "max_switches": tables.schedules.max_switches,
        "generalized_discount": (None if tables.generalized is None
                                 else tables.generalized.discount),
        "info": tables.info,
    }
    meta["checksum_sha256"] = _checksum(meta, arrays)
    buffer = io.BytesIO()
    np.savez(buffer, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buffer.getvalue())
    tmp.replace(path)
    _log.info("wrote %s (%d bytes)", path, path.stat().st_size)
    return path


def load_tables(path) -> CellMapTables:
    """Read and validate a table file; a bad one raises :class:`TableFileError` saying why."""
    path = Path(path)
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
    if meta.get("format") != FORMAT_NAME:
        raise TableFileError(f"{path}: expected format {FORMAT_NAME!r} instead of "
                             f"{meta.get('format')!r}")
    if meta.get("version") != FORMAT_VERSION:
        raise TableFileError(f"{path}: expected format version {FORMAT_VERSION} instead of "
                             f"{meta.get('version')!r}")
    stored = meta.pop("checksum_sha256", None)
    actual = _checksum(meta, contents)
    if stored != actual:
        raise TableFileError(f"{path}: checksum mismatch (expected {stored}, computed "
                             f"{actual}): the file is corrupted or was edited")
    try:
        model = model_from_config(meta["model"]["kind"], meta["model"]["params"])
        grid = CellGrid(edges=tuple(contents[f"edges_{a}"] for a in range(meta["n_dims"])),
                        box_to_cell=contents["box_to_cell"])
        transitions = TransitionTable(image=contents["image"],
                                      nominal_share=contents["nominal_share"],
                                      gen_images=contents["gen_images"],
                                      gen_probs=contents["gen_probs"])
        schedules = ScheduleTable(image=contents["image"],
                                  target_members=contents["target_members"],
                                  steps_to_go=contents["steps_to_go"],
                                  best_input=contents["best_input"],
                                  max_switches=meta["max_switches"],
                                  forbidden=contents["forbidden"])
        generalized = None
        if meta["generalized_discount"] is not None:
            generalized = GeneralizedScheduleTable(
                arrival_value=contents["generalized_value"],
                best_input=contents["generalized_best_input"],
                most_probable_image=contents["gen_images"][:, :, 0],
                target_members=contents["target_members"],
                discount=meta["generalized_discount"])
        tables = CellMapTables(model=model, dt_cell_s=meta["dt_cell_s"],
                               integration_step_s=meta["integration_step_s"], grid=grid,
                               transitions=transitions, schedules=schedules,
                               generalized=generalized,
                               info=meta["info"])
    except (KeyError, TypeError) as exc:
        raise TableFileError(f"{path}: incomplete table file: missing {exc}") from exc
    except CellMappingError as exc:
        raise TableFileError(f"{path}: inconsistent tables: {exc}") from exc
    if grid.n_cells != transitions.n_cells:
        raise TableFileError(f"{path}: grid has {grid.n_cells} cells, transitions "
                             f"{transitions.n_cells}")
    return tables
