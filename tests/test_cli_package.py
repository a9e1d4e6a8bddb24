"""How the CLI is installed: as ``depthlabels.cli``, never as a top-level ``cli`` module.

The repository keeps the click application in ``cli/``; pyproject.toml maps it to
``depthlabels.cli``. A wheel is built from a copy of the sources and inspected: it must hold
every module and data file of ``depthlabels/`` and ``cli/`` at its installed path and nothing
at the top level but ``depthlabels/``; unpacked, ``import depthlabels.cli.main`` works and
``import cli`` does not.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "depthlabels", "cli")


BUILD_DEBRIS = (".pyc", ".nbi", ".nbc")  # bytecode and numba caches, never shipped


def _installed_files() -> set[str]:
    """Paths a wheel must hold: every file of depthlabels/ as is and of cli/ under depthlabels/cli/
    (modules and package data alike)."""
    wanted = set()
    for top, prefix in (("depthlabels", "depthlabels"), ("cli", "depthlabels/cli")):
        for path in (REPO / top).rglob("*"):
            if path.is_file() and "__pycache__" not in path.parts and path.suffix not in BUILD_DEBRIS:
                wanted.add(f"{prefix}/{path.relative_to(REPO / top).as_posix()}")
    return wanted


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built (no isolation, no dependencies) from a copy of the sources, so that the
    build leaves no build/ or *.egg-info in the repository."""
    base = tmp_path_factory.mktemp("wheel")
    src = base / "src"
    src.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", *(f"*{suffix}" for suffix in BUILD_DEBRIS))
    for name in SOURCES:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, src / name, ignore=ignore)
        else:
            shutil.copy2(REPO / name, src / name)
    out = base / "dist"
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                           "--no-index", "-w", str(out), str(src)], capture_output=True, text=True)
    assert proc.returncode == 0, f"the wheel build needs setuptools>=77 and wheel here (make install):\n{proc.stderr}"
    (path,) = out.glob("depthlabels-*.whl")
    return path


def test_wheel_has_no_top_level_cli(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    tops = {name.split("/")[0] for name in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"depthlabels"}
    top_level = next(n for n in names if n.endswith(".dist-info/top_level.txt"))
    assert zipfile.ZipFile(wheel).read(top_level).decode().split() == ["depthlabels"]
    entry_points = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert "depthlabels = depthlabels.cli.main:main" in zipfile.ZipFile(wheel).read(entry_points).decode()


def test_wheel_holds_every_module_and_data_file(wheel):
    """A subpackage missing from pyproject.toml's explicit `packages` list fails here."""
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = sorted(_installed_files() - names)
    assert not missing, f"not in the wheel (add the package to [tool.setuptools] packages): {missing}"


def test_unpacked_wheel_imports_depthlabels_cli_not_cli(wheel, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    work = tmp_path / "elsewhere"  # not the repository: its cli/ folder must not be on sys.path
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}
    code = ("import depthlabels.cli.main as m, depthlabels as d; print(m.__file__); print(d.__file__)\n"
            "try:\n    import cli\nexcept ModuleNotFoundError:\n    print('no cli')\n"
            "else:\n    print('cli at', cli.__file__)\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=work, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    cli_file, package_file, cli_import = proc.stdout.strip().splitlines()
    assert Path(cli_file) == site / "depthlabels" / "cli" / "main.py"
    assert Path(package_file) == site / "depthlabels" / "__init__.py"
    assert cli_import == "no cli"
    version = subprocess.run([sys.executable, "-m", "depthlabels", "--version"], cwd=work, env=env,
                             capture_output=True, text=True)
    assert version.returncode == 0 and "depthlabels" in version.stdout, version.stderr


def test_installed_distribution_maps_depthlabels_cli_to_cli_folder(tmp_path):
    """The development install (editable) serves depthlabels.cli from the repository's cli/ and
    puts no top-level `cli` on the path."""
    code = ("import importlib.util, depthlabels.cli.main as m; print(m.__file__); "
            "print(importlib.util.find_spec('cli'))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    cli_file, cli_spec = proc.stdout.strip().splitlines()
    assert Path(cli_file) == REPO / "cli" / "main.py"
    assert cli_spec == "None"


def test_python_m_depthlabels_runs_the_cli(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "depthlabels", "--help"], cwd=tmp_path, capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("Usage: depthlabels ") and "precompute" in proc.stdout
    bad = subprocess.run([sys.executable, "-m", "depthlabels", "targets", "--info", str(tmp_path / "none.pkl"),
                          "--out", str(tmp_path / "t.npz")], cwd=tmp_path, capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("error: ") and "none.pkl" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
