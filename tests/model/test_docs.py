"""docs/model.md's training example runs as written (at a small size): the test reads it from the doc."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.model._torch import import_torch

torch = import_torch()

DOC = Path(__file__).resolve().parents[2] / "docs" / "model.md"
SIZES = re.compile(r"^OUT, SCENES, SAMPLES, IMAGE_SIZE, STEPS = .*  # the sizes$", re.MULTILINE)


def training_example() -> str:
    """The first python block under the doc's "Training the depth branch" heading."""
    text = DOC.read_text()
    section = text[text.index("## Training the depth branch"):]
    match = re.search(r"```python\n(.*?)```", section, re.DOTALL)
    assert match, f"{DOC}: no python block in the training section"
    return match.group(1)


def test_training_example_runs(tmp_path, capsys, monkeypatch):
    code = training_example()
    for step in ("loss.backward()", "optimizer.step()", "optimizer.zero_grad()"):
        assert step in code, f"the example lost {step}"
    assert len(SIZES.findall(code)) == 1, "the example's sizes line changed: update SIZES here"
    small = f"OUT, SCENES, SAMPLES, IMAGE_SIZE, STEPS = {str(tmp_path)!r}, 1, 2, (64, 176), 2  # the sizes"
    monkeypatch.setattr(torch, "set_num_threads", lambda n: None)  # leave the test session's threads alone
    exec(compile(SIZES.sub(small, code), str(DOC), "exec"), {"__name__": "docs_example"})
    printed = capsys.readouterr().out
    match = re.search(r"^2 steps of 2x6 images: [0-9.]+ s a step, loss ([0-9.]+)$", printed, re.MULTILINE)
    assert match, printed
    assert 0.0 < float(match.group(1)) < 100.0
    assert (tmp_path / "train.zarr").is_dir()
