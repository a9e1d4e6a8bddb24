"""Every numba kernel of the package, in one private subpackage that imports nothing of depthlabels.

Layout (the wrappers in ``boxes``, ``raster``, ``discretize``, ``targets``, ``eval.matching`` and
``eval.rays`` import these; a kernel module imports only ``constants`` and ``jit`` of this
subpackage, never the reverse):

``constants``   numpy-only layout and codes: ``CORNER_SIGNS``, ``BOX_EDGES``, ``RULE_CODE``,
                ``PIXEL_CODE``, ``MODE_CODE`` (importing it does not import numba)
``jit``         ``kernel``: the one decorator (``numba.njit`` with a cache keyed on all kernel sources)
``boxes``       corners and the 2D-box rules exact / corners / crossdtr
``raster``      cell ranges, the sort-and-paint step, LiDAR depth, points in boxes
``discretize``  LID / UD / SID indices and targets
``targets``     the fused per-sample kernel (boxes → raster → bins)
``matching``    the evaluation's greedy matching, pair errors and quaternion headings (devkit rounding)
``rays``        the evaluation's depth-ray false positives
``halffloat``   float32 -> float16 bits for the store's writer (numpy's cast is a scalar loop)

Importing this package imports no numba; import a kernel module to compile.
"""
