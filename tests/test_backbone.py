"""The project's EfficientNet-Lite0 with the packaged ImageNet weights: it classifies, and its taps are sound."""

import cv2
import numpy as np
import pytest
import torch

from catfree3d.export.backbone import TAP_CHANNELS, pretrained_lite0
from catfree3d.export.model import Backbone

skimage_data = pytest.importorskip("skimage.data")


def _normalise(rgb: np.ndarray) -> torch.Tensor:
    return torch.from_numpy((rgb.astype(np.float32) - 127.0) / 128.0).permute(2, 0, 1)[None]


def test_cat_photo_is_classified_as_a_cat() -> None:
    net = pretrained_lite0(include_head=True)
    rgb = cv2.resize(skimage_data.chelsea(), (224, 224), interpolation=cv2.INTER_AREA)
    with torch.no_grad():
        logits = net(_normalise(rgb))
    top = logits.argmax(dim=1).item()
    assert 281 <= top <= 285  # ImageNet domestic cats (tabby, tiger cat, Persian, Siamese, Egyptian)


def test_taps_have_the_documented_strides_and_channels() -> None:
    with torch.no_grad():
        feats = Backbone()(torch.zeros(1, 3, 160, 96))
    assert [f.shape for f in feats] == [
        (1, c, 160 // s, 96 // s) for c, s in zip(TAP_CHANNELS, (8, 16, 32))
    ]


def test_features_do_not_depend_on_batch_composition() -> None:
    backbone = Backbone()
    backbone.train()  # must stay in eval mode: BatchNorm running statistics, never batch statistics
    rgb = cv2.resize(skimage_data.chelsea(), (128, 96), interpolation=cv2.INTER_AREA)
    cat = _normalise(rgb)
    noise = torch.randn(2, 3, 96, 128, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        alone = backbone(cat)
        batched = backbone(torch.cat([noise[:1], cat, noise[1:]]))
    for a, b in zip(alone, batched):
        torch.testing.assert_close(a[0], b[1], atol=1e-4, rtol=1e-4)


def test_backbone_is_frozen() -> None:
    assert not any(p.requires_grad for p in Backbone().parameters())
