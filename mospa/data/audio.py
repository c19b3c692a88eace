"""The audio feature recipe: binaural audio -> per-frame features (the single source of truth).

Per ear, 1136 dims at 120 frames a second (sr 30720 Hz, n_fft 2048, hop 256, librosa's
defaults otherwise: ``center=True`` with zero padding). Parts, in this order:

==============  ====  ==========================================================================
part            dims  how
==============  ====  ==========================================================================
mfcc              20  mel power spectrogram -> ``power_to_db(ref=np.max)`` (per ear) -> MFCC
mfcc_delta        20  ``librosa.feature.delta(mfcc, width=3)`` over time
chroma_cqt        12  on the HPSS harmonic waveform, 7 octaves
chroma_stft       12  on the HPSS harmonic waveform
onset              1  ``onset_strength`` of the HPSS percussive waveform, median aggregate
tempogram       1068  from that onset envelope, ``win_length = int(8.9 * sr / hop)``
beats              1  one-hot of ``beat_track`` frames on that onset envelope
rms                1  ``librosa.feature.rms`` of the STFT magnitude, frame length 2048
active             1  ``rms > 0.01``
==============  ====  ==========================================================================

Both ears are concatenated, ``[left 1136 | right 1136]`` = 2272 dims; frames are trimmed to
the shortest part; no normalisation. The dataset works at 30 fps: :func:`to_fps` keeps every
4th 120-fps frame starting at frame 0.

Three recipe options (``data.features`` in the config; window and beat_pool enter the feature
cache key and the evaluator's recorded recipe; :func:`recipe_options` passes causal on only when
it is true, so the default's options are what they were before it existed).
The defaults are the release's extractor:

* ``window`` (:data:`WINDOWS`): ``"symmetric"`` passes the callable
  ``scipy.signal.windows.hann`` to every librosa call that takes a window, as the release
  does (mel, HPSS, chroma_stft, onset, the tempogram and the STFT of RMS); librosa calls it
  as ``hann(n)``, the symmetric window. ``"periodic"`` is librosa's default ``"hann"``
  string. Either way, what runs at librosa's default in the release stays there: the CQT
  filters and the tuning estimate inside ``chroma_cqt`` and the beat tracker's own tempo
  estimate (the release gives them no window), and HPSS (``librosa.effects.hpss`` accepts a
  window but does not pass it on, in librosa 0.11).
* ``beat_pool`` (:data:`BEAT_POOLS`): ``"decimate"`` keeps every 4th frame of the beat
  one-hot like every other part (the release; about 3 of 4 beats are lost at 30 fps);
  ``"max"`` max-pools the beat column over each group of 4 frames, so every beat survives.
* ``causal`` (bool, default false): the causal variant below, for live use.

Two implementations of the same numbers live here:

* :func:`reference_ear_features` is the plain per-call librosa recipe, as a user would write
  it (every call computes its own STFT / HPSS). It is the baseline and the test oracle.
* :func:`extract_features` is the fast path, about 4x faster on one thread. It computes one
  STFT per ear and derives the mel spectrogram (``|S|^2``), the RMS (``|S|``) and HPSS
  from it, inverts the harmonic / percussive STFTs only once each, and replaces the slow
  steps by exact equivalents: HPSS's two 31-wide median filters run through scipy's 1-D rank
  filter (10x faster than the n-d one librosa calls), both soft masks share one pass over
  cache-sized blocks of frames, the tempograms autocorrelate contiguous blocks of windows,
  the tuning estimates only visit the bins ``piptrack`` can keep, the chroma_cqt tuning
  reuses every second frame of the harmonic STFT (periodic window; with the symmetric one it
  takes its own hop-512 STFT, as librosa does), and the CQT filter bank is built once per
  tuning value and cached (``_cqt_filter_bank``). Every shortcut was checked against the
  reference and kept only when the values are equal: on the test signals the two paths are
  bit-for-bit identical (``tests/test_audio_features.py``).
  Shortcuts tried and rejected because they change values:

  - chroma_stft from the harmonic spectrogram ``|H|^2`` instead of ``|stft(istft(H))|^2``
    (the masked STFT is not a consistent STFT; max abs diff about 0.08 on a 0..1 scale);
  - onset strength from the mel spectrogram of ``|P|^2`` instead of ``stft(istft(P))``
    (max abs diff about 1.3 on an envelope whose maximum is about 1.8);
  - mel spectrogram / chroma projections / RMS computed on the two-ear stack in one call
    (the batched matrix product sums in another order: relative diffs about 1e-7), so those
    stay per ear;
  - ``power_to_db(ref=np.max)`` and the onset's ``top_db`` clip over both ears together (they
    would take the maximum over both ears); they stay per ear, as do the tuning estimates;
  - not shortcuts but no faster: a numba sorted-window median (slower than scipy's 1-D rank
    filter), bottleneck's C running median ``move_median`` (0.13 s against the rank filter's
    0.11 s for one 2 x 1025 x 1201 filter, same values) and threads across ears (the rank
    filter holds the GIL; the FFT-bound steps gained nothing on two cores).

Beats are a one-hot at 120 fps; by default :func:`to_fps` keeps every 4th frame, so at 30 fps
a beat survives only when its 120-fps frame index is a multiple of 4 (as in the release).

The causal variant (``causal=True``)
------------------------------------

For a live, streaming character (``mospa live``): it computes the features on the audio heard
so far and must get the numbers its model was trained on. With ``causal=True`` the features of
frame t depend only on the samples before ``t * HOP + 1024 + 768`` (frame t ends at
``t * HOP + 1024``; only chroma_cqt reaches the 768 samples past it, everything else stops at
the frame's end) and on no statistic over the clip: the features of a prefix ``y[:n]`` are the
first frames of those of ``y`` for every frame that ends 1024 samples or more before n (the
tests check exactly this). The same parts, dims and frames as the default; other numbers for
every part but rms / active. Audio before the clip counts as silence. What the default does
that looks ahead, and what replaces it:

==============  ==========================================================================
part            causal variant
==============  ==========================================================================
mfcc            ``power_to_db(ref=np.max)`` and its ``top_db`` floor use the clip's maximum
                -> the running maximum of the frame maxima over the last
                :data:`CAUSAL_REF_WIN` = 120 frames (1 s; a trailing window, not a
                cumulative maximum, so the memory is bounded and a short live buffer
                reproduces it); floor ``TOP_DB`` = 80 dB below that
mfcc_delta      centred ``delta(width=3)`` (reads frame t+1) -> backward difference
                ``mfcc[t] - mfcc[t-1]``, 0 at frame 0 (no delay; half a frame of phase lag)
HPSS            centred 31-frame time median -> trailing median of frames ``t-30 .. t``
                (zeros before frame 0: a new tone turns harmonic 15 frames after its onset);
                the frequency median is within the frame already. It runs on the one STFT of
                the ``window`` option (the default's runs on the periodic window, as
                librosa's ``hpss`` ignores its window argument)
chroma_stft     ``|stft(istft(H))|^2`` (the istft reaches 7 frames ahead) -> ``|H|^2`` itself;
                the clip-wide tuning estimate -> tuning 0 (A440)
chroma_cqt      librosa's CQT centres each filter on the frame (up to 0.8 s ahead at C1) and
                resamples with soxr -> the same 252 filters applied as trailing windows that
                end at the frame centre ``t * HOP`` of the harmonic waveform ``istft(H)``
                (sample s of it depends on frames up to ``(s + 1024) // HOP``, hence the
                768 samples), octaves halved by a causal 31-tap FIR; tuning 0. On a steady
                tone it matches librosa's CQT within 1 %; each bin lags by half its filter
                (up to 0.8 s at C1), which is what a causal CQT is
onset           ``|stft(istft(P))|^2`` -> ``|P|^2``; the ``top_db`` floor below the clip's
                maximum -> below the running maximum (as for mfcc); librosa's ``center=True``
                shift is a 4-frame *delay* (causal already) and is dropped
                (``center=False``): onset[t] is the flux from frame t-1 to t, onset[0] = 0
tempogram       window centred on t (4.45 s ahead) -> trailing window of frames
                ``t-1067 .. t``, zeros before frame 0 (librosa: linear ramps both sides)
beats           ``beat_track`` (clip-wide tempo, dynamic programming over the clip) -> onset
                peaks, ``librosa.util.peak_pick(onset, **CAUSAL_BEAT_PEAKS)``: ``post_max =
                post_avg = 1`` (no frame after t), ``pre_max = pre_avg = 12`` (100 ms),
                ``delta`` 2 dB, ``wait`` 12 frames. Onsets, not a tempo-locked beat grid
rms, active     per frame, centred: they end at the frame's end; kept (bit for bit)
==============  ==========================================================================

Memory: without the tempogram no part reaches further back than about 1.3 s (the 1-s running
maximum of the dB references plus the 31-frame HPSS median); the tempogram reaches about 10 s
(its 8.9-s window of onset values, each with the 1-s running maximum under its dB floor); the
beat picker's ``wait``
chains each pick to the previous one, and the chain restarts after 100 ms without a candidate.

There is no librosa oracle for it: the steps it replaces are librosa's own centred or
clip-wide ones, and no librosa call gives the trailing versions, so
:func:`reference_ear_features` stays the default recipe only. The tests check the prefix
property on a changing two-ear signal (and that the default recipe fails it), and each causal
step against what it stands for: the trailing median / maximum against loops, the causal
tempogram against librosa's ``center=False`` tempogram of the envelope delayed by one window,
the causal CQT against librosa's on steady tones.
"""

