"""The one sampler over a stand-in engine: sizes from the spec, noise order, the regress branch, min-mu selection.

No graphs needed: the engine is a few lines of numpy, so these checks are about the sampler alone.
"""

from __future__ import annotations

import numpy as np
import pytest

from catfree3d.models_spec import parse_spec, template_dict
from catfree3d.runtime.ddim import ddim_step, time_pairs
from catfree3d.runtime.errors import InputError
from catfree3d.runtime.sampler import Conditions, Sampler, select_min_mu


class HalvingEngine:
    """x0 = x_t / 2, mu = sum of x0 over the box parameters; cond and prompt are passed through."""

    def __init__(self) -> None:
        self.calls: list[tuple[tuple[int, ...], float]] = []

    def encode_image(self, image):
        return (image,)

    def encode_prompts(self, features, boxes, prompt):
        return np.zeros((len(boxes), 4), np.float32), prompt

    def denoise(self, x_t, t, cond, prompt):
        assert x_t.dtype == np.float32 and t.dtype == np.float32 and t.shape == (cond.shape[0],)
        self.calls.append((x_t.shape, float(t[0])))
        x0 = x_t / 2
        return x0, x0.sum(axis=-1)


def _spec(box_params: int = 12, objective: str = "diffusion"):
    data = template_dict()
    T = data["diffusion"]["T"]
    data["diffusion"].update(alphas_cumprod=[1.0 - (t + 1) / (T + 1) for t in range(T)], objective=objective,
                             regress_t=7)
    data["dims"].update(D=4, C8=40, C16=112, C32=320)
    names = data["box_params"]["names"][:box_params]  # 11: the absolute encoding (format 1's), 12: relative
    data["box_params"]["names"] = names
    if box_params == 11:
        data["box_params"].update(encoding="absolute", max_dims=4.0)
    step = data["graphs"]["denoise_step"]
    for tensor in (step["inputs"][0], step["outputs"][0]):  # x_t, x0
        tensor["shape"][-1] = len(names)
    return parse_spec(data, trained=True)


def _conditions(n: int) -> Conditions:
    return Conditions(np.zeros((n, 4), np.float32), np.zeros((n, 9), np.float32))


@pytest.mark.parametrize("box_params", [11, 12])
def test_the_number_of_box_parameters_comes_from_the_spec(box_params):
    engine = HalvingEngine()
    out = Sampler(engine, _spec(box_params)).sample(_conditions(3), samples=5, steps=2, seed=0)
    assert out.params.shape == (3, 5, box_params) and out.mu.shape == (3, 5)
    assert [shape for shape, _ in engine.calls] == [(3, 5, box_params)] * 2


def test_ddim_steps_follow_the_time_pairs_and_the_noise_order():
    spec = _spec()
    engine = HalvingEngine()
    out = Sampler(engine, spec).sample(_conditions(2), samples=3, steps=3, seed=4, eta=0.5)
    pairs = time_pairs(spec.diffusion.T, 3, spec.sampling.time_pairs)
    assert [t for _, t in engine.calls] == [float(a) for a, _ in pairs]
    rng = np.random.default_rng(4)
    x = rng.standard_normal((2, 3, 12))
    noise = [rng.standard_normal((2, 3, 12)) for _ in range(3)]
    alphas = np.asarray(spec.diffusion.alphas_cumprod)
    for i, (t_now, t_next) in enumerate(pairs):
        x = ddim_step(x, x.astype(np.float32) / 2, t_now, t_next, alphas, 0.5, noise[i])
    np.testing.assert_array_equal(out.params, x)


def test_the_regress_branch_is_one_pass_on_zeros_without_noise():
    engine = HalvingEngine()
    rng = np.random.default_rng(1)
    state = rng.bit_generator.state
    out = Sampler(engine, _spec(objective="regress")).sample(_conditions(2), samples=4, steps=5, seed=rng)
    assert engine.calls == [((2, 4, 12), 7.0)]
    assert rng.bit_generator.state == state and np.all(out.params == 0)


def test_min_mu_selection_takes_each_objects_smallest_mu():
    params = np.arange(2 * 3 * 2, dtype=np.float64).reshape(2, 3, 2)
    mu = np.array([[0.5, 0.1, 0.3], [0.2, 0.2, 0.9]])
    chosen, best = select_min_mu(params, mu)
    np.testing.assert_array_equal(chosen, [params[0, 1], params[1, 0]])  # a tie goes to the first proposal
    np.testing.assert_array_equal(best, [0.1, 0.2])


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"samples": 0}, "samples must be a positive integer"),
    ({"steps": True}, "steps must be a positive integer"),
    ({"steps": 1001}, "steps must be at most T=1000"),
    ({"eta": float("nan")}, "eta must be a finite number >= 0"),
])
def test_bad_settings_are_input_errors(kwargs, message):
    with pytest.raises(InputError, match=message):
        Sampler(HalvingEngine(), _spec()).sample(_conditions(1), **kwargs)


def test_proposal_spread_is_zero_for_agreeing_or_symmetric_proposals_and_grows_with_scatter() -> None:
    from catfree3d.runtime.geometry import box_corners
    from catfree3d.runtime.spread import HALF_TURNS, proposal_spread

    rng = np.random.default_rng(0)
    center, dims = np.array([[0.5, 0.2, 6.0]]), np.array([[0.8, 1.0, 2.0]])
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    R = (q * np.sign(np.linalg.det(q)))[None]
    corners = box_corners(center, dims, R)
    turned = np.stack([R[0] @ np.diag(h) for h in HALF_TURNS])[None]  # (1, 4, 3, 3): the same box, other axes
    same = np.broadcast_to(corners[:, None], (1, 4, 8, 3))
    m, d = proposal_spread(corners, R, box_corners(np.repeat(center, 4, 0), np.repeat(dims, 4, 0), turned[0])[None],
                           turned)
    assert np.allclose(m, 0, atol=1e-9) and np.allclose(d, 0, atol=1e-5)
    for scale, previous in ((0.05, 0.0), (0.2, None)):
        moved = same + rng.normal(0, scale, (1, 4, 1, 3))
        m, _ = proposal_spread(corners, R, moved, np.broadcast_to(R[:, None], (1, 4, 3, 3)))
        assert m[0] > 0.5 * scale
