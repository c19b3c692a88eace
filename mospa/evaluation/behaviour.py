"""Does a trained model react to where the sound is? Generate the test clips and score them.

The one reaction evaluation, for every mode of ``eval.ssl`` (:data:`SSL_HANDS` says what each
hands the model). :func:`reaction_eval` samples every test clip of a data module (the first
window of each sequence), once with the original conditions and, with ``swap``, once mirrored
from the same start noise, scores the motion by FK of its rotations (the release's scoring)
and returns :func:`mospa.evaluation.metrics.reaction.reaction_summary` of it, with the ground
truth's own numbers beside (``gt_*``):

- ``gt``: the clip's ground-truth ears and local SSL track (the paper's protocol; both carry
  the ground-truth turn); the mirror swaps the ears and negates the SSL's x;
- ``world``: the ground truth's source placed in the world, the SSL loop closed on the
  generated body (:mod:`mospa.generation.world`); the mirror gets the mirrored source;
- ``heard``: the clip's MONO source placed on its world path, heard through the generated head
  (:mod:`mospa.generation.heard`): nothing of the ground truth reaches the model
  (:func:`heard_inputs` builds what it is given, :func:`heard_generate_batched` generates);
  the mirror negates the path's x, the mono unchanged.

``mospa eval`` (:mod:`mospa.evaluation.protocol`) builds its heard-mode inputs here too; the
demo and ``benchmarks/learning.py`` print these numbers.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from mospa.body.skeleton import Skeleton
from mospa.data.audio import part_slices
from mospa.data.datamodule import dataset_root
from mospa.data.heard_sources import has_side_folder, heard_window_for
from mospa.data.motion import mirror_vector, positions_from_vector
from mospa.evaluation.metrics.reaction import reaction_summary
from mospa.evaluation.metrics.scoring import scored_motion
from mospa.evaluation.metrics.spatial import mirror_audio_features, mirror_ssl
from mospa.generation.heard import generate_heard
from mospa.generation.world import Hops, generate_world_batched, world_sources
from mospa.models.conditions import BATCH_KEYS, CONDITIONS
from mospa.utils.errors import EvaluationError

#: What each eval.ssl mode hands the model, and which of its inputs carry the ground truth's answer.
SSL_HANDS = {
    "gt": "the ground truth's ears and local SSL track (both carry the ground-truth reaction)",
    "world": "the ground truth's ears (they carry the turn) and the SSL closed-loop from the generated body",
    "heard": "the clip's mono source rendered through the generated head and the SSL closed-loop (nothing of the "
             "ground truth's motion)",
}
HEARD_SIDE_FOLDER = "mono and world path from the dataset's heard/ side folder (exact)"
HEARD_APPROXIMATION = ("mono = mean of the recorded ears (approximation: SAM has no dry sources, and the mean still "
                       "carries the recorded head's interaural cues); world path = the npz sound_source taken to the "
                       "world by the ground truth's root pose")


def fk_joints(vectors: Tensor, skeleton=None) -> Tensor:
    """(N, T, 300) -> (N, T, 25, 3): FK of the 6D rotations from the root channel (0:3), the
    release's scoring (`mospa.evaluation.metrics.scoring.scored_motion`)."""
    return positions_from_vector(scored_motion(vectors.double(), skeleton or Skeleton.default(), "fk"))


def stack_split(ds, limit: int | None = None) -> dict[str, Any]:
    """The first ``limit`` items (all by default) of a split as one batch (motion as served)."""
    n = len(ds) if limit is None else min(int(limit), len(ds))
    items = [ds[i] for i in range(n)]
    out = {k: torch.stack([it[k] for it in items]) for k in BATCH_KEYS}
    out["id"] = [it["id"] for it in items]
    return out


def stack_test(dm, limit: int | None = None) -> dict[str, Any]:
    """The test split as one batch, motion in metres."""
    out = stack_split(dm.datasets["test"], limit)
    if dm.stats is not None:
        out["motion"] = dm.stats.denormalize(out["motion"]).float()
    return out


@torch.no_grad()
def generate_batched(module, cond: dict[str, Tensor], *, steps: int | None, seed: int,
                     batch_size: int = 16, guidance: float | None = None) -> Tensor:
    """(N, T, 300) samples in metres; one seeded generator over the batches, in order."""
    g = torch.Generator().manual_seed(int(seed))
    n = cond["audio"].shape[0]
    outs = []
    for a in range(0, n, batch_size):
        part = {k: cond[k][a:a + batch_size] for k in CONDITIONS}
        outs.append(module.generate(part, generator=g, steps=steps, guidance=guidance).float().cpu())
    return torch.cat(outs)


