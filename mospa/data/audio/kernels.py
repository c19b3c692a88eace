"""The fast path's building blocks: exact, faster equivalents of single librosa steps.

The running median of HPSS (scipy's 1-D rank filter over rows laid end to end), both HPSS soft
masks in one pass and the masked spectra in cache-sized blocks, the tempogram's
autocorrelation over blocks of windows, the tuning estimate on the bins ``piptrack`` keeps,
per-ear STFT / ISTFT into shared outputs, and RMS / active. Each gives librosa's values bit for
bit (``tests/test_audio_features.py``); :mod:`mospa.data.audio.fastpath` and
:mod:`mospa.data.audio.causal` put them together.
"""

from __future__ import annotations

import librosa
import numpy as np
import scipy.fft
import scipy.ndimage

from mospa.data.audio.recipe import ACTIVE_THRESHOLD, HOP, N_FFT

try:  # piptrack's parabolic-shift helper, used by _estimate_tuning (private in librosa 0.11)
    from librosa.core.pitch import _parabolic_interpolation
except ImportError:  # pragma: no cover - a librosa without it falls back to estimate_tuning
    _parabolic_interpolation = None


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
