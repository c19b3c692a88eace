"""Noise schedules, timestep spacing and training-time timestep draws.

Everything here is plain numpy (float64) or returns plain tensors; nothing knows about the
network. Index convention: a diffusion with T steps has timesteps t = 0 .. T-1, where t = 0 is
the least noisy step (alpha_bar_0 = 1 - beta_0) and t = T-1 the noisiest.
"""

from __future__ import annotations

import math
import zlib
from typing import Any, Mapping

import numpy as np
import torch


def cosine_alpha_bar(t: np.ndarray | float, num_steps: int, s: float = 0.008) -> np.ndarray:
    """The unclipped cosine alpha_bar(t) = f(t) / f(0), f(t) = cos^2(((t / T) + s) / (1 + s) * pi / 2).

    `t` is continuous in [0, T]; alpha_bar(0) = 1 and alpha_bar(T) = 0 (Nichol & Dhariwal 2021).
    """
    t = np.asarray(t, dtype=np.float64)

    def f(u: np.ndarray) -> np.ndarray:
        return np.cos((u / num_steps + s) / (1.0 + s) * math.pi / 2.0) ** 2

    return f(t) / f(np.zeros_like(t))


def cosine_betas(num_steps: int, s: float = 0.008, max_beta: float = 0.999) -> np.ndarray:
    """(T,) float64 betas of the cosine schedule.

    beta_t = min(1 - alpha_bar(t + 1) / alpha_bar(t), max_beta) with the continuous alpha_bar of
    `cosine_alpha_bar`, i.e. step t of the discrete chain goes from continuous time t to t + 1.
    The clip only bites at the very end (the last beta would otherwise be 1).
    """
    if num_steps < 1:
        raise ValueError(f"cosine_betas: num_steps must be >= 1, got {num_steps}")
    grid = np.arange(num_steps + 1, dtype=np.float64)
    abar = cosine_alpha_bar(grid, num_steps, s)
    betas = 1.0 - abar[1:] / abar[:-1]
    return np.minimum(betas, max_beta)


def linear_betas(num_steps: int, beta_start: float | None = None, beta_end: float | None = None) -> np.ndarray:
    """(T,) float64 betas of the DDPM linear schedule (Ho et al. 2020).

    Defaults are 1e-4 .. 0.02 at T = 1000, scaled by 1000 / T so that other step counts keep
    roughly the same total noise (the iDDPM convention).
    """
    if num_steps < 1:
        raise ValueError(f"linear_betas: num_steps must be >= 1, got {num_steps}")
    scale = 1000.0 / num_steps
    start = scale * 1e-4 if beta_start is None else beta_start
    end = scale * 0.02 if beta_end is None else beta_end
    return np.linspace(start, end, num_steps, dtype=np.float64)


def make_betas(name: str, num_steps: int) -> np.ndarray:
    """Betas by schedule name: "cosine" or "linear"."""
    if name == "cosine":
        return cosine_betas(num_steps)
    if name == "linear":
        return linear_betas(num_steps)
    raise ValueError(f"unknown beta schedule {name!r}; expected 'cosine' or 'linear'")


def space_timesteps(num_steps: int, count: int) -> np.ndarray:
    """Sorted (count,) int64 subset of 0 .. num_steps-1 that a respaced sampler visits.

    count >= 2: evenly spaced over [0, T-1], both ends included: round(i * (T-1) / (count-1))
    for i = 0 .. count-1 (rounding half up), like iDDPM's `space_timesteps` with one section.
    The stride is >= 1, so the rounded steps are distinct.
    count == 1: only T-1, so a one-step sampler denoises from pure noise (iDDPM would keep
    step 0 here, which never starts from noise).
    """
    if not 1 <= count <= num_steps:
        raise ValueError(f"space_timesteps: count must be in 1..{num_steps}, got {count}")
    if count == 1:
        return np.array([num_steps - 1], dtype=np.int64)
    stride = (num_steps - 1) / (count - 1)
    kept = np.floor(np.arange(count, dtype=np.float64) * stride + 0.5).astype(np.int64)
    if len(np.unique(kept)) != count or kept[0] != 0 or kept[-1] != num_steps - 1:
        raise AssertionError(f"space_timesteps: bad spacing for T={num_steps}, count={count}")
    return kept


def sample_timesteps(
    batch_size: int,
    num_steps: int,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """(B,) int64 timesteps drawn uniformly from 0 .. num_steps-1 (for training).

    Drawn on the generator's device (so a CPU generator works for CUDA training), then moved.
    """
    draw_device = generator.device if generator is not None else device
    t = torch.randint(0, num_steps, (batch_size,), generator=generator, device=draw_device)
    return t.to(device) if device is not None else t


def clip_generators(batch: Mapping[str, Any], size: int, salt: str | None = None) -> list[torch.Generator]:
    """One CPU generator per sample of ``batch``, seeded by crc32 of "<id>/<start>" (the
    sample's index where the batch has no "id"), with "/<salt>" appended when given: the
    validation draws, fixed per clip whatever the batching."""
    out = []
    for i in range(size):
        key = f"{batch['id'][i]}/{int(batch['start'][i])}" if "id" in batch else str(i)
        key = key if salt is None else f"{key}/{salt}"
        out.append(torch.Generator().manual_seed(zlib.crc32(key.encode())))
    return out


def draw_t_noise(
    shape: tuple[int, ...],
    num_steps: int,
    device: torch.device | str,
    dtype: torch.dtype | None = None,
    generator: torch.Generator | None = None,
    fixed_for: Mapping[str, Any] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Timesteps (B,) (`sample_timesteps`) and standard-normal noise of ``shape`` (B, ...).

    Random (from ``generator``) in training; with ``fixed_for`` = the batch, fixed per clip
    (`clip_generators`: each sample's timestep, then its noise), so a validation loss does not
    depend on batching."""
    b = shape[0]
    if fixed_for is None:
        t = sample_timesteps(b, num_steps, generator=generator, device=device)
        return t, torch.randn(shape, generator=generator, device=device, dtype=dtype)
    gens = clip_generators(fixed_for, b)
    t = torch.cat([torch.randint(0, int(num_steps), (1,), generator=g) for g in gens])
    noise = torch.stack([torch.randn(tuple(shape[1:]), generator=g) for g in gens])
    return t.to(device), noise.to(device=device, dtype=dtype)
