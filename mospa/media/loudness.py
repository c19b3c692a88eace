"""The clip's sound as a video sees it: the two ears read from wav files, and the per-frame
loudness that sizes the source marker.

:func:`read_ears` reads one mono wav per ear into a (2, N) array; :func:`loudness_from_audio`
turns a two-ear clip into one value in [0, 1] per video frame (the top 40 dB of the RMS).
Writing the sound into a video is :mod:`mospa.media.encoding`'s job.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import soundfile as sf

from mospa.media import FPS, MediaError

LOUDNESS_RANGE_DB = 40.0


def loudness_from_audio(audio: np.ndarray, sample_rate: int, frames: int, fps: int = FPS,
                        range_db: float = LOUDNESS_RANGE_DB) -> np.ndarray:
    """Per-frame loudness (frames,) in [0, 1] of a two-ear clip (2, N) (or mono (N,)).

    Frame k gets the RMS of both ears over the samples shown during it,
    [k * sr / fps, (k + 1) * sr / fps). In dB relative to the clip's loudest frame, the top
    ``range_db`` (40 dB) maps linearly to [0, 1]; quieter frames, silence and frames past the
    end of the audio are 0. A silent clip gives all zeros.
    """
    x = np.asarray(audio, dtype=np.float64)
    if x.ndim == 1:
        x = x[None]
    if x.ndim != 2 or x.shape[0] not in (1, 2) or not sample_rate or sample_rate <= 0:
        raise MediaError(f"audio: expected (2, N) samples and a positive sample rate, got shape "
                         f"{tuple(np.shape(audio))} at {sample_rate!r} Hz")
    frames = int(frames)
    power = (x * x).mean(axis=0)
    csum = np.concatenate([[0.0], np.cumsum(power)])
    n = power.shape[0]
    edges = np.round(np.arange(frames + 1) * (sample_rate / fps)).astype(np.int64)
    start, end = np.minimum(edges[:-1], n), np.minimum(edges[1:], n)
    count = end - start
    ms = np.where(count > 0, (csum[end] - csum[start]) / np.maximum(count, 1), 0.0)
    rms = np.sqrt(np.maximum(ms, 0.0))
    if frames == 0 or rms.max() <= 0:
        return np.zeros(frames)
    with np.errstate(divide="ignore"):
        db = 20 * np.log10(rms / rms.max())
    return np.clip(1.0 + db / range_db, 0.0, 1.0)


def read_ears(left: str | os.PathLike, right: str | os.PathLike) -> tuple[np.ndarray, int]:
    """Two mono wav files (one per ear) -> (float32 (2, N), sample rate); lengths trimmed to the shorter."""
    ears, rates = [], []
    for p in (left, right):
        p = Path(p)
        if not p.is_file():
            raise MediaError(f"{p}: audio file not found")
        try:
            y, sr = sf.read(str(p), dtype="float32", always_2d=True)
        except Exception as e:  # soundfile raises its own error types
            raise MediaError(f"{p}: cannot read audio ({e})") from None
        if y.shape[0] == 0:
            raise MediaError(f"{p}: audio file is empty")
        ears.append(y.mean(axis=1))
        rates.append(int(sr))
    if rates[0] != rates[1]:
        raise MediaError(f"{left} / {right}: ears have different sample rates ({rates[0]} and {rates[1]} Hz)")
    n = min(len(ears[0]), len(ears[1]))
    return np.stack([ears[0][:n], ears[1][:n]]), rates[0]


__all__ = ["LOUDNESS_RANGE_DB", "loudness_from_audio", "read_ears"]
