"""depthlabels.data.images.load_image: a DatasetError naming the file, never OpenCV's own log lines.

``capfd`` captures file descriptors 1 and 2, where OpenCV's C++ logger writes (around Python's
``sys.stderr``).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from cv2.utils import logging as cv_logging

from depthlabels.data.images import _opencv_log_silenced, load_image
from depthlabels.errors import DatasetError


def test_reads_an_image_as_bgr(tmp_path):
    image = np.zeros((4, 6, 3), np.uint8)
    image[..., 2] = 255  # red in BGR
    path = tmp_path / "red.png"
    assert cv2.imwrite(str(path), image)
    np.testing.assert_array_equal(load_image(path), image)


@pytest.mark.parametrize("case", ["missing", "folder", "not-an-image"])
def test_bad_files_raise_a_dataset_error_and_opencv_stays_quiet(tmp_path, capfd, case):
    path = tmp_path / "cam.jpg"
    if case == "folder":
        path.mkdir()
    elif case == "not-an-image":
        path.write_text("hello")
    reason = {"missing": "no such file", "folder": "no such file", "not-an-image": "not an image OpenCV can decode"}
    with pytest.raises(DatasetError, match=f"^{path}: cannot read the camera image: {reason[case]}$"):
        load_image(path)
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_the_log_is_silenced_inside_and_restored_after(tmp_path, capfd):
    before = cv_logging.getLogLevel()
    with _opencv_log_silenced():
        with _opencv_log_silenced():  # nested (another thread reading): still silent
            assert cv_logging.getLogLevel() == cv_logging.LOG_LEVEL_SILENT
        assert cv_logging.getLogLevel() == cv_logging.LOG_LEVEL_SILENT
        assert cv2.imread(str(tmp_path / "nothing.jpg")) is None  # OpenCV would warn here
    assert cv_logging.getLogLevel() == before
    assert capfd.readouterr().err == ""
