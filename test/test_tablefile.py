import json
import time
import zipfile

import numpy as np
import pytest

from cell_tables import TableFileError, TimingError
from cell_tables.pipeline.tablefile import FORMAT_VERSION
from cell_tables.pipeline.tablefile import load_sparse_tables as load_tables
from cell_tables.pipeline.tablefile import save_sparse_tables as save_tables


def test_save_load_round_trip_is_equal(default_tables, tmp_path):
    tables, _, _ = default_tables
    again = load_tables(save_tables(tables, tmp_path / "t.npz"))
    assert again.grid.same_as(tables.grid)
    assert tables.transitions is None and tables.schedules is None    # not stored by default
    for name in ("best_input", "target_members", "at_target"):
        assert np.array_equal(getattr(again.generalized, name),
                              getattr(tables.generalized, name))
    # The anticipated cell is kept where a schedule applies its input (format v3).
    best = tables.generalized.best_input
    for slot in range(best.shape[0]):
        cells = np.flatnonzero(best[slot] >= 0)
        assert np.array_equal(again.generalized.image[cells, best[slot, cells]],
                              tables.generalized.image[cells, best[slot, cells]])
    assert np.array_equal(again.target_states, tables.target_states)
    assert again.model == tables.model and again.dt_cell_s == tables.dt_cell_s
    assert again.info == tables.info
    # Deterministic compile: the same bytes twice.
    assert (tmp_path / "t.npz").read_bytes() == save_tables(again, tmp_path / "u.npz").read_bytes()


def test_online_tables_are_integers(default_tables):
    tables, _, _ = default_tables
    assert tables.generalized.best_input.dtype == np.int8
    assert tables.generalized.image.dtype == np.int32
    assert tables.grid.keys.dtype == np.int64


def test_default_tables_are_small_and_policy_bits_round_trip(default_tables, tmp_path):
    from cell_tables.pipeline.tablefile import _pack_policy, _unpack_policy
    tables, path, _ = default_tables
    assert path.stat().st_size <= 64 * 1024
    best = tables.generalized.best_input
    assert np.array_equal(_unpack_policy(_pack_policy(tables.generalized), best.shape[1]), best)


def test_tables_with_every_part_round_trip(tmp_path):
    """The simple cell mapping's schedules (the paper's nominal ones, the lattice oracle's)
    and the expected-time ones round-trip through the one format; the transitions are not
    stored, only each decision's anticipated cell."""
    from conftest import make_lattice_tables
    path = make_lattice_tables(tmp_path / "lattice.npz")
    tables = load_tables(path)
    again = load_tables(save_tables(tables, tmp_path / "again.npz"))
    assert tables.transitions is None and again.schedules is not None
    for name in ("image", "steps_to_go", "best_input", "target_members", "forbidden"):
        assert np.array_equal(getattr(again.schedules, name), getattr(tables.schedules, name))
    assert again.schedules.max_switches == tables.schedules.max_switches
    assert np.array_equal(again.generalized.best_input, tables.generalized.best_input)
    assert (tmp_path / "again.npz").read_bytes() == path.read_bytes()


def test_flipped_byte_is_refused(default_tables, tmp_path):
    _, path, _ = default_tables
    data = bytearray(path.read_bytes())
    # Flip a byte inside the policy member's data (not the zip directory).
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("policy_delta_bits.npy")
    data[info.header_offset + len(info.FileHeader()) + info.compress_size // 2] ^= 0x01
    bad = tmp_path / "flipped.npz"
    bad.write_bytes(bytes(data))
    with pytest.raises(TableFileError, match="checksum mismatch|corrupted"):
        load_tables(bad)


@pytest.mark.parametrize("keep_fraction", [0.0, 0.1, 0.5, 0.99])
def test_truncated_file_is_refused(default_tables, tmp_path, keep_fraction):
    _, path, _ = default_tables
    data = path.read_bytes()
    bad = tmp_path / "truncated.npz"
    bad.write_bytes(data[: int(len(data) * keep_fraction)])
    with pytest.raises(TableFileError):
        load_tables(bad)


def _rewrite_meta(path, out, edit):
    with np.load(path) as archive:
        contents = {k: archive[k] for k in archive.files}
    meta = json.loads(contents["meta"].tobytes())
    edit(meta)
    contents["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez_compressed(out, **contents)
    return out


def test_other_version_and_edited_metadata_are_refused(default_tables, tmp_path):
    _, path, _ = default_tables
    newer = _rewrite_meta(path, tmp_path / "v2.npz",
                          lambda m: m.update(version=FORMAT_VERSION + 1))
    with pytest.raises(TableFileError, match="version"):
        load_tables(newer)
    edited = _rewrite_meta(path, tmp_path / "dt.npz", lambda m: m.update(dt_cell_s=0.1))
    with pytest.raises(TableFileError, match="checksum"):
        load_tables(edited)
    with pytest.raises(TableFileError, match="no such table file"):
        load_tables(tmp_path / "missing.npz")


def test_mismatched_joints_model_or_period_are_refused(default_tables):
    tables, _, _ = default_tables
    assert tables.check_matches(joint_names=["pendulum_joint"], controller_period_s=0.01) == 1
    assert tables.check_matches(controller_period_s=0.005) == 2
    with pytest.raises(TableFileError, match="joints"):
        tables.check_matches(joint_names=["elbow"])
    with pytest.raises(TableFileError, match="model"):
        tables.check_matches(model=tables.model.with_params(payload_kg=1.0))
    with pytest.raises(TimingError, match="0.03"):
        tables.check_matches(controller_period_s=0.03)


def test_load_is_fast_enough_for_start_up(default_tables):
    # Not a benchmark (see `benchmark`); a guard against loading going pathological.
    _, path, _ = default_tables
    t0 = time.perf_counter()
    load_tables(path)
    assert time.perf_counter() - t0 < 1.0


def test_a_dense_file_of_the_retired_pipeline_is_refused_naming_version_and_command(tmp_path):
    """open_tables (the nodes' loader) refuses a file of the retired dense pipeline (format
    ``cell_mapping_tables``; its last version was 3), naming its version and the command that
    rebuilds it in the one format."""
    from cell_tables.pipeline.tablefile import (RETIRED_FORMAT_NAME, open_tables,
                                                write_checked_archive)
    DENSE_VERSION = 3
    old = write_checked_archive(tmp_path / "old.npz",
                                {"format": RETIRED_FORMAT_NAME, "version": DENSE_VERSION},
                                {"swath_mask": np.zeros(4, np.uint8)})
    with pytest.raises(TableFileError, match=rf"version {DENSE_VERSION}.*retired.*"
                                             rf"compile_tables --config"):
        open_tables(old)
