"""Training: the loss falls on a tiny set, kill -9 + --resume equals an uninterrupted run, DDP runs."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from catfree3d.cli import app
from catfree3d.data import load_omni3d
from catfree3d.depth_prompts import masked_surface_depths, record_depth_map
from catfree3d.errors import InputError
from catfree3d.export.config import TrainConfig
from catfree3d.export.features import build_cache
from catfree3d.export.train import train
from catfree3d.inputs import map_depths
from catfree3d.models_spec import DepthMapRule
from catfree3d.runtime.prompts import SPREAD_WIDTH
from typer.testing import CliRunner

TINY_MODEL = {"d_model": 32, "stages": 2, "roi_channels": 8, "attn_dim": 16}
CLI = [str(Path(sys.executable).with_name("catfree3d")), "train"]


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """12 train + 4 val synthetic images (96 px) with their feature cache already built."""
    root = tmp_path_factory.mktemp("synth")
    runner = CliRunner()
    for split, n, seed in (("train", 12, 1), ("val", 4, 2)):
        res = runner.invoke(app, ["synth", "--out", str(root), "--images", str(n), "--size", "96", "--seed",
                                  str(seed), "--split", split])
        assert res.exit_code == 0, res.output
    cache = root / "cache"
    build_cache(load_omni3d(root / "train.json"), cache, flip=True, engine="torch")
    build_cache(load_omni3d(root / "val.json"), cache, flip=False, engine="torch")
    return {"train": root / "train.json", "val": root / "val.json", "cache": cache}


def _config(tiny_data: dict[str, Path], out: Path, **overrides: object) -> TrainConfig:
    values = dict(data=str(tiny_data["train"]), val=str(tiny_data["val"]), out=str(out), cache=str(tiny_data["cache"]),
                  steps=40, images_per_step=4, n_train=4, lr=3e-3, warmup_steps=5, log_every=1, val_every=20,
                  model=dict(TINY_MODEL))
    values.update(overrides)
    return TrainConfig(**values)


def _log(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]


def test_smoke_loss_falls_and_run_files_are_written(tiny_data: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "run"
    result = train(_config(tiny_data, out, steps=60))
    rows = [r for r in _log(out) if "loss" in r]
    chamfer = np.array([r["chamfer"] for r in rows])
    assert chamfer[-10:].mean() < 0.85 * chamfer[:5].mean()
    assert result["step"] == 60 and 0 <= result["val_iou"] <= 100 and result["val_nhd"] > 0
    assert (out / "curves.png").stat().st_size > 0
    saved = json.loads((out / "config.json").read_text())
    assert saved["model"]["d_model"] == 32 and saved["model"]["scale"] == 2.0
    ckpt = torch.load(out / "last.pt", weights_only=False)
    assert ckpt["step"] == 60 and len(ckpt["alphas_cumprod"]) == ckpt["config"]["T"]
    # the surface prompts were read by the default depth-map rule, which the checkpoint's contract records
    assert ckpt["contract"]["depth_map_percentile"] == 25 and ckpt["contract"]["depth_map_region"] == 0.5
    assert list(tiny_data["cache"].glob(f"train-*-depths-p25-r0.5-w{SPREAD_WIDTH}-wb.npy"))


def test_surface_prompts_follow_the_depth_map_rule(tiny_data: dict[str, Path]) -> None:
    """The training table's surface depths are the given depth-map rule: a nearer percentile never reads a farther
    depth, and open objects before a far background read nearer; the whole box is another region."""
    from catfree3d.export.batches import ObjectTable

    dataset = load_omni3d(tiny_data["train"])
    near, median, whole = (ObjectTable.from_dataset(dataset, DepthMapRule(percentile=p, region=r))
                           for p, r in ((25, 0.5), (50, 0.5), (25, 1.0)))
    both = np.isfinite(near.surface) & np.isfinite(median.surface)
    assert both.sum() > 10 and np.all(near.surface[both] <= median.surface[both])
    assert np.any(near.surface[both] < median.surface[both])
    assert np.any(np.isfinite(whole.surface) & (whole.surface != near.surface))
    # each surface depth comes with its box's dq quantiles and near-depth cells, read as the runtime reads them
    assert near.spread.shape == (len(near.surface), SPREAD_WIDTH)
    np.testing.assert_array_equal(np.isfinite(near.spread).all(axis=1), np.isfinite(near.surface))
    k = int(np.flatnonzero(np.isfinite(near.surface))[0])
    z, spread = map_depths(record_depth_map(dataset.images[int(near.image[k])]), near.boxes[k][None],
                           rule=DepthMapRule(percentile=25))
    assert z[0] == near.surface[k] and np.array_equal(spread[0], near.spread[k])


def test_mask_reads_read_each_objects_own_pixels(tiny_data: dict[str, Path]) -> None:
    """With masked reads (mask_read_prob 1) the training table's surface depths are read over each object's ideal
    mask, as eval --depth-source map-masked reads them: within the GT box's reach of the centre depth, and not the
    box rule's."""
    from catfree3d.export.batches import ObjectTable

    dataset = load_omni3d(tiny_data["train"])
    rule = DepthMapRule()
    plain, masked = (ObjectTable.from_dataset(dataset, rule, masked=m) for m in (False, True))
    ok = np.isfinite(masked.surface)
    reach = np.linalg.norm(masked.dims, axis=1) / 2 * 1.05 + 0.05
    assert ok.sum() > 10 and np.all(np.abs(masked.surface - masked.depth)[ok] <= reach[ok])
    assert np.any(masked.surface[ok] != plain.surface[ok])
    assert masked.spread.shape == plain.spread.shape
    k = int(np.flatnonzero(ok)[0])
    record = dataset.images[int(masked.image[k])]
    kept = [obj for obj in record.objects if not obj.ignore]
    row = k - int(masked.objects[int(masked.image[k])][0])
    z, spread = masked_surface_depths(record_depth_map(record), masked.boxes[k][None], rule, record.K, [kept[row]])
    assert z[0] == masked.surface[k] and np.array_equal(spread[0], masked.spread[k])


