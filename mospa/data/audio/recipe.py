"""The recipe's definition: its constants, its parts and their columns, its options and its
frame rate.

What every other module of :mod:`mospa.data.audio` computes to: the sample rate, STFT size and
hop, the nine parts per ear and their dims (:data:`FEATURE_PARTS`, 1136 per ear), where each
part's columns sit in the two-ear vector (:func:`part_slices`), the recipe options
(:data:`WINDOWS`, :data:`BEAT_POOLS`, ``causal``: :func:`check_options`,
:func:`recipe_options`), the causal variant's constants, the 120 -> 30 fps step
(:func:`to_fps`), :class:`AudioError` and the check of an input signal.
"""

from __future__ import annotations

import types
from collections.abc import Iterable, Mapping

import librosa
import numpy as np
import scipy.signal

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

# The causal variant (``causal=True``; see mospa.data.audio.causal) ------------------------------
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


class AudioError(ValueError):
    """Audio that cannot be turned into features: unreadable, empty, wrong channels, ..."""


# --------------------------------------------------------------------------------------------
# Parts, columns, options, frame rate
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
# The input signal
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
