"""Output paths the CLI cannot write: one line, exit code 2, never a traceback."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from depthlabels.cli.main import cli


@pytest.fixture()
def blocker(tmp_path):
    """A plain file where the commands expect a folder."""
    path = tmp_path / "afile"
    path.write_text("not a folder")
    return path


def _assert_exit_2(result, *needles):
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    assert result.output.strip().splitlines()[-1].startswith("error: ")
    for needle in needles:
        assert needle in result.output


def test_demo_into_a_file(blocker):
    _assert_exit_2(CliRunner().invoke(cli, ["demo", "--out", str(blocker / "out")]), str(blocker))


def test_synth_into_a_file(blocker):
    _assert_exit_2(CliRunner().invoke(cli, ["synth", str(blocker / "root"), "--scenes", "1", "--samples", "1"]),
                   str(blocker))


def test_targets_png_unwritable(mmdet3d_demo_dir, tmp_path, blocker):
    pkl = next(mmdet3d_demo_dir.glob("*.pkl"))
    args = ["targets", "--info", str(pkl), "--out", str(tmp_path / "t.npz")]
    _assert_exit_2(CliRunner().invoke(cli, args + ["--png", str(blocker / "x.png")]), "x.png")
    _assert_exit_2(CliRunner().invoke(cli, args + ["--png", str(tmp_path / "x.xyz")]), "suffix")
    _assert_exit_2(CliRunner().invoke(cli, ["targets", "--info", str(pkl), "--out", str(blocker / "t.npz")]),
                   str(blocker))
