"""Box conventions: mmdet3d box objects, bottom-centred tensors (>= 1.0 and 0.x), never guessed silently."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest
import torch

import depthlabels as dl
from depthlabels.boxes import BOX_CONVENTIONS, boxes_from_convention
from depthlabels.errors import ConfigError
from tests.test_boxes import load_demo, points_in_box_reference

IMAGE = (900, 1600)


class LiDARBoxesStandIn:
    """A stand-in for mmdet3d's ``LiDARInstance3DBoxes`` (mmdet3d cannot be installed here: it needs
    mmcv's compiled ops). It mirrors the attributes mmdet3d documents, for both its versions:

    * ``tensor``: (N, box_dim) rows ``(x, y, z, x_size, y_size, z_size, yaw, ...)`` with (x, y, z) the
      bottom centre (relative origin (0.5, 0.5, 0)); the constructor moves a given ``origin`` there
      as ``BaseInstance3DBoxes.__init__`` does (``tensor[:, :3] += tensor[:, 3:6] * (dst - src)``);
    * ``gravity_center`` = bottom centre + (0, 0, z_size / 2); ``bottom_center``; ``dims`` =
      ``tensor[:, 3:6]``; ``yaw`` = ``tensor[:, 6]``;
    * ``corners``: ``dims`` times the unit-cube corners less (0.5, 0.5, 0), rotated about z by
      ``yaw`` and moved to the bottom centre; mmdet3d >= 1.0 rotates counter-clockwise
      (``rotation_3d_in_axis(..., clockwise=False)``), 0.x clockwise (its ``rot_mat_T`` rows
      ``[cos, -sin, 0], [sin, cos, 0]`` applied as ``points @ rot_mat_T``).

    mmdet3d keeps the tensor in float32; the stand-in keeps float64 so that comparisons can be exact.
    """

    def __init__(self, tensor, box_dim=7, origin=(0.5, 0.5, 0.0), version="1.x"):
        self.tensor = torch.as_tensor(np.asarray(tensor, dtype=np.float64)).reshape(-1, box_dim).clone()
        self.version = version
        shift = torch.tensor([0.5, 0.5, 0.0], dtype=torch.float64) - torch.tensor(origin, dtype=torch.float64)
        self.tensor[:, :3] += self.tensor[:, 3:6] * shift

    @property
    def bottom_center(self):
        return self.tensor[:, :3]

    @property
    def gravity_center(self):
        out = self.bottom_center.clone()
        out[:, 2] = self.bottom_center[:, 2] + self.tensor[:, 5] * 0.5
        return out

    @property
    def dims(self):
        return self.tensor[:, 3:6]

    @property
    def yaw(self):
        return self.tensor[:, 6]

    @property
    def corners(self):
        unit = torch.tensor(np.stack(np.unravel_index(np.arange(8), [2] * 3), axis=1), dtype=torch.float64)
        local = self.dims[:, None, :] * (unit[[0, 1, 3, 2, 4, 5, 7, 6]] - torch.tensor([0.5, 0.5, 0.0]))[None]
        c, s = torch.cos(self.yaw)[:, None], torch.sin(self.yaw)[:, None]
        if self.version == "0.17":  # clockwise
            x, y = local[..., 0] * c + local[..., 1] * s, -local[..., 0] * s + local[..., 1] * c
        else:  # counter-clockwise
            x, y = local[..., 0] * c - local[..., 1] * s, local[..., 0] * s + local[..., 1] * c
        return torch.stack([x, y, local[..., 2]], dim=-1) + self.bottom_center[:, None, :]


def mmdet3d_1x_rows(boxes):
    """mmdet3d >= 1.0 converter rows: gravity centre, (l, w, h), yaw (what our boxes are)."""
    return np.asarray(boxes, dtype=np.float64).copy()


def mmdet3d_017_rows(boxes):
    """mmdet3d 0.17 converter rows (``tools/data_converter/nuscenes_converter.py``):
    gravity centre, ``wlh``, ``-yaw - pi/2``."""
    b = np.asarray(boxes, dtype=np.float64)
    return np.column_stack([b[:, :3], b[:, 4], b[:, 3], b[:, 5], -b[:, 6] - np.pi / 2, b[:, 7:]])


def same_corner_sets(a, b, atol=1e-9):
    """Each box's 8 corners in ``a`` (N, 8, 3) are those of ``b``, in any order."""
    dist = np.linalg.norm(np.asarray(a)[:, :, None, :] - np.asarray(b)[:, None, :, :], axis=-1)  # (N, 8, 8)
    return bool(np.all(dist.min(axis=2) < atol) and np.all(dist.min(axis=1) < atol))


