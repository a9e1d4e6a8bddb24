"""Errors of the CLI: one line on stderr, exit code 2, never a traceback (output paths it cannot
write; the one place where library errors are mapped)."""

from __future__ import annotations

import importlib
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from depthlabels.cli.main import cli
from depthlabels.errors import DatasetError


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


# -- the one place where library errors become exit code 2 -------------------------------------
@click.command("fail")
@click.argument("kind")
def _failing_command(kind):
    """Raises what KIND names, as a command's library call would."""
    if kind == "library":
        raise DatasetError("tables.json: sample 'abc': field 'x' missing")
    if kind == "os":
        raise PermissionError(13, "Permission denied", "/some/out.npz")
    if kind == "bug":
        raise RuntimeError("a bug, not a user's mistake")


@pytest.fixture()
def failing_command(monkeypatch):
    import depthlabels.cli.main as main_module

    monkeypatch.setitem(main_module.COMMANDS, "fail", (__name__, "_failing_command", "Fails."))


@pytest.mark.parametrize(("kind", "line"), [
    ("library", "error: tables.json: sample 'abc': field 'x' missing"),
    ("os", "error: /some/out.npz: Permission denied"),
])
def test_the_group_maps_library_and_os_errors_of_any_command(failing_command, kind, line):
    result = CliRunner().invoke(cli, ["fail", kind])
    assert result.exit_code == 2
    assert result.output.splitlines() == [line]


def test_a_bug_is_not_disguised_as_a_user_error(failing_command):
    result = CliRunner().invoke(cli, ["fail", "bug"])
    assert result.exit_code == 1 and isinstance(result.exception, RuntimeError)


def test_no_command_module_maps_errors_itself():
    """The mapping lives in LazyGroup.invoke only (commands stay thin)."""
    from depthlabels.cli.main import COMMANDS

    for module_name, _, _ in COMMANDS.values():
        source = Path(importlib.import_module(module_name).__file__).read_text()
        assert "except DepthLabelsError" not in source and "except OSError" not in source, module_name
