"""Validation during training: val IoU3D / NHD of the current weights with GT 2D boxes and GT centre depths."""

from __future__ import annotations

import numpy as np
import torch

from catfree3d.export.batches import ObjectTable, make_batch
from catfree3d.export.config import TrainConfig, spec
from catfree3d.export.contract import filled_spec
from catfree3d.export.features import FeatureCache
from catfree3d.export.model import CatFree3D
from catfree3d.export.torch_engine import torch_sampler
from catfree3d.runtime import box_params
from catfree3d.runtime.geometry import box_corners
from catfree3d.runtime.sampler import Conditions, select_min_mu


@torch.no_grad()
def validate(net: CatFree3D, table: ObjectTable, cache: FeatureCache, tcfg: TrainConfig,
             chunk: int = 16) -> dict[str, float]:
    """Val metrics with GT 2D boxes and GT depth: DDIM 1 step (spec sampling), ``val_samples`` proposals, min mu.

    Noise is fixed (seed 0 per chunk of images), so curves compare across steps. Returns val_iou (%), val_nhd,
    and the same per group (seen / novel) where the data says.
    """
    from catfree3d.metrics import iou_3d, nhd

    was_training = net.training
    net.eval()
    mcfg = net.config
    images = [i for i, objs in enumerate(table.objects) if len(objs)][: tcfg.val_images]
    by_bucket: dict[str, list[int]] = {}
    for i in images:
        by_bucket.setdefault(cache.locate(i, False)[0], []).append(i)
    preds, gts, groups = [], [], []
    steps = spec().sampling.steps
    box_sampler = torch_sampler(net, filled_spec(net)[0])
    for bucket in sorted(by_bucket):
        ids = by_bucket[bucket]
        for start in range(0, len(ids), chunk):
            part = ids[start:start + chunk]
            batch = make_batch(table, cache, part, [False] * len(part), [table.objects[i] for i in part], mcfg)
            cond = net.prompt_encoder(*batch.feats, batch.boxes_in, batch.prompt, batch.image_index)
            out = box_sampler.sample(Conditions(cond, batch.prompt), samples=tcfg.val_samples, steps=steps,
                                     seed=np.random.default_rng(start))
            params, _ = select_min_mu(out.params, out.mu)
            c, d, R = box_params.decode(box_sampler.spec.box_params, params, batch.boxes.double().numpy(),
                                        batch.depth.double().numpy(), batch.surface.numpy() > 0,
                                        batch.K.double().numpy(), batch.size.double().numpy())
            preds.append(box_corners(c, d, R))
            gts.append(batch.corners.double().numpy())
            groups.extend(batch.group)
    net.train(was_training)
    pred, gt = np.concatenate(preds), np.concatenate(gts)
    iou, dist_ = iou_3d(pred, gt), nhd(pred, gt)
    metrics = {"val_iou": float(np.mean(iou) * 100), "val_nhd": float(np.nanmean(dist_))}
    g = np.array([str(x) for x in groups])
    for name in ("seen", "novel"):
        if (g == name).any() and (g != name).any():
            metrics[f"val_iou_{name}"] = float(np.mean(iou[g == name]) * 100)
            metrics[f"val_nhd_{name}"] = float(np.nanmean(dist_[g == name]))
    return metrics