from __future__ import annotations

import functools
import os
import tempfile
import types
from collections.abc import Iterable, Mapping
from pathlib import Path

import librosa
import numpy as np
import scipy.fft
import scipy.ndimage
import scipy.sparse
import scipy.signal
import soundfile as sf

try:  # piptrack's parabolic-shift helper, used by _estimate_tuning (private in librosa 0.11)
    from librosa.core.pitch import _parabolic_interpolation
except ImportError:  # pragma: no cover - a librosa without it falls back to estimate_tuning
    _parabolic_interpolation = None

__all__ = [
    "ACTIVE_THRESHOLD",
    "AudioError",
    "BEAT_POOLS",
    "CAUSAL_BEAT_PEAKS",
    "CAUSAL_REF_WIN",
    "EAR_DIMS",
    "FEATURE_FPS",
    "FEATURE_PARTS",
    "HOP",
    "MAX_EAR_MISMATCH_S",
    "N_FFT",
    "RECIPE_VERSION",
    "SAMPLE_RATE",
    "TEMPOGRAM_WIN",
    "WINDOWS",
    "check_options",
    "extract_features",
    "feature_dims",
    "features_command",
    "features_from_files",
    "load_ears",
    "load_stereo",
    "normalize_parts",
    "part_slices",
    "recipe_options",
    "reference_ear_features",
    "to_fps",
]

# --------------------------------------------------------------------------------------------
# The recipe's constants
# --------------------------------------------------------------------------------------------

#: Bump whenever anything below changes the numbers (feature caches key on it, beside the
#: options). v2: the release's defaults (symmetric window, plain decimation of the beats).
RECIPE_VERSION = "mospa-audio-1136-v2"

SAMPLE_RATE = 30720
N_FFT = 2048
HOP = 256
#: Frame rate of the features as computed (SAMPLE_RATE / HOP).
FEATURE_FPS = SAMPLE_RATE // HOP
N_MFCC = 20
DELTA_WIDTH = 3
CQT_OCTAVES = 7
CQT_BINS_PER_OCTAVE = 36  # librosa's chroma_cqt default, written out because tuning uses it
N_CHROMA = 12
HPSS_KERNEL = 31  # librosa's default, both median filters
TEMPOGRAM_WIN = int(8.9 * SAMPLE_RATE / HOP)  # 1068
#: The beat tracker's own tempo estimate uses librosa's default 8-s autocorrelation window.
BEAT_TEMPO_WIN = int(librosa.time_to_frames(8.0, sr=SAMPLE_RATE, hop_length=HOP))
ACTIVE_THRESHOLD = 0.01
#: Ears whose durations differ by more than this are rejected; smaller gaps are trimmed.
MAX_EAR_MISMATCH_S = 0.010

#: Part name -> dims per ear, in the canonical order.
FEATURE_PARTS: Mapping[str, int] = types.MappingProxyType(
    {
        "mfcc": N_MFCC,
        "mfcc_delta": N_MFCC,
        "chroma_cqt": N_CHROMA,
        "chroma_stft": N_CHROMA,
        "onset": 1,
        "tempogram": TEMPOGRAM_WIN,
        "beats": 1,
        "rms": 1,
        "active": 1,
    }
)
EAR_DIMS = sum(FEATURE_PARTS.values())  # 1136

_HARMONIC_PARTS = frozenset({"chroma_cqt", "chroma_stft"})
_ONSET_PARTS = frozenset({"onset", "tempogram", "beats"})
_MEL_PARTS = frozenset({"mfcc", "mfcc_delta"})
_RMS_PARTS = frozenset({"rms", "active"})

#: ``window`` option -> what librosa is given: the release's callable (symmetric), or
#: librosa's own default string (periodic). The first entry is the default.
WINDOWS: Mapping[str, object] = types.MappingProxyType(
    {"symmetric": scipy.signal.windows.hann, "periodic": "hann"}
)
#: ``beat_pool`` option: how the beat one-hot goes from 120 to 30 fps. The first is the default.
BEAT_POOLS = ("decimate", "max")

# The causal variant (``causal=True``; see the module docstring) ------------------------------
#: ``power_to_db``'s ``top_db``: the dB floor below the reference level (librosa's default).
TOP_DB = 80.0
#: Trailing window, in 120-fps frames, of the running maximum that replaces the clip's maximum
#: as the dB reference of the mfcc and the ``top_db`` floor of the onset envelope: 1 s (a
#: trailing window rather than a cumulative maximum, so the memory stays bounded, and short, so
#: a live session recomputes each hop's features on a buffer of the hop plus about 1.5 s rather
#: than 10 s; an automatic gain of one second).
CAUSAL_REF_WIN = FEATURE_FPS
#: ``librosa.util.peak_pick`` parameters (120-fps frames) of the causal beats: a frame is a
#: beat when its onset strength is the largest of the last 100 ms (``pre_max`` 12, and
#: ``post_max`` 1: no frame after it), at least ``delta`` dB above the mean of the last 100 ms
#: (``pre_avg`` 12, ``post_avg`` 1) and at least 100 ms after the previous beat (``wait``).
CAUSAL_BEAT_PEAKS: Mapping[str, float] = types.MappingProxyType(
    {"pre_max": 12, "post_max": 1, "pre_avg": 12, "post_avg": 1, "delta": 2.0, "wait": 12}
)
#: Causal anti-alias lowpass of the causal CQT's octave decimation (31 taps, linear phase:
#: 15 samples of delay at the rate it runs at; passband flat far above the next octave).
_DECIMATE_FIR = scipy.signal.firwin(31, 0.45)


class AudioError(ValueError):
    """Audio that cannot be turned into features: unreadable, empty, wrong channels, ..."""


# --------------------------------------------------------------------------------------------
# Layout
# --------------------------------------------------------------------------------------------