def test_map_degrade_prob_and_mask_erode_px_change_the_reads_they_name(tiny_data: dict[str, Path]) -> None:
    """With map_degrade_prob the table's surface depths of the images drawn for degradation are read from their
    maps smeared and noised (catfree3d.depth_degrade), as a real depth source gives them, and every other image's
    as before; the option is a probability. mask_erode_px erodes the masks of the mask reads."""
    from catfree3d.depth_degrade import training_degradation
    from catfree3d.export.batches import ObjectTable

    dataset = load_omni3d(tiny_data["train"])
    exact, degraded = (ObjectTable.from_dataset(dataset, DepthMapRule(), degrade=p) for p in (0.0, 0.5))
    drawn = np.array([training_degradation(int(i), 0.5) is not None for i in exact.image])
    ok = np.isfinite(exact.surface) & np.isfinite(degraded.surface)
    assert drawn.any() and (~drawn).any()
    np.testing.assert_array_equal(degraded.surface[~drawn], exact.surface[~drawn])
    assert np.all(degraded.surface[drawn & ok] != exact.surface[drawn & ok])
    with pytest.raises(InputError, match="map_degrade_prob"):
        TrainConfig(data="d", out="o", map_degrade_prob=1.5)
    # mask_erode_px: the mask reads take each mask's core pixels (eval --mask-erode), still the object's own
    whole, core = (ObjectTable.from_dataset(dataset, DepthMapRule(), masked=True, erode_px=e) for e in (0, 1))
    ok = np.isfinite(whole.surface) & np.isfinite(core.surface)
    reach = np.linalg.norm(core.dims, axis=1) / 2 * 1.05 + 0.05
    assert np.any(core.surface[ok] != whole.surface[ok])
    assert np.all(np.abs(core.surface - core.depth)[ok] <= reach[ok])
    with pytest.raises(InputError, match="mask_erode_px"):
        TrainConfig(data="d", out="o", mask_erode_px=-1)


def test_adverse_prob_caches_a_share_of_the_copies_at_night_or_in_haze(tiny_data: dict[str, Path],
                                                                        tmp_path: Path) -> None:
    """adverse_prob p: a cache of its own, whose copies drawn below p by their own generator (CONDITION_SEED, image,
    copy) hold another image's features (seen at night or in haze) and whose other copies equal the daylight
    cache's to the bit; the option must lie in [0, 1]."""
    from catfree3d.conditions import CONDITION_SEED

    dataset = load_omni3d(tiny_data["train"])
    # both built here by one engine (a shared cache folder may hold an ONNX-built copy, equal only to ~1e-4)
    daylight = build_cache(dataset, tmp_path, flip=True, engine="torch", augment=0)
    adverse = build_cache(dataset, tmp_path, flip=True, engine="torch", augment=0, adverse=0.5)
    assert adverse.root.name.endswith("-aug-adverse0.5") and daylight.root != adverse.root
    changed = []
    for index in range(len(dataset.images)):
        for flipped in (False, True):
            drawn = np.random.default_rng([CONDITION_SEED, index, int(flipped)]).random() < 0.5
            maps = []
            for cache in (daylight, adverse):
                bucket, row = cache.locate(index, flipped)
                maps.append(cache.load(bucket, [row])[2])
            assert torch.equal(*maps) != drawn
            changed.append(drawn)
    assert 0 < sum(changed) < len(changed)
    with pytest.raises(InputError, match="adverse_prob must be in"):
        TrainConfig(adverse_prob=1.5)


