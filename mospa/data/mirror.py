"""Left/right mirroring of the conditions: swap the ears of the audio features, flip the
sound-source locations' x. Data-layer maths, shared by training-window augmentation and the
spatial metrics' swap-the-ears probe (`mospa.evaluation.metrics.spatial` re-exports both)."""

from __future__ import annotations

from typing import Any, Iterable

import numpy as np
import torch

from mospa.body import source_frame


def mirror_audio_features(audio: Any, parts: str | Iterable[str] | None = None) -> Any:
    """Swap the ears: the feature vector (..., F) is [left | right] with equal halves.

    Works for any part selection (both halves have the width of the selected parts); with
    `parts` given the width is checked against `mospa.data.audio.feature_dims(parts)`.
    numpy in, numpy out; tensors in, tensors out.
    """
    width = audio.shape[-1]
    if parts is not None:
        from mospa.data.audio import feature_dims  # lazy: mospa.data.audio imports librosa (slow): only here

        if width != feature_dims(parts):
            raise ValueError(
                f"audio: expected {feature_dims(parts)} features for parts {parts!r}, "
                f"got {width}"
            )
    if width % 2:
        raise ValueError(f"audio: expected an even feature width [left | right], got {width}")
    half = width // 2
    if torch.is_tensor(audio):
        return torch.cat((audio[..., half:], audio[..., :half]), dim=-1)
    a = np.asarray(audio)
    return np.concatenate((a[..., half:], a[..., :half]), axis=-1)


def mirror_ssl(ssl: Any) -> Any:
    """Mirror sound-source locations left/right: x -> -x (..., 3). numpy or torch."""
    if ssl.shape[-1] != 3:
        raise ValueError(f"ssl: expected shape (..., 3), got {tuple(ssl.shape)}")
    return source_frame.mirror_source(ssl)
