"""MultiAttentionDecoderLayer: the operation order against a hand-written reference, masks, gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.model._torch import import_torch

torch = import_torch()

from depthlabels.testing import camera_rig  # noqa: E402
from depthlabels.errors import ConfigError  # noqa: E402
from depthlabels.geometry import apply_image_aug, aug_resize  # noqa: E402
from depthlabels.model import MultiAttentionDecoderLayer, PositionEncoder3D  # noqa: E402

B, Q, C, N, H, W, HD, WD = 2, 5, 8, 3, 3, 5, 2, 3


def attention(mha, query, key, value, mask=None):
    """Multi-head attention by hand from a torch MultiheadAttention's weights; mask True = ignore."""
    heads = mha.num_heads
    wq, wk, wv = mha.in_proj_weight.chunk(3)
    bq, bk, bv = mha.in_proj_bias.chunk(3)
    q, k, v = query @ wq.T + bq, key @ wk.T + bk, value @ wv.T + bv

    def split(x):
        return x.view(x.shape[0], x.shape[1], heads, -1).transpose(1, 2)  # (B, heads, L, d)

    q, k, v = split(q), split(k), split(v)
    scores = q @ k.transpose(-1, -2) / math.sqrt(q.shape[-1])
    if mask is not None:
        scores = scores.masked_fill(mask[:, None, None, :], float("-inf"))
    out = (scores.softmax(-1) @ v).transpose(1, 2).reshape(query.shape[0], query.shape[1], -1)
    return mha.out_proj(out)


def reference(layer, query, feats, depth, query_pos, key_pos, mask=None):
    """cross-depth → norm → self → norm → cross-view (keys + 3D pos) → norm → FFN → norm."""
    def tokens(x):
        return x.permute(0, 1, 3, 4, 2).reshape(x.shape[0], -1, x.shape[2])

    d, f, p = tokens(depth), tokens(feats), tokens(key_pos)
    m = None if mask is None else mask.reshape(mask.shape[0], -1)
    x = layer.norms[0](query + attention(layer.cross_depth_attn, query + query_pos, d, d))
    x = layer.norms[1](x + attention(layer.self_attn, x + query_pos, x + query_pos, x))
    x = layer.norms[2](x + attention(layer.cross_view_attn, x + query_pos, f + p, f, m))
    return layer.norms[3](x + layer.ffn(x))


@pytest.fixture()
def inputs():
    torch.manual_seed(0)
    return dict(query=torch.randn(B, Q, C), image_feats=torch.randn(B, N, C, H, W),
                depth_embed=torch.randn(B, N, C, HD, WD), query_pos=torch.randn(B, Q, C),
                key_pos=torch.randn(B, N, C, H, W))


def make_layer(**kwargs):
    torch.manual_seed(1)
    return MultiAttentionDecoderLayer(C, num_heads=2, ffn_dims=16, dropout=0.0, **kwargs).eval()


def test_matches_hand_written_reference(inputs):
    layer = make_layer()
    got = layer(inputs["query"], inputs["image_feats"], inputs["depth_embed"], query_pos=inputs["query_pos"],
                key_pos=inputs["key_pos"])
    assert got.shape == (B, Q, C) and got.dtype == torch.float32
    want = reference(layer, inputs["query"], inputs["image_feats"], inputs["depth_embed"], inputs["query_pos"],
                     inputs["key_pos"])
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


def test_key_padding_mask(inputs):
    layer = make_layer()
    mask = torch.zeros(B, N, H, W, dtype=torch.bool)
    mask[0, 1:] = True           # sample 0 sees only camera 0
    mask[1, :, :, 2:] = True     # sample 1 sees the left columns
    got = layer(**inputs, key_padding_mask=mask)
    want = reference(layer, inputs["query"], inputs["image_feats"], inputs["depth_embed"], inputs["query_pos"],
                     inputs["key_pos"], mask)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    # masked keys do not matter, unmasked ones do; the flat (B, N·H·W) form is the same mask
    changed = dict(inputs, image_feats=inputs["image_feats"].masked_fill(mask[:, :, None], 7.0))
    torch.testing.assert_close(layer(**changed, key_padding_mask=mask.flatten(1)), got)
    assert not torch.allclose(layer(**changed), layer(**inputs))


def test_depth_key_padding_mask(inputs):
    layer = make_layer()
    mask = torch.zeros(B, N, HD, WD, dtype=torch.bool)
    mask[:, 2] = True
    base = layer(**inputs, depth_key_padding_mask=mask)
    depth = inputs["depth_embed"].clone()
    depth[:, 2] += 5.0
    torch.testing.assert_close(layer(**dict(inputs, depth_embed=depth), depth_key_padding_mask=mask), base)
    depth[:, 0] += 5.0
    assert not torch.allclose(layer(**dict(inputs, depth_embed=depth), depth_key_padding_mask=mask), base)


def test_position_encoder_path_equals_explicit_key_pos(inputs):
    encoder = PositionEncoder3D(C, depth_num=4)
    layer = make_layer(position_encoder=encoder)
    lidar2img, _, _ = camera_rig((900, 1600))
    cams = torch.as_tensor(np.stack([apply_image_aug(lidar2img[:N], aug_resize(80 / 1600, 48 / 900))] * B),
                           dtype=torch.float32)
    key_pos, _ = encoder(cams, (48, 80), (H, W))
    args = {k: v for k, v in inputs.items() if k != "key_pos"}
    torch.testing.assert_close(layer(**args, lidar2img=cams, image_size=(48, 80)), layer(**args, key_pos=key_pos))


def test_gradients_reach_every_parameter(inputs):
    layer = MultiAttentionDecoderLayer(C, num_heads=2, ffn_dims=16, position_encoder=PositionEncoder3D(C, 4))
    lidar2img, _, _ = camera_rig((48, 80), focal=40.0)
    cams = torch.as_tensor(np.stack([lidar2img[:N]] * B), dtype=torch.float32)
    args = {k: v.requires_grad_(True) for k, v in inputs.items() if k != "key_pos"}
    layer(**args, lidar2img=cams, image_size=(48, 80)).square().mean().backward()
    missing = [n for n, p in layer.named_parameters() if p.grad is None or not torch.any(p.grad != 0)]
    assert missing == []
    assert all(torch.any(v.grad != 0) for v in args.values())  # queries, features and depth all matter


def test_bad_inputs(inputs):
    layer = make_layer()
    with pytest.raises(ConfigError, match="key_pos"):
        layer(**{k: v for k, v in inputs.items() if k != "key_pos"})
    with pytest.raises(ConfigError, match="bool"):
        layer(**inputs, key_padding_mask=torch.zeros(B, N * H * W))
    with pytest.raises(ConfigError, match="keys"):
        layer(**inputs, key_padding_mask=torch.zeros(B, N * H * W + 1, dtype=torch.bool))
    with pytest.raises(ConfigError, match="depth_embed"):
        layer(**dict(inputs, depth_embed=torch.randn(B, N, C + 1, HD, WD)))
    with pytest.raises(ConfigError, match="num_heads"):
        MultiAttentionDecoderLayer(C, num_heads=3)
