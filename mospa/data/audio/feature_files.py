"""Features of audio files: :func:`features_from_files` (the feature cache's extractor) and
:func:`features_command` (``mospa features``: one recording's features written atomically)."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from mospa.data.audio.fastpath import extract_features
from mospa.data.audio.recipe import SAMPLE_RATE
from mospa.data.audio.wavfiles import load_ears, load_stereo


def features_from_files(
    left: str | os.PathLike,
    right: str | os.PathLike,
    parts: str | Iterable[str] | None = None,
    **recipe,
) -> np.ndarray:
    """:func:`load_ears` then :func:`extract_features` (``parts`` and the recipe's keywords:
    ``fps``, ``window``, ``beat_pool``, ``causal``, with its defaults)."""
    ears = load_ears(left, right)
    return extract_features(ears[0], ears[1], SAMPLE_RATE, parts=parts, **recipe)


def features_command(
    left: str | os.PathLike | None,
    right: str | os.PathLike | None,
    stereo: str | os.PathLike | None,
    out: str | os.PathLike,
    parts: str | Iterable[str] | None = None,
    **recipe,
) -> np.ndarray:
    """What ``mospa features`` does: features of one recording written to ``out`` (.npy).

    Give either ``left`` and ``right`` (one mono file per ear) or ``stereo``; ``parts`` and the
    recipe's keywords as for :func:`features_from_files`. The (frames, dims) float32 array is written
    atomically (a temporary file in the same folder, then ``os.replace``) to exactly ``out``,
    and returned.
    """
    if stereo is not None:
        if left is not None or right is not None:
            raise ValueError("give either stereo or left and right, not both")
        ears = load_stereo(stereo)
    elif left is not None and right is not None:
        ears = load_ears(left, right)
    else:
        raise ValueError("give both left and right ear files, or one stereo file")
    features = extract_features(ears[0], ears[1], SAMPLE_RATE, parts=parts, **recipe)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.save(fh, features)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, out)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return features
