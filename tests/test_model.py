"""The torch model, its geometry twins and the sampler agree with the numpy runtime (export: test_export_parity.py)."""

from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from catfree3d.export.backbone import TAP_CHANNELS
from catfree3d.export.diffusion import make_alphas_cumprod
from catfree3d.export.model import CatFree3D, ModelConfig
from catfree3d.export.batches import flip_labels
from catfree3d.export.config import spec
from catfree3d.export.torch_geometry import chamfer_l1, decode_corners
from catfree3d.metrics import chamfer_l1 as chamfer_np
from catfree3d.models_spec import load_spec
from catfree3d.runtime import box_params
from catfree3d.runtime.ddim import ddim_step
from catfree3d.runtime.geometry import box_corners, project_points
from catfree3d.runtime.prompts import SPREAD_CLIP, SPREAD_WIDTH, box_depth_context, depth_spread, make_prompt

K = np.array([[420.0, 0.0, 300.0], [0.0, 410.0, 190.0], [0.0, 0.0, 1.0]])
SIZE = (640, 400)


def _boxes(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    center = np.stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-1, 1, n), rng.uniform(2, 8, n)], axis=-1)
    dims = rng.uniform(0.2, 2.5, (n, 3))
    R = Rotation.random(n, random_state=seed).as_matrix()
    return center, dims, R


@pytest.fixture(scope="module")
def tiny_model() -> CatFree3D:
    torch.manual_seed(0)
    return CatFree3D(ModelConfig(d_model=32, stages=2, roi_channels=8, attn_dim=16)).eval()


def _prompts(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 500, (n, 2))
    return np.concatenate([xy, xy + rng.uniform(5, 120, (n, 2))], axis=1), rng.uniform(0.5, 9, n)


def test_format1_prompt_fields_keep_their_formulas() -> None:
    boxes, z = _prompts(6, 0)
    ref = make_prompt(["u2d", "v2d", "w2d", "h2d", "w3d", "h3d", "z", "ray_x", "ray_y"], boxes, z, K, SIZE)
    assert ref.shape == (6, 9) and ref.dtype == np.float32
    np.testing.assert_allclose(ref[:, 4], (boxes[:, 2] - boxes[:, 0]) * z / K[0, 0], rtol=1e-6)  # w3d
    np.testing.assert_allclose(ref[:, 7], ((boxes[:, 0] + boxes[:, 2]) / 2 - K[0, 2]) / K[0, 0], rtol=1e-6)


def test_format2_prompt_holds_no_metres_and_marks_surface_depths() -> None:
    boxes, z = _prompts(6, 1)
    fields = spec().prompt_fields
    surface = np.array([True, False] * 3)
    near, far = (make_prompt(fields, boxes, z * k, K, SIZE, surface) for k in (1.0, 37.0))
    np.testing.assert_array_equal(near, far)  # scaling the scene changes nothing the network sees
    np.testing.assert_array_equal(near[:, fields.index("surface")], surface)
    with pytest.raises(ValueError, match="unknown prompt field"):
        make_prompt(["u2d", "zz"], boxes, z, K, SIZE)


def test_depth_map_spread_fields_are_ratios_and_zero_without_a_map() -> None:
    boxes, z = _prompts(3, 2)
    fields = spec().prompt_fields
    dq = [fields.index(f) for f in ("dq10", "dq25", "dq50", "dq75")]
    box = np.array([2.0, 2.1, 2.2, 9.0, 9.5, 10.0, 10.0, 10.5])  # a thin object before the far wall of the centre
    patch = box.reshape(2, 4)  # the same depths as a box's map: the near object in the top row
    spread = np.stack([box_depth_context(patch, 10.0), box_depth_context(patch * 5.0, 50.0),
                       np.full(SPREAD_WIDTH, np.nan)])
    np.testing.assert_allclose(spread[0], spread[1])  # a scale error of the whole map changes nothing
    np.testing.assert_allclose(spread[0, :4], depth_spread(box, 10.0))
    assert spread[0][0] < -1.0 < spread[0][2] < 0.0  # the near object shows as a low dq10
    np.testing.assert_array_equal(spread[0, 4:], box_depth_context(patch[:, ::-1], 10.0)[4:])  # mirror-blind
    prompt = make_prompt(fields, boxes, z, K, SIZE, np.array([True, True, False]), spread)
    np.testing.assert_allclose(prompt[:2][:, dq], spread[:2, :4], rtol=1e-6)
    np.testing.assert_array_equal(prompt[:, fields.index("map")], [1.0, 1.0, 0.0])
    np.testing.assert_array_equal(prompt[2, dq], 0.0)
    assert np.array_equal(make_prompt(fields, boxes, z, K, SIZE), make_prompt(fields, boxes, z, K, SIZE, None,
                                                                              np.full((3, SPREAD_WIDTH), np.nan)))
    assert abs(depth_spread(np.array([1.0, 1.0, 1000.0]), 1000.0)).max() <= SPREAD_CLIP
    # the masked field says a depth was read over the object's mask; it is 0 for the rule's reads and without a map
    masked = np.stack([box_depth_context(patch, 10.0, masked=True), spread[0], spread[2]])
    np.testing.assert_array_equal(masked[0, :-1], spread[0, :-1])
    prompt = make_prompt(["masked"], boxes, z, K, SIZE, np.array([True, True, False]), masked)
    np.testing.assert_array_equal(prompt[:, 0], [1.0, 0.0, 0.0])


