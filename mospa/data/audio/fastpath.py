"""The fast path: :func:`extract_features`, both ears' features of the default recipe (or, with
``causal=True``, of the causal one, :mod:`mospa.data.audio.causal`).

Two implementations of the same numbers (this one and :mod:`mospa.data.audio.reference`):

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

"""

from __future__ import annotations

from collections.abc import Iterable

import librosa
import numpy as np

from mospa.data.audio.causal import _ears_features_causal
from mospa.data.audio.cqt import _chroma_cqt
from mospa.data.audio.kernels import (
    _estimate_tuning,
    _hpss_spectra,
    _istft,
    _median_filter,
    _rms_parts,
    _stft,
    _tempogram,
)
from mospa.data.audio.recipe import (
    _HARMONIC_PARTS,
    _MEL_PARTS,
    _ONSET_PARTS,
    _RMS_PARTS,
    BEAT_TEMPO_WIN,
    DELTA_WIDTH,
    HOP,
    HPSS_KERNEL,
    N_CHROMA,
    N_FFT,
    N_MFCC,
    SAMPLE_RATE,
    TEMPOGRAM_WIN,
    WINDOWS,
    AudioError,
    _check_signal,
    _frame_step,
    check_options,
    normalize_parts,
    to_fps,
)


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

    ``causal=True`` computes the causal variant instead (:mod:`mospa.data.audio.causal`): the same parts,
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
