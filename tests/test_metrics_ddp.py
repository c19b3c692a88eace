"""Metrics under DDP: 2 CPU processes (gloo) give what one process gives on the whole set."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from mospa.body.joints import FOOT_JOINTS, NUM_JOINTS
from mospa.evaluation.metrics import (
    APD,
    MPJPE,
    PFC,
    ApproachAgreement,
    Diversity,
    FacingError,
    FootSkating,
    FrechetDistance,
    PenetrationFloating,
    RPrecision,
    SwapConsistency,
    mirror_joints,
)

N = 45  # uneven halves: 25 + 20; a padded sampler gives 23 + 23
WORLD = 2
TIMEOUT_S = 90


def make_data() -> dict[str, torch.Tensor]:
    g = np.random.default_rng(123)
    audio = g.normal(size=(N, 6))
    joints = np.cumsum(0.03 * g.normal(size=(N, 16, NUM_JOINTS, 3)), axis=1)
    joints[..., 1] += 0.04  # heights around the contact threshold: some skating
    joints[:, :, list(FOOT_JOINTS), 1] = np.abs(joints[:, :, list(FOOT_JOINTS), 1])
    data = {
        "audio": audio,
        "motion": audio + 0.7 * g.normal(size=(N, 6)),
        "emb": g.normal(size=(N, 5)),
        "real": g.normal(size=(N, 4)),
        "fake": g.normal(size=(N, 4)) * 1.3 + 0.2,
        "pred": joints,
        "gt": joints + 0.05 * g.normal(size=joints.shape),
        "source": g.normal(size=(N, 3)) * 3,
    }
    out = {k: torch.from_numpy(v) for k, v in data.items()}
    out["mirrored"] = mirror_joints(out["pred"]) + 0.01 * torch.from_numpy(
        g.normal(size=joints.shape))
    return out


# name -> (factory, feed(metric, data, rows, index or None)); `index` only for cat states
def _feed_rprec(m, d, rows, index):
    m.update(d["audio"][rows], d["motion"][rows], index=index)


SPECS = {
    "fid": (lambda: FrechetDistance(4),
            lambda m, d, r, i: (m.update(d["real"][r], True), m.update(d["fake"][r], False))),
    "rprec_mospa": (lambda: RPrecision(pool_size=8, repeats=4, seed=3), _feed_rprec),
    "rprec_guo": (lambda: RPrecision(protocol="guo", pool_size=8, repeats=4, seed=3),
                  _feed_rprec),
    "diversity": (lambda: Diversity(pairs=16, repeats=4, seed=3),
                  lambda m, d, r, i: m.update(d["emb"][r], index=i)),
    "apd": (APD, lambda m, d, r, i: m.update(d["pred"][r], index=i)),
    **{
        f"mpjpe_{mode}": ((lambda mode=mode: MPJPE(mode=mode)),
                          lambda m, d, r, i: m.update(d["pred"][r], d["gt"][r]))
        for mode in ("global", "root_relative", "procrustes", "mean")
    },
    "skating": (FootSkating, lambda m, d, r, i: m.update(d["pred"][r])),
    "pfc": (PFC, lambda m, d, r, i: m.update(d["pred"][r])),
    "ground": (PenetrationFloating, lambda m, d, r, i: m.update(d["pred"][r])),
    "facing": (FacingError, lambda m, d, r, i: m.update(d["pred"][r], d["source"][r])),
    "approach": (lambda: ApproachAgreement(dead_zone=0.05),
                 lambda m, d, r, i: m.update(d["pred"][r], d["gt"][r], d["source"][r])),
    "swap": (SwapConsistency, lambda m, d, r, i: m.update(d["pred"][r], d["mirrored"][r])),
}
CAT_STATE = {"rprec_mospa", "rprec_guo", "diversity", "apd"}


def rank_rows(split: str, rank: int) -> list[torch.Tensor]:
    """The rows one process sees, as a list of update batches."""
    if split == "halves":  # contiguous, uneven, rank 0 in two updates
        return [torch.arange(0, 12), torch.arange(12, 25)] if rank == 0 else [torch.arange(25, N)]
    # DistributedSampler(shuffle=False): interleaved, padded to a multiple of the world size
    padded = torch.cat((torch.arange(N), torch.arange(N)[: (-N) % WORLD]))
    return [padded[rank::WORLD]]


def compute_all(data, split: str | None, rank: int = 0) -> dict:
    results = {}
    for name, (factory, feed) in SPECS.items():
        if split == "sampler" and name not in CAT_STATE:
            # sum states cannot drop padded duplicates: interleave without padding
            batches = [torch.arange(N)[rank::WORLD]]
        else:
            batches = [torch.arange(N)] if split is None else rank_rows(split, rank)
        m = factory()
        for rows in batches:
            feed(m, data, rows, rows if split == "sampler" else None)
        results[name] = {k: v.cpu() for k, v in m.compute().items()}
    return results


def _worker(rank: int, init_file: str, out: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank,
                            world_size=WORLD)
    try:
        data = make_data()
        res = {split: compute_all(data, split, rank) for split in ("halves", "sampler")}
        torch.save(res, Path(out) / f"rank{rank}.pt")
    finally:
        dist.destroy_process_group()


@pytest.mark.slow
def test_metrics_two_process_ddp_equal_single_process(tmp_path):
    ctx = mp.spawn(_worker, args=(str(tmp_path / "init"), str(tmp_path)), nprocs=WORLD,
                   join=False)
    deadline = time.monotonic() + TIMEOUT_S
    try:
        while not ctx.join(timeout=2):
            if time.monotonic() > deadline:
                pytest.fail(f"DDP workers did not finish in {TIMEOUT_S} s")
    finally:
        for p in ctx.processes:
            if p.is_alive():
                p.terminate()

    whole = compute_all(make_data(), None)
    for rank in range(WORLD):
        got = torch.load(tmp_path / f"rank{rank}.pt")
        for split, results in got.items():
            assert set(results) == set(whole)
            for name, values in results.items():
                assert set(values) == set(whole[name]), (split, name)
                for key, value in values.items():
                    torch.testing.assert_close(
                        value, whole[name][key], rtol=1e-9, atol=1e-9,
                        msg=lambda m, s=split, n=name, k=key: f"{s} {n} {k}: {m}",
                    )
