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
* ``causal`` (bool, default false): the causal variant (:mod:`mospa.data.audio.causal`), for live use.

Beats are a one-hot at 120 fps; by default :func:`to_fps` keeps every 4th frame, so at 30 fps
a beat survives only when its 120-fps frame index is a multiple of 4 (as in the release).

Where each piece lives (everything is re-exported here: ``from mospa.data.audio import X``):

* :mod:`~mospa.data.audio.recipe`: the recipe's constants, its parts and their columns, the
  options (window, beat pooling, causal) and the 120 -> 30 fps step;
* :mod:`~mospa.data.audio.reference`: :func:`reference_ear_features`, the plain librosa
  recipe (the baseline and the test oracle);
* :mod:`~mospa.data.audio.fastpath`: :func:`extract_features`, the fast path of the default
  recipe (and the entry to the causal one), built on
* :mod:`~mospa.data.audio.kernels` (exact, faster equivalents of librosa's STFT, HPSS, median,
  tempogram and tuning steps) and :mod:`~mospa.data.audio.cqt` (chroma_cqt's CQT with the
  filter bank cached);
* :mod:`~mospa.data.audio.causal`: the causal variant (``causal=True``), for live use;
* :mod:`~mospa.data.audio.wavfiles`: reading audio files (checked, resampled, ears matched);
* :mod:`~mospa.data.audio.feature_files`: features of audio files and the ``mospa features``
  command's writer.
"""

from __future__ import annotations

from mospa.data.audio import causal as _causal
from mospa.data.audio import cqt as _cqt
from mospa.data.audio import kernels as _kernels
from mospa.data.audio.fastpath import extract_features
from mospa.data.audio.feature_files import features_command, features_from_files
from mospa.data.audio.recipe import (
    ACTIVE_THRESHOLD,
    BEAT_POOLS,
    BEAT_TEMPO_WIN,
    CAUSAL_BEAT_PEAKS,
    CAUSAL_REF_WIN,
    CQT_BINS_PER_OCTAVE,
    CQT_OCTAVES,
    DELTA_WIDTH,
    EAR_DIMS,
    FEATURE_FPS,
    FEATURE_PARTS,
    HOP,
    HPSS_KERNEL,
    MAX_EAR_MISMATCH_S,
    N_CHROMA,
    N_FFT,
    N_MFCC,
    RECIPE_VERSION,
    SAMPLE_RATE,
    TEMPOGRAM_WIN,
    TOP_DB,
    WINDOWS,
    AudioError,
    check_options,
    feature_dims,
    normalize_parts,
    part_slices,
    recipe_options,
    to_fps,
)
from mospa.data.audio.reference import reference_ear_features
from mospa.data.audio.wavfiles import check_samples, load_ears, load_stereo, read_audio_file, wav_truncation

# The private steps the tests and benchmarks check one by one, under their old names. A test that
# patches one patches the module that calls it (``mospa.data.audio.fastpath._median_filter``).
_median_filter, _hpss_masks, _stft, _istft = _kernels._median_filter, _kernels._hpss_masks, _kernels._stft, _kernels._istft
_tempogram, _estimate_tuning = _kernels._tempogram, _kernels._estimate_tuning
_cqt_filter_bank, _cqt_magnitude = _cqt._cqt_filter_bank, _cqt._cqt_magnitude
_trailing_max, _trailing_median = _causal._trailing_max, _causal._trailing_median
_causal_cqt_magnitude = _causal._causal_cqt_magnitude

__all__ = [
    "ACTIVE_THRESHOLD",
    "AudioError",
    "BEAT_POOLS",
    "BEAT_TEMPO_WIN",
    "CAUSAL_BEAT_PEAKS",
    "CAUSAL_REF_WIN",
    "CQT_BINS_PER_OCTAVE",
    "CQT_OCTAVES",
    "DELTA_WIDTH",
    "EAR_DIMS",
    "FEATURE_FPS",
    "FEATURE_PARTS",
    "HOP",
    "HPSS_KERNEL",
    "MAX_EAR_MISMATCH_S",
    "N_CHROMA",
    "N_FFT",
    "N_MFCC",
    "RECIPE_VERSION",
    "SAMPLE_RATE",
    "TEMPOGRAM_WIN",
    "TOP_DB",
    "WINDOWS",
    "check_options",
    "check_samples",
    "extract_features",
    "feature_dims",
    "features_command",
    "features_from_files",
    "load_ears",
    "load_stereo",
    "normalize_parts",
    "part_slices",
    "read_audio_file",
    "recipe_options",
    "reference_ear_features",
    "to_fps",
    "wav_truncation",
]
