"""Held ears: training windows whose binaural audio is what heard mode feeds (issue 24).

In heard mode (:mod:`mospa.generation.heard`) the ears of a hop's new frames are rendered from the head of
the last generated frame (HELD: the future head is not known yet) and the ears of the frames
already generated from their own head. A model trained only on the ground-truth ears (rendered
from the moving head, so they carry the reaction: the ILD goes to 0 as the subject faces the
source) reads the turn off its input and, fed held ears, does not turn. ``data.ears_hold``
serves a share of the training windows with held ears instead:

For a training window starting at sequence frame ``s`` (``length`` frames at 30 fps) and a hold
frame ``k`` (window-relative, one of ``data.ears_hold_frames``), the ears are re-rendered from the
sequence's dry mono (the ``heard/`` side folder, :mod:`mospa.data.heard_sources`) with the head
pose track

- frames ``f < s + k``: the ground-truth head pose of frame ``f``;
- frames ``f >= s + k``: the head pose of frame ``s + k`` (held),

the head pose taken from the served 300-d motion vectors by :func:`mospa.generation.heard.head_pose` (the
pose heard mode computes from the generated motion), rendered by :func:`mospa.generation.heard.render_hop`
with the renderer of the set's ``heard.json`` and the track of :func:`mospa.generation.heard.hop_track`
(``done = s + k``). The rendered segment starts :func:`context_frames` before the window (the
reach of heard mode's trailing buffer: 1.5 s, 10.5 s with the tempogram; clipped at frame 0)
and ends at the window's end plus the recipe's lookahead, as a heard hop's buffer does; the
window's features are its rows of the segment's features (``extract_features`` with the data's
recipe, :func:`mospa.data.audio.recipe_options`). The SSL of such a window is held from the
same ``k`` (:func:`mospa.data.datamodule.hold_ssl`): both halves of what heard mode feeds.

With ``k = length`` nothing is held: the render reproduces the dataset's own ears (the
synthetic generator rendered them from the same mono and head at 120 fps; here the track is at
30 fps) and, with the causal recipe, the features are the cached ones to rounding; the release's
recipe has clip-wide steps (the mfcc's dB reference, the beat tracker, the tuning), so a
segment's features are close to, not equal to, the whole clip's.

The features are computed once per (sequence, window start, k) in ``prepare_data`` and cached
beside the feature cache (:func:`mospa.data.cache.held_key`): one file per training sequence,
its windows' held features stacked (windows, holds, length, dims).

A dataset without the ``heard/`` side folder (real SAM) has no dry mono: ``data.ears_hold > 0``
is refused there (:func:`require_sources`). The mean of the recorded ears would be a mono with
the recording's own spatial colouring and room, and re-rendered through the synthetic renderer
its held windows would differ from the recorded ones in timbre: a cue telling the model which
windows are held, not what a held head hears.
"""

from __future__ import annotations

import math
import multiprocessing
from pathlib import Path
from typing import Sequence

import numpy as np
from omegaconf import OmegaConf

from mospa.data.audio import extract_features, feature_dims, recipe_options
from mospa.data.cache import cache_key, cache_path, held_key, held_path, load_entry, load_held, run_jobs
from mospa.data.heard_sources import _heard_files, _manifest, has_side_folder, heard_source, heard_window_for
from mospa.data.layout import DatasetError, SequenceFiles, load_motion
from mospa.data.streaming import (CAUSAL_REACH_S, CAUSAL_REACH_TEMPOGRAM_S, MIN_SAMPLES, SAMPLE_RATE,
                                  SAMPLES_PER_FRAME, feature_lookahead)
from mospa.synth.ears import head_pose, hop_track, render_hop, renderer_fn
from mospa.utils.io import save_npy_atomic

#: The default hold frames (window-relative): the first hop (k = 0) and, at the default hop of
#: 30 frames and context of 210 (``sample.hop``/``sample.context``, :mod:`mospa.generation.world`), the
#: steady-state hop (k = 210), with three between.
DEFAULT_HOLD_FRAMES = (0, 60, 120, 180, 210)