@pytest.fixture(scope="module")
def random_boxes():
    rng = np.random.default_rng(5)
    n = 50
    return np.column_stack([rng.uniform(-40, 40, (n, 2)), rng.uniform(-2, 1, n), rng.uniform(0.5, 6, n),
                            rng.uniform(0.4, 2.5, n), rng.uniform(0.8, 3, n), rng.uniform(-np.pi, np.pi, n)])


class TestStandIn:
    """The stand-in itself: both versions' converter rows describe the same physical boxes as ours."""

    def test_converter_rows_are_our_boxes(self, random_boxes):
        ours = dl.box_corners(random_boxes)
        new = LiDARBoxesStandIn(mmdet3d_1x_rows(random_boxes), origin=(0.5, 0.5, 0.5), version="1.x")
        old = LiDARBoxesStandIn(mmdet3d_017_rows(random_boxes), origin=(0.5, 0.5, 0.5), version="0.17")
        assert same_corner_sets(new.corners.numpy(), ours)
        assert same_corner_sets(old.corners.numpy(), ours)
        np.testing.assert_allclose(new.bottom_center[:, 2].numpy(), random_boxes[:, 2] - random_boxes[:, 5] / 2)


class TestBoxesFromConvention:
    @pytest.mark.parametrize("version, convention, rows", [("1.x", "mmdet3d", mmdet3d_1x_rows),
                                                           ("0.17", "mmdet3d-v0", mmdet3d_017_rows)])
    def test_box_objects_and_their_tensors(self, random_boxes, version, convention, rows):
        obj = LiDARBoxesStandIn(rows(random_boxes), origin=(0.5, 0.5, 0.5), version=version)
        for value in (obj, obj.tensor, obj.tensor.numpy()):
            got = boxes_from_convention(value, convention)
            assert got.shape == (50, 7) and got.dtype == np.float64
            assert same_corner_sets(dl.box_corners(got), obj.corners.numpy())
            np.testing.assert_allclose(got[:, :6], random_boxes[:, :6], rtol=0, atol=1e-12)
            np.testing.assert_allclose(np.cos(got[:, 6] - random_boxes[:, 6]), 1.0, rtol=0, atol=1e-12)

    def test_depthlabels_is_the_identity_and_drops_velocity(self, random_boxes):
        with_velocity = np.column_stack([random_boxes, np.ones((50, 2))])
        np.testing.assert_array_equal(boxes_from_convention(with_velocity), random_boxes)
        np.testing.assert_array_equal(boxes_from_convention(torch.as_tensor(with_velocity), "depthlabels"),
                                      random_boxes)

    def test_mistakes_name_the_options(self, random_boxes):
        obj = LiDARBoxesStandIn(random_boxes)
        with pytest.raises(ConfigError, match="box_convention: expected one of") as err:
            boxes_from_convention(random_boxes, "mmdet3d-v1")
        assert all(name in str(err.value) for name in BOX_CONVENTIONS)
        with pytest.raises(ConfigError, match="plain array of boxes needs one of"):
            boxes_from_convention(random_boxes, None)
        with pytest.raises(ConfigError, match="a box object is mmdet3d's"):
            boxes_from_convention(obj, "depthlabels")
        with pytest.raises(ConfigError, match="cannot tell the convention of a LiDARBoxesStandIn"):
            boxes_from_convention(obj, None)  # not mmdet3d's class: no version to read

    @pytest.mark.parametrize("version, convention", [("0.17.3", "mmdet3d-v0"), ("1.0.0rc0", "mmdet3d"),
                                                     ("1.4.0", "mmdet3d")])
    def test_a_box_object_of_mmdet3d_takes_its_version(self, random_boxes, monkeypatch, version, convention):
        fake = types.ModuleType("mmdet3d")
        fake.__version__ = version
        monkeypatch.setitem(sys.modules, "mmdet3d", fake)
        cls = type("LiDARInstance3DBoxes", (LiDARBoxesStandIn,), {"__module__": "mmdet3d.structures.bbox_3d"})
        rows = mmdet3d_017_rows if convention == "mmdet3d-v0" else mmdet3d_1x_rows
        obj = cls(rows(random_boxes), origin=(0.5, 0.5, 0.5), version="0.17" if convention == "mmdet3d-v0" else "1.x")
        np.testing.assert_array_equal(boxes_from_convention(obj, None), boxes_from_convention(obj, convention))
        assert same_corner_sets(dl.box_corners(boxes_from_convention(obj, None)), dl.box_corners(random_boxes))


