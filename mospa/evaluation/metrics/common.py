"""Shared plumbing of the metrics: input checks and the order-free "rows" state.

Conventions of every metric in `mospa.evaluation.metrics`:

- a `torchmetrics.Metric`; every state is declared with `add_state` and a reduction (sums are
  float64 or int64 and reduced by "sum"; per-sample data sit in one "cat" state); `update`
  is the only method that changes state; `compute` sees the synced state;
- `compute()` returns a ``dict[str, Tensor]`` of float64 tensors with unique, documented
  keys: scalars are 0-d tensors; a metric computed over random repeats also returns the
  per-repeat values as a 1-d tensor under ``"<key>_all"`` (so a confidence interval can be
  taken, see `mospa.evaluation.metrics.stats.summarize`); a few return a small matrix (a confusion).
  Dict outputs flatten into a `torchmetrics.MetricCollection`;
- joint positions are world positions in metres, Y up, shaped (N, T, J, 3) (N clips of T
  frames at `fps`); metrics that take joints also accept 300-d motion vectors (N, T, 300),
  read with `mospa.data.motion.positions_from_vector`;
- use `update` and `compute`; do not call the metric (``forward``) per batch: metrics that
  draw random pools need the whole set.

The cat state ("rows"): per-sample data and an optional integer sample index are stored in
one float64 tensor per update, ``[data | index]``, so that a gather across processes keeps
every row whole. When an index is given in every update, `compute` sorts the rows by it and
keeps the first row of each index: the result is then the same however the samples were
spread over processes, and the duplicates a `DistributedSampler` pads with are dropped.
Without an index the rows are used in arrival order (under DDP: rank 0's, then rank 1's ...).
Every process must update at least once before `compute` (torchmetrics cannot gather an
empty cat state next to a full one).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric
from torchmetrics.utilities.data import dim_zero_cat

from mospa.body.joints import NUM_JOINTS
from mospa.data.motion import MOTION_DIM, positions_from_vector


class EvalMetric(Metric):
    """The base of every metric here: scored, never differentiated, and its ``update`` does not
    need the full state (torchmetrics' ``full_state_update=False`` fast path). A subclass says
    only its ``higher_is_better`` (None where the value closest to the real motion's is best)."""

    is_differentiable = False
    full_state_update = False


def as_tensor(x: Any, name: str) -> Tensor:
    """A tensor from a tensor or array-like (numpy arrays are not copied when possible)."""
    t = x if torch.is_tensor(x) else torch.as_tensor(x)
    if not (t.is_floating_point() or t.dtype in (torch.int32, torch.int64)):
        raise TypeError(f"{name}: expected real numbers, got dtype {t.dtype}")
    return t


def check_features(x: Any, name: str, width: int | None = None) -> Tensor:
    """(N, D) features; D == width when width is given."""
    t = as_tensor(x, name)
    if t.dim() != 2 or (width is not None and t.shape[1] != width):
        want = f"(N, {width})" if width is not None else "(N, D)"
        raise ValueError(f"{name}: expected shape {want}, got {tuple(t.shape)}")
    return t


def check_joints(x: Any, name: str, num_joints: int | None = NUM_JOINTS) -> Tensor:
    """(N, T, J, 3) joint positions, or (N, T, 300) motion vectors read as positions.

    num_joints: the required J (None: any).
    """
    t = as_tensor(x, name)
    if t.dim() == 3 and t.shape[-1] == MOTION_DIM:
        t = positions_from_vector(t)
    if t.dim() != 4 or t.shape[-1] != 3 or (num_joints is not None and t.shape[2] != num_joints):
        j = num_joints if num_joints is not None else "J"
        raise ValueError(
            f"{name}: expected joint positions (N, T, {j}, 3) or motion vectors "
            f"(N, T, {MOTION_DIM}), got {tuple(t.shape)}"
        )
    return t


def check_same_shape(a: Tensor, b: Tensor, names: str) -> None:
    if a.shape != b.shape:
        raise ValueError(f"{names}: shapes differ, {tuple(a.shape)} vs {tuple(b.shape)}")


def check_index(index: Any, n: int) -> Tensor | None:
    """Validate an optional per-sample index: (n,) non-negative integers."""
    if index is None:
        return None
    idx = torch.as_tensor(index)
    if idx.dim() != 1 or idx.shape[0] != n:
        raise ValueError(f"index: expected shape ({n},), got {tuple(idx.shape)}")
    if idx.is_floating_point() or idx.is_complex() or idx.dtype == torch.bool:
        raise TypeError(f"index: expected integers, got dtype {idx.dtype}")
    if n and int(idx.min()) < 0:
        raise ValueError("index: expected non-negative sample indices")
    if n and int(idx.max()) >= 2**53:
        raise ValueError("index: sample indices must be below 2**53")
    return idx


def make_rows(data: Tensor, index: Any, device: torch.device) -> Tensor:
    """(N, F) data + optional (N,) index -> (N, F + 1) float64 rows; index -1 when absent."""
    idx = check_index(index, data.shape[0])
    data = data.to(device=device, dtype=torch.float64)
    col = (torch.full((data.shape[0],), -1.0, dtype=torch.float64, device=device) if idx is None
           else idx.to(device=device, dtype=torch.float64))
    return torch.cat((data, col[:, None]), dim=1)


def ordered_rows(rows: Any) -> Tensor:
    """The data part of the (synced) rows state, sorted and de-duplicated by index if given."""
    if isinstance(rows, list) and not rows:
        raise RuntimeError("no samples: update the metric before compute")
    full = dim_zero_cat(rows)
    if full.dim() != 2 or full.shape[0] == 0:
        raise RuntimeError("no samples: update the metric before compute")
    data, idx = full[:, :-1], full[:, -1]
    given = idx >= 0
    if bool(given.all()):
        order = torch.argsort(idx, stable=True)
        data, idx = data[order], idx[order]
        keep = torch.ones_like(idx, dtype=torch.bool)
        keep[1:] = idx[1:] != idx[:-1]
        data = data[keep]
    elif bool(given.any()):
        raise ValueError("index: give it in every update or in none")
    return data


__all__ = [
    "as_tensor",
    "check_features",
    "check_joints",
    "check_same_shape",
    "check_index",
    "make_rows",
    "ordered_rows",
]