def context_frames(parts: Sequence[str], fps: int = 30) -> int:
    """Frames rendered before a window: the reach of heard mode's trailing buffer."""
    reach = CAUSAL_REACH_TEMPOGRAM_S if "tempogram" in list(parts) else CAUSAL_REACH_S
    return int(math.ceil(reach * fps))


def renderer_of(root: str | Path) -> str:
    """The renderer that made a set's ears (``heard/heard.json``; spherical when unrecorded)."""
    return str(_manifest(Path(root)).get("renderer", "spherical"))


def renderer_of_cfg(data_cfg) -> str:
    from mospa.data.datamodule import dataset_root  # lazy: cycle, mospa.data.datamodule imports this

    return renderer_of(dataset_root(data_cfg))


def require_sources(data_cfg) -> None:
    """Refuse ``data.ears_hold > 0`` on a dataset without the heard/ side folder (one line)."""
    from mospa.data.datamodule import dataset_root  # lazy: cycle, mospa.data.datamodule imports this

    root = dataset_root(data_cfg)
    if not has_side_folder(root):
        raise DatasetError(
            f"data.ears_hold={float(data_cfg.ears_hold):g} needs the dry mono sources of a heard/ side "
            f"folder (the built-in synthetic set has them); {root} has none (real SAM has no dry "
            f"sources): set data.ears_hold=0")


def hold_frames(data_cfg) -> list[int]:
    return [int(k) for k in data_cfg.get("ears_hold_frames", DEFAULT_HOLD_FRAMES)]


# ---------------------------------------------------------------------- one window
def segment_span(start: int, length: int, parts: Sequence[str], fps: int = 30,
                 context: int | None = None) -> tuple[int, int, int]:
    """(first frame, first sample, end sample) of the segment rendered for a window: from
    :func:`context_frames` before it (clipped at 0) to its end plus the recipe's lookahead."""
    context = context_frames(parts, fps) if context is None else int(context)
    first = max(0, int(start) - context)
    lo = first * SAMPLES_PER_FRAME
    hi = max((int(start) + int(length)) * SAMPLES_PER_FRAME + feature_lookahead(list(parts)), lo + MIN_SAMPLES)
    return first, lo, hi