def active_frames(audio: Tensor, parts) -> Tensor | None:
    """(N, T) bool: either ear's ``active`` channel (RMS > 0.01); None without that part."""
    sl = part_slices(list(parts)).get("active")
    if sl is None:
        return None
    return torch.stack([audio[..., s].squeeze(-1) > 0.5 for s in sl]).any(dim=0)


# ---------------------------------------------------------------------- heard mode's inputs
def window_starts(ds, n: int) -> list[int]:
    """The start frame of each of the first ``n`` windows of a split (WindowDataset.windows, or
    the items' ``start``)."""
    if hasattr(ds, "windows"):
        return [int(ds.windows[i][1]) for i in range(n)]
    starts = []
    for i in range(n):
        it = ds[i]
        if "start" not in it:
            raise EvaluationError("eval.ssl=heard needs each test window's start frame; this data module's test "
                                  "split gives none")
        starts.append(int(it["start"]))
    return starts


def heard_renderer(root) -> str:
    """The renderer that made a dataset's ears (its heard/heard.json; ``spherical`` without one)."""
    path = Path(root) / "heard" / "heard.json"
    if path.is_file():
        try:
            meta = json.loads(path.read_text())
        except ValueError:
            meta = {}
        if isinstance(meta, dict) and meta.get("renderer"):
            return str(meta["renderer"])
    return "spherical"


def heard_inputs(data_cfg, body_cfg, ids: list[str], starts: list[int], length: int,
                 static_tolerance: float = 0.05) -> dict[str, Any]:
    """What heard mode hands the model for the test windows ``(ids[i], starts[i])`` of
    ``length`` frames: ``mono`` (N, length * 1024) float32 at 30720 Hz, ``source_world`` (N,
    length, 3) in the served windows' coordinates (:func:`mospa.data.heard_sources.heard_window_for`),
    ``moving`` (N,) bool (a path straying more than ``static_tolerance`` m from its first frame),
    ``approximate`` (the SAM fallback), ``source`` (the label of where they came from) and
    ``renderer`` (the one that made the dataset's ears)."""
    root = dataset_root(data_cfg)
    monos, paths, approx = [], [], []
    for seq_id, start in zip(ids, starts):
        w = heard_window_for(data_cfg, body_cfg, seq_id, int(start), int(length))
        monos.append(w.mono)
        paths.append(w.source_world)
        approx.append(bool(w.approximate))
    mono = torch.from_numpy(np.stack(monos)).float()
    path = torch.from_numpy(np.stack(paths)).double()
    moving = (path - path[:, :1]).norm(dim=-1).amax(dim=1) > float(static_tolerance)
    approximate = any(approx)
    side = has_side_folder(root)
    return {"mono": mono, "source_world": path, "moving": moving, "approximate": approximate,
            "source": HEARD_APPROXIMATION if approximate else HEARD_SIDE_FOLDER,
            "renderer": heard_renderer(root) if side else "spherical"}


def heard_generate_batched(module, inputs: dict, *, hops=None, steps: int | None = None,
                           guidance: float | None = None, sampler: str | None = None,
                           generator: torch.Generator | None = None, renderer: str = "spherical",
                           batch_size: int = 16) -> Tensor:
    """(N, T, 300) heard-mode samples in metres from ``inputs`` = ``{"mono", "source_world",
    "genre"}`` and nothing else (the ground truth's audio features, SSL and motion are not
    arguments), in batches, one generator over them in order (as world mode)."""
    n = inputs["mono"].shape[0]
    frames = int(inputs["source_world"].shape[1])
    outs = []
    for a in range(0, n, batch_size):
        res = generate_heard(module, inputs["mono"][a:a + batch_size].numpy(),
                             inputs["source_world"][a:a + batch_size].double().numpy(),
                             inputs["genre"][a:a + batch_size], frames, hops=hops, steps=steps, guidance=guidance,
                             sampler=sampler, generator=generator, renderer=renderer)
        outs.append(torch.from_numpy(res.motion).float())
    return torch.cat(outs)


