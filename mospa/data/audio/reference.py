"""The reference recipe: :func:`reference_ear_features`, plain per-call librosa, as a user would
write it (every call computes its own STFT / HPSS). The baseline and the test oracle of the
fast path (:mod:`mospa.data.audio.fastpath`)."""

from __future__ import annotations

import librosa
import numpy as np

from mospa.data.audio.recipe import (
    ACTIVE_THRESHOLD,
    CQT_OCTAVES,
    DELTA_WIDTH,
    HOP,
    N_FFT,
    N_MFCC,
    SAMPLE_RATE,
    TEMPOGRAM_WIN,
    WINDOWS,
    _check_signal,
    check_options,
)


def reference_ear_features(
    y: np.ndarray, sr: int = SAMPLE_RATE, window: str = "symmetric"
) -> np.ndarray:
    """One ear's full 1136-d features at 120 fps, (frames, 1136) float32, the plain way.

    Every librosa call gets the waveform and computes what it needs itself; the ones the
    release gives its window get ``WINDOWS[window]`` (not ``chroma_cqt`` or ``beat_track``;
    ``effects.hpss`` takes it and, in librosa 0.11, does not use it).
    ``y`` is cast to float32 first (as :func:`load_ears` returns it), so the STFTs are
    complex64.
    """
    y = _check_signal(y, sr, "reference_ear_features")
    check_options(window=window)
    stft = dict(n_fft=N_FFT, hop_length=HOP, window=WINDOWS[window])

    mel = librosa.feature.melspectrogram(y=y, sr=sr, **stft)
    mfcc = librosa.feature.mfcc(S=librosa.power_to_db(mel, ref=np.max), n_mfcc=N_MFCC)
    mfcc_delta = librosa.feature.delta(mfcc, width=DELTA_WIDTH)

    y_harm, y_perc = librosa.effects.hpss(y, **stft)  # librosa ignores its window (periodic)
    chroma_cqt = librosa.feature.chroma_cqt(
        y=y_harm, sr=sr, hop_length=HOP, n_octaves=CQT_OCTAVES
    )
    chroma_stft = librosa.feature.chroma_stft(y=y_harm, sr=sr, **stft)

    onset = librosa.onset.onset_strength(y=y_perc, sr=sr, aggregate=np.median, **stft)
    tempogram = librosa.feature.tempogram(
        onset_envelope=onset, sr=sr, hop_length=HOP, win_length=TEMPOGRAM_WIN,
        window=WINDOWS[window],
    )
    _, beat_frames = librosa.beat.beat_track(onset_envelope=onset, sr=sr, hop_length=HOP)
    beats = np.zeros_like(onset)
    beats[beat_frames] = 1.0

    magnitude = np.abs(librosa.stft(y, **stft))
    rms = librosa.feature.rms(S=magnitude, frame_length=N_FFT, hop_length=HOP)
    active = (rms > ACTIVE_THRESHOLD).astype(np.float32)

    rows = [mfcc, mfcc_delta, chroma_cqt, chroma_stft, onset[None], tempogram,
            beats[None], rms, active]
    n_frames = min(r.shape[-1] for r in rows)
    return np.concatenate([r[:, :n_frames] for r in rows], axis=0).T.astype(np.float32)
