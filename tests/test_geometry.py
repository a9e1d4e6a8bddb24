"""Geometry: quaternions, rigid transforms, lidar2img from records, projection, augmentation."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from pyquaternion import Quaternion

import depthlabels as dl
from depthlabels.errors import ConfigError, DatasetError

RNG = np.random.default_rng(0)


def random_quaternion(rng) -> np.ndarray:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


class TestQuaternion:
    def test_matches_pyquaternion(self):
        qs = np.stack([random_quaternion(RNG) for _ in range(50)])
        ours = dl.quaternion_to_rotation(qs)
        ref = np.stack([Quaternion(q).rotation_matrix for q in qs])
        np.testing.assert_allclose(ours, ref, atol=1e-12)

    def test_unnormalised_input_is_normalised(self):
        q = random_quaternion(RNG)
        np.testing.assert_allclose(dl.quaternion_to_rotation(3.0 * q), dl.quaternion_to_rotation(q), atol=1e-12)

    def test_round_trip(self):
        qs = np.stack([random_quaternion(RNG) for _ in range(50)])
        back = dl.rotation_to_quaternion(dl.quaternion_to_rotation(qs))
        qs = qs * np.sign(qs[:, :1])
        np.testing.assert_allclose(back, qs, atol=1e-9)

    def test_round_trip_near_every_branch(self):
        """Rotations by ~π about each axis exercise Shepperd's non-trace branches."""
        for axis in range(3):
            for angle in (np.pi, np.pi - 1e-3, 3.0):
                q = dl.quaternion_about_axis(axis, angle)
                back = dl.rotation_to_quaternion(dl.quaternion_to_rotation(q))
                np.testing.assert_allclose(back, q * np.sign(q[0] if q[0] != 0 else 1), atol=1e-9)

    def test_multiply_matches_pyquaternion(self):
        a, b = random_quaternion(RNG), random_quaternion(RNG)
        np.testing.assert_allclose(dl.quaternion_multiply(a, b), (Quaternion(a) * Quaternion(b)).elements, atol=1e-12)
        ra, rb = dl.quaternion_to_rotation(a), dl.quaternion_to_rotation(b)
        np.testing.assert_allclose(dl.quaternion_to_rotation(dl.quaternion_multiply(a, b)), ra @ rb, atol=1e-12)
        z = dl.quaternion_about_axis(2, 0.7)
        np.testing.assert_allclose(z, Quaternion(axis=[0, 0, 1], radians=0.7).elements, atol=1e-12)

    def test_zero_quaternion_is_an_error(self):
        with pytest.raises(ConfigError, match="zero"):
            dl.quaternion_to_rotation([0, 0, 0, 0])

    def test_yaw_is_the_heading_angle(self):
        from depthlabels.geometry import yaw_from_quaternion

        for _ in range(20):
            q = random_quaternion(RNG)
            heading = Quaternion(q).rotation_matrix @ [1.0, 0, 0]
            assert yaw_from_quaternion(q) == pytest.approx(np.arctan2(heading[1], heading[0]), abs=1e-12)
            pure = Quaternion(axis=[0, 0, 1], radians=RNG.uniform(-np.pi, np.pi))
            assert yaw_from_quaternion(pure.elements) == pytest.approx(pure.yaw_pitch_roll[0], abs=1e-12)


