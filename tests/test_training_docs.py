"""docs/training.md: its three recipes run as written, at a small size (the code is read from the doc)."""

from __future__ import annotations

import re
from pathlib import Path


DOC = Path(__file__).resolve().parents[1] / "docs" / "training.md"
SIZES = re.compile(r"^(OUT, [A-Z_, ]+) = .*  # the sizes$", re.MULTILINE)


def recipe(heading: str) -> str:
    """The python block of the section whose heading starts with ``heading``."""
    text = DOC.read_text()
    start = text.index(f"## {heading}")
    end = text.find("\n## ", start + 1)
    match = re.search(r"```python\n(.*?)```", text[start:end if end > 0 else None], re.DOTALL)
    assert match, f"{DOC}: no python block under {heading!r}"
    return match.group(1)


def run(code: str, sizes: str, tmp_path: Path) -> None:
    found = SIZES.findall(code)
    assert len(found) == 1, "a recipe's sizes line changed: update the test"
    small = f"{found[0]} = {str(tmp_path)!r}, {sizes}  # the sizes"
    exec(compile(SIZES.sub(small, code), str(DOC), "exec"), {"__name__": "docs_recipe"})


def test_mmdet3d_recipe(tmp_path, capsys):
    run(recipe("Recipe 1"), "1, 2", tmp_path)
    out = capsys.readouterr().out
    assert re.search(r"DepthTargetsTransform\(.*\) \(6, 20, 50\) fg 0\.\d+", out), out  # crossdtr: floor(320/16)


def test_store_recipe(tmp_path, capsys):
    run(recipe("Recipe 2"), "1, 4, (64, 176)", tmp_path)
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 and all(line.startswith("(2, 6, 3, 64, 176) (2, 6, 4, 11) fg ") for line in out), out


def test_online_recipe(tmp_path, capsys):
    run(recipe("Recipe 3"), "1, 4, 0", tmp_path)
    out = capsys.readouterr().out.splitlines()
    assert out == [f"{e} (2, 6, 3, 320, 800) (2, 6, 20, 50) (2, 3, 3)" for e in (0, 0, 1, 1)], out