def test_mask_read_prob_mixes_both_reads_and_flags_the_masked_ones(tiny_data: dict[str, Path]) -> None:
    """With 0 < mask_read_prob < 1 each surface prompt is read over the object's mask or by the rule, drawn per
    object and step, and its spread's masked column says which; 0 draws nothing more (earlier runs' batches)."""
    from catfree3d.export.batches import ObjectTable, prompt_depths

    dataset = load_omni3d(tiny_data["train"])
    plain, masked = (ObjectTable.from_dataset(dataset, DepthMapRule(), masked=m) for m in (False, True))
    both = replace(plain, mask_reads=(masked.surface, masked.surface_proj, masked.spread, masked.spread_proj))
    pick = np.arange(len(plain.surface))
    proj = np.zeros(len(pick), dtype=bool)
    tcfg = TrainConfig(data="x", out="y", depth_sources=(0.0, 1.0, 0.0), map_context_drop=0.0, mask_read_prob=0.5)
    z, surf, spread = prompt_depths(both, pick, proj, np.random.default_rng(0), tcfg)
    flag = spread[surf, -1]
    assert set(np.unique(flag)) == {0.0, 1.0}
    np.testing.assert_array_equal(z[surf][flag == 1.0], masked.surface[surf][flag == 1.0])
    np.testing.assert_array_equal(z[surf][flag == 0.0], plain.surface[surf][flag == 0.0])
    with pytest.raises(InputError, match="mask_read_prob"):
        TrainConfig(data="x", out="y", mask_read_prob=1.5)


def test_regress_objective_trains(tiny_data: dict[str, Path], tmp_path: Path) -> None:
    result = train(_config(tiny_data, tmp_path / "reg", steps=10, objective="regress", val_every=10))
    assert result["step"] == 10 and np.isfinite(result["val_nhd"])


def test_existing_run_needs_resume(tiny_data: dict[str, Path], tmp_path: Path) -> None:
    from catfree3d.errors import InputError

    train(_config(tiny_data, tmp_path / "r", steps=2, val=None))
    with pytest.raises(InputError, match="--resume"):
        train(_config(tiny_data, tmp_path / "r", steps=2, val=None))


def test_a_damaged_checkpoint_is_one_line_not_a_traceback(tiny_data: dict[str, Path], tmp_path: Path) -> None:
    """Resuming over, or starting from, a file torch cannot read or a checkpoint without its parts names the file."""
    from catfree3d.errors import InputError

    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "last.pt").write_bytes(b"half a checkpoint")
    with pytest.raises(InputError, match=r"last.pt: not a catfree3d checkpoint \("):
        train(_config(tiny_data, tmp_path / "r", steps=2, val=None), resume=True)
    torch.save({"weights": 1}, tmp_path / "r" / "last.pt")
    with pytest.raises(InputError, match=r"no train_config\); cannot resume it"):
        train(_config(tiny_data, tmp_path / "r", steps=2, val=None), resume=True)
    with pytest.raises(InputError, match="init_from: not a catfree3d checkpoint"):
        train(_config(tiny_data, tmp_path / "s", steps=1, val=None, init_from=str(tmp_path / "r" / "last.pt")))
    assert (tmp_path / "r" / "last.pt").is_file()  # never replaced


def _cli_args(tiny_data: dict[str, Path], out: Path, config: Path, steps: int) -> list[str]:
    return ["--data", str(tiny_data["train"]), "--out", str(out), "--config", str(config), "--steps", str(steps),
            "--threads", "1"]


def test_kill_9_then_resume_equals_uninterrupted(tiny_data: dict[str, Path], tmp_path: Path) -> None:
    options = {"images_per_step": 4, "n_train": 4, "lr": 3e-3, "warmup_steps": 5, "log_every": 1,
               "checkpoint_minutes": 0.004, "cache": str(tiny_data["cache"]), "model": TINY_MODEL}
    config = tmp_path / "cfg.json"
    config.write_text(json.dumps(options))
    steps = 80
    cut = tmp_path / "cut"
    proc = subprocess.Popen(CLI + _cli_args(tiny_data, cut, config, steps), env={**os.environ, "OMP_NUM_THREADS": "1"},
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (cut / "last.pt").exists():
        time.sleep(0.02)
    time.sleep(0.3)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = torch.load(cut / "last.pt", weights_only=False)["step"]
    assert 0 < killed_at < steps, "the run must be killed mid-way"

    base = dict(data=str(tiny_data["train"]), steps=steps, threads=1, **options)
    res = subprocess.run(CLI + ["--resume", "--out", str(cut), "--threads", "1"], capture_output=True, text=True,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})  # the run's saved options: no --data needed
    assert res.returncode == 0, res.stderr[-2000:]
    full = tmp_path / "full"
    train(TrainConfig(**base, out=str(full)))
    a = torch.load(full / "last.pt", weights_only=False)
    b = torch.load(cut / "last.pt", weights_only=False)
    assert a["step"] == b["step"] == steps
    for key, value in a["model"].items():
        torch.testing.assert_close(b["model"][key], value, atol=1e-6, rtol=1e-5)
    assert [r["step"] for r in _log(cut)] == [r["step"] for r in _log(full)]  # no duplicated or lost log lines


