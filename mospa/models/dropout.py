"""Dropout with a fast mask on CPU: the same distribution as `nn.Dropout`, without its serial
`bernoulli_`.

On CPU, `torch.bernoulli_` draws one double per entry from a single-threaded Mersenne
Twister, which made the attention dropout the largest cost of a training step. `keep_mask`
draws the mask from numpy's SFC64 generator instead (one stream per 2^20 entries, filled in
parallel threads; the mask does not depend on the thread count), 8 bits per entry (eight
entries per 64-bit draw): with p * 2^8 = K + f (K an integer, 0 <= f < 1), an entry whose
8-bit uniform integer u is > K is kept, < K dropped, and = K (probability 2^-8) dropped with
probability f by one more uniform double. So each entry is dropped independently with
probability K / 2^8 + f / 2^8 = p (exact up to the double's 53 bits). The generator is
seeded with one draw of torch's default generator, so `torch.manual_seed` and a checkpointed
torch RNG state decide the masks as they decide everything else (an exact resume stays
exact).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn


def keep_mask(shape: tuple[int, ...] | torch.Size, p: float, dtype: torch.dtype = torch.float32,
              out: Tensor | None = None) -> Tensor:
    """A CPU tensor of `shape`, 1 with probability 1 - p and 0 otherwise, independently
    (see the module docstring).

    Written into `out` (a contiguous CPU tensor of that shape) when given, else into a new
    tensor of `dtype`.
    """
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"keep_mask: p must be in [0, 1], got {p}")
    shape = tuple(shape)
    numel = 1
    for d in shape:
        numel *= int(d)
    if out is None:
        out = torch.empty(shape, dtype=dtype)
    elif tuple(out.shape) != shape or not out.is_contiguous() or out.device.type != "cpu":
        raise ValueError(f"keep_mask: out must be a contiguous CPU tensor of shape {shape}")
    if p >= 1.0:
        return out.zero_()
    seed = int(torch.randint(0, 2**62, (1,)))
    flat = out.view(-1)
    starts = range(0, numel, _PIECE)
    if len(starts) > 1 and torch.get_num_threads() > 1:
        list(_pool().map(lambda i: _fill(flat, i, seed, p), starts))
    else:
        for i in starts:
            _fill(flat, i, seed, p)
    return out


_PIECE = 1 << 20  # entries per generator stream (a multiple of 8)
_POOL: list[ThreadPoolExecutor] = []


# A forked child (a DataLoader worker, ddp_fork) inherits the executor but not its threads.
os.register_at_fork(after_in_child=_POOL.clear)


def _pool() -> ThreadPoolExecutor:
    if not _POOL:
        _POOL.append(ThreadPoolExecutor(max_workers=max(2, torch.get_num_threads()),
                                        thread_name_prefix="keep_mask"))
    return _POOL[0]


def _fill(flat: Tensor, start: int, seed: int, p: float) -> None:
    """Entries [start, start + _PIECE) of the mask, from their own stream (seed, piece index):
    the same mask whatever the number of threads. numpy releases the GIL in both loops."""
    piece = flat[start:start + _PIECE]
    n = piece.numel()
    rng = np.random.Generator(np.random.SFC64(np.random.SeedSequence(seed, spawn_key=(start // _PIECE,))))
    u = rng.bit_generator.random_raw((n + 7) // 8).view(np.uint8)[:n]
    k, f = divmod(p * 256.0, 1.0)
    k = int(k)
    ties = np.flatnonzero(u == k)
    keep_ties = rng.random(ties.size) >= f
    if piece.dtype in (torch.float32, torch.float64, torch.bool, torch.uint8):
        view = piece.numpy()
        np.greater(u, k, out=view, casting="unsafe")  # one pass, no temporaries
        view[ties] = keep_ties
    else:  # (bf16/fp16: numpy has no such dtype)
        mask = np.greater(u, k)
        mask[ties] = keep_ties
        piece.copy_(torch.from_numpy(mask))


class Dropout(nn.Dropout):
    """`nn.Dropout` (same arguments, same function) with `keep_mask` in CPU training."""

    @torch.compiler.disable  # numpy draws the mask: not traceable
    def forward(self, x: Tensor) -> Tensor:
        p = float(self.p)
        if not self.training or p == 0.0 or p >= 1.0 or self.inplace or x.device.type != "cpu":
            return F.dropout(x, p, self.training, self.inplace)
        return x * keep_mask(x.shape, p, x.dtype).mul_(1.0 / (1.0 - p))


__all__ = ["Dropout", "keep_mask"]