@pytest.mark.parametrize("template", ["relative", "absolute"])
def test_box_parameters_round_trip(template: str) -> None:
    bp = spec().box_params if template == "relative" else load_spec(
        Path(__file__).parent / "fixtures" / "spec_format1.json").box_params
    center, dims, R = _boxes(6, 5)
    boxes = np.tile([100.0, 80.0, 180.0, 200.0], (6, 1))
    surface = np.array([True, False] * 3)
    z = center[:, 2] - np.where(surface, 0.3, 0.0)  # surface prompts lie in front of the centre
    x0 = box_params.encode(bp, center, dims, R, boxes, z, surface, K, np.array(SIZE, float))
    assert x0.shape == (6, len(bp.names))
    c, d, r = box_params.decode(bp, x0, boxes, z if template == "relative" else center[:, 2], surface, K,
                                np.array(SIZE, float))
    np.testing.assert_allclose(c, center, atol=1e-9)
    np.testing.assert_allclose(d, dims, atol=1e-9)
    np.testing.assert_allclose(r, R, atol=1e-9)


def test_relative_decoding_is_scale_equivariant_and_never_shifts_a_centre_depth() -> None:
    bp = spec().box_params
    rng = np.random.default_rng(3)
    boxes = np.tile([100.0, 80.0, 180.0, 200.0], (4, 1))
    x0 = rng.normal(0, 0.5, (4, 12))
    surface = np.array([True, True, False, False])
    z = np.array([2.0, 5.0, 2.0, 5.0])
    c1, d1, _ = box_params.decode(bp, x0, boxes, z, surface, K, np.array(SIZE, float))
    c5, d5, _ = box_params.decode(bp, x0, boxes, 5 * z, surface, K, np.array(SIZE, float))
    np.testing.assert_allclose(c5, 5 * c1, rtol=1e-12)
    np.testing.assert_allclose(d5, 5 * d1, rtol=1e-12)
    np.testing.assert_allclose(c1[~surface, 2], z[~surface])


def test_decoded_corners_equal_runtime_geometry() -> None:
    bp = spec().box_params
    center, dims, R = _boxes(5, 1)
    boxes = np.tile([100.0, 80.0, 180.0, 200.0], (5, 1))
    surface = np.array([True, False, True, False, True])
    z = center[:, 2] - 0.2 * surface
    x0 = box_params.encode(bp, center, dims, R, boxes, z, surface, K, np.array(SIZE, float))
    x0 = x0[:, None, :] + np.random.default_rng(2).normal(0, 0.3, (5, 3, 12))  # 3 perturbed proposals each
    ref = box_corners(*box_params.decode(bp, x0, boxes, z, surface, K, np.array(SIZE, float)))
    got = decode_corners(torch.from_numpy(x0), torch.from_numpy(boxes), torch.from_numpy(z),
                         torch.from_numpy(surface.astype(np.float64)), torch.from_numpy(K).expand(5, 3, 3),
                         torch.tensor(SIZE, dtype=torch.float64).expand(5, 2), bp.log_dims_range, bp.scale,
                         bp.min_dim)
    np.testing.assert_allclose(got.numpy(), ref, atol=1e-9)


def test_chamfer_twin_equals_metrics() -> None:
    center, dims, R = _boxes(4, 3)
    a, b = box_corners(center, dims, R), box_corners(center + 0.1, dims * 1.2, R)
    np.testing.assert_allclose(chamfer_l1(torch.from_numpy(a), torch.from_numpy(b)).numpy(), chamfer_np(a, b),
                               rtol=1e-9)


