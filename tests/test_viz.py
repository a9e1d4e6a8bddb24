"""viz: each cell painted over exactly its pixels, the legend's colours, montage errors."""

from __future__ import annotations

import numpy as np
import pytest

import depthlabels as dl
from depthlabels.viz import cells_to_pixels, colorize_depth, depth_legend, montage, overlay_targets, write_image

IMAGE = (900, 1600)
GRIDS = {
    "stride 16, ceil (tiles with padding)": dl.DepthConfig(stride=16),
    "stride 8 (tiles exactly)": dl.DepthConfig(stride=8),
    "crossdtr floor 56x100": dl.DepthConfig.preset("crossdtr"),
    "output size 37x61 (fractional cells)": dl.DepthConfig(output_size=(37, 61)),
    "output size 7x1000 (cells under 2 px wide)": dl.DepthConfig(output_size=(7, 1000)),
}


def _cell_rectangles(config, cells):
    """[x1, y1, x2, y2) pixel rectangle of each (r, c): docs/raster.md, cell (r, c) covers
    [c·sx, (c+1)·sx) x [r·sy, (r+1)·sy)."""
    _, _, sy, sx = config.output_shape(IMAGE)
    return {(r, c): (c * sx, r * sy, (c + 1) * sx, (r + 1) * sy) for r, c in cells}


@pytest.mark.parametrize("name", list(GRIDS))
def test_every_painted_pixel_lies_in_its_cell(name):
    """Paint single cells (corners, last row / column, random ones) and check the painted pixels
    are those whose centres lie in the cell's rectangle: none outside, none missing."""
    config = GRIDS[name]
    out_h, out_w, _, _ = config.output_shape(IMAGE)
    rng = np.random.default_rng(0)
    cells = {(0, 0), (out_h - 1, out_w - 1), (out_h - 1, 0), (0, out_w - 1)}
    cells |= {(int(rng.integers(out_h)), int(rng.integers(out_w))) for _ in range(6)}
    rows, cols = np.mgrid[0:IMAGE[0], 0:IMAGE[1]] + 0.5  # pixel centres
    for (r, c), (x1, y1, x2, y2) in _cell_rectangles(config, sorted(cells)).items():
        depth = np.zeros((out_h, out_w), np.float32)
        depth[r, c] = 20.0
        picture = overlay_targets(None, IMAGE, depth, config)
        painted = (picture != 40).any(axis=2)
        inside = (x1 <= cols) & (cols < x2) & (y1 <= rows) & (rows < y2)
        assert painted.any(), (name, r, c)
        assert not (painted & ~inside).any(), f"{name}: cell {(r, c)} painted outside [{x1}, {x2}) x [{y1}, {y2})"
        assert not (inside & ~painted).any(), f"{name}: cell {(r, c)} left pixels of its rectangle unpainted"


def test_floor_grid_leaves_the_uncovered_rim_alone():
    config = dl.DepthConfig.preset("crossdtr")  # 56x100 cells of 16 px: rows 896..899 belong to no cell
    out_h, out_w, _, _ = config.output_shape(IMAGE)
    up = cells_to_pixels(np.ones((out_h, out_w), np.float32), IMAGE, (16.0, 16.0))
    assert up[:896].all() and not up[896:].any()


def test_overlay_blends_over_the_image_and_draws_boxes():
    config = dl.DepthConfig(stride=16)
    image = np.full((*IMAGE, 3), 100, np.uint8)
    depth = np.zeros(config.output_shape(IMAGE)[:2], np.float32)
    depth[10:20, 30:40] = 15.0
    boxes = np.array([[100.0, 100.0, 300.0, 200.0], [0, 0, 10, 10]])
    picture = overlay_targets(image, IMAGE, depth, config, boxes, valid=np.array([True, False]))
    expect = (0.6 * colorize_depth(np.full((1, 1), 15.0), config.depth_max)[0, 0] + 0.4 * 100).astype(np.uint8)
    np.testing.assert_array_equal(picture[170, 500], expect)  # cell (10, 31)
    assert (picture[150, 100] == 255).all() and (picture[5, 5] == 100).all()  # a drawn and a skipped box


def test_overlay_errors():
    config = dl.DepthConfig(stride=16)
    with pytest.raises(dl.ConfigError, match="57x100 grid"):
        overlay_targets(None, IMAGE, np.zeros((56, 100)), config)
    with pytest.raises(dl.ConfigError, match="900x1600 pixels"):
        overlay_targets(np.zeros((10, 10, 3), np.uint8), IMAGE, np.zeros((57, 100)), config)


def test_legend_shows_the_colour_of_each_depth():
    legend = depth_legend(640, 61.2)
    assert legend.shape == (44, 640, 3) and legend.dtype == np.uint8
    for x in (0, 100, 333, 639):
        depth = 61.2 * (x + 0.5) / 640
        np.testing.assert_array_equal(legend[5, x], colorize_depth(np.full((1, 1), depth), 61.2)[0, 0])
    near, far = legend[5, 0].astype(int), legend[5, -1].astype(int)
    assert near[2] > near[0] and far[0] > far[2]  # near is red, far is blue (BGR)
    assert (legend[30:] > 200).any()  # tick labels under the bar
    with pytest.raises(dl.ConfigError, match="depth_max"):
        depth_legend(640, 0.0)


def test_montage_appends_the_legend_and_checks_its_tiles(tmp_path):
    tiles = [np.full((90, 160, 3), i * 40, np.uint8) for i in range(5)]
    grid = montage(tiles, [f"cam{i}" for i in range(5)], cols=3, scale=0.5)
    assert grid.shape == (90, 240, 3)
    with_legend = montage(tiles, cols=3, scale=0.5, depth_max=60.0)
    assert with_legend.shape == (90 + 44, 240, 3)
    np.testing.assert_array_equal(with_legend[90:], depth_legend(240, 60.0))
    with pytest.raises(dl.ConfigError, match="no tiles"):
        montage([])
    with pytest.raises(dl.ConfigError, match="one size"):
        montage([tiles[0], np.zeros((10, 10, 3), np.uint8)])
    with pytest.raises(dl.ConfigError, match="suffix"):
        write_image(tmp_path / "x.nope", grid)
