"""A Gaussian low-pass over frames, on (B, T, D) tensors: the one filter behind
``diffusion.smooth_frames`` (on samples, after the fact) and ``model.output_lowpass`` (on the
MOSPA denoiser's output, trained through).
"""

from __future__ import annotations

import torch
from torch import Tensor


def gaussian_frames(x: Tensor, sigma: float | None, truncate: float = 4.0, key: str = "sigma") -> Tensor:
    """x (B, T, D) filtered along T with a Gaussian of standard deviation ``sigma`` frames,
    radius int(truncate * sigma + 0.5), the ends held (each clip's first and last frame
    repeated: scipy.ndimage.gaussian_filter1d's mode="nearest"). sigma 0 or None: x itself.
    ``key`` names the setting in the error for a negative sigma."""
    sigma = float(sigma or 0.0)
    if sigma < 0:
        raise ValueError(f"{key} must be >= 0 (a kernel width in frames), got {sigma}")
    if sigma == 0 or x.shape[1] < 2:
        return x
    radius = int(truncate * sigma + 0.5)
    k = torch.arange(-radius, radius + 1, dtype=torch.float64)
    kernel = torch.exp(-0.5 * (k / sigma) ** 2)
    kernel = (kernel / kernel.sum()).to(x.dtype).to(x.device)
    d = x.shape[-1]
    y = torch.nn.functional.pad(x.transpose(1, 2), (radius, radius), mode="replicate")
    y = torch.nn.functional.conv1d(y, kernel.view(1, 1, -1).expand(d, 1, -1).contiguous(), groups=d)
    return y.transpose(1, 2)


__all__ = ["gaussian_frames"]
