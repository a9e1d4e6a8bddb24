"""DDNLoss: equals a hand-written CaDDN / MonoDETR reference; fg/bg terms; ignore mask; input checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.model._torch import import_torch

torch = import_torch()

from depthlabels.config import DepthConfig  # noqa: E402
from depthlabels.testing import camera_rig, demo_boxes  # noqa: E402
from depthlabels.errors import ConfigError  # noqa: E402
from depthlabels.model import DDNLoss, softmax_focal_loss  # noqa: E402
from depthlabels.targets import object_depth_targets  # noqa: E402


def reference_loss(logits, bins, fg, ignore=None, alpha=0.25, gamma=2.0, fg_weight=13.0, bg_weight=1.0, eps=0.0):
    """CaDDN's DDN loss written out pixel by pixel in float64 (kornia focal loss + Balancer)."""
    logits = np.asarray(logits, dtype=np.float64)
    b, k, h, w = logits.shape
    fg_sum = bg_sum = 0.0
    count = 0
    for i in range(b):
        for y in range(h):
            for x in range(w):
                if ignore is not None and ignore[i, y, x]:
                    continue
                z = logits[i, :, y, x]
                log_p = z - (z.max() + math.log(np.exp(z - z.max()).sum()))
                p = np.exp(log_p)
                pixel = 0.0
                for c in range(k):
                    one_hot = (1.0 if c == bins[i, y, x] else 0.0) + eps
                    pixel += one_hot * (-alpha * (1 - p[c]) ** gamma * log_p[c])
                count += 1
                if fg[i, y, x]:
                    fg_sum += fg_weight * pixel
                else:
                    bg_sum += bg_weight * pixel
    return fg_sum / count, bg_sum / count


@pytest.fixture(scope="module")
def random_case():
    rng = np.random.default_rng(0)
    b, d, h, w = 3, 9, 5, 7
    logits = rng.normal(0, 2.0, (b, d + 1, h, w)).astype(np.float32)
    bins = rng.integers(0, d + 1, (b, h, w)).astype(np.uint8)
    fg = rng.random((b, h, w)) < 0.3
    fg[0, 0, 0], bins[0, 0, 0] = True, d  # a foreground cell beyond depth_max: fg weight, background class
    return logits, bins, fg


@pytest.mark.parametrize("eps", [0.0, 1e-6])
def test_equals_reference(random_case, eps):
    logits, bins, fg = random_case
    terms = DDNLoss(one_hot_eps=eps).terms(torch.from_numpy(logits), torch.from_numpy(bins), torch.from_numpy(fg))
    fg_ref, bg_ref = reference_loss(logits, bins, fg, eps=eps)
    assert float(terms.fg) == pytest.approx(fg_ref, rel=1e-5)
    assert float(terms.bg) == pytest.approx(bg_ref, rel=1e-5)
    assert float(terms.loss) == pytest.approx(fg_ref + bg_ref, rel=1e-5)
    assert int(terms.num_pixels) == bins.size and int(terms.num_fg) == int(fg.sum())
    assert terms.loss.shape == () and terms.loss.dtype == torch.float32


def test_weights_and_focusing_are_used(random_case):
    logits, bins, fg = random_case
    args = [torch.from_numpy(a) for a in random_case]
    base = DDNLoss().terms(*args)
    assert float(DDNLoss(fg_weight=26.0).terms(*args).fg) == pytest.approx(2 * float(base.fg), rel=1e-6)
    assert float(DDNLoss(bg_weight=0.0).terms(*args).bg) == 0.0
    fg_ref, bg_ref = reference_loss(logits, bins, fg, alpha=0.5, gamma=0.0)
    assert float(DDNLoss(alpha=0.5, gamma=0.0)(*args)) == pytest.approx(fg_ref + bg_ref, rel=1e-5)


def test_all_background_has_zero_fg_term():
    torch.manual_seed(0)
    logits = torch.randn(2, 5, 4, 6)
    bins = torch.full((2, 4, 6), 4, dtype=torch.uint8)
    fg = torch.zeros(2, 4, 6, dtype=torch.bool)
    terms = DDNLoss().terms(logits, bins, fg)
    assert float(terms.fg) == 0.0 and int(terms.num_fg) == 0
    assert float(terms.bg) > 0 and float(terms.loss) == float(terms.bg)