def test_two_process_ddp_run(tiny_data: dict[str, Path], tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    config = tmp_path / "cfg.json"
    config.write_text(json.dumps({"images_per_step": 2, "n_train": 2, "log_every": 1, "val_every": 6,
                                  "cache": str(tiny_data["cache"]), "model": TINY_MODEL}))
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
           "--master_port", str(port), "--no-python"] + CLI + _cli_args(tiny_data, out, config, 6) + [
               "--val", str(tiny_data["val"])]
    res = subprocess.run(cmd, env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    ckpt = torch.load(out / "last.pt", weights_only=False)
    assert ckpt["step"] == 6
    assert [r["step"] for r in _log(out) if "loss" in r] == [1, 2, 3, 4, 5, 6]
    assert "val_iou" in ckpt["metrics"]


def test_bad_options_exit_2_with_one_line(tmp_path: Path) -> None:
    res = subprocess.run(CLI + ["--data", str(tmp_path / "none.json"), "--out", str(tmp_path / "o"), "--objective",
                                "guess"], capture_output=True, text=True)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == ["error: training option objective must be one of diffusion, regress, "
                                               "got 'guess'"]
    res = subprocess.run(CLI + ["--resume", "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [("error: --data is required (only --resume of a run in --out can do "
                                                "without it)")]


def test_init_from_checkpoint_starts_from_its_weights(tiny_data: dict[str, Path], tmp_path: Path) -> None:
    first = tmp_path / "first"
    train(_config(tiny_data, first, steps=30, val=None))
    trained = torch.load(first / "last.pt", weights_only=False)["model"]
    second = tmp_path / "second"
    train(_config(tiny_data, second, steps=1, val=None, lr=0.0, init_from=str(first / "last.pt")))
    again = torch.load(second / "last.pt", weights_only=False)["model"]
    keys = [k for k in trained if k.startswith(("prompt_encoder.", "denoiser."))]
    assert keys and all(torch.equal(trained[k], again[k]) for k in keys)  # lr 0: the weights are the initial ones
    assert json.loads((second / "config.json").read_text())["init_from"] == str(first / "last.pt")
    from catfree3d.errors import InputError

    with pytest.raises(InputError, match="differs in d_model"):
        train(_config(tiny_data, tmp_path / "third", steps=1, val=None, init_from=str(first / "last.pt"),
                      model={**TINY_MODEL, "d_model": 48}))


def test_init_from_a_checkpoint_with_fewer_prompt_fields_widens_them_with_zeros(tiny_data: dict[str, Path],
                                                                                tmp_path: Path) -> None:
    """A model trained before the depth-map spread fields warm-starts one that has them: the new fields' input
    weights start at zero, so it computes exactly what the old one did."""
    from catfree3d.export.config import spec

    fields = list(spec().prompt_fields)
    old_fields = fields[:fields.index("surface") + 1]
    first = tmp_path / "first"
    train(_config(tiny_data, first, steps=5, val=None, model={**TINY_MODEL, "prompt_fields": old_fields}))
    trained = torch.load(first / "last.pt", weights_only=False)["model"]
    second = tmp_path / "second"
    train(_config(tiny_data, second, steps=1, val=None, lr=0.0, init_from=str(first / "last.pt")))
    again = torch.load(second / "last.pt", weights_only=False)["model"]
    n, extra = len(old_fields), len(fields) - len(old_fields)
    widened = [k for k in trained
               if k.startswith(("prompt_encoder.", "denoiser.")) and trained[k].shape != again[k].shape]
    assert sorted(widened) == ["prompt_encoder.prompt_mlp.0.weight", "prompt_encoder.query.0.weight"]
    for k in widened:
        assert torch.equal(again[k][:, :n], trained[k][:, :n])
        assert torch.equal(again[k][:, n + extra:], trained[k][:, n:])
        assert not again[k][:, n:n + extra].any()


def test_train_only_fields_moves_only_their_input_columns(tiny_data: dict[str, Path], tmp_path: Path) -> None:
    """train_only_fields ["masked"] from a start without that field or the masked adapter: only the masked column
    of the two prompt input weights and the adapter move (away from zero), every other weight is the start's to
    the bit, so every prompt with masked 0 gets the start's outputs; its training ranges hold the start's."""
    from catfree3d.errors import InputError
    from catfree3d.export.config import spec

    fields = [*spec().prompt_fields, "masked"]
    first = tmp_path / "first"
    train(_config(tiny_data, first, steps=5, val=None, model={**TINY_MODEL, "prompt_fields": fields[:-1]}))
    start_ckpt = torch.load(first / "last.pt", weights_only=False)
    start = start_ckpt["model"]
    second = tmp_path / "second"
    train(_config(tiny_data, second, steps=10, val=None, init_from=str(first / "last.pt"), mask_read_prob=1.0,
                  depth_sources=(0.0, 1.0, 0.0), train_only_fields=("masked",),
                  model={**TINY_MODEL, "prompt_fields": fields, "masked_adapter": 8}))
    tuned_ckpt = torch.load(second / "last.pt", weights_only=False)
    tuned = tuned_ckpt["model"]
    for key, (lo, hi) in start_ckpt["training_ranges"].items():  # the frozen part keeps what it was trained on
        assert tuned_ckpt["training_ranges"][key][0] <= lo and tuned_ckpt["training_ranges"][key][1] >= hi
    moved = sorted(k for k in start if not (start[k].shape == tuned[k].shape and torch.equal(start[k], tuned[k])))
    assert moved == ["prompt_encoder.prompt_mlp.0.weight", "prompt_encoder.query.0.weight"]
    col = len(fields) - 1
    for k in moved:
        assert torch.equal(tuned[k][:, :col], start[k][:, :col]) and torch.equal(tuned[k][:, col + 1:],
                                                                                 start[k][:, col:])
        assert tuned[k][:, col].abs().max() > 0
    adapter = sorted(set(tuned) - set(start))
    assert adapter == [f"prompt_encoder.masked_adapter.{k}" for k in ("0.bias", "0.weight", "2.bias", "2.weight")]
    assert tuned["prompt_encoder.masked_adapter.2.weight"].abs().max() > 0
    with pytest.raises(InputError, match="train_only_fields needs init_from"):
        _config(tiny_data, tmp_path / "third", train_only_fields=("masked",))
    with pytest.raises(InputError, match="'height' is not a prompt field"):
        train(_config(tiny_data, tmp_path / "fourth", steps=1, val=None, init_from=str(first / "last.pt"),
                      train_only_fields=("height",), model={**TINY_MODEL, "prompt_fields": fields}))


def test_init_from_the_default_bundle_reproduces_its_graphs() -> None:
    """The weights read back from the shipped bundle's ONNX graphs give the graphs' outputs in torch."""
    import catfree3d
    from catfree3d.export.graphs import (
        EXAMPLE_SIZES,
        example_inputs,
        graph_module,
        scene_inputs,
    )
    from catfree3d.export.model import CatFree3D, ModelConfig
    from catfree3d.export.warm_start import TRAINED_GRAPHS, initial_weights
    from catfree3d.runtime.bundle import Bundle, create_session

    bundle = Bundle.load(Path(catfree3d.__file__).parent / "models" / "default")
    mcfg = ModelConfig.from_dict(bundle.manifest["training"]["model_config"])
    net = CatFree3D(mcfg).eval()
    weights = initial_weights(bundle.path, mcfg)
    assert set(weights) == {k for k, _ in net.named_parameters() if k.startswith(("prompt_encoder.", "denoiser."))}
    net.load_state_dict(weights, strict=False)
    scene = scene_inputs(bundle.spec, EXAMPLE_SIZES, seed=1)
    for name in TRAINED_GRAPHS:
        inputs = example_inputs(bundle.spec.graphs[name], scene)
        session = create_session(bundle.graph_bytes[name], ["CPUExecutionProvider"])
        want = session.run(None, {k: v.numpy() for k, v in inputs.items()})
        with torch.no_grad():
            got = graph_module(name, net, bundle.spec)(*inputs.values())
        got = got if isinstance(got, tuple) else (got,)
        for w, g in zip(want, got):
            np.testing.assert_allclose(g.numpy(), w, atol=1e-4)


def test_wta_term_and_t_power() -> None:
    from catfree3d.errors import InputError
    from catfree3d.export.diffusion import training_loss

    gt = torch.tensor([[[x, y, z] for x in (0.0, 1.0) for y in (0.0, 1.0) for z in (0.0, 1.0)]])  # (1, 8, 3)
    copies = torch.stack([gt[0] + 0.0, gt[0] + 0.5])[None]  # (1, 2, 8, 3): one copy exact, one off

    def loss(wta: float) -> float:
        return float(training_loss([copies], torch.zeros(1, 2), gt, 0.05, wta_weight=wta)[0])

    assert loss(1.0) == pytest.approx(loss(0.0))  # the best copy is exact: the min term adds nothing
    copies = copies + 0.1
    assert loss(1.0) > loss(0.0)
    with pytest.raises(InputError, match="t_power"):
        TrainConfig(t_power=0.0)


def test_dz_term_counts_only_surface_prompts_in_reference_sizes(tiny_data: dict[str, Path], tmp_path: Path) -> None:
    """dz_l1 is |dz_hat - dz| / scale averaged over the surface-prompted objects (centre prompts add nothing); a run
    with dz_weight logs the term and still trains."""
    from catfree3d.export.diffusion import dz_l1

    x0 = torch.zeros(2, 12)
    x0[:, 11] = torch.tensor([2.0, 0.0])  # object 0: dz 1 r (scale 2); object 1 a centre prompt
    out = torch.zeros(2, 3, 12)
    out[1, :, 11] = 5.0  # a centre prompt's dz is ignored whatever it is
    surface = torch.tensor([1.0, 0.0])
    assert float(dz_l1([out], x0, surface, 11, 2.0)) == pytest.approx(1.0)
    out[0, :, 11] = 2.0
    assert float(dz_l1([out, out], x0, surface, 11, 2.0)) == 0.0
    assert float(dz_l1([out], x0, torch.zeros(2), 11, 2.0)) == 0.0
    with pytest.raises(InputError, match="dz_weight"):
        TrainConfig(dz_weight=-1.0)
    run = tmp_path / "dz"
    train(_config(tiny_data, run, steps=6, val_every=6, dz_weight=1.0, depth_sources=(0.0, 1.0, 0.0)))
    rows = [r for r in _log(run) if "loss" in r]
    assert len(rows) == 6 and all(np.isfinite(r["dz"]) and r["dz"] > 0 for r in rows)


def test_dims_term_is_the_sorted_log_dimension_error(tiny_data: dict[str, Path], tmp_path: Path) -> None:
    """dims_l1 is the mean |log(d_hat / d)| of the sorted dimensions: 0 for the GT box and for the same box with
    its axes named otherwise, log 6 / 3 for a panel predicted six times as thick; a run with dims_weight logs the
    term and still trains."""
    from catfree3d.export.diffusion import dims_l1

    scale, log_range = 2.0, 2.0
    dims = torch.tensor([[0.05, 1.0, 0.6]])  # a panel, in reference sizes (r = 1)
    x0 = torch.zeros(1, 12)
    x0[:, 2:5] = scale * torch.log(dims) / log_range
    out = x0[:, None].repeat(1, 3, 1)
    assert float(dims_l1([out], x0, 2, scale, log_range)) == pytest.approx(0.0, abs=1e-7)
    out[:, :, 2:5] = out[:, :, [4, 2, 3]]  # the same box, axes renamed
    assert float(dims_l1([out], x0, 2, scale, log_range)) == pytest.approx(0.0, abs=1e-7)
    out[:, :, 3] += scale * np.log(6.0) / log_range  # the 5 cm side predicted 30 cm
    assert float(dims_l1([out, out], x0, 2, scale, log_range)) == pytest.approx(np.log(6.0) / 3, rel=1e-5)
    with pytest.raises(InputError, match="dims_weight"):
        TrainConfig(dims_weight=-1.0)
    run = tmp_path / "dims"
    train(_config(tiny_data, run, steps=6, val_every=6, dims_weight=1.0))
    rows = [r for r in _log(run) if "loss" in r]
    assert len(rows) == 6 and all(np.isfinite(r["dims"]) and r["dims"] > 0 for r in rows)


def test_containment_term_counts_only_shortfalls_of_exact_boxes(tiny_data: dict[str, Path], tmp_path: Path) -> None:
    """containment is zero for the GT box and for a larger one, grows as the box shrinks inside its tight 2D box,
    ignores sides at the image border and objects not marked exact; a batch marks exactly the clean tight prompts;
    a run with contain_weight logs the term and still trains."""
    from catfree3d.export.batches import ObjectTable, make_batch
    from catfree3d.export.diffusion import containment
    from catfree3d.export.features import build_cache
    from catfree3d.export.model import ModelConfig
    from catfree3d.runtime.geometry import box_corners, box_to_2d

    K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    size = np.array([640.0, 480.0])
    center, dims, R = np.array([[0.3, 0.2, 6.0]]), np.array([[1.0, 1.5, 2.0]]), np.eye(3)[None]
    box = box_to_2d(box_corners(center, dims, R), K, size)[1]

    def short(scale: float, exact: float = 1.0, box_px: np.ndarray = box) -> float:
        corners = torch.tensor(box_corners(center, scale * dims, R))[:, None]  # (1, 1, 8, 3)
        return float(containment(corners, torch.tensor(box_px), torch.tensor(K)[None], torch.tensor(size)[None],
                                 torch.tensor([exact], dtype=torch.float64)))

    assert short(1.0) == pytest.approx(0.0, abs=1e-9) and short(1.3) == 0.0
    assert 0.0 < short(0.9) < short(0.7)
    assert short(0.7, exact=0.0) == 0.0
    at_border = box.copy()
    at_border[:, 0] = 0.0  # a side at the border says nothing: only the other three count
    assert short(0.9, box_px=at_border) < short(0.9)
    dataset = load_omni3d(tiny_data["train"])
    table = ObjectTable.from_dataset(dataset, DepthMapRule())
    cache = build_cache(dataset, tiny_data["cache"], flip=True, engine="torch")
    images = [i for i, objs in enumerate(table.objects) if len(objs)][:2]
    picks = [table.objects[i] for i in images]
    mcfg = ModelConfig(**TINY_MODEL)
    for prob, noise_prob in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0)):
        tcfg = TrainConfig(box_noise_prob=noise_prob, proj_box_prob=prob, depth_sources=(1.0, 0.0, 0.0))
        batch = make_batch(table, cache, images, [False] * len(images), picks, mcfg, np.random.default_rng(0), tcfg)
        expected = np.concatenate([table.tight[p] for p in picks]) & (prob == 0.0) & (noise_prob == 0.0)
        np.testing.assert_array_equal(batch.exact.numpy(), expected.astype(np.float32))
    assert table.tight.any()
    with pytest.raises(InputError, match="contain_weight"):
        TrainConfig(contain_weight=-1.0)
    run = tmp_path / "contain"
    train(_config(tiny_data, run, steps=6, val_every=6, contain_weight=1.0, box_noise_prob=0.0))
    rows = [r for r in _log(run) if "loss" in r]
    assert len(rows) == 6 and all(np.isfinite(r["short"]) and r["short"] >= 0 for r in rows)


