"""Inputs of the devkit's own detection unit tests, made by the devkit's own generators.

Usage:
    python devkit_test_inputs.py nd_score
        The inputs of ``test_algo.TestAlgo.test_nd_score`` (seeded as that test seeds them:
        ``random.seed(42)``, ``np.random.seed(42)``, then ``TestAlgo._mock_results(30, 3, 25, name)``
        for each class of ``detection_cvpr_2019``, in order) and the NDS the devkit computes from
        them with the test's own steps. Prints ``{"classes": {name: {"gt": ..., "pred": ...}},
        "nd_score": float, "stated": float}`` (boxes as ``EvalBoxes.serialize()`` gives them).
    python devkit_test_inputs.py mock_submission DATAROOT VERSION SPLIT OUT [SEED]
        ``test_evaluate.TestMain._mock_submission(nusc, SPLIT)`` on the tables of DATAROOT
        (``random.seed(SEED)``, ``np.random.seed(SEED)`` as ``test_delta`` does, default 42),
        written to OUT; prints ``{"results": OUT, "samples": int, "boxes": int}``.

    python devkit_test_inputs.py headings SEED N
        N quaternions (random, scaled, tiny, zero, negative) and the rotated +x axis the devkit's
        ``quaternion_yaw`` takes its arctan2 of (``Quaternion(q).rotation_matrix @ [1, 0, 0]``);
        prints ``{"q": [[w, x, y, z], ...], "axis": [[x, y, z], ...], "yaw": [...]}``.

Nothing of the tests' code is copied: the generators are imported from the installed devkit.
Everything the devkit prints goes to stderr; stdout carries only the JSON document.
"""

import contextlib
import json
import random
import sys

import numpy as np


def nd_score() -> dict:
    from nuscenes.eval.common.utils import center_distance
    from nuscenes.eval.detection.algo import accumulate, calc_ap, calc_tp
    from nuscenes.eval.detection.constants import TP_METRICS
    from nuscenes.eval.detection.data_classes import DetectionMetricDataList, DetectionMetrics
    from nuscenes.eval.detection.tests.test_algo import TestAlgo

    cfg = TestAlgo.cfg
    random.seed(42)
    np.random.seed(42)
    classes = {}
    mdl = DetectionMetricDataList()
    for name in cfg.class_names:
        gt, pred = TestAlgo._mock_results(30, 3, 25, name)
        classes[name] = {"gt": gt.serialize(), "pred": pred.serialize()}
        for dist_th in cfg.dist_ths:  # as test_nd_score: every threshold matched at 2 m
            mdl.set(name, dist_th, accumulate(gt, pred, name, center_distance, 2))
    metrics = DetectionMetrics(cfg)
    for name in cfg.class_names:
        for dist_th in cfg.dist_ths:
            metrics.add_label_ap(name, dist_th, calc_ap(mdl[(name, dist_th)], cfg.min_recall, cfg.min_precision))
        for metric in TP_METRICS:
            if (name == "traffic_cone" and metric in ("attr_err", "vel_err", "orient_err")) or \
                    (name == "barrier" and metric in ("attr_err", "vel_err")):
                tp = np.nan
            else:
                tp = calc_tp(mdl[(name, cfg.dist_th_tp)], cfg.min_recall, metric)
            metrics.add_label_tp(name, metric, tp)
    return {"classes": classes, "nd_score": float(metrics.nd_score), "stated": 0.08606662159639042}


def mock_submission(dataroot: str, version: str, split: str, out: str, seed: int = 42) -> dict:
    from nuscenes import NuScenes
    from nuscenes.eval.detection.tests.test_evaluate import TestMain

    nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
    random.seed(seed)
    np.random.seed(seed)
    submission = TestMain._mock_submission(nusc, split)
    with open(out, "w") as f:
        json.dump(submission, f)
    return {"results": out, "samples": len(submission["results"]),
            "boxes": sum(len(b) for b in submission["results"].values())}


def headings(seed: int, n: int) -> dict:
    from nuscenes.eval.common.utils import quaternion_yaw
    from pyquaternion import Quaternion

    rng = np.random.default_rng(seed)
    q = np.concatenate([rng.random((n, 4)), rng.normal(size=(n, 4)), rng.normal(size=(n, 4)) * 1e-3,
                        np.array([[1.0, 0, 0, 0], [0, 0, 0, 1.0], [0, 0, 0, 0], [-1.0, 0, 0, 0], [0, 0, 1.0, 0]])])
    axis = [list(np.dot(Quaternion(list(row)).rotation_matrix, np.array([1, 0, 0]))) for row in q]
    yaw = [float(quaternion_yaw(Quaternion(list(row)))) for row in q]
    return {"q": q.tolist(), "axis": [[float(v) for v in a] for a in axis], "yaw": yaw}


def main(argv: list[str]) -> None:
    with contextlib.redirect_stdout(sys.stderr):
        if argv[0] == "nd_score":
            doc = nd_score()
        elif argv[0] == "headings":
            doc = headings(int(argv[1]), int(argv[2]))
        elif argv[0] == "mock_submission":
            doc = mock_submission(*argv[1:5], *(int(a) for a in argv[5:6]))
        else:
            raise SystemExit(f"unknown mode {argv[0]!r}")
    json.dump(doc, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1:])