def normalize_parts(parts: str | Iterable[str] | None = None) -> tuple[str, ...]:
    """Validate a part selection and return it in canonical order, without duplicates.

    ``None`` means every part. A string is one name or a comma-separated list
    (``"mfcc,tempogram"``). Unknown names raise ``ValueError`` listing the valid ones.
    """
    if parts is None:
        return tuple(FEATURE_PARTS)
    if isinstance(parts, str):
        parts = [p.strip() for p in parts.split(",") if p.strip()]
    wanted = list(parts)
    unknown = [p for p in wanted if p not in FEATURE_PARTS]
    if unknown:
        raise ValueError(
            f"unknown audio feature part(s) {unknown}; valid parts are {list(FEATURE_PARTS)}"
        )
    if not wanted:
        raise ValueError(
            f"empty audio feature part selection; valid parts are {list(FEATURE_PARTS)}"
        )
    return tuple(p for p in FEATURE_PARTS if p in wanted)


def feature_dims(parts: str | Iterable[str] | None = None, *, ears: int = 2) -> int:
    """Width of the feature vector: ``ears=2`` (default) for both ears, ``ears=1`` per ear.

    ``feature_dims() == 2272``, ``feature_dims(ears=1) == 1136``.
    """
    if ears not in (1, 2):
        raise ValueError(f"ears must be 1 or 2, got {ears}")
    return ears * sum(FEATURE_PARTS[p] for p in normalize_parts(parts))


def part_slices(
    parts: str | Iterable[str] | None = None, *, ears: int = 2
) -> dict[str, tuple[slice, ...]]:
    """Columns of each selected part in the feature vector: name -> one slice per ear.

    With both ears the vector is ``[left parts | right parts]``, so for the full recipe
    ``part_slices()["rms"] == (slice(1134, 1135), slice(2270, 2271))``.
    """
    names = normalize_parts(parts)
    per_ear = feature_dims(names, ears=1)
    out: dict[str, tuple[slice, ...]] = {}
    start = 0
    for name in names:
        stop = start + FEATURE_PARTS[name]
        out[name] = tuple(slice(e * per_ear + start, e * per_ear + stop) for e in range(ears))
        start = stop
    return out


def check_options(
    window: str | None = None, beat_pool: str | None = None, causal: bool | None = None
) -> None:
    """Raise ``ValueError`` naming the valid choices for an unknown recipe option (``causal``
    must be a bool: a string such as ``"false"`` is refused, not read as true)."""
    if window is not None and window not in WINDOWS:
        raise ValueError(f"unknown feature window {window!r}; choose one of {list(WINDOWS)}")
    if beat_pool is not None and beat_pool not in BEAT_POOLS:
        raise ValueError(f"unknown beat_pool {beat_pool!r}; choose one of {list(BEAT_POOLS)}")
    if causal is not None and not isinstance(causal, (bool, np.bool_)):
        raise ValueError(
            f"feature option causal must be true or false, got {causal!r} "
            f"({type(causal).__name__})"
        )


def recipe_options(data_cfg=None) -> dict[str, object]:
    """The recipe options of a data config (``data_cfg.features``), validated, as keyword
    arguments for :func:`extract_features` and the cache: ``{"window": ..., "beat_pool": ...}``,
    plus ``"causal": True`` when the causal variant is on. ``causal`` is left out at its
    default (false), so the default recipe's options, and with them its cache keys and the
    evaluator's record, are exactly what they were before the option existed. A config
    without ``features`` (or ``None``) gives the defaults."""
    features = getattr(data_cfg, "features", None)
    out: dict[str, object] = {
        "window": str(getattr(features, "window", next(iter(WINDOWS)))),
        "beat_pool": str(getattr(features, "beat_pool", BEAT_POOLS[0])),
    }
    causal = getattr(features, "causal", False)
    check_options(out["window"], out["beat_pool"], causal)
    if causal:
        out["causal"] = True
    return out