# ---------------------------------------------------------------------- the reaction numbers
def reaction_eval(module, dm, *, steps: int | None = None, seed: int = 0, batch_size: int = 16,
                  limit: int | None = None, swap: bool = True, test: dict | None = None, ssl: str = "gt",
                  hops=None, static_tolerance: float = 0.05) -> dict[str, Any]:
    """Sample the test clips (and their mirrors) in mode ``ssl`` and score the reaction; see the
    module doc. ``hops`` (world and heard mode) default to the checkpoint's ``sample.*``;
    ``static_tolerance`` (heard) is how far a path may stray and still count as static. The
    result also has ``ssl``, ``hands``, and in heard mode ``heard_source`` (the side folder or
    the SAM approximation, :data:`HEARD_APPROXIMATION`) and ``heard_moving``."""
    if ssl not in SSL_HANDS:
        raise ValueError(f"ssl must be one of {', '.join(SSL_HANDS)}, got {ssl!r}")
    parts = list(module.cfg.data.feature_parts)
    test = test if test is not None else stack_test(dm, limit)
    extra: dict[str, Any] = {}
    if ssl == "heard":
        hops = hops or Hops.from_cfg(module.cfg)
        heard = heard_inputs(getattr(dm, "data_cfg", None) or module.cfg.data, module.cfg.body, test["id"],
                             window_starts(dm.datasets["test"], len(test["id"])), test["motion"].shape[1],
                             static_tolerance)
        extra = {"heard_source": heard["source"], "heard_moving": int(heard["moving"].sum())}
    t0 = time.perf_counter()

    def gen(cond: dict) -> Tensor:
        if ssl == "gt":
            return generate_batched(module, cond, steps=steps, seed=seed, batch_size=batch_size)
        g = torch.Generator().manual_seed(int(seed))
        if ssl == "world":
            src, _ = world_sources(cond["ssl"], cond["motion"])
            return generate_world_batched(module, cond, src, hops=hops, steps=steps, batch_size=batch_size,
                                          generator=g)
        with torch.no_grad():
            return heard_generate_batched(module, cond, hops=hops, steps=steps, renderer=heard["renderer"],
                                          generator=g, batch_size=batch_size)

    if ssl == "heard":
        cond = {"mono": heard["mono"], "source_world": heard["source_world"], "genre": test["genre"]}
        mirror = {**cond, "source_world": mirror_ssl(cond["source_world"])}
    else:
        cond = test
        mirror = {**test, "audio": mirror_audio_features(test["audio"], parts), "ssl": mirror_ssl(test["ssl"]),
                  "motion": torch.as_tensor(mirror_vector(test["motion"].numpy())).float()}
    motion = gen(cond)
    mirrored = fk_joints(gen(mirror)) if swap else None
    seconds = time.perf_counter() - t0
    joints, gt = fk_joints(motion), fk_joints(test["motion"])
    out = reaction_summary(joints, gt, test["ssl"], mirrored_joints=mirrored, genre=test["genre"],
                           active=active_frames(test["audio"], parts))
    root = joints[:, :, 0]
    out["max_root_speed_mps"] = float((root[:, 1:] - root[:, :-1]).norm(dim=-1).max() * 30.0)
    out["gt_max_root_speed_mps"] = float((gt[:, 1:, 0] - gt[:, :-1, 0]).norm(dim=-1).max() * 30.0)
    out["steps"] = int(steps or module.cfg.diffusion.sample_steps)
    out["sampling_seconds"] = round(seconds, 2)
    out["ssl"], out["hands"] = ssl, SSL_HANDS[ssl]
    out.update(extra)
    out["motion"] = motion
    return out


def heard_reaction_eval(module, dm, **kwargs) -> dict[str, Any]:
    """:func:`reaction_eval` in heard mode (``ssl="heard"``), the same arguments otherwise."""
    return reaction_eval(module, dm, ssl="heard", **kwargs)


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


def headline_from_eval(result: dict[str, Any]) -> str:
    """One line of an `evaluate` result: the mode it was scored in, then the model row's
    turn-toward, swap mirror and turning share (the Real motion row's beside them), FID against
    the Random training motion row's, and the body columns (joint speed and acceleration about
    the root, model / Real motion). Means over repeats; '-' where a number is missing."""
    rows = {r["method"]: r["metrics"] for r in result.get("rows", [])}
    model, real, rnd = rows.get("model", {}), rows.get("Real motion", {}), rows.get("Random training motion", {})

    def mean(row, key):
        v = row.get(key, {}).get("mean")
        return None if v is None or v != v else float(v)

    def f(v, unit=""):
        return "-" if v is None else f"{v:.2f}{unit}"

    def ratio(key):
        m, r = mean(model, key), mean(real, key)
        return None if m is None or not r else m / r

    mode = str(result.get("ssl_mode", "gt"))
    return (f"{mode} mode: turn toward {f(mean(model, 'turn_toward'))} (ground truth {f(mean(real, 'turn_toward'))}), "
            f"swap mirror {f(mean(model, 'swap_mirror'))}, turning share {f(mean(model, 'turning_share'))} "
            f"(ground truth {f(mean(real, 'turning_share'))}), FID {f(mean(model, 'FID'))} "
            f"(Random training motion {f(mean(rnd, 'FID'))}), joint speed {f(ratio('joint_speed'), 'x')} and "
            f"acceleration {f(ratio('joint_accel'), 'x')} the data's (about the root)")


__all__ = ["SSL_HANDS", "active_frames", "fk_joints", "generate_batched", "headline_from_eval",
           "heard_generate_batched", "heard_inputs", "heard_reaction_eval", "reaction_eval",
           "reaction_lines_from_eval", "stack_split", "stack_test",
           "window_starts"]
