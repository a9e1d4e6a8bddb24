"""``precompute --dask-scheduler`` with a bad or unreachable address: one line, exit 2, in seconds.

Each command runs as a process under a generous subprocess timeout (a guard against the old
hang, not a timed assertion).
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from depthlabels._dask import check_scheduler_address, connect_client
from depthlabels.errors import ConfigError



@pytest.mark.parametrize(("address", "message"), [
    ("not an address", "not a scheduler address such as tcp://host:8786"),
    ("tcp://scheduler", "not a scheduler address such as tcp://host:8786 (missing port number"),
    ("nope://host:8786", "not a scheduler address"),
    ("tcp://127.0.0.1:99999", "port 99999 is outside 1-65535"),
    ("tcp://127.0.0.1:1", "cannot connect to 127.0.0.1:1 (Connection refused); is the scheduler running there?"),
])
def test_bad_addresses_are_refused(address, message):
    for check in (check_scheduler_address, connect_client):
        with pytest.raises(ConfigError, match=f"^dask_scheduler {address!r}: .*") as info:
            check(address, timeout_s=5.0)
        assert message in str(info.value)


@pytest.fixture(scope="module")
def dataroot(tmp_path_factory):
    from depthlabels.data.synth import write_synthetic_dataset

    return write_synthetic_dataset(tmp_path_factory.mktemp("dask") / "root", scenes=1, samples=2, seed=1,
                                   images=False, results=False, sweeps=0)


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:1", "127.0.0.1", "tcp:/127.0.0.1:8786"])
def test_precompute_with_a_bad_scheduler_fails_with_one_line(dataroot, tmp_path, address):
    args = [sys.executable, "-m", "depthlabels", "precompute", "--dataroot", str(dataroot), "--version", "v1.0-mini",
            "--split", "all",
            "--out", str(tmp_path / "s.zarr"), "--dask-scheduler", address, "--quiet"]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"error: dask_scheduler {address!r}: ")
    assert proc.stdout == ""


def test_a_bad_scheduler_fails_before_anything_is_read_or_written(tmp_path):
    """The address is checked first: no dataroot is read (it does not even exist) and no store made."""
    from depthlabels.precompute import precompute

    with pytest.raises(ConfigError, match="^dask_scheduler 'tcp://127.0.0.1:1': cannot connect"):
        precompute(tmp_path / "no-dataroot", "v1.0-mini", tmp_path / "s.zarr", dask_scheduler="tcp://127.0.0.1:1")
    assert not (tmp_path / "s.zarr").exists()
