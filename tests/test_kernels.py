"""The kernels subpackage: its layering, its codes, and a cache that is never stale and never fatal."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import depthlabels
from depthlabels import config
from depthlabels._kernels.constants import MODE_CODE, PIXEL_CODE, RULE_CODE

PACKAGE = Path(depthlabels.__file__).resolve().parent
KERNELS = PACKAGE / "_kernels"
CORE_WRAPPERS = ("boxes", "raster", "discretize", "targets", "geometry", "config", "_parse")


def _imports(path: Path) -> list[tuple[int, str]]:
    """(relative level, module) of every import statement in a file."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [(0, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            found.append((node.level, node.module or ""))
    return found


def test_codes_cover_the_option_names():
    assert set(RULE_CODE) == set(config.RULES) - {"devkit"}
    assert set(PIXEL_CODE) == set(config.PIXEL_RULES)
    assert set(MODE_CODE) == set(config.MODES)
    for codes in (RULE_CODE, PIXEL_CODE, MODE_CODE):
        assert sorted(codes.values()) == list(range(len(codes)))


def test_kernels_import_nothing_of_the_package():
    """A kernel module imports numpy, numba, the standard library and its siblings: never depthlabels."""
    for path in KERNELS.glob("*.py"):
        for level, module in _imports(path):
            assert level <= 1, f"{path.name} imports from outside _kernels: {'.' * level}{module}"
            assert not module.startswith("depthlabels"), f"{path.name} imports {module}"


def test_constants_import_no_numba():
    code = ("import sys; import depthlabels._kernels.constants, depthlabels.discretize, depthlabels.config; "
            "print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


@pytest.mark.parametrize("name", CORE_WRAPPERS)
def test_no_kernel_outside_the_kernels(name):
    """The core's wrappers hold no numba code of their own."""
    text = (PACKAGE / f"{name}.py").read_text()
    assert "njit" not in text and "prange" not in text
    assert all(module.split(".")[0] != "numba" for level, module in _imports(PACKAGE / f"{name}.py") if level == 0)


def test_no_compiled_code_outside_the_kernels():
    """All numba code of the package (core and eval alike) lives in ``_kernels``: no module
    elsewhere imports numba or the ``kernel`` decorator (so the all-sources cache stamp covers
    every kernel a kernel can call)."""
    offenders = []
    for path in PACKAGE.rglob("*.py"):
        if KERNELS in path.parents:
            continue
        for level, module in _imports(path):
            if (level == 0 and module.split(".")[0] == "numba") or module.endswith("_kernels.jit"):
                offenders.append(f"{path.relative_to(PACKAGE)}: {'.' * level}{module}")
    assert not offenders, offenders


def test_every_kernel_uses_the_kernel_decorator():
    for path in KERNELS.glob("*.py"):
        assert "numba.njit(" not in path.read_text() or path.name == "jit.py", path.name
    for path in PACKAGE.rglob("*.py"):
        if path != KERNELS / "jit.py":
            assert "cache=True" not in path.read_text(), f"{path}: use _kernels.jit.kernel, not numba's cache=True"


def _copy_package(tmp_path: Path) -> Path:
    """A copy of the package (no caches) under tmp_path; returns the directory to put on sys.path."""
    root = tmp_path / "site"
    shutil.copytree(PACKAGE, root / "depthlabels", ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    return root


def _run(root: Path, code: str, **env: str) -> subprocess.CompletedProcess:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_CACHE")}
    clean.update(PYTHONPATH=str(root), PYTHONDONTWRITEBYTECODE="1", **env)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=clean, cwd=root)


# box_depth of the fused kernel: it comes from centre_depth, a callee in another file (_kernels/boxes.py)
_FUSED = """
import numpy as np, depthlabels as dl
from depthlabels._kernels.targets import targets_kernel
assert dl.__file__.startswith({root!r}), dl.__file__
K = np.array([[1000., 0, 800], [0, 1000, 450], [0, 0, 1]])
cam = dl.intrinsics_4x4(K) @ dl.transform_matrix(np.array([[0., -1, 0], [0, 0, -1], [1, 0, 0]]), [0, 0, 0])
t = dl.object_depth_targets(np.array([[10., 0, 0, 4, 2, 1.5, 0]]), [cam], (900, 1600))
print(float(t.box_depth[0, 0]), sum(targets_kernel.stats.cache_hits.values()), sum(targets_kernel.stats.cache_misses.values()))
"""


@pytest.mark.slow
def test_editing_a_callee_reaches_its_cached_caller(tmp_path):
    root = _copy_package(tmp_path)
    code = _FUSED.format(root=str(root))
    first = _run(root, code)
    assert first.returncode == 0, first.stderr
    assert first.stdout.split() == ["10.0", "0", "1"]  # compiled
    second = _run(root, code)
    assert second.stdout.split() == ["10.0", "1", "0"], second.stderr  # loaded from the cache
    callee = root / "depthlabels" / "_kernels" / "boxes.py"
    text = callee.read_text()
    body = "    return cams[m, 2, 0] * points[n, 0]"
    assert text.count(body) == 1
    callee.write_text(text.replace(body, "    return 1.0 + cams[m, 2, 0] * points[n, 0]"))
    third = _run(root, code)
    assert third.returncode == 0, third.stderr
    assert third.stdout.split() == ["11.0", "0", "1"]  # the caller was recompiled with the new callee


def test_no_writable_cache_directory_falls_back_to_memory(tmp_path):
    """Package directory and HOME unusable: kernels compile in memory, with one warning.

    Running as root, chmod does not stop writes, so both directories are made impossible to
    create instead: ``_kernels/__pycache__`` is a plain file, and HOME / XDG_CACHE_HOME lie below
    a plain file. A plain ``numba.njit(cache=True)`` function in the same place is checked to fail
    (numba's ``no locator available``), so the setup is the one that breaks numba's own cache.
    """
    root = _copy_package(tmp_path)
    kernels = root / "depthlabels" / "_kernels"
    (kernels / "__pycache__").write_text("not a directory")
    (kernels / "plain_numba.py").write_text(
        "import numba\n\n\n@numba.njit(cache=True)\ndef twice(x):\n    return 2 * x\n")
    blocker = tmp_path / "blocker"
    blocker.write_text("not a directory")
    if os.geteuid() != 0:
        kernels.chmod(0o555)  # and read-only, as an installed package is for a user
    code = f"""
import numpy as np, depthlabels as dl
assert dl.__file__.startswith({str(root)!r}), dl.__file__
print(dl.points_in_boxes([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]], [[0, 0, 0, 2, 1, 1, 0.0]]).tolist())
print(dl.discretize(np.array([0.0, 30.0]), "lid", 1e-3, 61.2, 64).tolist())
try:
    import depthlabels._kernels.plain_numba
except RuntimeError as exc:
    print("plain numba:", exc)
"""
    try:
        proc = _run(root, code, HOME=str(blocker / "home"), XDG_CACHE_HOME=str(blocker / "cache"))
    finally:
        kernels.chmod(0o755)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[:2] == ["[0, -1]", "[64, 44]"]
    assert "no locator available" in lines[2]
    assert proc.stderr.count("no writable numba cache directory") == 1, proc.stderr