def to_fps(
    features: np.ndarray,
    fps: int = 30,
    parts: str | Iterable[str] | None = None,
    beat_pool: str = "decimate",
) -> np.ndarray:
    """Downsample 120-fps feature frames (axis 0) to ``fps``: keep every (120 // fps)-th frame
    starting at frame 0, every part alike (``beat_pool="decimate"``, the release: only the
    beats that fall on a multiple of four survive, about a quarter of them). ``fps`` must
    divide 120; ``fps=120`` returns the input.

    With ``beat_pool="max"`` the ``beats`` columns are max-pooled over each group of frames
    instead, so a beat on any of the four 120-fps frames survives at 30 fps; ``parts`` (the
    parts the columns hold, as laid out by :func:`extract_features`) must then be given.
    """
    step = _frame_step(fps)
    check_options(beat_pool=beat_pool)
    out = features[::step]
    if beat_pool == "decimate" or step == 1:
        return out
    if parts is None:
        raise ValueError("to_fps(beat_pool='max') needs the parts the columns hold")
    if "beats" not in normalize_parts(parts):
        return out
    out = np.array(out, copy=True)
    n = features.shape[0]
    pad = (-n) % step
    for sl in part_slices(parts, ears=features.shape[1] // feature_dims(parts, ears=1))["beats"]:
        col = features[:, sl]
        if pad:
            col = np.concatenate([col, np.zeros((pad, col.shape[1]), col.dtype)])
        out[:, sl] = col.reshape(-1, step, col.shape[1]).max(axis=1)
    return out


def _frame_step(fps: int) -> int:
    if not isinstance(fps, (int, np.integer)) or fps <= 0 or FEATURE_FPS % fps:
        raise ValueError(f"fps must be a positive divisor of {FEATURE_FPS}, got {fps!r}")
    return FEATURE_FPS // int(fps)


# --------------------------------------------------------------------------------------------
# The reference recipe (plain librosa; the baseline and the test oracle)
# --------------------------------------------------------------------------------------------


def _check_signal(y: np.ndarray, sr: int, what: str) -> np.ndarray:
    if sr != SAMPLE_RATE:
        raise ValueError(f"the recipe is defined at sr={SAMPLE_RATE}, got sr={sr}; resample first")
    y = np.asarray(y, dtype=np.float32)
    if y.ndim != 1:
        raise AudioError(f"{what}: expected a 1-D signal, got shape {y.shape}")
    if y.shape[0] < N_FFT:
        raise AudioError(f"{what}: {y.shape[0]} samples is shorter than one frame ({N_FFT})")
    if not np.isfinite(y).all():
        raise AudioError(f"{what}: contains NaN or inf samples")
    return y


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


# --------------------------------------------------------------------------------------------
# The fast path
# --------------------------------------------------------------------------------------------


def _median_filter_last_axis(x: np.ndarray, size: int) -> np.ndarray:
    """Exact running median over the last axis with scipy's 'reflect' boundary.

    Equals ``scipy.ndimage.median_filter(x, size=(1, ..., size), mode="reflect")`` (what
    ``librosa.decompose.hpss`` calls) but runs scipy's fast 1-D rank filter once over all
    rows laid end to end: each row is padded by ``size // 2`` mirrored samples (numpy's
    'symmetric' is scipy's 'reflect'), so no window reaches into a neighbouring row. The
    median of an odd-sized window is one of its samples, so the result is bit-for-bit the
    same. The n-d filter visits the whole 31-sample footprint per output; the 1-D one keeps
    a running order and is about 10x faster.
    """
    half = size // 2
    rows = x.shape[-1]
    if rows <= half:  # the mirror would have to repeat; leave that to scipy's n-d filter
        footprint = (1,) * (x.ndim - 1) + (size,)
        return scipy.ndimage.median_filter(x, size=footprint, mode="reflect")
    padded = np.pad(x, [(0, 0)] * (x.ndim - 1) + [(half, half)], mode="symmetric")
    flat = scipy.ndimage.median_filter(padded.reshape(-1), size=size, mode="reflect")
    return flat.reshape(padded.shape)[..., half:-half]


def _median_filter(x: np.ndarray, size: int, axis: int) -> np.ndarray:
    moved = np.ascontiguousarray(np.moveaxis(x, axis, -1))
    return np.moveaxis(_median_filter_last_axis(moved, size), -1, axis)


def _hpss_masks(harm: np.ndarray, perc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both of librosa's HPSS soft masks (power 2, margin 1) in one pass.

    ``librosa.util.softmask(harm, perc)`` and ``softmask(perc, harm)`` share the scale
    ``Z = max(harm, perc)`` and the sum ``a + b`` of the two squared ratios, so this computes
    them once; every element goes through the same float32 operations as in librosa.
    """
    scale = np.maximum(harm, perc)
    bad = scale < np.finfo(scale.dtype).tiny
    scale[bad] = 1
    a = harm / scale
    a **= 2.0
    b = perc / scale
    b **= 2.0
    total = a + b
    np.divide(a, total, out=a, where=~bad)
    np.divide(b, total, out=b, where=~bad)
    a[bad] = 0.0
    b[bad] = 0.0
    return a, b


def _hpss_spectra(
    spec: np.ndarray,
    harm_med: np.ndarray,
    perc_med: np.ndarray,
    harmonic: bool,
    percussive: bool,
    block: int = 64,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``librosa.decompose.hpss(spec)`` given its two median-filtered magnitudes.

    Returns the harmonic and percussive complex spectra ``(|D| * mask) * phase`` (either can
    be skipped), computed ``block`` frames at a time so the temporaries stay in cache; the
    operations per element are librosa's (``magphase``, ``softmask``, the two products).
    """
    harm = np.empty_like(spec) if harmonic else None
    perc = np.empty_like(spec) if percussive else None
    for lead in np.ndindex(spec.shape[:-2]):
        for start in range(0, spec.shape[-1], block):
            cols = lead + (slice(None), slice(start, start + block))
            magnitude, phase = librosa.magphase(spec[cols])
            mask_harm, mask_perc = _hpss_masks(harm_med[cols], perc_med[cols])
            if harm is not None:
                harm[cols] = (magnitude * mask_harm) * phase
            if perc is not None:
                perc[cols] = (magnitude * mask_perc) * phase
    return harm, perc


def _tempogram(
    onset: np.ndarray,
    win_length: int,
    window: object = "hann",
    block: int = 64,
    causal: bool = False,
) -> np.ndarray:
    """``librosa.feature.tempogram(onset_envelope=onset, win_length=..., window=...)``, same
    values (``window`` as librosa takes it: a name or a callable).

    librosa runs its autocorrelation FFT down the frame axis of one big (win, frames) array;
    here the windows are rows, taken ``block`` frames at a time so the working arrays stay in
    cache (about 1.5x faster), with the same 1-D transforms and float64 arithmetic per
    window. Works on (..., frames) envelopes; returns (..., win_length, frames).

    ``causal=True`` (the causal recipe): the window of frame t is the trailing one, frames
    ``t - win_length + 1 .. t``, with zeros (silence) before frame 0, instead of librosa's
    centred window between linear ramps; that is librosa's ``center=False`` tempogram of the
    envelope with ``win_length - 1`` zeros in front.
    """
    n_frames = onset.shape[-1]
    half = win_length // 2
    if causal:
        padded = np.pad(onset, [(0, 0)] * (onset.ndim - 1) + [(win_length - 1, 0)])
    else:
        padded = np.pad(
            onset, [(0, 0)] * (onset.ndim - 1) + [(half, half)], mode="linear_ramp",
            end_values=[0, 0],
        )
    frames = np.lib.stride_tricks.sliding_window_view(padded, win_length, axis=-1)
    window = librosa.filters.get_window(window, win_length, fftbins=True)
    n_pad = scipy.fft.next_fast_len(2 * win_length - 1, real=True)
    out = np.empty(onset.shape[:-1] + (n_frames, win_length))
    for lead in np.ndindex(onset.shape[:-1]):
        for start in range(0, n_frames, block):
            rows = lead + (slice(start, min(start + block, n_frames)),)
            power = librosa.util.abs2(scipy.fft.rfft(frames[rows] * window, n=n_pad, axis=-1))
            autocorr = scipy.fft.irfft(power, n=n_pad, axis=-1)[..., :win_length]
            # librosa.util.normalize(norm=np.inf) per window: the maximum is exact whatever
            # the order, and the division is the same elementwise operation.
            length = np.max(np.abs(autocorr), axis=-1, keepdims=True)
            length[length < librosa.util.tiny(autocorr)] = 1.0
            np.divide(autocorr, length, out=out[rows])
    return np.swapaxes(out, -1, -2)


def _estimate_tuning(S: np.ndarray, sr: float, bins_per_octave: int) -> float:
    """``librosa.estimate_tuning(S=S, sr=sr, bins_per_octave=...)``, same value, less work.

    ``piptrack`` (fmin 150 Hz, fmax 4000 Hz, threshold 0.1) computes gradients, parabolic
    shifts and local maxima over all 1025 bins and then keeps only the bins in
    [fmin, fmax): about a quarter of them. Every kept bin depends on itself and its two
    neighbours only, so this runs the same librosa steps on those rows plus one on each
    side; the per-frame reference level still uses the maximum over all bins.
    """
    S = np.abs(S)
    n_fft = 2 * (S.shape[-2] - 1)
    freqs = librosa.fft_frequencies(sr=sr, n_fft=n_fft)
    band = np.flatnonzero((150.0 <= freqs) & (freqs < min(4000.0, float(sr) / 2)))
    lo, hi = int(band[0]), int(band[-1]) + 1
    if lo < 1 or hi >= S.shape[-2] or _parabolic_interpolation is None:
        return float(librosa.estimate_tuning(S=S, sr=sr, bins_per_octave=bins_per_octave))
    sub = S[lo - 1 : hi + 1]
    avg = np.gradient(sub, axis=-2)[1:-1]
    shift = _parabolic_interpolation(sub, axis=-2)[1:-1]
    dskew = 0.5 * avg * shift
    ref_value = 0.1 * np.max(S, axis=-2)[np.newaxis]
    peaks = librosa.util.localmax(sub * (sub > ref_value), axis=-2)[1:-1]
    rows, cols = np.nonzero(peaks)
    pitch = ((rows + lo + shift[rows, cols]) * float(sr) / n_fft).astype(S.dtype)
    mag = sub[1:-1][rows, cols] + dskew[rows, cols]
    voiced = pitch > 0
    threshold = np.median(mag[voiced]) if voiced.any() else 0.0
    return float(
        librosa.pitch_tuning(
            pitch[(mag >= threshold) & voiced], resolution=0.01, bins_per_octave=bins_per_octave
        )
    )


def _stft(y: np.ndarray, window: object = "hann") -> np.ndarray:
    """``librosa.stft`` of a (n,) or (ears, n) signal with ``window`` (as librosa takes it);
    one call per ear into a shared output (librosa's multichannel path gives the same values
    but is slower).

    Each ear's (freq, time) block is Fortran-ordered, exactly as ``librosa.stft`` returns
    it for one ear: sums over frequency (RMS, the mel and chroma products) then add in the
    same order as in the reference and give the same bits.
    """
    if y.ndim == 1:
        return librosa.stft(y, n_fft=N_FFT, hop_length=HOP, window=window)
    n_frames = 1 + y.shape[-1] // HOP
    out = np.empty((len(y), n_frames, 1 + N_FFT // 2), dtype=np.complex64).transpose(0, 2, 1)
    for e in range(len(y)):
        librosa.stft(y[e], n_fft=N_FFT, hop_length=HOP, window=window, out=out[e])
    return out


def _istft(spec: np.ndarray, length: int, window: object = "hann") -> np.ndarray:
    """``librosa.istft`` (float32, trimmed to ``length``), one call per ear like :func:`_stft`."""
    out = np.empty(spec.shape[:-2] + (length,), dtype=np.float32)
    for e in np.ndindex(spec.shape[:-2]):
        librosa.istft(
            spec[e], n_fft=N_FFT, hop_length=HOP, window=window, length=length,
            dtype=np.float32, out=out[e],
        )
    return out


def _rms_parts(magnitude: np.ndarray, out: list[dict]) -> None:
    """``rms`` and ``active`` of each ear's STFT magnitude into ``out[ear]``."""
    for e in range(len(out)):
        rms = librosa.feature.rms(S=magnitude[e], frame_length=N_FFT, hop_length=HOP)
        out[e]["rms"] = rms
        out[e]["active"] = (rms > ACTIVE_THRESHOLD).astype(np.float32)


def _ears_features(
    ears: np.ndarray, sr: int, names: tuple[str, ...], window: str = "symmetric"
) -> list[dict[str, np.ndarray]]:
    """The selected parts for a (2, n) float32 stack: one dict name -> (dims, frames) per ear."""
    n_ears, n_samples = ears.shape
    want = set(names)
    win = WINDOWS[window]
    out: list[dict[str, np.ndarray]] = [{} for _ in range(n_ears)]
    harmonic, percussive = bool(want & _HARMONIC_PARTS), bool(want & _ONSET_PARTS)
    # librosa.effects.hpss takes a window argument but does not use it (librosa 0.11):
    # HPSS always runs on the default (periodic) window's STFT. With that window one STFT
    # of each ear serves everything; with the symmetric one mel/RMS get their own.
    spec = magnitude = None
    if want & (_MEL_PARTS | _RMS_PARTS) or (window == "periodic" and (harmonic or percussive)):
        spec = _stft(ears, win)
        magnitude = np.abs(spec)

    if want & _MEL_PARTS:
        for e in range(n_ears):
            mel = librosa.feature.melspectrogram(S=magnitude[e] ** 2, sr=sr)
            mfcc = librosa.feature.mfcc(S=librosa.power_to_db(mel, ref=np.max), n_mfcc=N_MFCC)
            out[e]["mfcc"] = mfcc
            if "mfcc_delta" in want:
                out[e]["mfcc_delta"] = librosa.feature.delta(mfcc, width=DELTA_WIDTH)

    if want & _RMS_PARTS:
        _rms_parts(magnitude, out)

    if not (harmonic or percussive):
        return out
    if window != "periodic" or spec is None:
        spec = _stft(ears)
        magnitude = np.abs(spec)

    # HPSS as librosa.effects.hpss does it (periodic window), with the fast median filter.
    harm_med = _median_filter(magnitude, HPSS_KERNEL, axis=-1)  # across time
    perc_med = _median_filter(magnitude, HPSS_KERNEL, axis=-2)  # across frequency
    spec_harm, spec_perc = _hpss_spectra(spec, harm_med, perc_med, harmonic, percussive)
    del spec, magnitude, harm_med, perc_med

    if harmonic:
        y_harm = _istft(spec_harm, n_samples)
        del spec_harm
        magnitude_harm = np.abs(_stft(y_harm, win))
        if "chroma_cqt" in want:
            # chroma_cqt's own tuning estimate looks at |stft| with librosa's default window
            tuning_frames = magnitude_harm[..., ::2] if window == "periodic" else None
            _chroma_cqt(y_harm, tuning_frames, sr, out)
        if "chroma_stft" in want:
            power_harm = magnitude_harm**2
            for e in range(n_ears):
                tuning = _estimate_tuning(power_harm[e], sr, N_CHROMA)
                out[e]["chroma_stft"] = librosa.feature.chroma_stft(
                    S=power_harm[e], sr=sr, tuning=tuning
                )
            del power_harm
        del magnitude_harm, y_harm

    if percussive:
        y_perc = _istft(spec_perc, n_samples)
        del spec_perc
        power_perc = np.abs(_stft(y_perc, win)) ** 2
        onsets = []
        for e in range(n_ears):
            mel_db = librosa.power_to_db(
                np.abs(librosa.feature.melspectrogram(S=power_perc[e], sr=sr))
            )
            onsets.append(
                librosa.onset.onset_strength(
                    S=mel_db, sr=sr, n_fft=N_FFT, hop_length=HOP, aggregate=np.median
                )
            )
        onset = np.stack(onsets)
        if "onset" in want:
            for e in range(n_ears):
                out[e]["onset"] = onset[e][None]
        if "tempogram" in want:
            tempogram = _tempogram(onset, TEMPOGRAM_WIN, win)
            for e in range(n_ears):
                out[e]["tempogram"] = tempogram[e]
        if "beats" in want:
            # beat_track's tempo estimate: librosa's default window whatever the option
            tempo_grams = _tempogram(onset, BEAT_TEMPO_WIN) if onset.any() else None
            for e in range(n_ears):
                beats = np.zeros_like(onset[e])
                if onset[e].any():  # beat_track returns no beats for a flat envelope
                    # contiguous like librosa's own tempogram, so the mean over time sums
                    # in the same (pairwise) order
                    tg = np.ascontiguousarray(tempo_grams[e])
                    bpm = librosa.feature.tempo(tg=tg, sr=sr, hop_length=HOP)
                    _, frames = librosa.beat.beat_track(
                        onset_envelope=onset[e], sr=sr, hop_length=HOP, bpm=bpm
                    )
                    beats[frames] = 1.0
                out[e]["beats"] = beats[None]
    return out


# chroma_cqt: librosa's CQT with the filter bank built once per tuning ----------------------
#
# ``librosa.cqt`` rebuilds its 252 wavelet filters (about 0.1 s) on every call, although they
# depend only on the tuning estimate, which takes values on a 0.01-bin grid: both ears of a
# recording, and every recording of the same source, usually share it. The functions below
# are librosa 0.11's ``vqt`` loop for the recipe's settings (``intervals="equal"``,
# ``gamma=0``, ``filter_scale=1``, ``norm=1``, ``sparsity=0.01``, Hann, ``scale=True``,
# zero padding, soxr_hq), statement for statement, with the per-octave filter FFTs cached.
# The tests check the result against ``librosa.feature.chroma_cqt`` for equality.

_CQT_BINS = CQT_OCTAVES * CQT_BINS_PER_OCTAVE


def _relative_bandwidth(freqs: np.ndarray) -> np.ndarray:
    """``librosa.filters._relative_bandwidth``: bandwidth of each filter relative to its centre."""
    bpo = np.empty_like(freqs)
    logf = np.log2(freqs)
    bpo[0] = 1 / (logf[1] - logf[0])
    bpo[-1] = 1 / (logf[-1] - logf[-2])
    bpo[1:-1] = 2 / (logf[2:] - logf[:-2])
    return (2.0 ** (2 / bpo) - 1) / (2.0 ** (2 / bpo) + 1)


def _sparsify_rows(x: np.ndarray, quantile: float, dtype: type) -> scipy.sparse.csr_matrix:
    """``librosa.util.sparsify_rows``, building the CSR matrix directly instead of filling a
    LIL matrix row by row: the same kept entries (each row's smallest magnitudes summing to
    less than ``quantile`` of the row are dropped), the same values and order."""
    mags = np.abs(x)
    norms = np.sum(mags, axis=1, keepdims=True)
    mag_sort = np.sort(mags, axis=1)
    cumulative_mag = np.cumsum(mag_sort / norms, axis=1)
    threshold_idx = np.argmin(cumulative_mag < quantile, axis=1)
    keep = mags >= mag_sort[np.arange(len(x)), threshold_idx][:, np.newaxis]
    rows, cols = np.nonzero(keep)
    indptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=x.shape[0]))])
    return scipy.sparse.csr_matrix((x[rows, cols].astype(dtype), cols, indptr), shape=x.shape)


