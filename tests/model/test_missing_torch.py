"""Without torch, ``import depthlabels`` works and ``import depthlabels.model`` names the missing extra."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import json, sys
    sys.modules["torch"] = None  # every later `import torch` raises ImportError, as if it were not installed
    import numpy as np
    import depthlabels as dl
    from depthlabels.testing import camera_rig, demo_boxes

    out = {"torch_blocked": sys.modules.get("torch", "absent") is None}
    lidar2img, _, _ = camera_rig((900, 1600))
    boxes, _ = demo_boxes()
    t = dl.object_depth_targets(boxes, lidar2img, (900, 1600), dl.DepthConfig())
    out["core_fg_cells"] = int(t.fg.sum())
    try:
        import depthlabels.model  # noqa: F401
    except dl.MissingExtraError as exc:
        out.update(error=type(exc).__name__, message=str(exc), extra=exc.extra, module=exc.module,
                   is_import_error=isinstance(exc, ImportError), is_library_error=isinstance(exc, dl.DepthLabelsError))
    print(json.dumps(out))
    """
)


def test_model_without_torch_names_the_extra():
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["torch_blocked"] is True
    assert out["core_fg_cells"] > 0  # the core library works without torch
    assert out["error"] == "MissingExtraError"
    assert out["extra"] == "model" and out["module"] == "torch"
    assert out["is_import_error"] and out["is_library_error"]
    assert "depthlabels[model]" in out["message"] and "torch" in out["message"]
    assert "depthlabels.model" in out["message"]
