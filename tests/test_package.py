"""Package hygiene: a light import, the public API, the CLI's help and version."""

from __future__ import annotations

import subprocess
import sys

import pytest
from click.testing import CliRunner

import depthlabels as dl
from depthlabels.cli.main import COMMANDS, cli


def test_import_is_light():
    code = "import sys, depthlabels; print(sorted(m for m in ('numba', 'zarr', 'click', 'torch', 'shapely', 'matplotlib') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"


def test_public_api_resolves():
    for name in dl.__all__:
        assert getattr(dl, name) is not None, name
    assert callable(dl.discretize)  # the function, not the submodule of the same name
    with pytest.raises(AttributeError):
        dl.not_a_name  # noqa: B018


def test_version_and_help():
    runner = CliRunner()
    out = runner.invoke(cli, ["--version"])
    assert out.exit_code == 0 and dl.__version__ in out.output
    out = runner.invoke(cli, ["--help"])
    assert out.exit_code == 0
    for name in COMMANDS:
        assert name in out.output


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_has_help(name):
    out = CliRunner().invoke(cli, [name, "--help"])
    assert out.exit_code == 0, out.output
    assert "Usage:" in out.output and "--help" in out.output


def test_demo_writes_pngs(tmp_path):
    out = CliRunner().invoke(cli, ["demo", "--out", str(tmp_path)])
    assert out.exit_code == 0, out.output
    pngs = sorted(tmp_path.glob("*.png"))
    assert len(pngs) >= 4 and all(p.stat().st_size > 5000 for p in pngs)
    assert str(pngs[0]) in out.output


def test_console_script_maps_library_errors_to_exit_2(tmp_path):
    exe = [sys.executable, "-c", "from depthlabels.cli.main import main; main()"]
    proc = subprocess.run(exe + ["targets", "--info", str(tmp_path / "missing.pkl"), "--out", str(tmp_path / "x.npz")],
                          capture_output=True, text=True)
    assert proc.returncode == 2, proc.stderr
    assert "missing.pkl" in proc.stderr and "Traceback" not in proc.stderr
