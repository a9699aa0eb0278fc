"""Atomic files and folders, the overwrite rule, .npy bytes."""

import io

import numpy as np
import pytest

from sst_core.atomic import (
    atomic_folder,
    atomic_path,
    atomic_write_bytes,
    check_target,
    npy_bytes,
)
from sst_core.errors import InputError


def error(e, path, words):
    text = str(e.value)
    assert text.startswith(str(path)) and words in text and "\n" not in text


def test_atomic_path_context_manager(tmp_path):
    target = tmp_path / "sub" / "corpus.npz"
    with atomic_path(target) as part:
        assert part.parent == target.parent and part.name.endswith(".npz")
        np.savez(part, x=np.arange(3))
        assert not target.exists()
    np.testing.assert_array_equal(np.load(target)["x"], np.arange(3))
    with pytest.raises(RuntimeError), atomic_path(target, force=True) as part:
        part.write_bytes(b"partial")
        raise RuntimeError("crash")
    assert np.load(target)["x"].tolist() == [0, 1, 2]
    assert [p.name for p in target.parent.iterdir()] == ["corpus.npz"]
    with pytest.raises(InputError) as e:
        atomic_write_bytes(tmp_path / "sub", b"x", force=True)
    error(e, tmp_path / "sub", "is a folder")


def test_check_target_is_the_one_overwrite_rule(tmp_path):
    path = tmp_path / "report.md"
    check_target(path, force=False)  # missing: fine
    path.write_text("x")
    with pytest.raises(InputError) as e:
        check_target(path, force=False)
    error(e, path, "exists; pass --force to overwrite")
    check_target(path, force=True)
    with pytest.raises(InputError) as e:
        check_target(tmp_path, force=True)
    error(e, tmp_path, "is a folder")


def test_atomic_folder_replaces_only_when_complete(tmp_path):
    out = tmp_path / "out"
    with atomic_folder(out) as staging:
        (staging / "a.txt").write_text("1")
    assert (out / "a.txt").read_text() == "1"
    with pytest.raises(InputError):
        with atomic_folder(out):
            pass
    with pytest.raises(RuntimeError), atomic_folder(out, force=True) as staging:
        (staging / "b.txt").write_text("2")
        raise RuntimeError("crash")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert sorted(p.name for p in out.iterdir()) == ["a.txt"]


def test_npy_bytes_round_trip_in_c_order():
    array = np.arange(12, dtype=np.float32).reshape(3, 4).T  # not C-contiguous
    back = np.load(io.BytesIO(npy_bytes(array)), allow_pickle=False)
    np.testing.assert_array_equal(back, array)
    assert back.flags["C_CONTIGUOUS"] and npy_bytes(array) == npy_bytes(array.copy())