def test_box_noise_relative_draws_the_training_noise_in_units_of_each_box(tiny_data: dict[str, Path]) -> None:
    """box_noise_relative 1: every noisy step's box noise is a detector's (relative to each box), so each prompt
    box keeps its size within the noise's spread whatever the box's size; the option is a probability."""
    from catfree3d.export.batches import ObjectTable, make_batch
    from catfree3d.export.features import build_cache
    from catfree3d.export.model import ModelConfig

    dataset = load_omni3d(tiny_data["train"])
    table = ObjectTable.from_dataset(dataset, DepthMapRule())
    cache = build_cache(dataset, tiny_data["cache"], flip=True, engine="torch")
    images = [i for i, objs in enumerate(table.objects) if len(objs)][:2]
    picks = [table.objects[i] for i in images]
    gt = np.concatenate([table.boxes[p] for p in picks])
    for seed in range(5):
        tcfg = TrainConfig(box_noise_prob=1.0, box_noise_max=0.08, box_noise_relative=1.0, proj_box_prob=0.0,
                           depth_sources=(1.0, 0.0, 0.0))
        batch = make_batch(table, cache, images, [False] * len(images), picks, ModelConfig(**TINY_MODEL),
                           np.random.default_rng(seed), tcfg)
        boxes = batch.boxes.numpy().astype(np.float64)
        assert not np.allclose(boxes, gt, atol=1e-3)
        ratio = (boxes[:, 2:] - boxes[:, :2]) / (gt[:, 2:] - gt[:, :2])
        assert np.all(np.abs(np.log(ratio)) < 5 * 0.08)
    with pytest.raises(InputError, match="box_noise_relative"):
        TrainConfig(box_noise_relative=1.5)


