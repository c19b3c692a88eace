"""Shared network pieces: the sinusoid, a positional encoding and a timestep embedding.

`sinusoid(positions, dim)` is the one formula both use (the Transformer / MDM table):

    out[..., 2i]     = sin(p * w_i)
    out[..., 2i + 1] = cos(p * w_i),       w_i = 10000 ** (-2i / dim)

so `SinusoidalPositionalEncoding`'s table row n equals `sinusoid(n, dim)`, and the timestep
embedding of step t is MDM's `pe[t]` followed by Linear, SiLU, Linear. An odd `dim` is fine
(the last column is a sine).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from mospa.models.dropout import Dropout

MAX_PERIOD = 10000.0


def sinusoid(positions: Tensor, dim: int, max_period: float = MAX_PERIOD) -> Tensor:
    """Positions (...,) (integer or float) -> (..., dim) interleaved sin/cos features.

    Computed in float32 (float64 for float64 input), so large integer steps stay exact.
    """
    if dim < 1:
        raise ValueError(f"sinusoid: dim must be >= 1, got {dim}")
    p = torch.as_tensor(positions)
    dtype = torch.float64 if p.dtype == torch.float64 else torch.float32
    p = p.to(dtype)
    half = (dim + 1) // 2
    i = torch.arange(half, dtype=dtype, device=p.device)
    freqs = torch.exp(i * (-2.0 * math.log(max_period) / dim))
    angles = p.unsqueeze(-1) * freqs  # (..., half)
    out = torch.empty(*p.shape, dim, dtype=dtype, device=p.device)
    out[..., 0::2] = torch.sin(angles)
    out[..., 1::2] = torch.cos(angles[..., : dim // 2])
    return out


class SinusoidalPositionalEncoding(nn.Module):
    """x (B, N, dim) -> dropout(x + table[:N]), N <= max_len.

    The table is a non-persistent buffer: it is not stored in checkpoints, so a model can be
    reloaded with another `max_len`.
    """

    def __init__(self, dim: int, max_len: int, dropout: float = 0.0) -> None:
        super().__init__()
        if max_len < 1:
            raise ValueError(f"SinusoidalPositionalEncoding: max_len must be >= 1, got {max_len}")
        self.dim = int(dim)
        self.max_len = int(max_len)
        self.dropout = Dropout(dropout)  # nn.Dropout's function, a fast mask on CPU
        self.register_buffer("table", sinusoid(torch.arange(max_len), dim), persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        if x.dim() != 3 or x.shape[-1] != self.dim:
            raise ValueError(
                f"positional encoding: expected (B, N, {self.dim}), got {tuple(x.shape)}"
            )
        n = x.shape[1]
        if n > self.max_len:
            raise ValueError(
                f"positional encoding: {n} tokens, more than max_len={self.max_len}"
            )
        return self.dropout(x + self.table[:n].to(x.dtype))

    def extra_repr(self) -> str:
        return f"dim={self.dim}, max_len={self.max_len}"


class TimestepEmbedding(nn.Module):
    """Diffusion steps t (B,) -> (B, dim): sinusoid(t, dim) -> Linear, SiLU, Linear."""

    def __init__(self, dim: int, max_period: float = MAX_PERIOD) -> None:
        super().__init__()
        self.dim = int(dim)
        self.max_period = float(max_period)
        self.mlp = nn.Sequential(nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, dim))

    def forward(self, t: Tensor) -> Tensor:
        emb = sinusoid(t, self.dim, self.max_period)
        return self.mlp(emb.to(self.mlp[0].weight.dtype))

    def extra_repr(self) -> str:
        return f"dim={self.dim}"


__all__ = ["MAX_PERIOD", "sinusoid", "SinusoidalPositionalEncoding", "TimestepEmbedding"]