@functools.lru_cache(maxsize=128)
def _cqt_filter_bank(tuning: float, sr: float) -> tuple[tuple, np.ndarray]:
    """Per octave (top first): (sparse filter FFTs, n_fft, hop); and the filter lengths."""
    fmin = librosa.note_to_hz("C1") * 2.0 ** (tuning / CQT_BINS_PER_OCTAVE)
    freqs = librosa.interval_frequencies(
        n_bins=_CQT_BINS,
        fmin=fmin,
        intervals="equal",
        bins_per_octave=CQT_BINS_PER_OCTAVE,
        sort=True,
    )
    alpha = _relative_bandwidth(freqs)
    lengths, cutoff = librosa.filters.wavelet_lengths(
        freqs=freqs, sr=sr, window="hann", filter_scale=1, gamma=0, alpha=alpha
    )
    # librosa would first downsample the signal if the top filter sat far below Nyquist; with
    # 7 octaves from C1 at 30720 Hz it does not (this replica does not implement that branch).
    if int(np.ceil(np.log2(sr / 2.0 / cutoff)) - 1) - 1 > 0:
        raise NotImplementedError("CQT early downsampling is not part of the recipe")
    octaves = []
    my_sr, my_hop = sr, HOP
    n = CQT_BINS_PER_OCTAVE
    for i in range(CQT_OCTAVES):
        sl = slice(-n, None) if i == 0 else slice(-n * (i + 1), -n * i)
        basis, oct_lengths = librosa.filters.wavelet(
            freqs=freqs[sl], sr=my_sr, filter_scale=1, norm=1, pad_fft=True,
            window="hann", gamma=0, alpha=alpha[sl],
        )
        n_fft = basis.shape[1]
        basis *= oct_lengths[:, np.newaxis] / float(n_fft)
        fft_basis = librosa.get_fftlib().fft(basis, n=n_fft, axis=1)[:, : (n_fft // 2) + 1]
        fft_basis = _sparsify_rows(fft_basis, quantile=0.01, dtype=np.complex64)
        fft_basis[:] *= np.sqrt(sr / my_sr)
        octaves.append((fft_basis, n_fft, my_hop))
        if my_hop % 2 == 0:
            my_hop //= 2
            my_sr /= 2.0
    return tuple(octaves), lengths


def _cqt_magnitude(y: np.ndarray, sr: float, tuning: float) -> np.ndarray:
    """``np.abs(librosa.cqt(y, sr=sr, hop_length=HOP, n_bins=252, bins_per_octave=36,
    tuning=tuning))`` for a 1-D float32 signal."""
    octaves, lengths = _cqt_filter_bank(float(tuning), float(sr))
    responses = []
    for fft_basis, n_fft, hop in octaves:
        spec = librosa.stft(
            y, n_fft=n_fft, hop_length=hop, window="ones", pad_mode="constant",
            dtype=np.complex64,
        )
        responses.append(fft_basis.dot(spec))
        if hop % 2 == 0:
            y = librosa.resample(y, orig_sr=2, target_sr=1, res_type="soxr_hq", scale=True)
    n_frames = min(r.shape[-1] for r in responses)
    cqt = np.empty((_CQT_BINS, n_frames), dtype=np.complex64, order="F")
    end = _CQT_BINS
    for r in responses:
        cqt[end - r.shape[-2] : end, :] = r[:, :n_frames]
        end -= r.shape[-2]
    cqt /= np.sqrt(lengths)[:, np.newaxis]
    return np.abs(cqt)


def _chroma_cqt(
    y_harm: np.ndarray,
    tuning_frames: np.ndarray | None,
    sr: int,
    out: list[dict[str, np.ndarray]],
) -> None:
    """chroma_cqt of each ear's harmonic waveform.

    ``chroma_cqt(y=...)`` estimates the tuning from ``|stft(y)|`` at librosa's default hop of
    512 (``n_fft // 4``) and default (periodic) window. With ``center=True`` those frames are
    every second frame of a hop-256 periodic-window STFT: pass them as ``tuning_frames``
    (ears, freq, frames) when the caller has one; ``None`` computes the hop-512 STFT here.
    """
    if tuning_frames is None:
        tuning_frames = np.abs(
            np.stack([librosa.stft(y, n_fft=N_FFT, hop_length=2 * HOP) for y in y_harm])
        )
    for e in range(y_harm.shape[0]):
        tuning = _estimate_tuning(tuning_frames[e], sr, CQT_BINS_PER_OCTAVE)
        out[e]["chroma_cqt"] = librosa.feature.chroma_cqt(
            C=_cqt_magnitude(y_harm[e], sr, tuning),
            sr=sr,
            hop_length=HOP,
            bins_per_octave=CQT_BINS_PER_OCTAVE,
        )


# --------------------------------------------------------------------------------------------
# The causal variant (causal=True): frame t sees audio up to the end of frame t, +1024 samples
# --------------------------------------------------------------------------------------------
#
# No librosa oracle: librosa's HPSS, tempogram, beat tracker, CQT and dB conversion are all
# centred or clip-global, so there is no librosa call that gives these numbers. The tests check
# the defining property instead: the features of a prefix of a signal are the first frames of
# the features of the whole signal.


def _trailing_median(x: np.ndarray, size: int) -> np.ndarray:
    """Running median over the last axis of the trailing window ``t - size + 1 .. t``, with
    zeros (the STFT of silence) before frame 0. Same rows-end-to-end trick as
    :func:`_median_filter_last_axis`: each row gets ``size - 1`` zeros in front, so no window
    reaches into the previous row, and the 1-D rank filter runs once over all of them."""
    pad = size - 1
    padded = np.pad(x, [(0, 0)] * (x.ndim - 1) + [(pad, 0)])
    flat = scipy.ndimage.median_filter(padded.reshape(-1), size=size, mode="constant")
    start = pad - size // 2  # the centred window at padded index start + t covers t - pad .. t
    return flat.reshape(padded.shape)[..., start : start + x.shape[-1]]


def _trailing_max(x: np.ndarray, size: int) -> np.ndarray:
    """``max(x[..., t - size + 1 : t + 1])`` along the last axis (the window shortens at the
    start: frame 0 itself stands for the frames before it)."""
    padded = np.pad(x, [(0, 0)] * (x.ndim - 1) + [(size - 1, 0)], mode="edge")
    return np.lib.stride_tricks.sliding_window_view(padded, size, axis=-1).max(axis=-1)


def _causal_db(power: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """dB of a (freq, frames) power spectrogram with causal references: ``(db, ref_db)``.

    ``db = max(10 log10(max(amin, S)), ref_db - TOP_DB)`` is ``power_to_db(S)`` (ref 1.0) with
    its ``top_db`` floor taken below ``ref_db``, the running maximum of the frame maxima over
    the last :data:`CAUSAL_REF_WIN` frames, instead of below the clip's maximum. The causal mfcc
    uses ``db - ref_db`` (librosa's ``ref=np.max``, with the running maximum), the onset ``db``.
    """
    db = librosa.power_to_db(power, ref=1.0, top_db=None)
    ref_db = _trailing_max(db.max(axis=-2), CAUSAL_REF_WIN)
    return np.maximum(db, ref_db - TOP_DB), ref_db


@functools.lru_cache(maxsize=8)
def _causal_cqt_bases(sr: float) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Per octave (top first): the 36 CQT filters of :func:`_cqt_filter_bank` at tuning 0
    (librosa's ``wavelet``: Hann-windowed phasors, l1-normalised, at the octave's sample rate)
    as the columns of a (width, 36) matrix, each filter *right-aligned* (its last tap on the
    last row), and the scale ``sqrt(length at sr)`` of each (librosa's ``scale=True``)."""
    fmin = librosa.note_to_hz("C1")
    freqs = librosa.interval_frequencies(
        n_bins=_CQT_BINS, fmin=fmin, intervals="equal", bins_per_octave=CQT_BINS_PER_OCTAVE,
        sort=True,
    )
    lengths, _ = librosa.filters.wavelet_lengths(
        freqs=freqs, sr=sr, window="hann", filter_scale=1, gamma=0,
        alpha=_relative_bandwidth(freqs),
    )
    octaves = []
    n = CQT_BINS_PER_OCTAVE
    for i in range(CQT_OCTAVES):
        my_sr = sr / 2**i
        sl = slice(_CQT_BINS - n * (i + 1), _CQT_BINS - n * i)
        filters = []
        for freq, ilen in zip(freqs[sl], lengths[sl] / 2**i):
            sig = librosa.util.phasor(
                np.arange(-ilen // 2, ilen // 2, dtype=float) * 2 * np.pi * freq / my_sr
            )
            sig *= librosa.filters.get_window("hann", len(sig))
            filters.append(librosa.util.normalize(sig, norm=1))
        basis = np.zeros((max(len(f) for f in filters), n), dtype=np.complex128)
        for j, sig in enumerate(filters):
            basis[basis.shape[0] - len(sig) :, j] = sig
        octaves.append((basis, np.sqrt(lengths[sl])))
    return tuple(octaves)


def _causal_cqt_magnitude(y: np.ndarray, sr: float, n_frames: int) -> np.ndarray:
    """(252, n_frames) float32 causal CQT magnitude of a 1-D signal: the filters of frame t end
    at sample ``t * HOP`` (the frame centre; exclusive), zeros before the signal.

    The same 7 x 36 filters and scaling as ``librosa.cqt`` (tuning 0; a steady tone's response
    is within 1 % of librosa's), but every filter is applied as a trailing window, so bin k of
    frame t sees the samples ``t * HOP - length_k .. t * HOP - 1`` only; librosa's is centred
    on ``t * HOP`` (half a filter, up to 0.8 s at C1, ahead). Octave by octave (top first) the
    signal is halved with a causal FIR lowpass (:data:`_DECIMATE_FIR`) and decimated, where
    librosa resamples with soxr (which looks ahead); each halving adds 15 samples of delay at
    its rate (945 samples, 31 ms, in all for the lowest octave).
    """
    x = np.asarray(y, dtype=np.float64)
    out = np.empty((_CQT_BINS, n_frames), dtype=np.float32)
    n = CQT_BINS_PER_OCTAVE
    for i, (basis, scale) in enumerate(_causal_cqt_bases(float(sr))):
        hop = HOP >> i
        width = basis.shape[0]
        padded = np.concatenate([np.zeros(width), x])
        # row t: padded[t * hop : t * hop + width] = x[t * hop - width : t * hop]
        frames = np.lib.stride_tricks.sliding_window_view(padded, width)[::hop][:n_frames]
        frames = np.ascontiguousarray(frames)
        response = np.hypot(frames @ basis.real, frames @ basis.imag) * scale
        out[_CQT_BINS - n * (i + 1) : _CQT_BINS - n * i] = response.T
        if i + 1 < CQT_OCTAVES:
            x = scipy.signal.lfilter(_DECIMATE_FIR, 1.0, x)[::2]
    return out


def _ears_features_causal(
    ears: np.ndarray, sr: int, names: tuple[str, ...], window: str = "symmetric"
) -> list[dict[str, np.ndarray]]:
    """:func:`_ears_features` for ``causal=True`` (see the module docstring): one STFT per ear
    (``window``) serves every part; nothing looks past the end of frame t by more than
    1024 samples, and no statistic spans more than the last :data:`CAUSAL_REF_WIN` frames."""
    n_ears, n_samples = ears.shape
    want = set(names)
    win = WINDOWS[window]
    out: list[dict[str, np.ndarray]] = [{} for _ in range(n_ears)]
    harmonic, percussive = bool(want & _HARMONIC_PARTS), bool(want & _ONSET_PARTS)
    spec = _stft(ears, win)
    magnitude = np.abs(spec)
    n_frames = spec.shape[-1]

    if want & _MEL_PARTS:
        for e in range(n_ears):
            mel = librosa.feature.melspectrogram(S=magnitude[e] ** 2, sr=sr)
            db, ref_db = _causal_db(mel)
            mfcc = librosa.feature.mfcc(S=db - ref_db, n_mfcc=N_MFCC)
            out[e]["mfcc"] = mfcc
            if "mfcc_delta" in want:  # backward difference; 0 at frame 0
                out[e]["mfcc_delta"] = np.diff(mfcc, axis=-1, prepend=mfcc[:, :1])

    if want & _RMS_PARTS:  # per frame already (centred: 1024 samples past the centre)
        _rms_parts(magnitude, out)

    if not (harmonic or percussive):
        return out
    # HPSS with a trailing time median (frames t - 30 .. t); the frequency median is within
    # the frame already. The harmonic / percussive spectrograms are used as they are
    # (librosa's way, istft then stft, would look 7 frames further ahead).
    harm_med = _trailing_median(magnitude, HPSS_KERNEL)
    perc_med = _median_filter(magnitude, HPSS_KERNEL, axis=-2)
    spec_harm, spec_perc = _hpss_spectra(spec, harm_med, perc_med, harmonic, percussive)
    del spec, magnitude, harm_med, perc_med

    if harmonic:
        if "chroma_stft" in want:
            power_harm = np.abs(spec_harm) ** 2
            for e in range(n_ears):
                out[e]["chroma_stft"] = librosa.feature.chroma_stft(
                    S=power_harm[e], sr=sr, tuning=0.0
                )
            del power_harm
        if "chroma_cqt" in want:
            # a waveform for the CQT's long filters: the istft sample s depends on frames up
            # to (s + 1024) // HOP, so filters ending at the frame centre stay within reach
            y_harm = _istft(spec_harm, n_samples, win)
            for e in range(n_ears):
                out[e]["chroma_cqt"] = librosa.feature.chroma_cqt(
                    C=_causal_cqt_magnitude(y_harm[e], sr, n_frames), sr=sr, hop_length=HOP,
                    bins_per_octave=CQT_BINS_PER_OCTAVE,
                )
            del y_harm
        del spec_harm

    if percussive:
        power_perc = np.abs(spec_perc) ** 2
        del spec_perc
        onsets = []
        for e in range(n_ears):
            db, _ = _causal_db(librosa.feature.melspectrogram(S=power_perc[e], sr=sr))
            # center=False: onset[t] = median over bands of max(0, db[t] - db[t-1]), onset[0] = 0
            # (librosa's center=True delays that by 4 more frames)
            onsets.append(
                librosa.onset.onset_strength(
                    S=db, sr=sr, n_fft=N_FFT, hop_length=HOP, aggregate=np.median, center=False
                )
            )
        onset = np.stack(onsets).astype(np.float32)
        for e in range(n_ears):
            if "onset" in want:
                out[e]["onset"] = onset[e][None]
            if "beats" in want:
                beats = np.zeros_like(onset[e])
                beats[librosa.util.peak_pick(onset[e], **CAUSAL_BEAT_PEAKS)] = 1.0
                out[e]["beats"] = beats[None]
        if "tempogram" in want:
            tempogram = _tempogram(onset, TEMPOGRAM_WIN, win, causal=True)
            for e in range(n_ears):
                out[e]["tempogram"] = tempogram[e]
    return out


def extract_features(
    left: np.ndarray,
    right: np.ndarray,
    sr: int = SAMPLE_RATE,
    parts: str | Iterable[str] | None = None,
    fps: int = 30,
    window: str = "symmetric",
    beat_pool: str = "decimate",
    causal: bool = False,
) -> np.ndarray:
    """Features of both ears, (frames, feature_dims(parts)) float32, ``[left | right]``.

    Same values as :func:`reference_ear_features` (with ``window``) on each ear,
    concatenated, trimmed to the shorter part and passed through :func:`to_fps` (with
    ``beat_pool``); only the selected ``parts`` (canonical order whatever order they are
    given in) are computed. ``left`` and ``right`` are mono signals of equal length at ``sr``
    (which must be :data:`SAMPLE_RATE`), cast to float32. The defaults are the release's.

    ``causal=True`` computes the causal variant instead (module docstring): the same parts,
    dims and frames, but frame t depends on the audio up to 1024 samples past its end only,
    so the features of a prefix of a clip are the first frames of the clip's features. It has
    no librosa reference.
    """
    check_options(window, beat_pool, causal)
    names = normalize_parts(parts)
    left = _check_signal(left, sr, "left ear")
    right = _check_signal(right, sr, "right ear")
    if left.shape != right.shape:
        raise AudioError(
            f"ears differ in length ({left.shape[0]} vs {right.shape[0]} samples); "
            "load them with load_ears, which trims small differences"
        )
    _frame_step(fps)  # validate fps before the work
    extract = _ears_features_causal if causal else _ears_features
    per_ear = extract(np.stack([left, right]), sr, names, window)
    n_frames = min(p.shape[-1] for ear in per_ear for p in ear.values())
    columns = [ear[name][:, :n_frames] for ear in per_ear for name in names]
    features = np.concatenate(columns, axis=0).T  # (frames at 120 fps, dims)
    return np.ascontiguousarray(to_fps(features, fps, names, beat_pool), dtype=np.float32)


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------


def wav_truncation(path: str | os.PathLike) -> str | None:
    """Why a RIFF/WAVE file is cut off (its data chunk is shorter than its header says), or None.

    libsndfile reads such a file as the shorter clip it holds, silently; this reads the header.
    Files that are not RIFF/WAVE, and streamed headers whose data size is unset (0 or
    0xFFFFFFFF), are left to libsndfile."""
    import struct

    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(12)
            if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"WAVE":
                return None
            rate, block = 0, 0
            while True:
                chunk = fh.read(8)
                if len(chunk) < 8:
                    return None
                cid, csize = chunk[:4], struct.unpack("<I", chunk[4:])[0]
                start = fh.tell()
                if cid == b"fmt ":
                    fmt = fh.read(min(csize, 16))
                    if len(fmt) >= 14:
                        rate, block = struct.unpack("<I", fmt[4:8])[0], struct.unpack("<H", fmt[12:14])[0]
                elif cid == b"data":
                    if csize in (0, 0xFFFFFFFF):
                        return None
                    have = size - start
                    if have >= csize:
                        return None
                    if rate and block:
                        return (f"is truncated: its header promises {csize / block / rate:.3f} s of audio, "
                                f"the file holds {have / block / rate:.3f} s (cut off while copying or downloading?)")
                    return f"is truncated: its header promises {csize} bytes of audio, the file holds {have}"
                fh.seek(start + csize + (csize & 1))
    except (OSError, struct.error):
        return None


def _read(path: str | os.PathLike, channels: int, target_sr: int) -> np.ndarray:
    """Read ``path`` as float32 (channels, n) at ``target_sr``, with errors naming the file."""
    path = Path(path)
    if not path.is_file():
        raise AudioError(f"{path}: audio file not found")
    cut = wav_truncation(path)
    if cut:
        raise AudioError(f"{path}: {cut}")
    try:
        data, sr = sf.read(str(path), dtype="float32", always_2d=True)
    except Exception as exc:  # soundfile raises its own LibsndfileError / RuntimeError
        raise AudioError(f"{path}: cannot read audio ({exc})") from exc
    n, found = data.shape
    if found != channels:
        expected = "a mono ear file (1 channel)" if channels == 1 else "a stereo file (2 channels)"
        raise AudioError(f"{path}: expected {expected}, found {found} channel(s)")
    if n == 0:
        raise AudioError(f"{path}: audio file is empty (0 samples)")
    if not np.isfinite(data).all():
        bad = int(np.count_nonzero(~np.isfinite(data)))
        raise AudioError(f"{path}: contains {bad} NaN or inf sample(s)")
    data = np.ascontiguousarray(data.T)
    if sr != target_sr:
        data = librosa.resample(data, orig_sr=sr, target_sr=target_sr).astype(np.float32)
    return data


def _match_lengths(left: np.ndarray, right: np.ndarray, sr: int, what: str) -> np.ndarray:
    gap = abs(left.shape[-1] - right.shape[-1])
    if gap > MAX_EAR_MISMATCH_S * sr:
        raise AudioError(
            f"{what}: ear lengths differ by {gap / sr * 1000:.1f} ms "
            f"({left.shape[-1] / sr:.3f} s vs {right.shape[-1] / sr:.3f} s; "
            f"at most {MAX_EAR_MISMATCH_S * 1000:.0f} ms is trimmed)"
        )
    n = min(left.shape[-1], right.shape[-1])
    return np.stack([left[..., :n], right[..., :n]])


def load_ears(
    left_path: str | os.PathLike,
    right_path: str | os.PathLike,
    target_sr: int = SAMPLE_RATE,
) -> np.ndarray:
    """Load one mono file per ear as float32 (2, n) at ``target_sr``.

    Other sample rates are resampled (``librosa.resample``, soxr). Ears whose durations
    differ by more than :data:`MAX_EAR_MISMATCH_S` raise :class:`AudioError`; smaller gaps are
    trimmed to the shorter ear. Missing, unreadable, empty, multichannel or non-finite files
    raise :class:`AudioError` naming the file.
    """
    left = _read(left_path, 1, target_sr)[0]
    right = _read(right_path, 1, target_sr)[0]
    return _match_lengths(left, right, target_sr, f"{left_path} / {right_path}")


def load_stereo(path: str | os.PathLike, target_sr: int = SAMPLE_RATE) -> np.ndarray:
    """Load a 2-channel file (channel 0 = left ear) as float32 (2, n) at ``target_sr``."""
    return _read(path, 2, target_sr)


def features_from_files(
    left: str | os.PathLike,
    right: str | os.PathLike,
    parts: str | Iterable[str] | None = None,
    fps: int = 30,
    window: str = "symmetric",
    beat_pool: str = "decimate",
    causal: bool = False,
) -> np.ndarray:
    """:func:`load_ears` then :func:`extract_features`."""
    ears = load_ears(left, right)
    return extract_features(
        ears[0], ears[1], SAMPLE_RATE, parts=parts, fps=fps, window=window, beat_pool=beat_pool,
        causal=causal,
    )


def features_command(
    left: str | os.PathLike | None,
    right: str | os.PathLike | None,
    stereo: str | os.PathLike | None,
    out: str | os.PathLike,
    parts: str | Iterable[str] | None = None,
    fps: int = 30,
    window: str = "symmetric",
    beat_pool: str = "decimate",
    causal: bool = False,
) -> np.ndarray:
    """What ``mospa features`` does: features of one recording written to ``out`` (.npy).

    Give either ``left`` and ``right`` (one mono file per ear) or ``stereo``. The
    (frames, dims) float32 array is written atomically (a temporary file in the same folder,
    then ``os.replace``) to exactly ``out``, and returned.
    """
    if stereo is not None:
        if left is not None or right is not None:
            raise ValueError("give either stereo or left and right, not both")
        ears = load_stereo(stereo)
    elif left is not None and right is not None:
        ears = load_ears(left, right)
    else:
        raise ValueError("give both left and right ear files, or one stereo file")
    features = extract_features(
        ears[0], ears[1], SAMPLE_RATE, parts=parts, fps=fps, window=window, beat_pool=beat_pool,
        causal=causal,
    )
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