def test_ignore_mask_drops_cells(random_case):
    logits, bins, fg = random_case
    ignore = np.zeros_like(fg)
    ignore[1] = True
    ignore[0, :, :2] = True
    terms = DDNLoss().terms(*(torch.from_numpy(a) for a in (logits, bins, fg, ignore)))
    fg_ref, bg_ref = reference_loss(logits, bins, fg, ignore=ignore)
    assert float(terms.fg) == pytest.approx(fg_ref, rel=1e-5) and float(terms.bg) == pytest.approx(bg_ref, rel=1e-5)
    assert int(terms.num_pixels) == int((~ignore).sum())
    # ignored cells do not matter at all
    changed = logits.copy()
    changed[ignore.repeat(logits.shape[1], 0).reshape(logits.shape)] = 0.0
    other = DDNLoss()(torch.from_numpy(changed), torch.from_numpy(bins), torch.from_numpy(fg), torch.from_numpy(ignore))
    assert float(other) == pytest.approx(float(terms.loss), rel=1e-6)


def test_real_targets_numpy_and_camera_axis():
    """bins / fg exactly as object_depth_targets makes them (numpy uint8 / bool, (M, H, W))."""
    config = DepthConfig(stride=32, num_bins=16)
    lidar2img, _, _ = camera_rig((900, 1600))
    t = object_depth_targets(demo_boxes()[0], lidar2img, (900, 1600), config)
    assert t.bins.dtype == np.uint8 and t.fg.dtype == bool and t.fg.any()
    m, h, w = t.bins.shape
    torch.manual_seed(0)
    logits = torch.randn(m, config.num_bins + 1, h, w)
    loss = DDNLoss()(logits, t.bins, t.fg)
    fg_ref, bg_ref = reference_loss(logits.numpy(), t.bins, t.fg)
    assert float(loss) == pytest.approx(fg_ref + bg_ref, rel=1e-5)
    # (B, N, ...) batches flatten to (B·N, ...)
    batched = DDNLoss()(logits.view(1, m, -1, h, w), torch.from_numpy(t.bins)[None], torch.from_numpy(t.fg)[None])
    assert float(batched) == pytest.approx(float(loss), rel=1e-6)


def test_gradient_is_finite_and_lowers_the_loss(random_case):
    logits, bins, fg = (torch.from_numpy(a) for a in random_case)
    logits = logits.clone().requires_grad_(True)
    loss = DDNLoss()(logits, bins, fg)
    loss.backward()
    assert torch.isfinite(logits.grad).all()
    with torch.no_grad():
        assert float(DDNLoss()(logits - 1.0 * logits.grad, bins, fg)) < float(loss)


def test_focal_loss_of_confident_right_answer_is_tiny():
    logits = torch.zeros(1, 3, 1, 1)
    logits[0, 1] = 20.0
    target = torch.ones(1, 1, 1, dtype=torch.long)
    assert float(softmax_focal_loss(logits, target)) < 1e-12
    assert float(softmax_focal_loss(logits, torch.zeros_like(target))) > 4.0


@pytest.mark.parametrize("change,match", [
    (lambda l, b, f: (l, b + 9, f), r"\[0, 9\]"),
    (lambda l, b, f: (l, b[:, :-1], f), "shape"),
    (lambda l, b, f: (l, b.float(), f), "integer"),
    (lambda l, b, f: (l, b, f.long()), "bool"),
    (lambda l, b, f: (l.long(), b, f), "floating"),
])
def test_bad_inputs(random_case, change, match):
    logits, bins, fg = (torch.from_numpy(a) for a in random_case)
    with pytest.raises(ConfigError, match=match):
        DDNLoss()(*change(logits, bins.long(), fg))


def test_bad_arguments():
    with pytest.raises(ConfigError, match="gamma"):
        DDNLoss(gamma=-1.0)
