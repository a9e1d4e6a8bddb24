"""Optional torch model pieces (the ``model`` extra): CrossDTR's depth predictor, DDN loss and decoder.

Plain PyTorch, no mmcv / mmdet3d. ``import depthlabels`` never imports this package; importing
it without torch raises :class:`depthlabels.errors.MissingExtraError` naming the extra::

    pip install 'depthlabels[model]'

Contents (docs/model.md gives the shapes, the anchors' code each follows and where it differs):

* :class:`DepthPredictor` — image features → depth logits over ``num_bins + 1`` classes,
  probabilities, expected depth, and a depth embedding refined by a transformer encoder.
* :class:`DDNLoss` — CaDDN / MonoDETR softmax focal loss with the fg/bg balancer, on the
  ``bins`` / ``fg`` arrays that ``depthlabels`` makes.
* :class:`MultiAttentionDecoderLayer` — cross-depth → self → cross-view attention → FFN.
* :func:`position_embedding_3d`, :class:`PositionEncoder3D` — PETR's frustum position embedding.
* :class:`TinyCrossDTR` — a small demonstration detector wiring them together.
* :class:`DepthTargetsDataset` — a torch ``Dataset`` of camera images and cached targets.
* :class:`OnlineTargetsDataset` — randomly augmented images with targets made online.
"""

from __future__ import annotations

from ..errors import MissingExtraError

try:
    import torch  # noqa: F401
except ImportError as exc:  # torch absent (or blocked): name the extra that provides it
    raise MissingExtraError("model", "torch", "depthlabels.model") from exc

from .crossdtr import BOX_CODE, TinyBackbone, TinyCrossDTR, decode_box_preds
from .dataset import DepthTargetsDataset, OnlineTargetsDataset, collate_targets
from .ddn_loss import DDNLoss, DDNLossTerms, softmax_focal_loss
from .decoder import MultiAttentionDecoderLayer
from .depth_predictor import DepthPrediction, DepthPredictor, depth_bin_values
from .position import PositionEncoder3D, inverse_sigmoid, pos2posemb3d, position_embedding_3d

__all__ = [
    "DepthPredictor",
    "DepthPrediction",
    "depth_bin_values",
    "DDNLoss",
    "DDNLossTerms",
    "softmax_focal_loss",
    "MultiAttentionDecoderLayer",
    "position_embedding_3d",
    "PositionEncoder3D",
    "inverse_sigmoid",
    "pos2posemb3d",
    "TinyBackbone",
    "TinyCrossDTR",
    "BOX_CODE",
    "decode_box_preds",
    "DepthTargetsDataset",
    "OnlineTargetsDataset",
    "collate_targets",
]
