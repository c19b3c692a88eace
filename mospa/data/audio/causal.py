"""The causal variant of the recipe (``causal=True``): frame t sees the audio up to the end of
frame t, plus 1024 samples.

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

No librosa oracle: librosa's HPSS, tempogram, beat tracker, CQT and dB conversion are all
centred or clip-global, so there is no librosa call that gives these numbers. The tests check
the defining property instead: the features of a prefix of a signal are the first frames of
the features of the whole signal. :func:`mospa.data.audio.extract_features` calls
:func:`_ears_features_causal` for ``causal=True``.
"""

from __future__ import annotations

import functools

import librosa
import numpy as np
import scipy.ndimage
import scipy.signal

from mospa.data.audio.cqt import _CQT_BINS, _relative_bandwidth
from mospa.data.audio.kernels import _hpss_spectra, _istft, _median_filter, _rms_parts, _stft, _tempogram
from mospa.data.audio.recipe import (
    _HARMONIC_PARTS,
    _MEL_PARTS,
    _ONSET_PARTS,
    _RMS_PARTS,
    CAUSAL_BEAT_PEAKS,
    CAUSAL_REF_WIN,
    CQT_BINS_PER_OCTAVE,
    CQT_OCTAVES,
    HOP,
    HPSS_KERNEL,
    N_FFT,
    N_MFCC,
    TEMPOGRAM_WIN,
    TOP_DB,
    WINDOWS,
)

#: Causal anti-alias lowpass of the causal CQT's octave decimation (31 taps, linear phase:
#: 15 samples of delay at the rate it runs at; passband flat far above the next octave).
_DECIMATE_FIR = scipy.signal.firwin(31, 0.45)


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
    """:func:`mospa.data.audio.fastpath._ears_features` for ``causal=True`` (see the module docstring): one STFT per ear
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
