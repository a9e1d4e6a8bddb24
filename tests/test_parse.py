"""The shared validators: accepted forms, one error class and one message per concept."""

import numpy as np
import pytest

import depthlabels as dl
from depthlabels._parse import parse_boxes, parse_image_size, parse_lidar2img, parse_points
from depthlabels.errors import ConfigError


class TestParseImageSize:
    @pytest.mark.parametrize("value", [(900, 1600), [900, 1600], np.array([900, 1600]), (900.0, 1600.0),
                                       "900x1600", " 900 X 1600 ", (np.int64(900), np.int32(1600))])
    def test_accepted_forms(self, value):
        assert parse_image_size(value) == (900, 1600)
        assert all(type(v) is int for v in parse_image_size(value))

    @pytest.mark.parametrize("value", [(900,), (900, 1600, 3), (0, 1600), (-1, 5), (900.5, 1600), (True, 3),
                                       "900*1600", "x1600", "0x5", None, 900, ("a", "b"), [[900, 1600]]])
    def test_rejected_forms_name_the_argument_and_value(self, value):
        with pytest.raises(ConfigError, match=r"^frame_size: expected \(H, W\) positive integer pixels") as err:
            parse_image_size(value, "frame_size")
        assert repr(value) in str(err.value)

    def test_image_shape_forms(self):
        assert parse_image_size((900, 1600, 3), image_shape=True) == (900, 1600)
        assert parse_image_size([(900, 1600, 3)] * 6, image_shape=True) == (900, 1600)
        assert parse_image_size(np.array([[450, 800]] * 2), image_shape=True) == (450, 800)
        with pytest.raises(ConfigError, match="different sizes"):
            parse_image_size([(900, 1600, 3), (900, 1599, 3)], "img_shape", image_shape=True)


class TestParseBoxes:
    def test_forms(self):
        out = parse_boxes([[1, 2, 3, 4, 5, 6, 0.5, 9, 9]])
        assert out.dtype == np.float64 and out.shape == (1, 7) and out.flags.c_contiguous
        assert out[0, 6] == 0.5
        assert parse_boxes([]).shape == (0, 7) and parse_boxes(np.zeros((0, 9))).shape == (0, 7)

    @pytest.mark.parametrize("value", [np.zeros((3, 6)), np.zeros(7), np.zeros((2, 7, 1)), np.zeros((0, 6))])
    def test_bad_shape(self, value):
        with pytest.raises(ConfigError, match=r"^gt: expected shape \(N, 7\) as \[x, y, z, l, w, h, yaw\], got"):
            parse_boxes(value, "gt")

    def test_not_numbers(self):
        with pytest.raises(ConfigError, match="^boxes: expected shape"):
            parse_boxes([["a"] * 7])

    def test_finite_unless_allowed(self):
        boxes = np.zeros((3, 7))
        boxes[2, 4] = np.nan
        with pytest.raises(ConfigError, match="row 2"):
            parse_boxes(boxes)
        assert np.isnan(parse_boxes(boxes, allow_nonfinite=True)[2, 4])


class TestParseLidar2img:
    def test_forms(self):
        t = np.arange(12.0).reshape(3, 4)
        out = parse_lidar2img(t)
        assert out.shape == (1, 4, 4) and out.dtype == np.float64
        np.testing.assert_array_equal(out[0, :3], t)
        np.testing.assert_array_equal(out[0, 3], [0, 0, 0, 1])
        full = np.random.default_rng(0).normal(size=(6, 4, 4))
        np.testing.assert_array_equal(parse_lidar2img(full), full)

    @pytest.mark.parametrize("shape", [(6, 4, 3), (6, 2, 4), (4,), (2, 6, 4, 4)])
    def test_bad_shape(self, shape):
        with pytest.raises(ConfigError, match=r"^lidar2img: expected shape \(M, 4, 4\) or \(M, 3, 4\), got"):
            parse_lidar2img(np.zeros(shape))

    def test_non_finite(self):
        t = np.tile(np.eye(4), (3, 1, 1))
        t[1, 0, 0] = np.inf
        with pytest.raises(ConfigError, match="camera 1"):
            parse_lidar2img(t)


def test_parse_points():
    out = parse_points(np.ones((5, 5), np.float32))
    assert out.shape == (5, 3) and out.dtype == np.float64 and out.flags.c_contiguous
    for bad in (np.zeros((5, 2)), np.zeros(3)):
        with pytest.raises(ConfigError, match=r"^points: expected shape \(P, 3\+\)"):
            parse_points(bad)


def test_one_message_for_one_wrong_lidar2img_everywhere():
    """boxes_2d, the raster wrappers and object_depth_targets report a bad lidar2img alike."""
    bad = np.zeros((2, 4, 3))
    boxes = np.array([[10.0, 0, 0, 4, 2, 1.5, 0]])
    out_shape = (57, 100, 16.0, 16.0)
    calls = [
        lambda: dl.boxes_2d(boxes, bad, (900, 1600)),
        lambda: dl.object_depth_targets(boxes, bad, (900, 1600)),
        lambda: dl.lidar_depth_map(np.zeros((4, 3)), bad, (900, 1600), out_shape, 1.0, 60.0),
    ]
    messages = set()
    for call in calls:
        with pytest.raises(ConfigError) as err:
            call()
        messages.add(str(err.value))
    assert messages == {"lidar2img: expected shape (M, 4, 4) or (M, 3, 4), got (2, 4, 3)"}


def test_one_message_for_one_wrong_image_size_everywhere():
    lidar2img = np.tile(np.eye(4), (1, 1, 1))
    boxes = np.zeros((0, 7))
    calls = [
        lambda: dl.boxes_2d(boxes, lidar2img, (900, 0)),
        lambda: dl.object_depth_targets(boxes, lidar2img, (900, 0)),
        lambda: dl.lidar_depth_map(np.zeros((4, 3)), lidar2img, (900, 0), (57, 100, 16.0, 16.0), 1.0, 60.0),
        lambda: dl.DepthConfig().output_shape((900, 0)),
    ]
    messages = set()
    for call in calls:
        with pytest.raises(ConfigError) as err:
            call()
        messages.add(str(err.value))
    assert messages == {"image_size: expected (H, W) positive integer pixels or 'HxW', got (900, 0)"}