def test_proj_box_prob_prompts_with_the_projected_boxes(tiny_data: dict[str, Path]) -> None:
    """proj_box_prob 1 swaps every prompt box for the projected 3D box clipped to the image (what a nuScenes-style
    annotation gives); 0 keeps the tight boxes; the box parameters are encoded against the box actually given."""
    from catfree3d.export.batches import ObjectTable, make_batch
    from catfree3d.export.features import build_cache
    from catfree3d.export.model import ModelConfig

    dataset = load_omni3d(tiny_data["train"])
    table = ObjectTable.from_dataset(dataset, DepthMapRule())
    cache = build_cache(dataset, tiny_data["cache"], flip=True, engine="torch")
    images = [i for i, objs in enumerate(table.objects) if len(objs)][:2]
    picks = [table.objects[i] for i in images]
    assert not np.allclose(table.boxes_proj, table.boxes)  # the synthetic silhouettes are tighter than the boxes
    mcfg = ModelConfig(**TINY_MODEL)
    for prob, expected in ((1.0, table.boxes_proj), (0.0, table.boxes)):
        tcfg = TrainConfig(box_noise_prob=0.0, proj_box_prob=prob, depth_sources=(1.0, 0.0, 0.0), depth_noise=0.0)
        batch = make_batch(table, cache, images, [False] * len(images), picks, mcfg, np.random.default_rng(0), tcfg)
        np.testing.assert_allclose(batch.boxes.numpy(), np.concatenate([expected[p] for p in picks]), atol=1e-3)
    # a surface-depth prompt is read in the box the object is prompted with
    assert not np.allclose(table.surface_proj, table.surface, equal_nan=True)
    for prob, expected in ((1.0, table.surface_proj), (0.0, table.surface)):
        tcfg = TrainConfig(box_noise_prob=0.0, proj_box_prob=prob, depth_sources=(0.0, 1.0, 0.0))
        batch = make_batch(table, cache, images, [False] * len(images), picks, mcfg, np.random.default_rng(0), tcfg)
        measured = np.concatenate([expected[p] for p in picks])
        given = np.isfinite(measured)
        assert given.any()
        np.testing.assert_allclose(batch.depth.numpy()[given], measured[given], rtol=1e-6)
        assert np.all(batch.surface.numpy()[given] == 1.0)
    with pytest.raises(InputError, match="proj_box_prob"):
        TrainConfig(proj_box_prob=1.5)
    # the bundle's training ranges cover the depths and box sizes of both prompt boxes
    from catfree3d.export.batches import training_ranges

    ranges = training_ranges(table)
    both = np.concatenate([table.surface, table.surface_proj, table.depth])
    both = both[np.isfinite(both)]
    assert ranges["depth_m"][0] <= np.percentile(both, 0.1) + 1e-9
    assert ranges["depth_m"][1] >= np.percentile(both, 99.9) - 1e-9


