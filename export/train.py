"""Training of the CatFree3D head on cached backbone features (single process or DDP under torchrun).

Reproducibility: the model is initialised from ``seed``; step ``k`` on rank ``r`` draws its images, flips, box
and depth noise, timesteps and diffusion noise from ``numpy.random.default_rng([seed, k, r])`` only. The data
order is therefore a function of (seed, step), and a run resumed from a checkpoint (model, optimiser, scheduler,
step) continues exactly as the uninterrupted run would.

Files in ``out``: ``config.json`` (full training config), ``log.jsonl`` (one JSON object per logged step or
validation), ``curves.png``, ``last.pt`` (checkpoint: every ``checkpoint_minutes``, at the end, on SIGTERM/SIGINT).
"""

from __future__ import annotations

import io
import json
import os
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from catfree3d.atomic import write_bytes_atomic, write_text_atomic
from catfree3d.data import IgnoreRules, Omni3DDataset, load_omni3d
from catfree3d.errors import InputError
from catfree3d.evaluation.noise import BoxNoise, perturb_boxes
from catfree3d.evaluation.prompts import gt_box_2d
from catfree3d.export.config import TrainConfig, spec
from catfree3d.export.contract import contract_record, filled_spec
from catfree3d.export.diffusion import q_sample, training_loss
from catfree3d.export.features import FeatureCache, build_cache
from catfree3d.export.model import N_PARAMS, CatFree3D, ModelConfig
from catfree3d.export.torch_engine import TorchEngine
from catfree3d.export.torch_geometry import make_prompt
from catfree3d.runtime.geometry import box_corners, decode_box, encode_box
from catfree3d.runtime.preprocess import LetterboxTransform
from catfree3d.runtime.sampler import Conditions, select_min_mu
from catfree3d.runtime.sampler import Sampler as BoxSampler

CHECKPOINT = "last.pt"