def test_flipped_labels_give_the_mirrored_box() -> None:
    center, dims, R = _boxes(8, 4)
    W = SIZE[0]
    boxes = np.tile([10.0, 20.0, 200.0, 150.0], (8, 1))
    fb, fc, fR, fK = flip_labels(boxes, center, R, K, W)
    np.testing.assert_allclose(np.linalg.det(fR), 1.0, atol=1e-12)
    mirrored = box_corners(center, dims, R) * np.array([-1.0, 1.0, 1.0])
    flipped = box_corners(fc, dims, fR)
    for m, f in zip(mirrored, flipped):  # equal as sets of 8 points
        dist = np.linalg.norm(m[:, None] - f[None], axis=-1)
        assert np.all(dist.min(axis=1) < 1e-9) and len(set(dist.argmin(axis=1))) == 8
    # In the mirrored image every corner projects to u' = W - 1 - u, and the 2D box mirrors the same way.
    uv, fuv = project_points(box_corners(center, dims, R), K), project_points(flipped, fK)
    np.testing.assert_allclose(np.sort(fuv[..., 0], axis=1), np.sort(W - 1 - uv[..., 0], axis=1), atol=1e-9)
    np.testing.assert_allclose(np.sort(fuv[..., 1], axis=1), np.sort(uv[..., 1], axis=1), atol=1e-9)
    np.testing.assert_allclose(fb[:, [0, 2]], W - 1 - boxes[:, [2, 0]])


