"""Metrics on evaluator embeddings: Frechet distance, R-precision (+ matching score), Diversity.

The evaluator (audio and motion encoders, REFERENCE section 7) maps a clip's conditions and a
motion to embeddings; these metrics only see the embeddings. Random draws (R-precision pools,
Diversity pairs) come from a `torch.Generator` seeded with the metric's `seed` at every
`compute`, so a result is a pure function of the data and the seed; the draw functions are
public so a test (or a reader) can reproduce them.

Returned keys (see `mospa.evaluation.metrics.common` for the conventions):

- `FrechetDistance`: ``fid``.
- `RPrecision`: ``R@1`` .. ``R@k`` (mean over repeats), ``R@1_all`` .. ``R@k_all`` (one
  value per repeat), ``matching_score`` (mean distance between paired embeddings).
- `Diversity`: ``diversity`` (mean over repeats), ``diversity_all``.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from mospa.evaluation.metrics.common import EvalMetric, check_features, check_same_shape, make_rows, ordered_rows

PROTOCOLS = ("mospa", "guo")


# ---------------------------------------------------------------------- Frechet distance
def mean_cov_from_sums(total: Tensor, outer: Tensor, count: Tensor | int) -> tuple[Tensor, Tensor]:
    """Mean and unbiased (N - 1) covariance from sum (D,), sum of outer products (D, D), N."""
    n = int(count)
    if n < 2:
        raise RuntimeError(f"the Frechet distance needs at least 2 samples per side, got {n}")
    mean = total / n
    cov = (outer - n * torch.outer(mean, mean)) / (n - 1)
    return mean, cov


def frechet_distance(
    mu1: Tensor, cov1: Tensor, mu2: Tensor, cov2: Tensor, eps: float = 1e-8
) -> Tensor:
    """||mu1 - mu2||^2 + Tr(S1 + S2 - 2 (S1 S2)^(1/2)), with S = cov + eps I, in float64.

    Tr((S1 S2)^(1/2)) is the sum of the square roots of the eigenvalues of S1 @ S2 (real and
    non-negative in exact arithmetic; the real parts are taken and tiny negatives clamped to 0).
    """
    mu1, mu2, cov1, cov2 = (t.to(torch.float64) for t in (mu1, mu2, cov1, cov2))
    eye = torch.eye(cov1.shape[0], dtype=torch.float64, device=cov1.device) * eps
    s1, s2 = cov1 + eye, cov2 + eye
    eig = torch.linalg.eigvals(s1 @ s2).real.clamp_min(0.0)
    return (mu1 - mu2).square().sum() + s1.trace() + s2.trace() - 2.0 * eig.sqrt().sum()


class FrechetDistance(EvalMetric):
    """FID between real and generated embeddings, from float64 running sums (exact under DDP).

    ``update(features (N, num_features), real: bool)``; ``compute() -> {"fid": Tensor}``.
    Covariances are unbiased (N - 1) and get ``eps * I`` (REFERENCE: 1e-8) before the square
    root. Each side needs at least 2 samples. Sum states cannot drop the duplicates a padded
    `DistributedSampler` adds: evaluate without padding (or accept their tiny effect).
    """

    higher_is_better = False

    def __init__(self, num_features: int, eps: float = 1e-8, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if int(num_features) < 1:
            raise ValueError(f"num_features must be positive, got {num_features}")
        self.num_features = int(num_features)
        self.eps = float(eps)
        d = self.num_features
        for side in ("real", "fake"):
            self.add_state(f"{side}_sum", torch.zeros(d, dtype=torch.float64),
                           dist_reduce_fx="sum")
            self.add_state(f"{side}_outer", torch.zeros(d, d, dtype=torch.float64),
                           dist_reduce_fx="sum")
            self.add_state(f"{side}_count", torch.zeros((), dtype=torch.long),
                           dist_reduce_fx="sum")

    def update(self, features: Tensor, real: bool) -> None:
        side = "real" if bool(real) else "fake"
        total = getattr(self, f"{side}_sum")
        x = check_features(features, "features", self.num_features)
        x = x.detach().to(device=total.device, dtype=torch.float64)
        setattr(self, f"{side}_sum", total + x.sum(dim=0))
        setattr(self, f"{side}_outer", getattr(self, f"{side}_outer") + x.T @ x)
        setattr(self, f"{side}_count", getattr(self, f"{side}_count") + x.shape[0])

    def compute(self) -> dict[str, Tensor]:
        mu_r, cov_r = mean_cov_from_sums(self.real_sum, self.real_outer, self.real_count)
        mu_f, cov_f = mean_cov_from_sums(self.fake_sum, self.fake_outer, self.fake_count)
        return {"fid": frechet_distance(mu_r, cov_r, mu_f, cov_f, self.eps)}


# ---------------------------------------------------------------------- random draws
def draw_pools(n: int, pool_size: int, repeats: int, generator: torch.Generator) -> Tensor:
    """(repeats, n, pool_size) sample indices: row i is [i, pool_size - 1 others].

    The others are drawn uniformly without replacement from the n - 1 samples other than i:
    the pool_size - 1 smallest of n i.i.d. uniform keys, in no particular order.
    """
    if pool_size < 1 or pool_size > n:
        raise ValueError(f"pool_size must be in [1, {n}] for {n} samples, got {pool_size}")
    own = torch.arange(n)
    out = torch.empty(repeats, n, pool_size, dtype=torch.long)
    for r in range(repeats):
        keys = torch.rand(n, n, generator=generator, dtype=torch.float64)
        keys[own, own] = 2.0  # uniform keys are < 1: sample i sorts last, never drawn
        out[r, :, 0] = own
        out[r, :, 1:] = keys.topk(pool_size - 1, dim=1, largest=False, sorted=False).indices
    return out


def draw_batches(n: int, batch_size: int, repeats: int, generator: torch.Generator) -> Tensor:
    """(repeats, n // batch_size, batch_size): a shuffle split into full batches (Guo)."""
    if batch_size < 1 or batch_size > n:
        raise ValueError(f"batch size must be in [1, {n}] for {n} samples, got {batch_size}")
    nb = n // batch_size
    out = torch.empty(repeats, nb, batch_size, dtype=torch.long)
    for r in range(repeats):
        out[r] = torch.randperm(n, generator=generator)[: nb * batch_size].view(nb, batch_size)
    return out


def draw_pairs(n: int, pairs: int, repeats: int, generator: torch.Generator) -> Tensor:
    """(repeats, 2, pairs): two independent draws of `pairs` indices without replacement.

    As in Guo et al.'s diversity code (first and second index sets each drawn without
    replacement, independently of each other; a pair may hold the same sample twice).
    """
    if pairs < 1 or pairs > n:
        raise ValueError(f"pairs must be in [1, {n}] for {n} samples, got {pairs}")
    out = torch.empty(repeats, 2, pairs, dtype=torch.long)
    for r in range(repeats):
        out[r, 0] = torch.randperm(n, generator=generator)[:pairs]
        out[r, 1] = torch.randperm(n, generator=generator)[:pairs]
    return out


# ---------------------------------------------------------------------- R-precision
def distance_matrix(a: Tensor, b: Tensor) -> Tensor:
    """Euclidean distances (Na, Nb) in float64, computed without the mm shortcut (exact)."""
    return torch.cdist(a.to(torch.float64)[None], b.to(torch.float64)[None],
                       compute_mode="donot_use_mm_for_euclid_dist")[0]


def pool_ranks(dist: Tensor, pools: Tensor) -> Tensor:
    """Rank of the true candidate in each pool: dist (n, n) query x candidate, pools (..., n, P)
    with the true candidate first -> (..., n) number of other pool members at a distance <= the
    true one's (ties count against the true candidate, so a collapsed evaluator scores 0)."""
    d = dist.expand(*pools.shape[:-2], *dist.shape).gather(-1, pools.to(dist.device))
    return (d[..., 1:] <= d[..., :1]).sum(dim=-1)


def batch_ranks(dist: Tensor, batches: Tensor) -> Tensor:
    """Guo's ranks: dist (n, n) query x candidate; batches (..., B) -> (..., B) the rank of
    each query's own candidate among the B candidates of its batch (ties against it)."""
    b = batches.to(dist.device)
    sub = dist[b[..., :, None], b[..., None, :]]  # (..., B, B)
    own = sub.diagonal(dim1=-2, dim2=-1)[..., None]
    eye = torch.eye(b.shape[-1], dtype=torch.bool, device=dist.device)
    return ((sub <= own) & ~eye).sum(dim=-1)


def topk_accuracy(ranks: Tensor, top_k: int) -> Tensor:
    """ranks (repeats, ...) -> (repeats, top_k): fraction with rank < k for k = 1..top_k."""
    flat = ranks.reshape(ranks.shape[0], -1)
    ks = torch.arange(1, top_k + 1, device=ranks.device)
    return (flat[:, None, :] < ks[None, :, None]).to(torch.float64).mean(dim=-1)


class RPrecision(EvalMetric):
    """R-precision of paired (audio/condition, motion) embeddings, top-1 .. top-k.

    ``update(audio_emb (B, D), motion_emb (B, D), index=None)``: row i of both is one clip
    (its conditions and the motion generated for them); both go into ONE cat state, so
    pairs stay aligned under DDP. `index` (B,) optional integer clip ids (see
    `mospa.evaluation.metrics.common`: makes the result independent of how DDP spread the clips).

    protocol="mospa" (the release): for each motion, a pool of its own audio embedding and
    pool_size - 1 others drawn without replacement; Euclidean distance; the rank of the own
    one. Repeated `repeats` times (default 32) with fresh pools.
    protocol="guo" (Guo et al. 2022): shuffle, split into batches of pool_size (the
    incomplete last batch is dropped), the full pool_size x pool_size distance matrix in each;
    as in Guo's code the rows are the condition (audio) embeddings, each ranking the batch's
    motions. Repeated `repeats` times (default 20, Guo's replication count; Guo regenerate
    the motions for each replication, here only the shuffle changes).

    Ties count against the true pair. Needs at least pool_size clips.
    ``compute() -> {"R@k": mean, "R@k_all": (repeats,), "matching_score": mean ||a_i - m_i||}``.
    """

    higher_is_better = True

    def __init__(
        self,
        top_k: int = 3,
        protocol: str = "mospa",
        pool_size: int = 32,
        repeats: int | None = None,
        seed: int = 0,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        if protocol not in PROTOCOLS:
            raise ValueError(f"protocol: expected one of {PROTOCOLS}, got {protocol!r}")
        if repeats is None:
            repeats = 32 if protocol == "mospa" else 20
        if int(top_k) < 1 or int(top_k) > int(pool_size):
            raise ValueError(f"top_k must be in [1, pool_size={pool_size}], got {top_k}")
        if int(repeats) < 1:
            raise ValueError(f"repeats must be positive, got {repeats}")
        self.top_k, self.protocol = int(top_k), protocol
        self.pool_size, self.repeats, self.seed = int(pool_size), int(repeats), int(seed)
        self.add_state("rows", default=[], dist_reduce_fx="cat")

    def update(self, audio_emb: Tensor, motion_emb: Tensor, index: Any = None) -> None:
        a = check_features(audio_emb, "audio_emb")
        m = check_features(motion_emb, "motion_emb")
        check_same_shape(a, m, "audio_emb, motion_emb")
        self.rows.append(make_rows(torch.cat((a.detach(), m.detach()), dim=1), index, self.device))

    def compute(self) -> dict[str, Tensor]:
        data = ordered_rows(self.rows)
        d = data.shape[1] // 2
        audio, motion = data[:, :d], data[:, d:]
        n = data.shape[0]
        if n < self.pool_size:
            raise RuntimeError(
                f"R-precision needs at least pool_size={self.pool_size} clips, got {n}"
            )
        g = torch.Generator().manual_seed(self.seed)
        if self.protocol == "mospa":
            dist = distance_matrix(motion, audio)  # rows: motions, columns: audio
            ranks = pool_ranks(dist, draw_pools(n, self.pool_size, self.repeats, g))
        else:
            dist = distance_matrix(audio, motion)  # rows: conditions (Guo: text), cols: motions
            ranks = batch_ranks(dist, draw_batches(n, self.pool_size, self.repeats, g))
        acc = topk_accuracy(ranks, self.top_k)  # (repeats, top_k)
        out: dict[str, Tensor] = {}
        for k in range(1, self.top_k + 1):
            out[f"R@{k}"] = acc[:, k - 1].mean()
        for k in range(1, self.top_k + 1):
            out[f"R@{k}_all"] = acc[:, k - 1]
        out["matching_score"] = dist.diagonal().mean()
        return out


# ---------------------------------------------------------------------- Diversity
def pair_diversity(emb: Tensor, pairs: Tensor) -> Tensor:
    """emb (n, D); pairs (repeats, 2, P) -> (repeats,) mean L2 distance over each repeat's pairs."""
    p = pairs.to(emb.device)
    e = emb.to(torch.float64)
    return (e[p[:, 0]] - e[p[:, 1]]).norm(dim=-1).mean(dim=-1)


class Diversity(EvalMetric):
    """Mean L2 distance between random pairs of (generated motion) embeddings.

    ``update(embeddings (B, D), index=None)``; pairs=64 (MOSPA) or 300 (Guo), repeated
    `repeats` times (MOSPA 32, Guo 20) with pairs drawn by `draw_pairs` (needs at least `pairs`
    samples). ``compute() -> {"diversity": mean, "diversity_all": (repeats,)}``.
    """

    higher_is_better = None  # closest to the real motion's value is best

    def __init__(self, pairs: int = 64, repeats: int = 32, seed: int = 0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if int(pairs) < 1 or int(repeats) < 1:
            raise ValueError(f"pairs and repeats must be positive, got {pairs}, {repeats}")
        self.pairs, self.repeats, self.seed = int(pairs), int(repeats), int(seed)
        self.add_state("rows", default=[], dist_reduce_fx="cat")

    def update(self, embeddings: Tensor, index: Any = None) -> None:
        e = check_features(embeddings, "embeddings")
        self.rows.append(make_rows(e.detach(), index, self.device))

    def compute(self) -> dict[str, Tensor]:
        emb = ordered_rows(self.rows)
        n = emb.shape[0]
        if n < self.pairs:
            raise RuntimeError(f"Diversity needs at least pairs={self.pairs} samples, got {n}")
        g = torch.Generator().manual_seed(self.seed)
        values = pair_diversity(emb, draw_pairs(n, self.pairs, self.repeats, g))
        return {"diversity": values.mean(), "diversity_all": values}


__all__ = [
    "PROTOCOLS",
    "mean_cov_from_sums",
    "frechet_distance",
    "FrechetDistance",
    "draw_pools",
    "draw_batches",
    "draw_pairs",
    "distance_matrix",
    "pool_ranks",
    "batch_ranks",
    "topk_accuracy",
    "RPrecision",
    "pair_diversity",
    "Diversity",
]
