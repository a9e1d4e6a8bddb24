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


# -- every command: bad input is one line on stderr and exit code 2 ------------------------------
# (command, arguments, a piece of the expected message); in both, {nothing} is a path that does not
# exist, {folder} an empty folder (no tables, no store), {file} a text file, {tmp} a scratch folder,
# {data} a one-sample synthetic dataroot (v1.0-mini, no images)
BAD_INVOCATIONS = [
    ("targets", "", "Missing option '--info'"),
    ("targets", "--info {nothing} --out {tmp}/t.npz", "{nothing}"),
    ("targets", "--info {file} --out {tmp}/t.npz", "{file}"),
    ("targets", "--info {folder} --out {tmp}/t.npz", "is a directory"),
    ("targets", "--info {file} --out t.npz --preset nope", "'nope' is not one of"),
    ("targets", "--info {file} --out t.npz --targets radar", "unknown kind(s) ['radar']"),
    ("targets", "--info {file} --out t.npz --stride 8 --output-size 8x8", "not both"),
    ("targets", "--info {file} --out t.npz --output-size 8", "or 'HxW', got '8'"),
    ("targets", "--info {file} --out t.npz --index first", "'first' is not a valid integer"),
    ("demo", "--seed x", "'x' is not a valid integer"),
    ("demo", "--real-sample {nothing}", "does not exist"),
    ("synth", "", "Missing argument 'OUT'"),
    ("synth", "{tmp}/d --scenes 0", "--scenes"),
    ("precompute", "--out {tmp}/s.zarr", "Missing option '--dataroot'"),
    ("precompute", "--dataroot {nothing} --out {tmp}/s.zarr", "does not exist"),
    ("precompute", "--dataroot {folder} --version v1.0-mini --out {tmp}/s.zarr", "{folder}"),
    ("precompute", "--dataroot {folder} --out {tmp}/s.zarr --workers 0", "--workers"),
    ("precompute", "--dataroot {folder} --out {tmp}/s.zarr --image-size 0x9", "positive integer pixels or 'HxW', got '0x9'"),
    ("precompute", "--dataroot {data} --split all --out {tmp}/s.zarr --workers 2 --dask-scheduler tcp://127.0.0.1:1",
     "not both"),
    ("precompute", "--dataroot {data} --split all --out {tmp}/s.zarr --stride 8 --output-size 8x8", "not both"),
    ("precompute", "--dataroot {data} --out {tmp}/s.zarr", "choose one, or 'all'"),
    ("precompute", "--dataroot {data} --version v1.0-trainval --split all --out {tmp}/s.zarr", "v1.0-trainval"),
    ("precompute", "--dataroot {data} --split all --out {file}", "{file}"),
    ("precompute", "--dataroot {folder} --out {tmp}/s.zarr --targets objects,x", "unknown kind(s) ['x']"),
    ("inspect", "{nothing}", "{nothing}"),
    ("inspect", "{folder}", "{folder}"),
    ("inspect", "{folder} --tokens", "{folder}"),
    ("show", "{folder} --sample 0 --out {tmp}/x.png", "{folder}"),
    ("show", "{folder} --out {tmp}/x.png", "Missing option '--sample'"),
    ("show", "{folder} --sample 0 --out x.png --target bins", "'bins' is not one of"),
    ("show", "{folder} --sample 0 --out x.png --scale 10", "--scale"),
    ("eval", "", "Missing argument 'RESULTS'"),
    ("eval", "{file} --out {tmp}/e", "the ground truth is missing"),
    ("eval", "{file} --out {tmp}/e --gt {file} --dataroot {folder}", "not both"),
    ("eval", "{file} --out {tmp}/e --gt {nothing}", "{nothing}"),
    ("eval", "{file} --out {tmp}/e --dataroot {folder} --version v1.0-mini", "{folder}"),
    ("gt", "--out {tmp}/g.json", "Missing option '--dataroot'"),
    ("gt", "--dataroot {folder} --version v1.0-mini --out {tmp}/g.json", "{folder}"),
    ("gt", "--dataroot {data} --split nosuch --out {tmp}/g.json", "nosuch"),
    ("gt", "--dataroot {data} --out {folder}", "{folder}"),
    ("nosuch", "", "No such command 'nosuch'"),
]


@pytest.fixture(scope="module")
def tiny_dataroot(tmp_path_factory) -> Path:
    from depthlabels.data.synth import write_synthetic_dataset

    return write_synthetic_dataset(tmp_path_factory.mktemp("errors") / "root", scenes=1, samples=1, seed=3,
                                   images=False, results=False, sweeps=0)


@pytest.mark.parametrize(("command", "args", "needle"), BAD_INVOCATIONS,
                         ids=[f"{c}-{i}" for i, (c, _, _) in enumerate(BAD_INVOCATIONS)])
def test_every_error_path_is_one_line_and_exit_2(tmp_path, tiny_dataroot, command, args, needle):
    (tmp_path / "folder").mkdir()
    (tmp_path / "file.txt").write_text("not a pkl, not JSON, not a folder")
    paths = {"nothing": tmp_path / "nothing", "folder": tmp_path / "folder", "file": tmp_path / "file.txt",
             "tmp": tmp_path, "data": tiny_dataroot}
    result = CliRunner().invoke(cli, [command, *args.format(**paths).split()])
    assert result.exit_code == 2, (result.output, result.exception)
    assert result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert needle.format(**paths) in lines[0], lines[0]
    if needle.startswith("Missing"):  # click's usage errors say where the options are listed
        assert lines[0].endswith(f"(see `depthlabels {command} --help`)"), lines[0]


def test_the_error_table_covers_every_command():
    from depthlabels.cli.main import COMMANDS

    assert {command for command, _, _ in BAD_INVOCATIONS} >= set(COMMANDS)
