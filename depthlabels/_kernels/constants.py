"""numpy-only layout constants and the integer codes kernels take for named options.

numba freezes module globals into compiled code, so these are the only globals kernels read.
The names behind the codes are the package's option values (``config.RULES``, ``config.PIXEL_RULES``,
``config.MODES``); tests/test_kernels.py checks that every name has its code.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CORNER_SIGNS", "BOX_EDGES", "RULE_CODE", "PIXEL_CODE", "MODE_CODE"]

#: Corner signs (8, 3) along (l, w, h), nuscenes-devkit ``Box.corners()`` order: 0-3 front face (+x), 4-7 back face.
CORNER_SIGNS = np.array(
    [
        [1, 1, 1, 1, -1, -1, -1, -1],  # x · l/2
        [1, -1, -1, 1, 1, -1, -1, 1],  # y · w/2
        [1, 1, -1, -1, 1, 1, -1, -1],  # z · h/2
    ],
    dtype=np.float64,
).T  # (8, 3)
CORNER_SIGNS.flags.writeable = False

#: The 12 edges (12, 2) of a box as corner-index pairs (front face, back face, front-to-back).
BOX_EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]],
    dtype=np.int64,
)
BOX_EDGES.flags.writeable = False

#: 2D-box rule name -> kernel code (the ``devkit`` rule is shapely, not a kernel).
RULE_CODE = {"exact": 0, "corners": 1, "crossdtr": 2}

#: Pixel rule name -> kernel code (which cells a 2D box covers).
PIXEL_CODE = {"center": 0, "overlap": 1, "truncate": 2}

#: Discretization mode name -> kernel code.
MODE_CODE = {"ud": 0, "lid": 1, "sid": 2}