class TestRealSampleResultsDict:
    """The real sample's info pkl, loaded as mmdet3d's pipeline loads it, gives the pkl path's targets."""

    @staticmethod
    def _results(info, lidar2img, version):
        rows = np.array([list(ins["bbox_3d"]) + list(ins.get("velocity", [0.0, 0.0])) for ins in info["instances"]])
        rows = mmdet3d_1x_rows(rows) if version == "1.x" else mmdet3d_017_rows(rows)
        boxes = LiDARBoxesStandIn(rows, box_dim=rows.shape[1], origin=(0.5, 0.5, 0.5), version=version)
        return {"gt_bboxes_3d": boxes, "lidar2img": list(lidar2img), "img_shape": [IMAGE] * len(lidar2img)}

    @pytest.mark.parametrize("version, convention", [("1.x", "mmdet3d"), ("0.17", "mmdet3d-v0")])
    @pytest.mark.parametrize("preset", ["default", "crossdtr"])
    def test_same_targets_as_the_pkl_path(self, mmdet3d_demo_dir, version, convention, preset):
        info, cams, lidar2img, boxes, points = load_demo(mmdet3d_demo_dir)
        config = dl.DepthConfig.preset(preset)
        want = dl.object_depth_targets(boxes, lidar2img, IMAGE, config)
        results = self._results(info, lidar2img, version)
        for got in (dl.object_depth_targets(results, config=config, box_convention=convention),
                    dl.object_depth_targets({**results, "gt_bboxes_3d": results["gt_bboxes_3d"].tensor},
                                            config=config, box_convention=convention),
                    dl.object_depth_targets(results["gt_bboxes_3d"], lidar2img, IMAGE, config,
                                            box_convention=convention)):
            np.testing.assert_array_equal(got.owner, want.owner)
            np.testing.assert_array_equal(got.depth, want.depth)
            np.testing.assert_array_equal(got.bins, want.bins)
            np.testing.assert_array_equal(got.valid, want.valid)
        assert want.fg.sum() > 1000
        # the old reading (the tensor taken as gravity-centred [l, w, h, yaw]) is visibly wrong
        wrong = dl.object_depth_targets(results["gt_bboxes_3d"].tensor.numpy(), lidar2img, IMAGE, config)
        assert (wrong.owner != want.owner).sum() > 100

    def test_a_plain_tensor_in_a_results_dict_needs_its_convention(self, mmdet3d_demo_dir):
        info, cams, lidar2img, boxes, points = load_demo(mmdet3d_demo_dir)
        results = self._results(info, lidar2img, "1.x")
        results["gt_bboxes_3d"] = results["gt_bboxes_3d"].tensor
        with pytest.raises(ConfigError, match="box layout cannot be told") as err:
            dl.object_depth_targets(results)
        assert all(name in str(err.value) for name in BOX_CONVENTIONS)

    @pytest.mark.parametrize("version, convention", [("1.x", "mmdet3d"), ("0.17", "mmdet3d-v0")])
    def test_lidar_points_in_a_box_land_in_its_2d_box(self, mmdet3d_demo_dir, version, convention):
        info, cams, lidar2img, _, points = load_demo(mmdet3d_demo_dir)
        results = self._results(info, lidar2img, version)
        config = dl.DepthConfig(depth_filter=False)
        t = dl.object_depth_targets(results, config=config, box_convention=convention)
        boxes = boxes_from_convention(results["gt_bboxes_3d"], convention)
        u, v, d = dl.project(lidar2img, points)
        checked = 0
        for n, box in enumerate(boxes):
            inside = points_in_box_reference(points, box)
            for m in range(len(cams)):
                seen = inside & (d[m] >= config.z_near) & (u[m] >= 0) & (u[m] < IMAGE[1]) & (v[m] >= 0) & (v[m] < IMAGE[0])
                if not seen.any():
                    continue
                u1, v1, u2, v2 = t.boxes2d[m, n]
                assert t.valid[m, n], (n, m)
                assert np.all((u[m][seen] >= u1 - 1e-6) & (u[m][seen] <= u2 + 1e-6)), (n, m)
                assert np.all((v[m][seen] >= v1 - 1e-6) & (v[m][seen] <= v2 + 1e-6)), (n, m)
                checked += int(seen.sum())
        assert checked > 1000
