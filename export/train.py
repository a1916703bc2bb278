"""Training of the CatFree3D head on cached backbone features (single process or DDP under torchrun).

Reproducibility: the model is initialised from ``seed``; step ``k`` on rank ``r`` draws its images, flips, box
and depth noise, timesteps and diffusion noise from ``numpy.random.default_rng([seed, k, r])`` only (the feature
style mixing from ``default_rng([seed, k, r, 1])``, so turning it on leaves every other draw as it was). The data
order is therefore a function of (seed, step), and a run resumed from a checkpoint (model, optimiser, scheduler,
step) continues exactly as the uninterrupted run would.

Files in ``out``: ``config.json`` (full training config), ``log.jsonl`` (one JSON object per logged step or
validation), ``curves.png``, ``last.pt`` (checkpoint: every ``checkpoint_minutes``, at the end, on SIGTERM/SIGINT).
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from catfree3d.atomic import write_text_atomic
from catfree3d.data import IgnoreRules, load_omni3d
from catfree3d.errors import InputError
from catfree3d.export.batches import (
    Batch,
    ObjectTable,
    Sampler,
    batch_corners,
    make_batch,
    training_ranges,
)
from catfree3d.export.checkpoint import read_checkpoint, write_checkpoint
from catfree3d.export.config import TrainConfig
from catfree3d.export.contract import contract_depth_map_rule, contract_record
from catfree3d.export.curves import plot_curves
from catfree3d.export.diffusion import (
    containment,
    dims_l1,
    dz_l1,
    q_sample,
    training_loss,
)
from catfree3d.export.feature_style import mix_styles
from catfree3d.export.features import FeatureCache, build_cache, cache_key
from catfree3d.export.freeze import prompt_column_params
from catfree3d.export.model import CatFree3D, ModelConfig
from catfree3d.export.soup import span_ranges
from catfree3d.export.validation import validate
from catfree3d.export.warm_start import initial_weights, recorded_ranges
from catfree3d.models_spec import DepthMapRule
from catfree3d.runtime.prompts import SPREAD_WIDTH
from torch import nn

CHECKPOINT = "last.pt"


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


def lr_factor(step: int, tcfg: TrainConfig) -> float:
    """Learning-rate multiplier at ``step``: linear warm-up, then x lr_gamma at each drop fraction of ``steps``."""
    warm = min(1.0, (step + 1) / max(1, tcfg.warmup_steps))
    drops = sum(step >= frac * tcfg.steps for frac in tcfg.lr_drops)
    return warm * tcfg.lr_gamma**drops


def noisy_inputs(batch: Batch, mcfg: ModelConfig, tcfg: TrainConfig, alphas: torch.Tensor,
                 rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """(x_t (N,P,12), t (N,)): diffusion noise on n_train copies of x0 at t = floor(T u^t_power), u ~ U(0, 1)
    (uniform over 0..T-1 for t_power 1), or x_t = 0 (regress)."""
    n, p = batch.x0.shape
    if mcfg.objective == "regress":
        return torch.zeros(n, 1, p), torch.full((n,), float(mcfg.regress_t))
    if tcfg.t_power == 1.0:
        t = torch.from_numpy(rng.integers(0, mcfg.T, size=n))
    else:
        t = torch.from_numpy(np.minimum((mcfg.T * rng.random(n) ** tcfg.t_power).astype(np.int64), mcfg.T - 1))
    eps = torch.from_numpy(rng.standard_normal((n, tcfg.n_train, p))).float()
    x0 = batch.x0[:, None, :].expand(n, tcfg.n_train, p)
    return q_sample(x0, t, eps, alphas), t.float()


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
                     sched: torch.optim.lr_scheduler.LRScheduler, step: int, metrics: dict, elapsed: float,
                     ranges: dict[str, list[float]], contract: dict[str, Any] | None) -> None:
    state = {"model": net.state_dict(), "config": net.config.to_dict(), "train_config": tcfg.to_dict(),
             "training_ranges": ranges,
             "alphas_cumprod": net.alphas_cumprod.tolist(), "optimizer": opt.state_dict(),
             "scheduler": sched.state_dict(), "rng": torch.get_rng_state(), "step": step, "metrics": metrics,
             "elapsed_s": elapsed, "contract": contract}
    write_checkpoint(path, state)


def _checked_field(mcfg: ModelConfig, name: str) -> str:
    """``name``, a prompt field of ``mcfg`` (InputError naming the fields when it has none of that name)."""
    if name not in mcfg.prompt_fields:
        raise InputError(f"training option train_only_fields: {name!r} is not a prompt field of the model "
                         f"({', '.join(mcfg.prompt_fields)})")
    return name


def _load_data(path: str, cache_root: Path, flip: bool, threads: int, say: Callable[[str], None],
               rank: int, rule: DepthMapRule, mask_read_prob: float, max_images: int | None = None,
               augment: int | None = None, degrade: float = 0.0,
               erode_px: int = 0, adverse: float = 0.0) -> tuple[ObjectTable, FeatureCache]:
    dataset = load_omni3d(path, rules=IgnoreRules())
    if max_images is not None:
        dataset = replace(dataset, images=dataset.images[:max_images])
    # -wb: a box whose central region holds no depth reads the whole box (caches before it hold NaN there)
    name = (f"{cache_key(dataset, False)}-depths-p{rule.percentile:g}-r{rule.region:g}-w{SPREAD_WIDTH}-wb"
            f"{f'-degraded{degrade:g}' if degrade else ''}")
    only_masked = mask_read_prob == 1.0
    mask = f"-mask{f'-eroded{erode_px}' if erode_px else ''}"
    table = ObjectTable.from_dataset(dataset, rule, cache_root / f"{name}{mask if only_masked else ''}.npy",
                                     only_masked, degrade, erode_px)
    if 0.0 < mask_read_prob < 1.0:  # both reads, each object's drawn per step (batches.prompt_depths)
        masked = ObjectTable.from_dataset(dataset, rule, cache_root / f"{name}{mask}.npy", True, degrade, erode_px)
        table = replace(table, mask_reads=(masked.surface, masked.surface_proj, masked.spread, masked.spread_proj))
    read = f"maps degraded as a real depth source's for {100 * degrade:g}% of images, " if degrade else ""
    if mask_read_prob > 0.0:
        eroded = f" eroded by {erode_px} px" if erode_px else ""
        share = "" if only_masked else f" for {100 * mask_read_prob:g}% of prompts"
        read += f"the median over each object's ideal mask{eroded} where it shows a pixel{share}, else "
    say(f"{path}: {len(dataset.images)} images, {len(table.image)} usable objects (surface depths: "
        f"{read}{rule.describe()}); feature cache"
        f"{f' ({100 * adverse:g}% of the copies at night or in haze)' if adverse else ''} ...")
    if rank == 0:
        bar = _bar_callback("features", rank == 0)
        try:
            cache = build_cache(dataset, cache_root, flip, threads, progress=bar, augment=augment, adverse=adverse)
        finally:
            bar(None, None)
    if dist.is_initialized():
        dist.barrier()
    if rank != 0:
        cache = build_cache(dataset, cache_root, flip, threads, augment=augment, adverse=adverse)
    return table, cache


def _bar_callback(label: str, enabled: bool) -> Callable[[int | None, int | None], None]:
    """progress(done, total) drawing a rich bar on stderr when it is a TTY; progress(None, None) closes it."""
    if not (enabled and sys.stderr.isatty()):
        return lambda done, total: None
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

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
        checkpoint = read_checkpoint(ckpt_path, ("train_config",),
                                     "not a catfree3d training checkpoint (no train_config); cannot resume it")
        if checkpoint.get("soup"):
            raise InputError(f"{ckpt_path}: a weight average (catfree3d soup) has no run to resume; start a new run "
                             "from it with init_from")
        saved = TrainConfig.from_dict(checkpoint["train_config"], str(ckpt_path))
        tcfg = TrainConfig.from_dict({**saved.to_dict(), "max_minutes": tcfg.max_minutes, "threads": tcfg.threads,
                                      "cache_threads": tcfg.cache_threads}, str(ckpt_path))
    mcfg = ModelConfig.from_dict({**ModelConfig().to_dict(), **tcfg.model, "objective": tcfg.objective})
    tcfg.model = mcfg.to_dict()
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        write_text_atomic(out / "config.json", json.dumps(tcfg.to_dict(), indent=2) + "\n")
    # A resumed run keeps the contract it started with: a field it lacks is the legacy rule's (the median of the
    # central 50% x 50%), and a checkpoint from before the record keeps none (it exports with the template's values).
    contract = checkpoint.get("contract") if checkpoint is not None else contract_record(tcfg.depth_map_rule)
    rule = contract_depth_map_rule(contract)
    cache_root = Path(tcfg.cache) if tcfg.cache else out / "cache"
    cache_threads = tcfg.cache_threads or tcfg.threads
    table, cache = _load_data(tcfg.data, cache_root, tcfg.flip, cache_threads, say, rank, rule, tcfg.mask_read_prob,
                              tcfg.max_train_images, tcfg.photometric, tcfg.map_degrade_prob, tcfg.mask_erode_px,
                              tcfg.adverse_prob)
    val = (_load_data(tcfg.val, cache_root, False, cache_threads, say, rank, rule, tcfg.mask_read_prob) if tcfg.val
           else None)

    torch.manual_seed(tcfg.seed)
    net = CatFree3D(mcfg)
    trainable = Trainable(net)
    if tcfg.train_only_fields:
        params = prompt_column_params(net, [_checked_field(mcfg, f) for f in tcfg.train_only_fields])
    else:
        params = [p for p in trainable.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=tcfg.lr, weight_decay=0.0 if tcfg.train_only_fields else tcfg.weight_decay,
                            foreach=True)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, tcfg))
    step, metrics, elapsed_before = 0, {}, 0.0
    if checkpoint is not None:
        net.load_state_dict(checkpoint["model"])
        opt.load_state_dict(checkpoint["optimizer"])
        sched.load_state_dict(checkpoint["scheduler"])
        torch.set_rng_state(checkpoint["rng"])
        step, metrics, elapsed_before = checkpoint["step"], checkpoint["metrics"], checkpoint["elapsed_s"]
        say(f"resumed from {ckpt_path} at step {step}")
    elif tcfg.init_from:
        net.load_state_dict(initial_weights(tcfg.init_from, mcfg), strict=False)
        say(f"initialised from the trained weights of {tcfg.init_from}")
    model = nn.parallel.DistributedDataParallel(trainable) if world > 1 else trainable
    alphas = torch.from_numpy(net.alphas_cumprod)
    sampler = Sampler(table, cache, tcfg)
    ranges = training_ranges(table)
    start_ranges = recorded_ranges(tcfg.init_from) if tcfg.train_only_fields else None
    if start_ranges:  # the frozen network keeps what it was trained on; the new weights add this run's data
        ranges = span_ranges([ranges, start_ranges])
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
                             elapsed_before + time.monotonic() - start, ranges, contract)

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
            style_rng = np.random.default_rng([tcfg.seed, step, rank, 1])
            if tcfg.style_mix_prob > 0 and style_rng.random() < tcfg.style_mix_prob:
                batch = replace(batch, feats=mix_styles(batch.feats, tcfg.style_mix_levels, tcfg.style_mix_alpha,
                                                        style_rng))
            x_t, t = noisy_inputs(batch, mcfg, tcfg, alphas, rng)
            outputs, mu = model(batch, x_t, t)
            corners = [batch_corners(batch, x0, mcfg) for x0 in outputs]  # each stage's, once
            loss, parts = training_loss(corners, mu, batch.corners, tcfg.lambda_reg,
                                        tcfg.eta_weighting == "normalized", tcfg.wta_weight)
            if tcfg.dz_weight > 0:
                dz = dz_l1(outputs, batch.x0, batch.surface, mcfg.param_names.index("dz"), mcfg.scale)
                loss, parts = loss + tcfg.dz_weight * dz, {**parts, "dz": float(dz.detach())}
            if tcfg.dims_weight > 0:
                dims = dims_l1(outputs, batch.x0, mcfg.param_names.index("w"), mcfg.scale, mcfg.log_dims_range)
                loss, parts = loss + tcfg.dims_weight * dims, {**parts, "dims": float(dims.detach())}
            if tcfg.contain_weight > 0:
                short = torch.stack([containment(c, batch.boxes, batch.K, batch.size, batch.exact)
                                     for c in corners]).mean()
                loss, parts = loss + tcfg.contain_weight * short, {**parts, "short": float(short.detach())}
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
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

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

