"""DDIM sampling as pure numpy functions over the schedule table (x0 prediction, paper Algorithm 2).

Time pairs follow the spec's named rule ``sampling.time_pairs``; the one rule, ``"linspace_floor"``: times =
floor(linspace(-1, T-1, steps+1)) reversed, so ``steps=1`` is the single pair (T-1, -1) and a negative t_next ends
with x0. Noise is drawn
from a numpy Generator in a fixed order, so the torch sampler fed the same arrays gives the same boxes.
"""

from __future__ import annotations

import numpy as np

from catfree3d.models_spec import TIME_PAIR_RULES


def time_pairs(T: int, steps: int, rule: str = "linspace_floor") -> list[tuple[int, int]]:
    """(t_now, t_next) pairs of a ``steps``-step DDIM schedule over ``T`` timesteps by ``rule`` (one of
    :data:`catfree3d.models_spec.TIME_PAIR_RULES`); the last t_next is -1."""
    if rule not in TIME_PAIR_RULES:
        raise ValueError(f"unknown time-pair rule {rule!r} (known: {', '.join(TIME_PAIR_RULES)})")
    if not 1 <= steps <= T:
        raise ValueError(f"steps must lie in [1, T={T}], got {steps}")
    times = np.floor(np.linspace(-1, T - 1, steps + 1)).astype(np.int64)[::-1]
    return [(int(a), int(b)) for a, b in zip(times[:-1], times[1:])]


def ddim_step(
    x_t: np.ndarray,
    x0: np.ndarray,
    t_now: int,
    t_next: int,
    alphas_cumprod: np.ndarray,
    eta: float,
    noise: np.ndarray | None,
) -> np.ndarray:
    """x at t_next from x_t (..., B) at t_now and the predicted x0 (..., B); t_next < 0 returns x0.

    eps = (x_t - sqrt(a_now) x0) / sqrt(1 - a_now); sigma = eta sqrt((1 - a_now/a_next)(1 - a_next)/(1 - a_now));
    x_next = sqrt(a_next) x0 + sqrt(1 - a_next - sigma^2) eps + sigma noise, with a = alphas_cumprod (T,).
    ``noise`` (same shape as x_t) is needed only when the step is stochastic (eta > 0 and t_next >= 0).
    """
    x0 = np.asarray(x0, dtype=np.float64)
    if t_next < 0:
        return x0
    a_now, a_next = float(alphas_cumprod[t_now]), float(alphas_cumprod[t_next])
    eps = (np.asarray(x_t, dtype=np.float64) - np.sqrt(a_now) * x0) / np.sqrt(1.0 - a_now)
    sigma = eta * np.sqrt((1.0 - a_now / a_next) * (1.0 - a_next) / (1.0 - a_now))
    out = np.sqrt(a_next) * x0 + np.sqrt(max(1.0 - a_next - sigma**2, 0.0)) * eps
    if sigma > 0:
        if noise is None:
            raise ValueError("a stochastic DDIM step (eta > 0) needs noise")
        out = out + sigma * np.asarray(noise, dtype=np.float64)
    return out


def draw_noise(
    rng: np.random.Generator, n: int, p: int, steps: int, eta: float, size: int
) -> tuple[np.ndarray, list[np.ndarray] | None]:
    """x_T (n, p, size) then, when eta > 0, one (n, p, size) array per step, drawn in that order from ``rng``.

    ``size`` is B, the number of box parameters. The per-step list has ``steps`` entries (the last step ends with
    x0 and leaves its entry unused). Returns float64 arrays.
    """
    x_T = rng.standard_normal((n, p, size))
    step_noise = [rng.standard_normal((n, p, size)) for _ in range(steps)] if eta > 0 else None
    return x_T, step_noise