def test_style_mixing_moves_channel_statistics_and_keeps_the_normalised_maps(tiny_data: dict[str, Path],
                                                                              tmp_path: Path) -> None:
    """MixStyle: the mixed levels' per-image channel means and stds lie between the image's own and its partner's,
    the normalised maps (the content) are unchanged, other levels are untouched; a run with it on trains and leaves
    every other draw of the step as it was."""
    from catfree3d.export.feature_style import mix_styles

    gen = torch.Generator().manual_seed(0)
    feats = tuple(torch.rand(4, 3, s, s, generator=gen) * (1 + torch.arange(4.0)).view(4, 1, 1, 1) for s in (8, 4, 2))
    mixed = mix_styles(feats, (0, 1), 0.1, np.random.default_rng(3))
    assert mixed[2] is feats[2]
    for level in (0, 1):
        x, y = feats[level], mixed[level]
        mx, my = x.mean(dim=(2, 3)), y.mean(dim=(2, 3))
        lo, hi = mx.min(dim=0).values, mx.max(dim=0).values
        assert torch.all(my >= lo - 1e-5) and torch.all(my <= hi + 1e-5)
        assert not torch.allclose(mx, my)

        def normalised(t: torch.Tensor) -> torch.Tensor:
            return (t - t.mean(dim=(2, 3), keepdim=True)) / t.std(dim=(2, 3), keepdim=True)

        torch.testing.assert_close(normalised(y), normalised(x), atol=1e-4, rtol=1e-4)
    assert mix_styles(feats, (), 0.1, np.random.default_rng(0)) is feats
    single = tuple(f[:1] for f in feats)
    assert all(a is b for a, b in zip(mix_styles(single, (0, 1), 0.1, np.random.default_rng(0)), single))
    with pytest.raises(InputError, match="style_mix"):
        TrainConfig(style_mix_levels=(3,))
    with pytest.raises(InputError, match="style_mix"):
        TrainConfig(style_mix_prob=1.5)
    plain, styled = tmp_path / "plain", tmp_path / "styled"
    train(_config(tiny_data, plain, steps=3, val_every=3))
    train(_config(tiny_data, styled, steps=3, val_every=3, style_mix_prob=1.0, style_mix_levels=(0, 1, 2)))
    rows = [[r for r in _log(run) if "loss" in r] for run in (plain, styled)]
    assert [r["objects"] for r in rows[0]] == [r["objects"] for r in rows[1]]  # the same images and objects
    assert rows[0][0]["loss"] != rows[1][0]["loss"] and all(np.isfinite(r["loss"]) for r in rows[1])
    assert json.loads((styled / "config.json").read_text())["style_mix_levels"] == [0, 1, 2]
