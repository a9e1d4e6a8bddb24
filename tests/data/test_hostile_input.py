"""Hostile input: crafted pickles, absurd nesting and integers, files that are not files."""

from __future__ import annotations

import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from depthlabels.data._files import MAX_INFO_BYTES, MAX_SPLIT_BYTES, MAX_TABLE_BYTES
from depthlabels.data.info_pickle import unpickle_info
from depthlabels.data.nuscenes import NuScenesTables
from depthlabels.data.splits import read_split_file
from depthlabels.errors import DatasetError
from tests.data._tiny_dataroot import VERSION as TINY_VERSION
from tests.data._tiny_dataroot import write_tiny_dataroot

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory) -> Path:
    return write_tiny_dataroot(tmp_path_factory.mktemp("hostile") / "root")


@pytest.fixture
def root(tiny_root, tmp_path) -> Path:
    copy = tmp_path / "root"
    shutil.copytree(tiny_root, copy)
    return copy


class _State:
    """Pickles as ``callable(*args)`` followed by BUILD ``state``: how numpy pickles dtypes and arrays."""

    def __init__(self, func, args, state):
        self.reduced = (func, args, state)

    def __reduce__(self):
        return self.reduced


def _reconstruct():
    from numpy._core.multiarray import _reconstruct

    return _reconstruct


def _object_array_from_raw_bytes() -> bytes:
    """An object dtype whose state clears its flags, filled with raw bytes: numpy would read them as pointers."""
    dtype = _State(np.dtype, ("O", False, True), (3, "|", None, None, None, 8, 8, 0))
    array = _State(_reconstruct(), (np.ndarray, (0,), b"b"), (1, (2,), dtype, False, b"\x41" * 16))
    return pickle.dumps({"data_list": [{"token": array}]}, protocol=2)  # the reader formats the token: SIGSEGV


def _run_loader(path: Path) -> subprocess.CompletedProcess:
    """load_info_pkl in a child process: a crash fails the test instead of killing pytest."""
    code = ("import sys\nfrom depthlabels.data.mmdet3d import load_info_pkl\nfrom depthlabels.errors import "
            "DatasetError\ntry:\n    load_info_pkl(sys.argv[1])\nexcept DatasetError as exc:\n    print(exc)\n")
    return subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=120,
                          cwd=str(REPO))


def test_object_array_of_raw_bytes_is_refused_not_a_crash(tmp_path):
    path = tmp_path / "crash.pkl"
    path.write_bytes(_object_array_from_raw_bytes())
    assert len(path.read_bytes()) < 300
    proc = _run_loader(path)
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])  # -11 = SIGSEGV
    assert "object dtype" in proc.stdout and "refused" in proc.stdout, proc.stdout


def test_dtype_state_other_than_numpys_is_refused(tmp_path):
    dtype = _State(np.dtype, ("f8", False, True), (3, "<", None, None, None, 64, 8, 0))  # item size 64
    array = _State(_reconstruct(), (np.ndarray, (0,), b"b"), (1, (1,), dtype, False, b"\0" * 64))
    path = tmp_path / "state.pkl"
    path.write_bytes(pickle.dumps([array], protocol=2))
    with pytest.raises(DatasetError, match=r"state\.pkl: a dtype state .* other than numpy's own.*refused"):
        unpickle_info(path)
    plain_object = tmp_path / "object.pkl"
    plain_object.write_bytes(pickle.dumps({"names": np.array(["car", None], dtype=object)}))
    with pytest.raises(DatasetError, match="object dtype"):
        unpickle_info(plain_object)


@pytest.mark.parametrize("protocol", range(0, pickle.HIGHEST_PROTOCOL + 1))
def test_plain_arrays_and_scalars_still_load(tmp_path, protocol):
    value = {
        "f32": np.arange(6, dtype=np.float32).reshape(2, 3), "i64": np.array([-1, 2**40]), "b": np.array([True]),
        "u": np.array(["car", "pedestrian"]), "s": np.array([b"ab"]), "big_endian": np.arange(3, dtype=">f8"),
        "fortran": np.asfortranarray(np.arange(6.0).reshape(2, 3)), "zero_d": np.array(2.5), "empty": np.zeros((0, 7)),
        "record": np.zeros(2, dtype=[("x", "<f4"), ("n", "<i8")]), "scalar": np.float64(1.25), "text": np.str_("a"),
        "nested": [{"t": (1, np.int32(3))}], "set": {1, 2},
    }
    path = tmp_path / "ok.pkl"
    path.write_bytes(pickle.dumps(value, protocol=protocol))
    loaded = unpickle_info(path)
    assert loaded.keys() == value.keys()
    for key in ("f32", "i64", "b", "u", "s", "big_endian", "fortran", "zero_d", "empty", "record"):
        assert type(loaded[key]) is np.ndarray, key
        assert loaded[key].dtype.newbyteorder("=") == value[key].dtype.newbyteorder("="), key  # numpy may swap
        np.testing.assert_array_equal(loaded[key], value[key])
    assert loaded["scalar"] == 1.25 and loaded["text"] == "a" and loaded["nested"] == [{"t": (1, 3)}]
    assert loaded["set"] == {1, 2}


