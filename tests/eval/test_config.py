"""DetectionConfig: the devkit's JSON loads unchanged, bad values are ConfigErrors."""

from __future__ import annotations

import json
import math

import pytest

from depthlabels.errors import ConfigError
from depthlabels.eval.config import DetectionConfig, load_config


def test_shipped_config_is_the_devkits():
    cfg = load_config()
    assert cfg.to_dict() == {
        "class_range": {"car": 50, "truck": 50, "bus": 50, "trailer": 50, "construction_vehicle": 50,
                        "pedestrian": 40, "motorcycle": 40, "bicycle": 40, "traffic_cone": 30, "barrier": 30},
        "dist_fcn": "center_distance", "dist_ths": [0.5, 1.0, 2.0, 4.0], "dist_th_tp": 2.0,
        "min_recall": 0.1, "min_precision": 0.1, "max_boxes_per_sample": 500, "mean_ap_weight": 5,
        "ignored_tp_metrics": {"traffic_cone": ["attr_err", "vel_err", "orient_err"], "barrier": ["attr_err", "vel_err"]},
        "yaw_period": {"barrier": math.pi}}
    assert cfg.period_of("barrier") == math.pi and cfg.period_of("car") == 2 * math.pi
    assert cfg.tp_metric_ignored("traffic_cone", "orient_err") and not cfg.tp_metric_ignored("barrier", "orient_err")
    assert DetectionConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize("change,field", [
    ({"dist_th_tp": 3.0}, "dist_th_tp"),
    ({"dist_ths": []}, "dist_ths"),
    ({"min_precision": 1.0}, "min_precision"),
    ({"min_recall": -0.1}, "min_recall"),
    ({"max_boxes_per_sample": 0}, "max_boxes_per_sample"),
    ({"dist_fcn": "iou"}, "dist_fcn"),
    ({"class_range": {"car": 50}}, "class_range"),
    ({"extra": 1}, "unknown key"),
])
def test_bad_config_values(tmp_path, change, field):
    content = load_config().to_dict()
    content.update(change)
    path = tmp_path / "cfg.json"
    path.write_text(json.dumps(content))
    with pytest.raises(ConfigError, match=field):
        load_config(path)


def _custom_rules() -> DetectionConfig:
    """A config whose class rules differ from the defaults (a dropped rule would show)."""
    base = load_config().to_dict()
    base.update(ignored_tp_metrics={"car": ["attr_err"], "pedestrian": ["vel_err", "orient_err"]},
                yaw_period={"barrier": math.pi, "traffic_cone": math.pi / 2})
    return DetectionConfig.from_dict(base)


def test_class_rules_round_trip():
    cfg = _custom_rules()
    assert cfg != load_config()
    assert cfg.tp_metric_ignored("car", "attr_err") and not cfg.tp_metric_ignored("traffic_cone", "attr_err")
    assert DetectionConfig.from_dict(cfg.to_dict()) == cfg
    assert DetectionConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_metrics_summary_cfg_loads_back(tmp_path):
    """The cfg that an evaluation writes into metrics_summary.json is the config it ran with."""
    from depthlabels.eval import evaluate, write_report
    from tests.eval._builders import boxes, ground_truth

    cfg = _custom_rules()
    gt = ground_truth(["s0"], [{"s": 0, "t": (5.0, 0.0)}])
    preds = boxes(["s0"], [{"s": 0, "t": (5.2, 0.0), "score": 0.9}])
    files = write_report(evaluate(preds, gt, cfg), tmp_path)
    summary = json.loads(files["summary"].read_text())
    assert DetectionConfig.from_dict(summary["cfg"]) == cfg


def test_unknown_name_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="unknown configuration"):
        load_config("detection_2077")
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.json")
