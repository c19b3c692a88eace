"""Does a trained model react to where the sound is? Generate the test clips and score them.

`reaction_eval(module, dm, steps=...)` samples every test clip of ``dm`` (the first window of
each sequence, the paper's protocol: conditioned on the ground-truth local SSL track), once
with the original conditions and once mirrored (ears swapped, SSL x -> -x) from the same
start noise, scores the motion by FK of its rotations (the release's scoring) and returns
`mospa.evaluation.metrics.reaction.reaction_summary` of it, with the ground truth's own numbers beside
(``gt_*``). The demo prints it; `benchmarks/learning.py` runs it at several step counts.
"""

from __future__ import annotations

import time
from typing import Any

import torch
from torch import Tensor


def fk_joints(vectors: Tensor, skeleton=None) -> Tensor:
    """(N, T, 300) -> (N, T, 25, 3): FK of the 6D rotations from the root channel (0:3), the
    release's scoring (`mospa.evaluation.metrics.scoring.scored_motion`)."""
    from mospa.body.skeleton import Skeleton
    from mospa.data.motion import positions_from_vector
    from mospa.evaluation.metrics.scoring import scored_motion

    return positions_from_vector(scored_motion(vectors.double(), skeleton or Skeleton.default(), "fk"))


def stack_test(dm, limit: int | None = None) -> dict[str, Any]:
    """The test split as one batch, motion in metres."""
    ds = dm.datasets["test"]
    n = len(ds) if limit is None else min(int(limit), len(ds))
    items = [ds[i] for i in range(n)]
    out = {k: torch.stack([it[k] for it in items]) for k in ("audio", "ssl", "genre", "motion")}
    if dm.stats is not None:
        out["motion"] = dm.stats.denormalize(out["motion"]).float()
    out["id"] = [it["id"] for it in items]
    return out


@torch.no_grad()
def generate_batched(module, cond: dict[str, Tensor], *, steps: int | None, seed: int,
                     batch_size: int = 16, guidance: float | None = None) -> Tensor:
    """(N, T, 300) samples in metres; one seeded generator over the batches, in order."""
    g = torch.Generator().manual_seed(int(seed))
    n = cond["audio"].shape[0]
    outs = []
    for a in range(0, n, batch_size):
        part = {k: cond[k][a:a + batch_size] for k in ("audio", "ssl", "genre")}
        outs.append(module.generate(part, generator=g, steps=steps, guidance=guidance).float().cpu())
    return torch.cat(outs)


def active_frames(audio: Tensor, parts) -> Tensor | None:
    """(N, T) bool: either ear's ``active`` channel (RMS > 0.01); None without that part."""
    from mospa.data.audio import part_slices

    sl = part_slices(list(parts)).get("active")
    if sl is None:
        return None
    return torch.stack([audio[..., s].squeeze(-1) > 0.5 for s in sl]).any(dim=0)


def reaction_eval(module, dm, *, steps: int | None = None, seed: int = 0, batch_size: int = 16,
                  limit: int | None = None, swap: bool = True, test: dict | None = None, ssl: str = "gt",
                  hops=None) -> dict[str, Any]:
    """Sample the test clips (and their mirrors) and score the reaction; see the module doc.

    ``ssl``: ``gt`` feeds each clip's ground-truth local track (the paper's protocol); ``world``
    places the ground truth's source in the world and closes the loop (`mospa.generation.world`, with
    ``hops``; the mirror gets the mirrored world source). Heard mode (the clip's mono source
    through the generated head) is :func:`mospa.evaluation.protocol.heard_reaction_eval`."""
    from mospa.evaluation.metrics.reaction import reaction_summary
    from mospa.evaluation.metrics.spatial import mirror_audio_features, mirror_ssl

    if ssl == "heard":  # (evaluation builds the heard inputs and imports this module: no call back up)
        raise ValueError("ssl='heard' is scored by mospa.evaluation.protocol.heard_reaction_eval (same arguments, same keys)")
    parts = list(module.cfg.data.feature_parts)
    test = test if test is not None else stack_test(dm, limit)
    t0 = time.perf_counter()
    if ssl not in ("gt", "world"):
        raise ValueError(f"ssl must be 'gt' or 'world' (heard: mospa.evaluation.protocol.heard_reaction_eval), got {ssl!r}")

    def gen(cond: dict) -> Tensor:
        if ssl == "gt":
            return generate_batched(module, cond, steps=steps, seed=seed, batch_size=batch_size)
        from mospa.generation.world import generate_world_batched, world_sources

        src, _ = world_sources(cond["ssl"], cond["motion"])
        return generate_world_batched(module, cond, src, hops=hops, steps=steps, batch_size=batch_size,
                                      generator=torch.Generator().manual_seed(int(seed)))

    motion = gen(test)
    mirrored = None
    if swap:
        from mospa.data.motion import mirror_vector

        mc = {**test, "audio": mirror_audio_features(test["audio"], parts), "ssl": mirror_ssl(test["ssl"]),
              "motion": torch.as_tensor(mirror_vector(test["motion"].numpy())).float()}
        mirrored = fk_joints(gen(mc))
    seconds = time.perf_counter() - t0
    joints = fk_joints(motion)
    gt = fk_joints(test["motion"])
    out = reaction_summary(joints, gt, test["ssl"], mirrored_joints=mirrored, genre=test["genre"],
                           active=active_frames(test["audio"], parts))
    root = joints[:, :, 0]
    out["max_root_speed_mps"] = float((root[:, 1:] - root[:, :-1]).norm(dim=-1).max() * 30.0)
    out["gt_max_root_speed_mps"] = float((gt[:, 1:, 0] - gt[:, :-1, 0]).norm(dim=-1).max() * 30.0)
    out["steps"] = int(steps or module.cfg.diffusion.sample_steps)
    out["sampling_seconds"] = round(seconds, 2)
    out["motion"] = motion
    return out


def reaction_lines_from_eval(result: dict[str, Any]) -> list[str]:
    """The reaction numbers of a `mospa.evaluation.protocol.evaluate` result: the model row's mean over
    repeats beside the Real motion row (the ground truth's own rate)."""
    rows = {r["method"]: r["metrics"] for r in result.get("rows", [])}
    model, real = rows.get("model", {}), rows.get("Real motion", {})

    def val(row, key):
        v = row.get(key, {}).get("mean")
        return "-" if v is None or v != v else f"{v:.2f}"

    lines = [
        f"turn toward the source: {val(model, 'turn_toward')} of the turning clips (ground truth {val(real, 'turn_toward')})",
        f"turns the way the ground truth turns: {val(model, 'turn_agreement')} of the turning clips "
        f"(where the data turns away, turning toward is wrong)",
        f"yaw ratio (model |turn| / ground truth |turn|): {val(model, 'yaw_ratio')} (ground truth 1.00)",
    ]
    if "swap_mirror" in model:
        lines.append(f"left/right swap mirrors the turn: {val(model, 'swap_mirror')}")
    return lines


__all__ = ["fk_joints", "reaction_lines_from_eval", "stack_test", "generate_batched", "active_frames", "reaction_eval"]