def flip_labels(
    boxes: np.ndarray, center: np.ndarray, R: np.ndarray, K: np.ndarray, width: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Labels of the horizontally mirrored image (pixel u -> W-1-u): boxes (N,4), center (N,3), R (N,3,3), K (3,3).

    The camera x axis is mirrored (centre x -> -x, cx -> W-1-cx) and, to keep R a proper rotation, one object
    axis too: R -> diag(-1,1,1) R diag(1,1,-1) (Omni3D); the box's corner set is then exactly the mirror image.
    """
    fb = np.stack([width - 1 - boxes[:, 2], boxes[:, 1], width - 1 - boxes[:, 0], boxes[:, 3]], axis=-1)
    fc = center * np.array([-1.0, 1.0, 1.0])
    fR = np.diag([-1.0, 1.0, 1.0]) @ R @ np.diag([1.0, 1.0, -1.0])
    fK = K.copy()
    fK[0, 2] = width - 1 - K[0, 2]
    fK[0, 1] = -K[0, 1]
    return fb, fc, fR, fK


@dataclass
class ObjectTable:
    """The usable objects of a dataset as arrays (objects not ``ignore``d), grouped by image.

    Per object: ``image`` index, GT 2D box (N,4) px, center (N,3), dims (N,3), R (N,3,3), depth (N,), group.
    Per image: ``objects[i]`` (indices), K (I,3,3), size (I,2) (W, H) px.
    """

    image: np.ndarray
    boxes: np.ndarray
    center: np.ndarray
    dims: np.ndarray
    R: np.ndarray
    depth: np.ndarray
    group: list[str | None]
    objects: list[np.ndarray]
    K: np.ndarray
    size: np.ndarray

    @classmethod
    def from_dataset(cls, dataset: Omni3DDataset) -> ObjectTable:
        rows: dict[str, list] = {k: [] for k in ("image", "boxes", "center", "dims", "R", "depth", "group")}
        objects = []
        for i, rec in enumerate(dataset.images):
            start = len(rows["image"])
            for obj in rec.objects:
                if obj.ignore:
                    continue
                rows["image"].append(i)
                rows["boxes"].append(gt_box_2d(obj, rec.K, (rec.width, rec.height))[0])
                rows["center"].append(obj.center_cam)
                rows["dims"].append(obj.dimensions)
                rows["R"].append(obj.R_cam)
                rows["depth"].append(obj.depth)
                rows["group"].append(obj.group)
            objects.append(np.arange(start, len(rows["image"])))
        if not rows["image"]:
            raise InputError(f"{dataset.path}: no usable objects (all ignored or none annotated)")
        arr = {k: np.asarray(v, dtype=np.float64) for k, v in rows.items() if k not in ("image", "group")}
        return cls(image=np.asarray(rows["image"], dtype=np.int64), group=rows["group"], objects=objects,
                   K=np.stack([r.K for r in dataset.images]),
                   size=np.array([[r.width, r.height] for r in dataset.images], dtype=np.float64), **arr)


@dataclass
class Batch:
    """One step's tensors (N objects grouped by image, B images of one bucket)."""

    feats: tuple[torch.Tensor, torch.Tensor, torch.Tensor]
    image_index: torch.Tensor
    boxes_in: torch.Tensor
    prompt: torch.Tensor
    depth: torch.Tensor
    K: torch.Tensor
    size: torch.Tensor
    x0: torch.Tensor
    corners: torch.Tensor
    group: list[str | None]


def make_batch(
    table: ObjectTable,
    cache: FeatureCache,
    images: list[int],
    flips: list[bool],
    picks: list[np.ndarray],
    mcfg: ModelConfig,
    rng: np.random.Generator | None = None,
    tcfg: TrainConfig | None = None,
) -> Batch:
    """Tensors for ``images`` (one bucket) with their objects ``picks`` (indices into the table), mirrored where
    ``flips``; with ``rng`` and ``tcfg`` the prompts get the configured box and depth noise (training)."""
    image_spec = spec().image
    bucket = None
    rows, idx, boxes_in, boxes_o, depth, Ks, sizes, x0s, corners, groups = ([] for _ in range(10))
    noise = None
    if rng is not None and tcfg is not None and tcfg.box_noise_max > 0 and rng.random() < tcfg.box_noise_prob:
        noise = BoxNoise(*(rng.uniform(0.0, tcfg.box_noise_max, size=2)))
    for b, (i, flipped, pick) in enumerate(zip(images, flips, picks)):
        bucket, row = cache.locate(i, flipped)
        rows.append(row)
        W, H = table.size[i]
        box, center, R, K = table.boxes[pick], table.center[pick], table.R[pick], table.K[i]
        if flipped:
            box, center, R, K = flip_labels(box, center, R, K, W)
        z = table.depth[pick]
        if noise is not None:
            box = perturb_boxes(box, (int(W), int(H)), noise, rng)
        if rng is not None and tcfg is not None and tcfg.depth_noise > 0:
            z = z * np.exp(tcfg.depth_noise * rng.standard_normal(len(pick)))
        tf = LetterboxTransform.fit(int(W), int(H), image_spec.input_long_side, image_spec.stride)
        idx.append(np.full(len(pick), b))
        boxes_in.append(tf.boxes_to_input(box))
        boxes_o.append(box)
        depth.append(z)
        Ks.append(np.broadcast_to(K, (len(pick), 3, 3)))
        sizes.append(np.broadcast_to([W, H], (len(pick), 2)))
        x0s.append(encode_box(center, table.dims[pick], R, K, np.array([W, H]), mcfg.max_dims, mcfg.scale))
        corners.append(box_corners(center, table.dims[pick], R))
        groups.extend(table.group[j] for j in pick)
    feats = cache.load(bucket, rows)

    def cat(parts: list[np.ndarray], dtype: torch.dtype = torch.float32) -> torch.Tensor:
        return torch.from_numpy(np.concatenate(parts)).to(dtype)

    K_t, size_t, depth_t = cat(Ks), cat(sizes), cat(depth)
    return Batch(feats=feats, image_index=cat(idx, torch.long), boxes_in=cat(boxes_in),
                 prompt=make_prompt(cat(boxes_o), depth_t, K_t, size_t), depth=depth_t, K=K_t, size=size_t,
                 x0=cat(x0s), corners=cat(corners), group=groups)


class Trainable(nn.Module):
    """The trained part (prompt encoder + denoiser) as one module, so DDP sees a single forward."""

    def __init__(self, net: CatFree3D) -> None:
        super().__init__()
        self.prompt_encoder = net.prompt_encoder
        self.denoiser = net.denoiser

    def forward(self, batch: Batch, x_t: torch.Tensor, t: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        """Every stage's x0 (N,P,11) and mu (N,P) for noisy boxes x_t (N,P,11) at timesteps t (N,)."""
        cond = self.prompt_encoder(*batch.feats, batch.boxes_in, batch.prompt, batch.image_index)
        return self.denoiser.forward_stages(x_t, t, cond, batch.prompt)


class Sampler:
    """The data order: which images (of which bucket), flips and objects step ``k`` of rank ``r`` uses."""

    def __init__(self, table: ObjectTable, cache: FeatureCache, tcfg: TrainConfig) -> None:
        self.table, self.cache, self.tcfg = table, cache, tcfg
        by_bucket: dict[str, list[int]] = {}
        for i, objs in enumerate(table.objects):
            if len(objs):
                by_bucket.setdefault(cache.locate(i, False)[0], []).append(i)
        self.buckets = sorted(by_bucket)
        self.images = [np.asarray(by_bucket[b]) for b in self.buckets]
        counts = np.array([len(v) for v in self.images], dtype=np.float64)
        self.weights = counts / counts.sum()

    def draw(self, rng: np.random.Generator) -> tuple[list[int], list[bool], list[np.ndarray]]:
        """(images, flips, object picks) for one step."""
        pool = self.images[int(rng.choice(len(self.buckets), p=self.weights))]
        chosen = rng.choice(pool, size=min(self.tcfg.images_per_step, len(pool)), replace=False)
        images = sorted(int(i) for i in chosen)
        flips = [bool(self.tcfg.flip and rng.random() < 0.5) for _ in images]
        picks = []
        for i in images:
            objs = self.table.objects[i]
            if len(objs) > self.tcfg.objects_per_image:
                objs = np.sort(rng.choice(objs, size=self.tcfg.objects_per_image, replace=False))
            picks.append(objs)
        return images, flips, picks


def lr_factor(step: int, tcfg: TrainConfig) -> float:
    """Learning-rate multiplier at ``step``: linear warm-up, then x lr_gamma at each drop fraction of ``steps``."""
    warm = min(1.0, (step + 1) / max(1, tcfg.warmup_steps))
    drops = sum(step >= frac * tcfg.steps for frac in tcfg.lr_drops)
    return warm * tcfg.lr_gamma**drops


def noisy_inputs(batch: Batch, mcfg: ModelConfig, tcfg: TrainConfig, alphas: torch.Tensor,
                 rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """(x_t (N,P,11), t (N,)): diffusion noise on n_train copies of x0 at t ~ U{0..T-1}, or x_t = 0 (regress)."""
    n = batch.x0.shape[0]
    if mcfg.objective == "regress":
        return torch.zeros(n, 1, N_PARAMS), torch.full((n,), float(mcfg.regress_t))
    t = torch.from_numpy(rng.integers(0, mcfg.T, size=n))
    eps = torch.from_numpy(rng.standard_normal((n, tcfg.n_train, N_PARAMS))).float()
    x0 = batch.x0[:, None, :].expand(n, tcfg.n_train, N_PARAMS)
    return q_sample(x0, t, eps, alphas), t.float()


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
    box_sampler = BoxSampler(TorchEngine(net), filled_spec(net)[0])
    for bucket in sorted(by_bucket):
        ids = by_bucket[bucket]
        for start in range(0, len(ids), chunk):
            part = ids[start:start + chunk]
            batch = make_batch(table, cache, part, [False] * len(part), [table.objects[i] for i in part], mcfg)
            cond = net.prompt_encoder(*batch.feats, batch.boxes_in, batch.prompt, batch.image_index)
            rng = np.random.default_rng(start)
            out = box_sampler.sample(Conditions(cond, batch.prompt), samples=tcfg.val_samples, steps=steps, seed=rng)
            params, _ = select_min_mu(out.params, out.mu)
            c, d, R = decode_box(params, batch.depth.double().numpy(),
                                 batch.K.double().numpy(), batch.size.double().numpy(), mcfg.max_dims,
                                 mcfg.scale, spec().box_params.min_dim)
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


def plot_curves(log_path: Path, png_path: Path) -> None:
    """PNG of the training loss (smoothed) and the validation IoU3D / NHD against step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in log_path.read_text(encoding="utf-8").splitlines() if line.strip()]
    train = [r for r in rows if "loss" in r]
    val = [r for r in rows if "val_iou" in r]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    if train:
        steps = np.array([r["step"] for r in train])
        for key, label in (("loss", "loss"), ("chamfer", "chamfer / diag (last stage)")):
            y = np.array([r[key] for r in train])
            k = max(1, len(y) // 50)
            axes[0].plot(steps[: len(y) - k + 1], np.convolve(y, np.ones(k) / k, mode="valid"), label=label)
        axes[0].set_yscale("log")
        axes[0].legend()
    if val:
        vs = [r["step"] for r in val]
        axes[1].plot(vs, [r["val_iou"] for r in val], "o-")
        axes[2].plot(vs, [r["val_nhd"] for r in val], "o-")
    for ax, title in zip(axes, ("train loss", "val IoU3D (%)", "val NHD")):
        ax.set_title(title)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_bytes_atomic(png_path, buf.getvalue())


class _Stop:
    """Set by SIGTERM / SIGINT; the loop checks it between steps, checkpoints and exits."""

    def __init__(self) -> None:
        self.requested = False
        self._previous = {sig: signal.signal(sig, self._handle) for sig in (signal.SIGTERM, signal.SIGINT)}

    def _handle(self, signum: int, frame: object) -> None:
        self.requested = True

    def restore(self) -> None:
        """Reinstall the handlers that were active before."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def _dist_info() -> tuple[int, int]:
    """(rank, world size); initialises the process group (gloo on CPU, nccl on GPU) under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def _save_checkpoint(path: Path, net: CatFree3D, tcfg: TrainConfig, opt: torch.optim.Optimizer,
                     sched: torch.optim.lr_scheduler.LRScheduler, step: int, metrics: dict, elapsed: float) -> None:
    state = {"model": net.state_dict(), "config": net.config.to_dict(), "train_config": tcfg.to_dict(),
             "alphas_cumprod": net.alphas_cumprod.tolist(), "optimizer": opt.state_dict(),
             "scheduler": sched.state_dict(), "rng": torch.get_rng_state(), "step": step, "metrics": metrics,
             "elapsed_s": elapsed, "contract": contract_record()}
    buf = io.BytesIO()
    torch.save(state, buf)
    write_bytes_atomic(path, buf.getvalue())


def _load_data(path: str, cache_root: Path, flip: bool, threads: int, say: Callable[[str], None],
               rank: int, max_images: int | None = None) -> tuple[ObjectTable, FeatureCache]:
    dataset = load_omni3d(path, rules=IgnoreRules())
    if max_images is not None:
        dataset = replace(dataset, images=dataset.images[:max_images])
    table = ObjectTable.from_dataset(dataset)
    say(f"{path}: {len(dataset.images)} images, {len(table.image)} usable objects; feature cache ...")
    if rank == 0:
        bar = _bar_callback("features", rank == 0)
        try:
            cache = build_cache(dataset, cache_root, flip, threads, progress=bar)
        finally:
            bar(None, None)
    if dist.is_initialized():
        dist.barrier()
    if rank != 0:
        cache = build_cache(dataset, cache_root, flip, threads)
    return table, cache


def _bar_callback(label: str, enabled: bool) -> Callable[[int | None, int | None], None]:
    """progress(done, total) drawing a rich bar on stderr when it is a TTY; progress(None, None) closes it."""
    if not (enabled and sys.stderr.isatty()):
        return lambda done, total: None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    task = None

    def update(done: int | None, total: int | None) -> None:
        nonlocal task
        if done is None:
            if task is not None:
                bar.stop()
            return
        if task is None:
            bar.start()
            task = bar.add_task(label, total=total)
        bar.update(task, completed=done)

    return update


def train(tcfg: TrainConfig, resume: bool = False, say: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run (or resume) training as configured; returns the final metrics. See the module docstring for files."""
    rank, world = _dist_info()
    say = say if say is not None and rank == 0 else (lambda msg: None)
    torch.set_num_threads(tcfg.threads)
    out = Path(tcfg.out)
    ckpt_path = out / CHECKPOINT
    checkpoint = None
    if ckpt_path.exists():
        if not resume:
            raise InputError(f"{ckpt_path}: a run already exists there; pass --resume or choose another --out")
        checkpoint = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        saved = TrainConfig.from_dict(checkpoint["train_config"], str(ckpt_path))
        tcfg = TrainConfig.from_dict({**saved.to_dict(), "max_minutes": tcfg.max_minutes, "threads": tcfg.threads,
                                      "cache_threads": tcfg.cache_threads}, str(ckpt_path))
    mcfg = ModelConfig.from_dict({**ModelConfig().to_dict(), **tcfg.model, "objective": tcfg.objective})
    tcfg.model = mcfg.to_dict()
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        write_text_atomic(out / "config.json", json.dumps(tcfg.to_dict(), indent=2) + "\n")
    cache_root = Path(tcfg.cache) if tcfg.cache else out / "cache"
    cache_threads = tcfg.cache_threads or tcfg.threads
    table, cache = _load_data(tcfg.data, cache_root, tcfg.flip, cache_threads, say, rank, tcfg.max_train_images)
    val = _load_data(tcfg.val, cache_root, False, cache_threads, say, rank) if tcfg.val else None

    torch.manual_seed(tcfg.seed)
    net = CatFree3D(mcfg)
    trainable = Trainable(net)
    params = [p for p in trainable.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=tcfg.lr, weight_decay=tcfg.weight_decay, foreach=True)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, tcfg))
    step, metrics, elapsed_before = 0, {}, 0.0
    if checkpoint is not None:
        net.load_state_dict(checkpoint["model"])
        opt.load_state_dict(checkpoint["optimizer"])
        sched.load_state_dict(checkpoint["scheduler"])
        torch.set_rng_state(checkpoint["rng"])
        step, metrics, elapsed_before = checkpoint["step"], checkpoint["metrics"], checkpoint["elapsed_s"]
        say(f"resumed from {ckpt_path} at step {step}")
    model = nn.parallel.DistributedDataParallel(trainable) if world > 1 else trainable
    alphas = torch.from_numpy(net.alphas_cumprod)
    sampler = Sampler(table, cache, tcfg)
    log_path = out / "log.jsonl"
    if rank == 0:
        kept = []
        if log_path.exists() and checkpoint is not None:
            kept = [ln for ln in log_path.read_text(encoding="utf-8").splitlines()
                    if ln.strip() and json.loads(ln)["step"] <= step]
        write_text_atomic(log_path, "".join(ln + "\n" for ln in kept))
    stop = _Stop()
    start = time.monotonic()
    last_ckpt = start
    progress = _progress(rank == 0, tcfg.steps, step)

    def log(record: dict) -> None:
        if rank == 0:
            with open(log_path, "a", encoding="utf-8") as f:
                f.write(json.dumps(record) + "\n")

    def checkpoint_now() -> None:
        if rank == 0:
            _save_checkpoint(ckpt_path, net, tcfg, opt, sched, step, metrics,
                             elapsed_before + time.monotonic() - start)

    net.train()
    try:
        while step < tcfg.steps:
            out_of_time = tcfg.max_minutes is not None and time.monotonic() - start > 60 * tcfg.max_minutes
            halt = torch.tensor([float(stop.requested or out_of_time)])
            if world > 1:
                dist.all_reduce(halt)
            if halt.item() > 0:
                break
            rng = np.random.default_rng([tcfg.seed, step, rank])
            batch = make_batch(table, cache, *sampler.draw(rng), mcfg, rng, tcfg)
            x_t, t = noisy_inputs(batch, mcfg, tcfg, alphas, rng)
            outputs, mu = model(batch, x_t, t)
            loss, parts = training_loss(outputs, mu, batch.corners, batch.depth, batch.K, batch.size,
                                        net.denoiser.max_dims, mcfg.scale, spec().box_params.min_dim,
                                        tcfg.lambda_reg, tcfg.eta_weighting == "normalized")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if tcfg.grad_clip > 0:
                nn.utils.clip_grad_norm_(params, tcfg.grad_clip)
            opt.step()
            sched.step()
            step += 1
            if step % tcfg.log_every == 0 or step == 1:
                log({"step": step, "loss": float(loss.detach()), **parts, "lr": opt.param_groups[0]["lr"],
                     "objects": len(batch.x0), "elapsed_s": round(elapsed_before + time.monotonic() - start, 2)})
            if val is not None and rank == 0 and (step % tcfg.val_every == 0 or step == tcfg.steps):
                metrics = {"step": step, **validate(net, *val, tcfg)}
                log(metrics)
                plot_curves(log_path, out / "curves.png")
            if world > 1 and val is not None and (step % tcfg.val_every == 0 or step == tcfg.steps):
                dist.barrier()
            progress(step, float(loss.detach()), metrics)
            if time.monotonic() - last_ckpt > 60 * tcfg.checkpoint_minutes:
                checkpoint_now()
                last_ckpt = time.monotonic()
        if val is not None and rank == 0 and step > 0 and metrics.get("step") != step:
            metrics = {"step": step, **validate(net, *val, tcfg)}  # stopped early: validate the final weights
            log(metrics)
        checkpoint_now()
        if rank == 0:
            plot_curves(log_path, out / "curves.png")
    finally:
        stop.restore()
        progress(None, None, None)
        if world > 1 and dist.is_initialized():
            dist.destroy_process_group()
    say(f"stopped at step {step}; checkpoint {ckpt_path}")
    return {"step": step, **{k: v for k, v in metrics.items() if k != "step"}}


def _progress(enabled: bool, total: int, done: int) -> Callable[[int | None, float | None, dict | None], None]:
    """A progress callback (rich bar on stderr when it is a TTY); call with None to close."""
    if not (enabled and sys.stderr.isatty()):
        return lambda *args: None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(TextColumn("train"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                   TextColumn("{task.fields[info]}"), transient=False)
    task = bar.add_task("train", total=total, completed=done, info="")
    bar.start()

    def update(step: int | None, loss: float | None, metrics: dict | None) -> None:
        if step is None:
            bar.stop()
            return
        info = f"loss {loss:.4f}"
        if metrics and "val_iou" in metrics:
            info += f"  val IoU {metrics['val_iou']:.1f}  NHD {metrics['val_nhd']:.3f}"
        bar.update(task, completed=step, info=info)

    return update