def held_segment(mono: np.ndarray, source_world: np.ndarray, head_pos: np.ndarray, head_rot: np.ndarray,
                 done: int, first: int, lo: int, hi: int, renderer: str = "spherical") -> np.ndarray:
    """(2, hi - lo) ears of samples lo..hi-1 with the head of every frame before ``done`` (sequence
    frames) and the head of frame ``done`` (the last frame's when ``done`` is past the motion)
    from then on: :func:`mospa.generation.heard.hop_track` and :func:`mospa.generation.heard.render_hop`, as a heard
    hop renders its buffer. ``mono`` (n,) at 30720 Hz from sequence frame 0; ``source_world``
    (frames, 3) and ``head_pos`` (frames, 3) / ``head_rot`` (frames, 3, 3) per 30-fps frame."""
    n = len(head_pos)
    if not 0 <= done <= n:
        raise DatasetError(f"held ears: hold frame {done} is outside the {n} frames of motion")
    held = min(int(done), n - 1)
    frames = -(-int(hi) // SAMPLES_PER_FRAME) + 2
    source = np.asarray(source_world, np.float64)[:frames]
    if len(source) < frames:  # past the path's end its last position, as heard mode pads it
        source = np.concatenate([source, np.repeat(source[-1:], frames - len(source), axis=0)])
    pos, rot = hop_track(head_pos, head_rot, head_pos[held], head_rot[held], first, int(done), hi)
    return render_hop(renderer_fn(renderer), np.asarray(mono, np.float32), source, pos, rot, first, lo, hi)


def held_window_features(mono: np.ndarray, source_world: np.ndarray, head_pos: np.ndarray, head_rot: np.ndarray,
                         start: int, length: int, holds: Sequence[int], *, parts: Sequence[str],
                         recipe: dict, renderer: str = "spherical", fps: int = 30,
                         context: int | None = None) -> np.ndarray:
    """(len(holds), length, D) float32 features of the window ``start .. start + length`` with the
    ears held from each window-relative frame ``k`` of ``holds`` (module docstring; ``k = length``:
    nothing held): the window's rows of the features of :func:`held_segment` over
    :func:`segment_span`. Inputs as :func:`held_segment`."""
    if fps * SAMPLES_PER_FRAME != SAMPLE_RATE:
        raise DatasetError(f"data.ears_hold renders at {SAMPLE_RATE // SAMPLES_PER_FRAME} fps; data.fps={fps}")
    parts = list(parts)
    start, length = int(start), int(length)
    if start < 0 or start + length > len(head_pos):
        raise DatasetError(f"held ears: window {start}..{start + length} is outside the {len(head_pos)} "
                           f"frames of motion")
    first, lo, hi = segment_span(start, length, parts, fps, context)
    out = np.empty((len(holds), length, feature_dims(parts)), np.float32)
    for j, k in enumerate(holds):
        if not 0 <= int(k) <= length:
            raise DatasetError(f"held ears: hold frame {k} is outside 0..{length}")
        seg = held_segment(mono, source_world, head_pos, head_rot, start + int(k), first, lo, hi, renderer)
        feats = extract_features(seg[0], seg[1], SAMPLE_RATE, parts=parts, fps=fps, **recipe)
        a = start - first
        if len(feats) < a + length:  # pragma: no cover - the recipe's frame count is fixed
            raise RuntimeError(f"features of a {(hi - lo) // SAMPLES_PER_FRAME}-frame segment gave {len(feats)} frames")
        out[j] = feats[a:a + length]
    return out


def sequence_inputs(data_cfg, body_cfg, seq: SequenceFiles, motion: np.ndarray):
    """(mono, source_world, head_pos, head_rot) of one sequence for :func:`held_window_features`:
    the heard/ mono and world path in the served coordinates (:func:`heard_window_for` over the
    whole sequence) and the head pose of the served motion vectors (``motion`` (T, 300))."""
    from mospa.data.datamodule import _default_skeleton, build_skeleton, dataset_root  # lazy: cycle, mospa.data.datamodule imports this

    root = dataset_root(data_cfg)
    src = heard_source(root, seq.id, src_fps=data_cfg.src_fps, fallback=False)
    ratio = int(round(src.fps / float(data_cfg.fps)))
    frames = len(src.source_world[::ratio])
    win = heard_window_for(data_cfg, body_cfg, seq.id, 0, length=frames, source=src)
    if body_cfg is not None and body_cfg.smplx_model:
        skeleton = build_skeleton(body_cfg, load_motion(seq.motion)["betas"])
    else:
        skeleton = _default_skeleton()
    head_pos, head_rot = head_pose(np.asarray(motion, np.float64), skeleton)
    return win.mono, win.source_world, head_pos, head_rot


# ---------------------------------------------------------------------- the cache
def _config_extra(data_cfg, body_cfg) -> str:
    body = "default"
    if body_cfg is not None and body_cfg.smplx_model:
        body = f"{body_cfg.smplx_model}|betas={bool(body_cfg.per_sequence_betas)}"
    return f"canonicalize={bool(data_cfg.canonicalize)}|src_fps={data_cfg.src_fps}|body={body}"


def held_entry(seq: SequenceFiles, data_cfg, body_cfg, cache_dir: str | Path) -> Path:
    """The cache path of a sequence's held-ear entry under the config's settings."""
    from mospa.data.datamodule import dataset_root  # lazy: cycle, mospa.data.datamodule imports this

    root = dataset_root(data_cfg)
    parts = list(data_cfg.feature_parts)
    mono, source = _heard_files(root, seq.id)
    key = held_key(seq, parts, int(data_cfg.fps), renderer=renderer_of(root), holds=hold_frames(data_cfg),
                   window=int(data_cfg.window), stride=int(data_cfg.stride),
                   context=context_frames(parts, data_cfg.fps),
                   extra=_config_extra(data_cfg, body_cfg), mono=mono if mono.is_file() else None,
                   source=source if source.is_file() else None, recipe=recipe_options(data_cfg))
    return held_path(cache_dir, seq, key)


def compute_sequence(job: tuple) -> str:
    """One cache job: every training window of one sequence, every hold frame; writes the entry
    (windows * holds * window rows, D) atomically. ``job``: (data cfg, body cfg as plain
    containers, the sequence, its feature rows, the entry's path)."""
    from mospa.data.datamodule import sequence_vectors, train_windows  # lazy: cycle, mospa.data.datamodule imports this

    data_c, body_c, seq, n_features, out = job
    data_cfg = OmegaConf.create(data_c)
    body_cfg = OmegaConf.create(body_c) if body_c is not None else None
    vec, _ = sequence_vectors(seq, data_cfg, body_cfg)
    n = min(len(vec), int(n_features))
    w = int(data_cfg.window)
    starts = [st for _, st in train_windows([n], w, int(data_cfg.stride))]
    if not starts:
        return out
    mono, source, head_pos, head_rot = sequence_inputs(data_cfg, body_cfg, seq, vec[:n])
    parts = list(data_cfg.feature_parts)
    blocks = [held_window_features(mono, source, head_pos, head_rot, st, w, hold_frames(data_cfg), parts=parts,
                                   recipe=recipe_options(data_cfg), renderer=renderer_of_cfg(data_cfg),
                                   fps=int(data_cfg.fps)) for st in starts]
    arr = np.concatenate([b.reshape(-1, b.shape[-1]) for b in blocks])
    save_npy_atomic(out, np.ascontiguousarray(arr, dtype=np.float32))
    return out


def build_held_cache(sequences: Sequence[SequenceFiles], data_cfg, body_cfg, cache_dir: str | Path,
                     workers: int = 1, progress: bool = True) -> dict[str, Path]:
    """Make sure every training sequence has a valid held-ear entry (after the feature cache,
    whose rows bound the windows); returns id -> path. Jobs as :func:`build_feature_cache`."""
    require_sources(data_cfg)
    parts = list(data_cfg.feature_parts)
    dims = feature_dims(parts)
    holds = hold_frames(data_cfg)
    w = int(data_cfg.window)
    for k in holds:
        if not 0 <= k < w:
            raise DatasetError(f"data.ears_hold_frames: {k} is outside [0, {w}) (frames of the window)")
    options = recipe_options(data_cfg)
    data_c = OmegaConf.to_container(data_cfg, resolve=True)
    body_c = OmegaConf.to_container(body_cfg, resolve=True) if body_cfg is not None else None
    paths: dict[str, Path] = {}
    jobs = []
    for seq in sequences:
        feats = load_entry(cache_path(cache_dir, seq, cache_key(seq, parts, data_cfg.fps, **options)), dims)
        if feats is None:
            raise DatasetError(f"{seq.id}: no feature cache entry; build the feature cache first")
        path = held_entry(seq, data_cfg, body_cfg, cache_dir)
        paths[seq.id] = path
        if len(feats) < w:
            continue
        if load_held(path, dims, len(holds), w) is None:
            jobs.append((data_c, body_c, seq, len(feats), str(path)))
    if not jobs:
        return paths
    Path(cache_dir, "held_ears").mkdir(parents=True, exist_ok=True)
    # spawn, not fork: the first job (run here, as build_feature_cache's) ran torch (the head's
    # FK), whose OpenMP pool a forked worker inherits locked: the workers then wait forever
    # (seen: 2 workers at 0% CPU).
    run_jobs(compute_sequence, jobs, workers, progress, "held-ear features",
             mp_context=multiprocessing.get_context("spawn"))
    return paths


__all__ = ["DEFAULT_HOLD_FRAMES", "build_held_cache", "compute_sequence", "context_frames", "held_entry",
           "held_segment", "held_window_features", "hold_frames", "renderer_of", "require_sources",
           "segment_span", "sequence_inputs"]
