"""Reading audio files: the cut-off WAV check, checked reads that name the file, resampling
to the recipe's rate and matching the two ears' lengths."""

from __future__ import annotations

import os
import struct
from collections.abc import Callable
from pathlib import Path

import librosa
import numpy as np
import soundfile as sf

from mospa.data.audio.recipe import MAX_EAR_MISMATCH_S, SAMPLE_RATE, AudioError


def wav_truncation(path: str | os.PathLike) -> str | None:
    """Why a RIFF/WAVE file is cut off (its data chunk is shorter than its header says), or None.

    libsndfile reads such a file as the shorter clip it holds, silently; this reads the header.
    Files that are not RIFF/WAVE, and streamed headers whose data size is unset (0 or
    0xFFFFFFFF), are left to libsndfile."""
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


#: What :func:`read_audio_file` and :func:`check_samples` call to build the exception they raise:
#: ``fail(kind, detail)``, kind one of "missing" (detail None), "truncated" (detail:
#: :func:`wav_truncation`'s reason), "unreadable" (detail: libsndfile's exception), "empty"
#: (None) or "nonfinite" (detail: the number of NaN / inf samples).
Fail = Callable[[str, object], Exception]


def read_audio_file(path: Path, fail: Fail, *, chain: bool = True) -> tuple[np.ndarray, int]:
    """``(data, sr)`` of an audio file: float32 (n, channels), as ``soundfile.read`` gives it.

    A missing file, a cut-off WAV (:func:`wav_truncation`) or one libsndfile cannot read raises
    ``fail(kind, detail)`` (:data:`Fail`); the libsndfile error is its cause when ``chain``,
    else it is suppressed (``raise ... from None``)."""
    if not path.is_file():
        raise fail("missing", None)
    cut = wav_truncation(path)
    if cut:
        raise fail("truncated", cut)
    try:
        return sf.read(str(path), dtype="float32", always_2d=True)
    except Exception as exc:  # soundfile raises its own LibsndfileError / RuntimeError
        raise fail("unreadable", exc) from (exc if chain else None)


def check_samples(data: np.ndarray, fail: Fail) -> None:
    """Raise ``fail("empty", None)`` for a clip of 0 samples (axis 0), ``fail("nonfinite", count)``
    for one holding NaN or inf samples."""
    if data.shape[0] == 0:
        raise fail("empty", None)
    if not np.isfinite(data).all():
        raise fail("nonfinite", int(np.count_nonzero(~np.isfinite(data))))


#: The messages of :func:`_read`'s :class:`AudioError`, after the file's name.
_READ_ERRORS = {
    "missing": "audio file not found",
    "truncated": "{}",
    "unreadable": "cannot read audio ({})",
    "empty": "audio file is empty (0 samples)",
    "nonfinite": "contains {} NaN or inf sample(s)",
}


def _read(path: str | os.PathLike, channels: int, target_sr: int) -> np.ndarray:
    """Read ``path`` as float32 (channels, n) at ``target_sr``, with errors naming the file."""
    path = Path(path)

    def fail(kind: str, detail: object) -> AudioError:
        return AudioError(f"{path}: " + _READ_ERRORS[kind].format(detail))

    data, sr = read_audio_file(path, fail)
    found = data.shape[1]
    if found != channels:
        expected = "a mono ear file (1 channel)" if channels == 1 else "a stereo file (2 channels)"
        raise AudioError(f"{path}: expected {expected}, found {found} channel(s)")
    check_samples(data, fail)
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