def test_proposals_and_objects_are_independent(tiny_model: CatFree3D) -> None:
    g = torch.Generator().manual_seed(0)
    feats = [torch.randn(1, c, 12, 10, generator=g) for c in TAP_CHANNELS]
    feats[1], feats[2] = feats[1][:, :, :6, :5], feats[2][:, :, :3, :3]
    boxes = torch.tensor([[5.0, 8, 40, 60], [20, 30, 70, 90], [0, 0, 79, 95]])
    prompt = torch.rand(3, len(spec().prompt_fields), generator=g) + 0.2
    with torch.no_grad():
        cond = tiny_model.prompt_encoder(*feats, boxes, prompt)
        alone = tiny_model.prompt_encoder(*feats, boxes[1:2], prompt[1:2])
        torch.testing.assert_close(alone[0], cond[1], atol=1e-5, rtol=1e-5)
        x = torch.randn(3, 5, 12, generator=g)
        t = torch.tensor([999.0, 500.0, 3.0])
        x0, mu = tiny_model.denoiser(x, t, cond, prompt)
        x2 = x.clone()
        x2[:, 0] += 1.0  # change proposal 0 only
        y0, nu = tiny_model.denoiser(x2, t, cond, prompt)
        one, one_mu = tiny_model.denoiser(x[:, 3:4], t, cond, prompt)  # a proposal alone
    torch.testing.assert_close(x0[:, 1:], y0[:, 1:])
    torch.testing.assert_close(mu[:, 1:], nu[:, 1:])
    assert not torch.allclose(x0[:, 0], y0[:, 0])
    torch.testing.assert_close(one[:, 0], x0[:, 3], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(one_mu[:, 0], mu[:, 3], atol=1e-5, rtol=1e-5)
    assert torch.all(mu > 0)


def test_masked_adapter_changes_only_prompts_with_masked_reads() -> None:
    """A model with the masked adapter (trained output layer) encodes a prompt with masked 0 exactly as the same
    weights without it, and one with masked 1 otherwise (the surface adapter likewise with the field surface); the
    adapter needs its field."""
    fields = [*spec().prompt_fields, "masked"]
    small = dict(d_model=32, stages=2, roi_channels=8, attn_dim=16, prompt_fields=fields)
    plain = CatFree3D(ModelConfig(**small)).eval()
    gated = CatFree3D(ModelConfig(**small, masked_adapter=8)).eval()
    assert set(gated.state_dict()) - set(plain.state_dict()) == {f"prompt_encoder.masked_adapter.{k}" for k in
                                                                   ("0.weight", "0.bias", "2.weight", "2.bias")}
    gated.load_state_dict(plain.state_dict(), strict=False)
    g = torch.Generator().manual_seed(2)
    with torch.no_grad():
        gated.prompt_encoder.masked_adapter[2].weight.normal_(generator=g)
        feats = [torch.randn(1, c, 96 // s, 64 // s, generator=g) for c, s in zip(TAP_CHANNELS, (8, 16, 32))]
        boxes = torch.tensor([[5.0, 8, 40, 60], [20, 30, 60, 90]])
        prompt = torch.rand(2, len(fields), generator=g) + 0.2
        prompt[:, -1] = torch.tensor([0.0, 1.0])
        a, b = plain.prompt_encoder(*feats, boxes, prompt), gated.prompt_encoder(*feats, boxes, prompt)
    assert torch.equal(a[0], b[0]) and not torch.allclose(a[1], b[1])
    both = CatFree3D(ModelConfig(**small, masked_adapter=8, surface_adapter=8)).eval()  # surface gates the other
    both.load_state_dict(gated.state_dict(), strict=False)
    surface = spec().prompt_fields.index("surface")
    with torch.no_grad():
        both.prompt_encoder.surface_adapter[2].weight.normal_(generator=g)
        prompt[:, surface] = torch.tensor([0.0, 1.0])
        c, d = gated.prompt_encoder(*feats, boxes, prompt), both.prompt_encoder(*feats, boxes, prompt)
    assert torch.equal(c[0], d[0]) and not torch.allclose(c[1], d[1])
    with pytest.raises(ValueError, match="masked_adapter needs the prompt field masked"):
        ModelConfig(d_model=32, stages=2, roi_channels=8, attn_dim=16, masked_adapter=8)


def test_training_path_equals_graph_path(tiny_model: CatFree3D) -> None:
    g = torch.Generator().manual_seed(1)
    feats = [torch.randn(3, c, 96 // s, 64 // s, generator=g) for c, s in zip(TAP_CHANNELS, (8, 16, 32))]
    image_index = torch.tensor([0, 0, 1, 2, 2, 2])
    boxes = torch.rand(6, 4, generator=g) * 40
    boxes[:, 2:] += boxes[:, :2] + 4
    prompt = torch.rand(6, len(spec().prompt_fields), generator=g) + 0.2
    with torch.no_grad():
        batched = tiny_model.prompt_encoder(*feats, boxes, prompt, image_index)
        single = torch.cat([tiny_model.prompt_encoder(*[f[i:i + 1] for f in feats], boxes[image_index == i],
                                                      prompt[image_index == i]) for i in range(3)])
    torch.testing.assert_close(batched, single, atol=1e-5, rtol=1e-5)


def test_torch_engine_in_the_sampler_runs_the_denoiser_and_the_ddim_loop(tiny_model: CatFree3D) -> None:
    from catfree3d.export.contract import filled_spec
    from catfree3d.export.torch_engine import torch_sampler
    from catfree3d.runtime.sampler import Conditions, select_min_mu

    n, p, steps, eta = 2, 4, 3, 0.5
    spec, _ = filled_spec(tiny_model)
    rng = np.random.default_rng(0)
    x_T, noise = rng.standard_normal((n, p, 12)), [rng.standard_normal((n, p, 12)) for _ in range(steps)]
    cond, prompt = torch.randn(n, 32), torch.rand(n, len(spec.prompt_fields)) + 0.2
    out = torch_sampler(tiny_model, spec).sample(Conditions(cond, prompt), samples=p, steps=steps, eta=eta,
                                                        seed=np.random.default_rng(0))
    from catfree3d.runtime.ddim import time_pairs

    x = x_T  # the same loop by hand: the torch denoiser, the numpy DDIM update, the noise in the documented order
    with torch.no_grad():
        for i, (t_now, t_next) in enumerate(time_pairs(1000, steps)):
            x0, mu = tiny_model.denoiser(torch.from_numpy(x).float(), torch.full((n,), float(t_now)), cond, prompt)
            x = ddim_step(x, x0.double().numpy(), t_now, t_next, tiny_model.alphas_cumprod, eta, noise[i])
    np.testing.assert_allclose(out.params, x, atol=1e-5)
    params, best_mu = select_min_mu(out.params, out.mu)
    best = mu.argmin(dim=1).numpy()
    np.testing.assert_allclose(params, x[np.arange(n), best], atol=1e-5)
    np.testing.assert_allclose(best_mu, mu.numpy()[np.arange(n), best], atol=1e-6)


def test_cosine_schedule_is_decreasing_from_one_to_zero() -> None:
    a = make_alphas_cumprod(1000, "cosine")
    assert a.shape == (1000,) and np.all(np.diff(a) < 0) and 0.99 < a[0] < 1.0 and a[-1] < 1e-4


def test_config_defaults_come_from_the_spec() -> None:
    from catfree3d.export.config import spec

    cfg = ModelConfig()
    assert (cfg.scale, cfg.T, cfg.schedule) == (spec().box_params.scale, spec().diffusion.T, spec().diffusion.schedule)
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
