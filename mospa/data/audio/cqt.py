"""chroma_cqt's constant-Q transform: librosa's CQT with the filter bank built once per tuning.

``librosa.cqt`` rebuilds its 252 wavelet filters (about 0.1 s) on every call, although they
depend only on the tuning estimate, which takes values on a 0.01-bin grid: both ears of a
recording, and every recording of the same source, usually share it. The functions here are
librosa 0.11's ``vqt`` loop for the recipe's settings (``intervals="equal"``, ``gamma=0``,
``filter_scale=1``, ``norm=1``, ``sparsity=0.01``, Hann, ``scale=True``, zero padding,
soxr_hq), statement for statement, with the per-octave filter FFTs cached
(:func:`_cqt_filter_bank`). The tests check the result against ``librosa.feature.chroma_cqt``
for equality. The causal CQT (:mod:`mospa.data.audio.causal`) reuses the filter frequencies.
"""

from __future__ import annotations

import functools

import librosa
import numpy as np
import scipy.sparse

from mospa.data.audio.kernels import _estimate_tuning
from mospa.data.audio.recipe import CQT_BINS_PER_OCTAVE, CQT_OCTAVES, HOP, N_FFT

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