def test_deeply_nested_pickle_is_one_error(tmp_path):
    depth = 100_000
    path = tmp_path / "deep.pkl"
    path.write_bytes(b"\x80\x02" + b"]" * depth + b"a" * (depth - 1) + b".")
    with pytest.raises(DatasetError, match=r"deep\.pkl: nested deeper than 100 levels"):
        unpickle_info(path)


def _edit_first_record(root: Path, table: str, insert: str) -> None:
    path = root / TINY_VERSION / f"{table}.json"
    text = path.read_text()
    path.write_text(text.replace("{", "{" + insert + ", ", 1))


@pytest.mark.parametrize("table", ["sample", "sample_data", "ego_pose", "sample_annotation"])
def test_tables_nested_100000_deep_are_one_error(root, table):
    _edit_first_record(root, table, '"junk": ' + "[" * 100_000 + "]" * 100_000)
    with pytest.raises(DatasetError, match=f"{table}\\.json: table '{table}': values nested too deeply"):
        NuScenesTables(root, TINY_VERSION)


@pytest.mark.parametrize("table, field", [("sample", "timestamp"), ("sample_annotation", "num_lidar_pts"),
                                          ("sample_data", "width")])
def test_integers_beyond_int64_are_one_error(root, table, field):
    _edit_first_record(root, table, f'"{field}": 1' + "0" * 30)
    with pytest.raises(DatasetError, match=f"{table}\\.json: record .* field '{field}': Expected `int` <= "):
        NuScenesTables(root, TINY_VERSION)


def _load_in_child(code: str) -> subprocess.CompletedProcess:
    """Run ``code`` in a child with a timeout: reading a FIFO would block forever."""
    return subprocess.run([sys.executable, "-c", "from depthlabels.errors import DatasetError\ntry:\n    " + code
                           + "\nexcept DatasetError as exc:\n    print(exc)\n"], capture_output=True, text=True,
                          timeout=120, cwd=str(REPO))


def test_tables_that_are_not_regular_files_are_refused(root):
    table = root / TINY_VERSION / "sample.json"
    table.unlink()
    table.symlink_to("/dev/zero")
    with pytest.raises(DatasetError, match=r"sample\.json: table 'sample' is a device, not a regular file"):
        NuScenesTables(root, TINY_VERSION)
    table.unlink()
    os.mkfifo(table)
    proc = _load_in_child(f"from depthlabels.data.nuscenes import NuScenesTables; NuScenesTables({str(root)!r})")
    assert proc.returncode == 0 and "table 'sample' is a FIFO, not a regular file" in proc.stdout, proc


def test_pkls_and_split_files_that_are_not_regular_files_are_refused(tmp_path, root):
    fifo = tmp_path / "infos.pkl"
    os.mkfifo(fifo)
    proc = _load_in_child(f"from depthlabels.data.mmdet3d import load_info_pkl; load_info_pkl({str(fifo)!r})")
    assert proc.returncode == 0 and "info pkl is a FIFO, not a regular file" in proc.stdout, proc
    with pytest.raises(DatasetError, match="info pkl is a device"):
        unpickle_info("/dev/zero")
    tables = NuScenesTables(root, TINY_VERSION)
    with pytest.raises(DatasetError, match="split file is a device"):
        tables.sample_tokens(Path("/dev/zero"))


def test_files_beyond_the_size_limit_are_refused(root, tmp_path):
    table = root / TINY_VERSION / "ego_pose.json"
    with open(table, "r+b") as f:  # sparse: no disk used, nothing read
        f.truncate(MAX_TABLE_BYTES + 1)
    with pytest.raises(DatasetError, match=rf"ego_pose\.json: table 'ego_pose' of {MAX_TABLE_BYTES + 1} bytes is "
                                           rf"beyond the limit of {MAX_TABLE_BYTES} bytes"):
        NuScenesTables(root, TINY_VERSION)
    pkl = tmp_path / "big.pkl"
    with open(pkl, "wb") as f:
        f.truncate(MAX_INFO_BYTES + 1)
    with pytest.raises(DatasetError, match="info pkl of .* bytes is beyond the limit"):
        unpickle_info(pkl)
    split = tmp_path / "split.txt"
    with open(split, "wb") as f:
        f.truncate(MAX_SPLIT_BYTES + 1)
    with pytest.raises(DatasetError, match="split file of .* bytes is beyond the limit"):
        read_split_file(split)


def test_reading_allocates_the_file_not_the_limit(tmp_path):
    import tracemalloc

    from depthlabels.data._files import read_regular

    path = tmp_path / "t.json"
    path.write_bytes(b"[]")
    tracemalloc.start()
    try:
        assert read_regular(path, "table", MAX_TABLE_BYTES) == b"[]"
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20  # not MAX_TABLE_BYTES (16 GiB) reserved for a 2-byte file
