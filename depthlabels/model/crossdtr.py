"""A small CrossDTR-like detector that wires the pieces together (a demonstration, not a recipe).

images (B, N, 3, H, W) → :class:`TinyBackbone` (stride s) → :class:`~depthlabels.model.DepthPredictor`
(depth logits at stride s for :class:`~depthlabels.model.DDNLoss`, depth embedding) and a 1x1
projection of the features; PETR's 3D position embedding of the features; learned reference
points → sine embedding → query positions; ``num_layers`` :class:`~depthlabels.model.MultiAttentionDecoderLayer`;
a shared class head and box head per layer. The box code is :data:`BOX_CODE` (``cx, cy, log l,
log w, cz, log h, sin, cos, vx, vy``): the layout ``depthlabels.decode_outputs`` reads by default
(``box_convention="mmdet3d"``), so the two wire together as they are; the centre is decoded
relative to the reference points and mapped to ``pc_range`` metres. No matcher or box loss ships
here: train the depth branch with DDNLoss and plug the outputs into a detection codebase's losses.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor, nn

from ..config import DepthConfig
from ..errors import ConfigError
from ._checks import as_tensor, groups_for, positive_int
from .decoder import MultiAttentionDecoderLayer
from .depth_predictor import DepthPredictor
from .position import DEFAULT_POSITION_RANGE, PositionEncoder3D, inverse_sigmoid, pos2posemb3d

__all__ = ["BOX_CODE", "TinyBackbone", "TinyCrossDTR", "decode_box_preds"]

#: The last axis of ``TinyCrossDTR``'s ``box_preds``: LiDAR frame, metres, radians, m/s; ``l`` is the
#: box's x-size at yaw 0 (along its heading), ``w`` its y-size. The order of ``decode_outputs``'s
#: default ``box_convention="mmdet3d"``.
BOX_CODE = ("cx", "cy", "log_l", "log_w", "cz", "log_h", "sin_yaw", "cos_yaw", "vx", "vy")


def decode_box_preds(box_preds: Tensor) -> tuple[Tensor, Tensor]:
    """The boxes a :data:`BOX_CODE` regression stands for.

    Parameters
    ----------
    box_preds : Tensor of shape (..., 10)
        ``TinyCrossDTR``'s ``box_preds`` (centre already in metres).

    Returns
    -------
    boxes : Tensor of shape (..., 7)
        ``[x, y, z, l, w, h, yaw]`` (LiDAR frame, z the gravity centre), the package's convention.
    velocity : Tensor of shape (..., 2)
        ``(vx, vy)`` m/s.
    """
    if box_preds.shape[-1] != len(BOX_CODE):
        raise ConfigError(f"box_preds: expected a last axis of {len(BOX_CODE)} ({', '.join(BOX_CODE)}), "
                          f"got shape {tuple(box_preds.shape)}")
    code = {name: box_preds[..., i] for i, name in enumerate(BOX_CODE)}
    boxes = torch.stack([code["cx"], code["cy"], code["cz"], code["log_l"].exp(), code["log_w"].exp(),
                         code["log_h"].exp(), torch.atan2(code["sin_yaw"], code["cos_yaw"])], dim=-1)
    return boxes, torch.stack([code["vx"], code["vy"]], dim=-1)


class TinyBackbone(nn.Module):
    """``log2(stride)`` x [conv3x3 stride 2 → GroupNorm → ReLU], then conv3x3 → GroupNorm → ReLU.

    Output size ``ceil(H / stride) x ceil(W / stride)``: the grid of ``DepthConfig(stride=stride)``.

    Parameters
    ----------
    out_channels : int
        Output channels C (earlier stages use C / 2).
    stride : int
        A power of two >= 2.
    in_channels : int
        Image channels.
    num_groups : int
        GroupNorm groups (divides C and C / 2).
    """

    def __init__(self, out_channels: int = 32, stride: int = 8, in_channels: int = 3, num_groups: int = 8) -> None:
        super().__init__()
        where = "TinyBackbone"
        out_channels = positive_int("out_channels", out_channels, where=where)
        stride = positive_int("stride", stride, where=where, minimum=2)
        if stride & (stride - 1):
            raise ConfigError(f"{where}: stride must be a power of two, got {stride}")
        half = max(out_channels // 2, 1)
        groups_for("num_groups", out_channels, num_groups, where=where)
        groups_for("num_groups", half, num_groups, where=where)
        stages, channels = [], in_channels
        for i in range(stride.bit_length() - 1):
            width = out_channels if i == stride.bit_length() - 2 else half
            stages += [nn.Conv2d(channels, width, 3, stride=2, padding=1), nn.GroupNorm(num_groups, width), nn.ReLU()]
            channels = width
        stages += [nn.Conv2d(channels, out_channels, 3, padding=1), nn.GroupNorm(num_groups, out_channels), nn.ReLU()]
        self.layers = nn.Sequential(*stages)
        self.stride = stride
        self.out_channels = out_channels

    def forward(self, images: Tensor) -> Tensor:
        """(B·N, 3, H, W) float images → (B·N, C, ceil(H/stride), ceil(W/stride)) features."""
        return self.layers(images)


class TinyCrossDTR(nn.Module):
    """A CPU-sized CrossDTR: backbone, depth predictor, PETR position embedding, decoder, heads.

    Parameters
    ----------
    config : DepthConfig
        The targets' discretization and stride (``config.stride`` is the backbone stride; the
        config must not set ``output_size``). Default ``DepthConfig(stride=8)``.
    num_classes : int
        Detection classes (sigmoid logits, as PETR).
    embed_dims : int
        Width C everywhere (even).
    num_queries, num_layers, num_heads, ffn_dims, dropout
        Decoder settings.
    depth_downsample : int
        Pooling of the depth embedding (CrossDTR: 2).
    depth_num : int
        Depth samples of the 3D position embedding.
    position_range, pc_range : 6 floats
        LiDAR-frame ranges of the position embedding and of the decoded box centres (m).
    num_groups : int
        GroupNorm groups of the backbone and the depth head.
    """

    def __init__(
        self,
        config: DepthConfig | None = None,
        num_classes: int = 10,
        embed_dims: int = 32,
        *,
        num_queries: int = 32,
        num_layers: int = 2,
        num_heads: int = 4,
        ffn_dims: int = 64,
        dropout: float = 0.0,
        depth_downsample: int = 2,
        depth_num: int = 16,
        position_range: Sequence[float] = DEFAULT_POSITION_RANGE,
        pc_range: Sequence[float] = DEFAULT_POSITION_RANGE,
        num_groups: int = 8,
    ) -> None:
        super().__init__()
        where = "TinyCrossDTR"
        config = DepthConfig(stride=8) if config is None else config
        if not isinstance(config, DepthConfig) or config.output_size is not None:
            raise ConfigError(f"{where}: config must be a DepthConfig without output_size (the backbone stride "
                              f"is config.stride), got {config!r}")
        embed_dims = positive_int("embed_dims", embed_dims, where=where, minimum=2)
        if embed_dims % 2:
            raise ConfigError(f"{where}: embed_dims must be even, got {embed_dims}")
        self.config = config
        self.num_classes = positive_int("num_classes", num_classes, where=where)
        self.num_queries = positive_int("num_queries", num_queries, where=where)
        num_layers = positive_int("num_layers", num_layers, where=where)
        self.pc_range = tuple(float(v) for v in pc_range)
        if len(self.pc_range) != 6:
            raise ConfigError(f"{where}: pc_range must have 6 values, got {tuple(pc_range)!r}")

        self.backbone = TinyBackbone(embed_dims, config.stride, num_groups=num_groups)
        self.depth = DepthPredictor.from_config(config, embed_dims, embed_dims=embed_dims, num_groups=num_groups,
                                                num_heads=num_heads, ffn_dims=ffn_dims, dropout=dropout,
                                                downsample=depth_downsample)
        self.input_proj = nn.Conv2d(embed_dims, embed_dims, kernel_size=1)
        self.position_encoder = PositionEncoder3D(embed_dims, depth_num, position_range=position_range)
        self.layers = nn.ModuleList(
            MultiAttentionDecoderLayer(embed_dims, num_heads, ffn_dims, dropout) for _ in range(num_layers))
        self.reference_points = nn.Embedding(self.num_queries, 3)
        nn.init.uniform_(self.reference_points.weight, 0.0, 1.0)
        self.query_embedding = nn.Sequential(nn.Linear(embed_dims * 3 // 2, embed_dims), nn.ReLU(),
                                             nn.Linear(embed_dims, embed_dims))
        self.cls_branch = nn.Sequential(nn.Linear(embed_dims, embed_dims), nn.LayerNorm(embed_dims), nn.ReLU(),
                                        nn.Linear(embed_dims, self.num_classes))
        self.reg_branch = nn.Sequential(nn.Linear(embed_dims, embed_dims), nn.ReLU(), nn.Linear(embed_dims, 10))

    def forward(self, images: Tensor, lidar2img: Tensor) -> dict[str, Tensor]:
        """Run the detector.

        Parameters
        ----------
        images : Tensor (B, N, 3, H, W) float
            Camera images (normalized as you train them).
        lidar2img : Tensor (B, N, 4, 4)
            LiDAR → image matrices of these images (pixels, after any resize / crop).

        Returns
        -------
        dict
            ``depth``: the :class:`~depthlabels.model.DepthPrediction` (logits (B·N, D+1, h, w) at
            ``config.stride``); ``cls_logits``: (L, B, Q, num_classes); ``box_preds``: (L, B, Q, 10),
            :data:`BOX_CODE` with the centre in metres (LiDAR frame; :func:`decode_box_preds` gives
            the boxes); ``reference_points``: (Q, 3) in [0, 1].
        """
        where = "TinyCrossDTR.forward"
        images = as_tensor("images", images, ndim=5, where=where)
        lidar2img = as_tensor("lidar2img", lidar2img, ndim=4, where=where)
        batch, cams, _, height, width = images.shape
        if tuple(lidar2img.shape[:2]) != (batch, cams):
            raise ConfigError(f"{where}: lidar2img must be (B={batch}, N={cams}, 4, 4), got {tuple(lidar2img.shape)}")
        feats = self.backbone(images.flatten(0, 1))
        depth = self.depth(feats, num_cams=cams)
        x = self.input_proj(feats)
        x = x.view(batch, cams, *x.shape[1:])
        key_pos, _ = self.position_encoder(lidar2img, (height, width), tuple(x.shape[-2:]))

        ref = self.reference_points.weight  # (Q, 3)
        query_pos = self.query_embedding(pos2posemb3d(ref, self.backbone.out_channels // 2))
        query_pos = query_pos.unsqueeze(0).expand(batch, -1, -1)
        query = torch.zeros_like(query_pos)
        ref_logit = inverse_sigmoid(ref)
        lo = torch.tensor(self.pc_range[:3], dtype=x.dtype, device=x.device)
        hi = torch.tensor(self.pc_range[3:], dtype=x.dtype, device=x.device)
        classes, boxes = [], []
        for layer in self.layers:
            query = layer(query, x, depth.embed, query_pos=query_pos, key_pos=key_pos)
            reg = self.reg_branch(query)
            centre = torch.stack([reg[..., 0] + ref_logit[:, 0], reg[..., 1] + ref_logit[:, 1],
                                  reg[..., 4] + ref_logit[:, 2]], dim=-1).sigmoid() * (hi - lo) + lo
            boxes.append(torch.cat([centre[..., :2], reg[..., 2:4], centre[..., 2:3], reg[..., 5:]], dim=-1))
            classes.append(self.cls_branch(query))
        return {"depth": depth, "cls_logits": torch.stack(classes), "box_preds": torch.stack(boxes),
                "reference_points": ref}
