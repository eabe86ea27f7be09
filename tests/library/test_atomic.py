"""sb3_dsr.common.atomic: a write that fails leaves the old file and no temporary; links and copies replace
atomically; temporary names are recognisable (a resumed run deletes them)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from sb3_dsr.common.atomic import (
    atomic_path,
    copy_atomic,
    is_temporary,
    link_or_copy_atomic,
    temporary_path,
    write_json_atomic,
    write_text_atomic,
)


def test_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "state.json"
    write_json_atomic(target, {"step": 1})
    with pytest.raises(RuntimeError, match="killed"), atomic_path(target) as tmp:
        tmp.write_text('{"step": 2, "half')
        raise RuntimeError("killed while writing")
    assert json.loads(target.read_text()) == {"step": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"]


def test_temporary_names_keep_the_suffix_writers_append_and_are_recognised(tmp_path):
    tmp = temporary_path(tmp_path / "model", ".zip")
    assert tmp.name == f".model.zip.tmp-{os.getpid()}.zip" and is_temporary(tmp)
    assert not is_temporary(tmp_path / "model.zip") and not is_temporary(tmp_path / ".hidden")
    with atomic_path(tmp_path / "evaluations.npz", ".npz") as tmp_npz:
        np.savez(str(tmp_npz), results=np.arange(3))  # NumPy keeps a name that ends in .npz
    with np.load(tmp_path / "evaluations.npz") as data:
        np.testing.assert_array_equal(data["results"], np.arange(3))
    assert not [p for p in tmp_path.iterdir() if is_temporary(p)]


def test_link_or_copy_replaces_the_destination_and_survives_the_source_being_replaced(tmp_path):
    source, destination = tmp_path / "best_model.zip", tmp_path / ".snapshot.zip"
    write_text_atomic(source, "first")
    write_text_atomic(destination, "stale")
    link_or_copy_atomic(source, destination)
    assert destination.read_text() == "first"
    link_or_copy_atomic(source, destination)  # already the same file: nothing to do, nothing left behind
    write_text_atomic(source, "second")  # writers replace files by renaming, so the snapshot keeps "first"
    assert destination.read_text() == "first"
    copy_atomic(source, tmp_path / "copy" / "best.zip")
    assert (tmp_path / "copy" / "best.zip").read_text() == "second"
    assert not [p for p in tmp_path.rglob("*") if is_temporary(p)]