class TestRigid:
    def test_inverse_flag_and_invert_rigid(self):
        q, t = random_quaternion(RNG), RNG.normal(size=3)
        forward = dl.transform_matrix(q, t)
        np.testing.assert_allclose(dl.transform_matrix(q, t, inverse=True) @ forward, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(dl.invert_rigid(forward), np.linalg.inv(forward), atol=1e-12)

    def test_batched_invert(self):
        mats = np.stack([dl.transform_matrix(random_quaternion(RNG), RNG.normal(size=3)) for _ in range(4)])
        np.testing.assert_allclose(dl.invert_rigid(mats), np.linalg.inv(mats), atol=1e-12)


def _record(rng, scale=1.0, **extra):
    return {"token": "t", "rotation": list(random_quaternion(rng)), "translation": list(scale * rng.normal(size=3)), **extra}


class TestLidar2Img:
    def test_chain_matches_pyquaternion_walk(self):
        """The devkit-style walk of a point: LiDAR → ego(t_lidar) → global → ego(t_cam) → camera → pixels."""
        K = np.array([[1266.0, 0, 816], [0, 1266.0, 491], [0, 0, 1]])
        lidar_cs, lidar_pose = _record(RNG), _record(RNG, 100)
        cam_cs, cam_pose = _record(RNG, camera_intrinsic=K.tolist()), _record(RNG, 100)
        T = dl.lidar2img_from_records(lidar_cs, lidar_pose, cam_cs, cam_pose)
        p = RNG.normal(size=3) * 10
        x = Quaternion(lidar_cs["rotation"]).rotate(p) + lidar_cs["translation"]
        x = Quaternion(lidar_pose["rotation"]).rotate(x) + lidar_pose["translation"]
        x = Quaternion(cam_pose["rotation"]).inverse.rotate(x - np.array(cam_pose["translation"]))
        x = Quaternion(cam_cs["rotation"]).inverse.rotate(x - np.array(cam_cs["translation"]))
        uvw = K @ x
        u, v, d = dl.project(T, p[None])
        assert d[0] == pytest.approx(x[2], abs=1e-9)
        assert u[0] == pytest.approx(uvw[0] / uvw[2], abs=1e-6)
        assert v[0] == pytest.approx(uvw[1] / uvw[2], abs=1e-6)

    @pytest.mark.parametrize(
        "bad, field",
        [
            ({"camera_intrinsic": [[1, 0, 0], [0, 1, 0], [0, 0, 0]]}, "singular"),
            ({"camera_intrinsic": [[np.nan, 0, 0], [0, 1, 0], [0, 0, 1]]}, "camera_intrinsic"),
            ({"rotation": [0, 0, 0, 0]}, "zero quaternion"),
            ({"translation": [0, np.nan, 0]}, "NaN"),
        ],
    )
    def test_bad_calibration_names_the_record_and_field(self, bad, field):
        cam_cs = {**_record(RNG, camera_intrinsic=np.eye(3).tolist()), "token": "cam-calib-7", **bad}
        with pytest.raises(DatasetError, match=field) as info:
            dl.lidar2img_from_records(_record(RNG), _record(RNG), cam_cs, _record(RNG))
        assert "cam-calib-7" in str(info.value)


class TestProject:
    def test_vectorised_over_cameras(self):
        cams = np.stack([dl.intrinsics_4x4(np.diag([1000.0, 1000, 1])) @ dl.transform_matrix(random_quaternion(RNG), RNG.normal(size=3)) for _ in range(3)])
        pts = RNG.normal(size=(7, 3)) * 5
        u, v, d = dl.project(cams, pts)
        assert u.shape == v.shape == d.shape == (3, 7)
        for m in range(3):
            um, vm, dm = dl.project(cams[m], pts)
            np.testing.assert_allclose(u[m], um)
            np.testing.assert_allclose(d[m], dm)
            h = cams[m][:3] @ np.c_[pts, np.ones(7)].T
            np.testing.assert_allclose(d[m], h[2])
            np.testing.assert_allclose(u[m] * d[m], h[0], atol=1e-9)

    def test_3x4_equals_4x4_and_zero_depth_is_nan(self):
        T = dl.intrinsics_4x4(np.diag([2.0, 3.0, 1.0]))
        pts = np.array([[1.0, 1.0, 2.0], [1.0, 1.0, 0.0]])
        u4, v4, d4 = dl.project(T, pts)
        u3, v3, d3 = dl.project(T[:3], pts)
        np.testing.assert_array_equal(d4, d3)
        assert u4[0] == pytest.approx(1.0) and np.isnan(u4[1]) and d4[1] == 0

    def test_bad_shapes(self):
        with pytest.raises(ConfigError, match="camera matrix"):
            dl.project(np.eye(3), np.zeros((1, 3)))
        with pytest.raises(ConfigError, match="points"):
            dl.project(np.eye(4), np.zeros((3,)))


class TestAugmentation:
    def _camera(self):
        K = np.array([[1266.0, 0, 816], [0, 1266.0, 491], [0, 0, 1]])
        R = np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])
        return dl.intrinsics_4x4(K) @ dl.transform_matrix(R, [0, 0, 0])

    @staticmethod
    def _steps_by_hand(u, v, scale, crop, flip_width, angle_deg, center):
        """Pixel (u, v) of the source image through resize → crop → flip → rotate, one step at a time."""
        u, v = u * scale, v * scale  # resize
        u, v = u - crop[0], v - crop[1]  # crop: the crop's top-left corner becomes (0, 0)
        if flip_width is not None:
            u = flip_width - u  # horizontal flip of the cropped image
        if angle_deg:
            # counter-clockwise as displayed (v down), OpenCV's getRotationMatrix2D
            a, b = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
            du, dv = u - center[0], v - center[1]
            u, v = a * du + b * dv + center[0], -b * du + a * dv + center[1]
        return u, v

    @pytest.mark.parametrize("flip_width, angle", [(None, 0.0), (704, 0.0), (704, 5.4), (None, -12.0)])
    def test_image_aug_matrix_equals_the_steps_by_hand(self, flip_width, angle):
        """A non-zero crop x: a flip applied before the crop (or a crop sign slip) moves u by 2·x0."""
        crop = (37.0, 140.0)
        A = dl.image_aug_matrix(resize=0.44, crop=crop, flip_width=flip_width, rotate_deg=angle,
                                rotate_center=(352.0, 128.0) if angle else None)
        u, v = RNG.uniform(0, 1600, 50), RNG.uniform(0, 900, 50)
        got = A @ np.stack([u, v, np.ones_like(u)])
        want_u, want_v = self._steps_by_hand(u, v, 0.44, crop, flip_width, angle, (352.0, 128.0))
        np.testing.assert_allclose(got[0], want_u, atol=1e-9)
        np.testing.assert_allclose(got[1], want_v, atol=1e-9)
        np.testing.assert_array_equal(got[2], 1.0)

    def test_projection_follows_pixel_transform(self):
        T = self._camera()
        A = dl.image_aug_matrix(resize=0.44, crop=(37, 140), flip_width=704, rotate_deg=5.4, rotate_center=(352, 128))
        pts = np.c_[RNG.uniform(5, 40, 20), RNG.uniform(-10, 10, 20), RNG.uniform(-2, 2, 20)]
        u, v, d = dl.project(T, pts)
        ua, va, da = dl.project(dl.apply_image_aug(T, A), pts)
        want_u, want_v = self._steps_by_hand(u, v, 0.44, (37, 140), 704, 5.4, (352.0, 128.0))
        np.testing.assert_allclose(ua, want_u, atol=1e-9)
        np.testing.assert_allclose(va, want_v, atol=1e-9)
        np.testing.assert_allclose(da, d)  # depth does not change

    def test_steps(self):
        p = np.array([100.0, 50.0, 1.0])
        np.testing.assert_allclose(dl.aug_resize(0.5, 2.0) @ p, [50, 100, 1])
        np.testing.assert_allclose(dl.aug_crop(10, 20) @ p, [90, 30, 1])
        np.testing.assert_allclose(dl.aug_hflip(704) @ p, [604, 50, 1])
        both = dl.compose_aug(dl.aug_resize(2.0), dl.aug_crop(10, 0))  # resize first, then crop
        np.testing.assert_allclose(both @ p, [190, 100, 1])

    def test_rotation_matches_opencv(self):
        for angle in (-5.4, 0.0, 30.0, 90.0):
            ours = dl.aug_rotate(angle, (352.0, 128.0))
            cv = cv2.getRotationMatrix2D((352.0, 128.0), angle, 1.0)
            np.testing.assert_allclose(ours[:2], cv, atol=1e-12)

    def test_rotation_needs_center(self):
        with pytest.raises(ConfigError, match="rotate_center"):
            dl.image_aug_matrix(rotate_deg=3.0)
