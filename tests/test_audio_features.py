"""The audio feature recipe: the fast extractor against the plain librosa reference and
against the release's extractor (rebuilt here call by call), the recipe options, the layout
helpers and the loaders.

The reference runs HPSS with scipy's n-d median filter (about 0.35 s per ear for these
2.5-s clips), so its results are computed once per module. librosa's numba code (the beat
tracker) compiles once per venv and caches next to librosa's own files, inside the venv.
"""

from __future__ import annotations

import os
from pathlib import Path

import librosa
import numpy as np
import pytest
import scipy.signal
import soundfile as sf

from mospa.data import audio as A

SR = A.SAMPLE_RATE
DURATION = 2.5

# silence has no pitched bins: librosa warns while estimating the tuning (both paths do)
pytestmark = pytest.mark.filterwarnings("ignore:Trying to estimate tuning:UserWarning")

# Largest |fast - reference| allowed per part. The fast path performs the same float
# operations as librosa, so on one machine the two are bit-identical (0 difference); these
# bounds leave room only for the last bits of the FFT / BLAS arithmetic. mfcc is in dB-like
# units (hundreds), the chroma, tempogram and rms parts are in [0, 1], onset in dB steps.
TOLERANCE = {
    "mfcc": 1e-3,
    "mfcc_delta": 1e-3,
    "chroma_cqt": 1e-5,
    "chroma_stft": 1e-5,
    "onset": 1e-4,
    "tempogram": 1e-5,
    "beats": 0.0,  # one-hot: must match exactly (HPSS is exact, so the envelope is too)
    "rms": 1e-6,
    "active": 0.0,
}


def _time(seconds: float = DURATION) -> np.ndarray:
    return np.arange(int(seconds * SR)) / SR


def _tone(freq: float, amp: float = 0.3) -> np.ndarray:
    return (amp * np.sin(2 * np.pi * freq * _time())).astype(np.float32)


def _clicks(rate_hz: float, amp: float = 0.8, offset: int = 0) -> np.ndarray:
    y = np.zeros(int(DURATION * SR), dtype=np.float32)
    y[offset :: int(SR / rate_hz)] = amp
    return y


def _noise(seed: int, amp: float = 0.1) -> np.ndarray:
    return (amp * np.random.default_rng(seed).standard_normal(int(DURATION * SR))).astype(
        np.float32
    )


def _signals() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    silence = np.zeros(int(DURATION * SR), dtype=np.float32)
    tone = _tone(440.0)
    clicks = _clicks(2.0)
    return {
        "silence": (silence, silence),
        # the same tone at both ears, the right one quieter and 0.5 ms later (binaural-like)
        "tone": (tone, 0.5 * np.roll(tone, 15)),
        "clicks": (clicks, clicks),
        "noise": (_noise(0), _noise(1, amp=0.05)),
        "different": (
            _tone(261.6, 0.2) + _noise(2, 0.02),
            _clicks(3.0, 0.6, offset=500) + _tone(1500.0, 0.05) + _noise(3, 0.01),
        ),
    }


SIGNALS = _signals()


def _both_ears(ear_fn, names=SIGNALS) -> dict[str, np.ndarray]:
    """name -> ``[left | right]`` of a per-ear function at 120 fps, trimmed to the shorter."""
    memo: dict[int, np.ndarray] = {}

    def ear(y: np.ndarray) -> np.ndarray:
        if id(y) not in memo:
            memo[id(y)] = ear_fn(y)
        return memo[id(y)]

    out = {}
    for name in names:
        lf, rf = (ear(y) for y in SIGNALS[name])
        n = min(len(lf), len(rf))
        out[name] = np.concatenate([lf[:n], rf[:n]], axis=1)
    return out


def _release_ear(y: np.ndarray) -> np.ndarray:
    """One ear as the release's extractor computes it, one librosa call per part, with the
    callable ``scipy.signal.windows.hann`` wherever the release passes its window. Written
    out here, independently of mospa.data.audio, as the oracle of the default recipe."""
    hann = scipy.signal.windows.hann
    kw = dict(n_fft=2048, hop_length=256, window=hann)
    mel = librosa.feature.melspectrogram(y=y, sr=SR, **kw)
    mfcc = librosa.feature.mfcc(S=librosa.power_to_db(mel, ref=np.max))
    mfcc_delta = librosa.feature.delta(mfcc, width=3)
    harm, perc = librosa.effects.hpss(y, **kw)
    chroma_cqt = librosa.feature.chroma_cqt(y=harm, sr=SR, n_octaves=7, hop_length=256)
    chroma_stft = librosa.feature.chroma_stft(y=harm, sr=SR, **kw)
    onset = librosa.onset.onset_strength(y=perc, sr=SR, aggregate=np.median, **kw)
    tempogram = librosa.feature.tempogram(
        onset_envelope=onset, sr=SR, hop_length=256, win_length=int(8.9 * SR / 256), window=hann
    )
    _, beat_frames = librosa.beat.beat_track(onset_envelope=onset, sr=SR, hop_length=256)
    beats = np.zeros(len(onset))
    beats[beat_frames] = 1
    magnitude, _ = librosa.magphase(librosa.stft(y=y, **kw))
    rms = librosa.feature.rms(S=magnitude, frame_length=2048, hop_length=256)
    rows = [mfcc, mfcc_delta, chroma_cqt, chroma_stft, onset[None], tempogram, beats[None],
            rms, rms > 0.01]
    n = min(r.shape[-1] for r in rows)
    return np.concatenate([r[:, :n] for r in rows]).T.astype(np.float32)


RELEASE_SIGNALS = ("clicks", "noise", "different")


@pytest.fixture(scope="module")
def reference():
    """name -> both ears' reference features at 120 fps, (frames, 2272), default window."""
    return _both_ears(lambda y: A.reference_ear_features(y, SR))


@pytest.fixture(scope="module")
def reference_periodic():
    return _both_ears(lambda y: A.reference_ear_features(y, SR, window="periodic"))


@pytest.fixture(scope="module")
def release():
    """name -> the release's features at 30 fps: every 4th 120-fps frame of every part."""
    return {k: v[::4] for k, v in _both_ears(_release_ear, RELEASE_SIGNALS).items()}


@pytest.fixture(scope="module")
def fast():
    """name -> extract_features at 120 fps (beats survive; at 30 fps most are dropped)."""
    return {name: A.extract_features(l, r, fps=120) for name, (l, r) in SIGNALS.items()}


def _assert_parts_close(got: np.ndarray, ref: np.ndarray, label: str) -> None:
    assert got.dtype == np.float32 and ref.dtype == np.float32
    assert got.shape == ref.shape, label
    for part, (left, right) in A.part_slices().items():
        for ear, cols in (("left", left), ("right", right)):
            diff = np.max(np.abs(got[:, cols].astype(np.float64) - ref[:, cols]))
            assert diff <= TOLERANCE[part], f"{label} {ear} {part}: max |diff| {diff:g}"


# --------------------------------------------------------------------------------------------
# fast == reference
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(SIGNALS))
def test_fast_equals_reference(name, reference, fast):
    n_frames = int(DURATION * SR) // A.HOP + 1
    assert reference[name].shape == (n_frames, 2272)
    _assert_parts_close(fast[name], reference[name], f"{name} @120fps")
    # the dataset's 30 fps: every 4th frame from frame 0, on both sides
    at30 = A.extract_features(*SIGNALS[name])
    assert at30.shape == ((n_frames + 3) // 4, 2272)
    _assert_parts_close(at30, A.to_fps(reference[name], 30), f"{name} @30fps")


@pytest.mark.parametrize("name", RELEASE_SIGNALS)
def test_default_recipe_equals_the_release(name, release):
    """The defaults (symmetric window, plain decimation of every part, beats included) give
    the release's numbers: within float32 rounding (the tolerances), in fact bit for bit."""
    got = A.extract_features(*SIGNALS[name])
    _assert_parts_close(got, release[name], f"{name} vs release")
    np.testing.assert_array_equal(got, release[name])


def test_periodic_window_is_not_the_release(release):
    """The check above can fail: librosa's default (periodic) window misses the release's
    MFCC delta and onset by far more than the tolerances."""
    got = A.extract_features(*SIGNALS["different"], window="periodic")
    want = release["different"]
    slices = A.part_slices()
    for part in ("mfcc_delta", "onset"):
        diff = max(np.abs(got[:, s] - want[:, s]).max() for s in slices[part])
        assert diff > 10 * TOLERANCE[part], part


@pytest.mark.parametrize("window", list(A.WINDOWS))
def test_fast_is_bit_identical(window, reference, reference_periodic, fast):
    """Stronger than the tolerances: the fast path performs librosa's own float operations in
    the same order, so the bits agree, under either window. A failure here with the tolerance
    tests passing means a replica drifted from librosa (e.g. after a librosa upgrade)."""
    for name in ("different", "clicks"):
        if window == "symmetric":
            got, want = fast[name], reference[name]
        else:
            got = A.extract_features(*SIGNALS[name], fps=120, window="periodic")
            want = reference_periodic[name]
        np.testing.assert_array_equal(got, want)
    # the two windows do give different numbers (the option is not a no-op)
    assert not np.array_equal(reference["different"], reference_periodic["different"])


def test_hpss_ignores_its_window_argument():
    """librosa.effects.hpss takes ``window`` and does not use it, so the release's HPSS ran
    with librosa's default window and the fast path does the same. If a librosa release
    starts honouring it, this fails and the fast path's HPSS window needs the option."""
    y = SIGNALS["different"][0]
    kw = dict(n_fft=A.N_FFT, hop_length=A.HOP)
    sym = librosa.effects.hpss(y, window=scipy.signal.windows.hann, **kw)
    per = librosa.effects.hpss(y, **kw)
    np.testing.assert_array_equal(sym[0], per[0])
    np.testing.assert_array_equal(sym[1], per[1])


def test_signals_exercise_every_part(reference):
    """Guard against a vacuous comparison: the clips give non-trivial values in each part."""
    slices = A.part_slices()
    full = np.concatenate([reference[n] for n in SIGNALS if n != "silence"])
    for part, (left, right) in slices.items():
        cols = np.concatenate([full[:, left], full[:, right]], axis=1)
        assert np.ptp(cols) > 0, part
    beats = reference["clicks"][:, slices["beats"][0]]
    assert beats.sum() >= 3  # the 2 Hz click train has beats (every 60 frames)
    silent = reference["silence"]
    assert not silent[:, slices["beats"][0]].any()
    assert not silent[:, slices["active"][0]].any()


def test_rejected_shortcuts_exceed_the_tolerance():
    """The shortcuts the fast path does not take would fail the comparison above."""
    left, right = SIGNALS["different"]
    ears = np.stack([left, right])
    spec = A._stft(ears)
    magnitude, phase = librosa.magphase(spec)
    mask_harm, mask_perc = A._hpss_masks(
        A._median_filter(magnitude, A.HPSS_KERNEL, -1),
        A._median_filter(magnitude, A.HPSS_KERNEL, -2),
    )
    harm = (magnitude * mask_harm) * phase
    y_harm = A._istft(harm, ears.shape[-1])
    # chroma_stft on |H|^2 instead of the STFT of the harmonic waveform
    exact = librosa.feature.chroma_stft(y=y_harm[0], sr=SR, n_fft=A.N_FFT, hop_length=A.HOP)
    shortcut = librosa.feature.chroma_stft(S=np.abs(harm[0]) ** 2, sr=SR)
    assert np.max(np.abs(exact - shortcut)) > 100 * TOLERANCE["chroma_stft"]
    # onset from the mel spectrogram of |P|^2 instead of the percussive waveform
    perc = (magnitude * mask_perc) * phase
    y_perc = A._istft(perc, ears.shape[-1])
    exact = librosa.onset.onset_strength(
        y=y_perc[1], sr=SR, n_fft=A.N_FFT, hop_length=A.HOP, aggregate=np.median
    )
    mel = librosa.power_to_db(librosa.feature.melspectrogram(S=np.abs(perc[1]) ** 2, sr=SR))
    shortcut = librosa.onset.onset_strength(
        S=mel, sr=SR, n_fft=A.N_FFT, hop_length=A.HOP, aggregate=np.median
    )
    assert np.max(np.abs(exact - shortcut)) > 100 * TOLERANCE["onset"]
    # power_to_db(ref=np.max) over both ears instead of per ear shifts the quieter ear's mfcc
    mel = librosa.feature.melspectrogram(S=magnitude**2, sr=SR)
    per_ear = librosa.feature.mfcc(S=librosa.power_to_db(mel[1], ref=np.max), n_mfcc=20)
    both = librosa.feature.mfcc(S=librosa.power_to_db(mel, ref=np.max), n_mfcc=20)[1]
    assert np.max(np.abs(per_ear - both)) > 100 * TOLERANCE["mfcc"]


def test_fast_helpers_match_librosa_exactly():
    rng = np.random.default_rng(7)
    x = rng.random((2, 40, 57), dtype=np.float32) ** 3
    import scipy.ndimage

    for axis, size in ((-1, (1, 1, 31)), (-2, (1, 31, 1))):
        np.testing.assert_array_equal(
            A._median_filter(x, 31, axis), scipy.ndimage.median_filter(x, size=size, mode="reflect")
        )
    short = x[..., :9]  # shorter than the filter's half-width: the fallback path
    np.testing.assert_array_equal(
        A._median_filter(short, 31, -1),
        scipy.ndimage.median_filter(short, size=(1, 1, 31), mode="reflect"),
    )
    harm, perc = x[0], x[1]
    mh, mp = A._hpss_masks(harm.copy(), perc.copy())
    np.testing.assert_array_equal(mh, librosa.util.softmask(harm, perc * 1.0, power=2.0))
    np.testing.assert_array_equal(mp, librosa.util.softmask(perc, harm * 1.0, power=2.0))
    onset = rng.random((2, 300), dtype=np.float32)
    np.testing.assert_array_equal(
        A._tempogram(onset, A.TEMPOGRAM_WIN),
        librosa.feature.tempogram(
            onset_envelope=onset, sr=SR, hop_length=A.HOP, win_length=A.TEMPOGRAM_WIN
        ),
    )
    for bpo in (12, 36):
        for trial in range(5):
            S = rng.random((1025, 50), dtype=np.float32) ** (2 + trial)
            assert A._estimate_tuning(S, SR, bpo) == librosa.estimate_tuning(
                S=S, sr=SR, bins_per_octave=bpo
            )
    y = SIGNALS["different"][0]
    for tuning in (0.0, -0.2, 0.31):
        np.testing.assert_array_equal(
            A._cqt_magnitude(y, SR, tuning),
            np.abs(
                librosa.cqt(
                    y, sr=SR, hop_length=A.HOP, n_bins=252, bins_per_octave=36, tuning=tuning
                )
            ),
        )


# --------------------------------------------------------------------------------------------
# layout
# --------------------------------------------------------------------------------------------


def test_dims_and_slices():
    assert list(A.FEATURE_PARTS) == [
        "mfcc", "mfcc_delta", "chroma_cqt", "chroma_stft", "onset", "tempogram", "beats",
        "rms", "active",
    ]
    assert A.TEMPOGRAM_WIN == 1068
    assert A.feature_dims(ears=1) == A.EAR_DIMS == 1136
    assert A.feature_dims() == 2272
    slices = A.part_slices()
    assert slices["mfcc"] == (slice(0, 20), slice(1136, 1156))
    assert slices["tempogram"] == (slice(65, 1133), slice(1201, 2269))
    assert slices["active"] == (slice(1135, 1136), slice(2271, 2272))
    covered = np.zeros(2272, dtype=int)
    for left, right in slices.values():
        covered[left] += 1
        covered[right] += 1
    assert (covered == 1).all()
    assert A.feature_dims(["rms", "mfcc"]) == 2 * 21
    assert A.part_slices("rms,mfcc") == {
        "mfcc": (slice(0, 20), slice(21, 41)),
        "rms": (slice(20, 21), slice(41, 42)),
    }
    assert A.part_slices(["onset"], ears=1) == {"onset": (slice(0, 1),)}
    assert isinstance(A.RECIPE_VERSION, str) and A.RECIPE_VERSION


def test_unknown_or_empty_part_is_rejected():
    with pytest.raises(ValueError, match="valid parts are") as info:
        A.normalize_parts(["mfcc", "spectral_flux"])
    assert "spectral_flux" in str(info.value) and "tempogram" in str(info.value)
    with pytest.raises(ValueError, match="valid parts"):
        A.extract_features(*SIGNALS["tone"], parts=["mfccs"])
    with pytest.raises(ValueError):
        A.normalize_parts([])


def test_part_selection_order_and_values(fast):
    left, right = SIGNALS["different"]
    full = fast["different"]
    wanted = ("tempogram", "active", "mfcc", "chroma_cqt", "mfcc")  # any order, duplicates
    got = A.extract_features(left, right, parts=wanted, fps=120)
    names = A.normalize_parts(wanted)
    assert names == ("mfcc", "chroma_cqt", "tempogram", "active")
    assert got.shape == (full.shape[0], A.feature_dims(names))
    full_slices, sub_slices = A.part_slices(), A.part_slices(names)
    for name in names:
        for ear in range(2):
            np.testing.assert_array_equal(
                got[:, sub_slices[name][ear]], full[:, full_slices[name][ear]]
            )


def test_unneeded_parts_are_not_computed(monkeypatch):
    def fail(*args, **kwargs):
        raise AssertionError("HPSS computed for parts that do not need it")

    monkeypatch.setattr("mospa.data.audio.fastpath._median_filter", fail)  # where extract_features calls it
    got = A.extract_features(*SIGNALS["noise"], parts=("mfcc", "mfcc_delta", "rms", "active"))
    assert got.shape[1] == 2 * 42


def test_to_fps():
    x = np.arange(10)[:, None]
    np.testing.assert_array_equal(A.to_fps(x, 30)[:, 0], [0, 4, 8])
    np.testing.assert_array_equal(A.to_fps(x, 120), x)
    with pytest.raises(ValueError):
        A.to_fps(x, 50)
    left, right = SIGNALS["clicks"]
    at120 = A.extract_features(left, right, parts="rms", fps=120)
    np.testing.assert_array_equal(A.extract_features(left, right, parts="rms"), at120[::4])


def test_bad_signals():
    tone = SIGNALS["tone"][0]
    with pytest.raises(A.AudioError, match="length"):
        A.extract_features(tone, tone[:-300])
    with pytest.raises(ValueError, match="sr="):
        A.extract_features(tone, tone, sr=44100)
    bad = tone.copy()
    bad[5] = np.nan
    with pytest.raises(A.AudioError, match="NaN"):
        A.extract_features(tone, bad)


# --------------------------------------------------------------------------------------------
# loaders
# --------------------------------------------------------------------------------------------


def _write(path: Path, data: np.ndarray, sr: int = SR, subtype: str = "PCM_16") -> Path:
    sf.write(str(path), data, sr, subtype=subtype)
    return path


def test_load_ears_and_stereo(tmp_path):
    left, right = (x[: SR // 2] for x in SIGNALS["different"])
    lp, rp = _write(tmp_path / "a_l.wav", left, subtype="FLOAT"), _write(
        tmp_path / "a_r.wav", right, subtype="FLOAT"
    )
    ears = A.load_ears(lp, rp)
    assert ears.dtype == np.float32 and ears.shape == (2, SR // 2)
    np.testing.assert_array_equal(ears, np.stack([left, right]))
    sp = _write(tmp_path / "st.wav", np.stack([left, right], axis=1), subtype="FLOAT")
    np.testing.assert_array_equal(A.load_stereo(sp), ears)
    # a small mismatch (5 ms) is trimmed to the shorter ear
    rp2 = _write(tmp_path / "b_r.wav", right[: SR // 2 - int(0.005 * SR)], subtype="FLOAT")
    assert A.load_ears(lp, rp2).shape == (2, SR // 2 - int(0.005 * SR))


@pytest.mark.parametrize(
    "case", ["missing", "empty", "stereo_as_ear", "mono_as_stereo", "mismatch", "nan", "garbage"]
)
def test_loader_errors_name_the_file(tmp_path, case):
    good = _write(tmp_path / "good_l.wav", SIGNALS["tone"][0][:SR])
    if case == "missing":
        bad, call = tmp_path / "nowhere_r.wav", lambda p: A.load_ears(good, p)
        match = "not found"
    elif case == "empty":
        bad = _write(tmp_path / "empty_r.wav", np.zeros(0, dtype=np.float32))
        call, match = (lambda p: A.load_ears(good, p)), "empty"
    elif case == "stereo_as_ear":
        bad = _write(tmp_path / "two_r.wav", np.zeros((SR, 2), dtype=np.float32))
        call, match = (lambda p: A.load_ears(good, p)), "mono"
    elif case == "mono_as_stereo":
        bad, call, match = good, A.load_stereo, "stereo"
    elif case == "mismatch":
        bad = _write(tmp_path / "long_r.wav", np.zeros(SR + int(0.011 * SR), dtype=np.float32))
        call, match = (lambda p: A.load_ears(good, p)), "differ"
    elif case == "nan":
        data = np.zeros(SR, dtype=np.float32)
        data[100] = np.nan
        bad = _write(tmp_path / "nan_r.wav", data, subtype="FLOAT")
        call, match = (lambda p: A.load_ears(good, p)), "NaN"
    else:
        bad = tmp_path / "garbage_r.wav"
        bad.write_bytes(b"this is not a wav file")
        call, match = (lambda p: A.load_ears(good, p)), "cannot read"
    with pytest.raises(A.AudioError, match=match) as info:
        call(bad)
    assert bad.name in str(info.value)
    assert isinstance(info.value, ValueError)


def test_resampled_file_gives_the_same_frame_count(tmp_path):
    seconds = 2.0
    t = np.arange(int(seconds * 44100)) / 44100
    y44 = (0.3 * np.sin(2 * np.pi * 440 * t)).astype(np.float32)
    t30 = np.arange(int(seconds * SR)) / SR
    y30 = (0.3 * np.sin(2 * np.pi * 440 * t30)).astype(np.float32)
    p44 = [_write(tmp_path / f"44_{e}.wav", y44, 44100, "FLOAT") for e in "lr"]
    p30 = [_write(tmp_path / f"30_{e}.wav", y30, SR, "FLOAT") for e in "lr"]
    ears44 = A.load_ears(*p44)
    assert ears44.dtype == np.float32 and abs(ears44.shape[1] - len(y30)) <= 1
    f44 = A.features_from_files(*p44, parts="rms", fps=120)
    f30 = A.features_from_files(*p30, parts="rms", fps=120)
    assert abs(len(f44) - len(f30)) <= 1
    # same tone, same level: the resampled RMS matches away from the edges
    np.testing.assert_allclose(f44[10:-10, 0], f30[10 : len(f44) - 10, 0], rtol=1e-2)


def test_features_command_writes_atomically(tmp_path, fast):
    left, right = SIGNALS["different"]
    lp = _write(tmp_path / "x_l.wav", left, subtype="FLOAT")
    rp = _write(tmp_path / "x_r.wav", right, subtype="FLOAT")
    out = tmp_path / "feats" / "x.npy"
    got = A.features_command(lp, rp, None, out, None)
    np.testing.assert_array_equal(np.load(out), got)
    np.testing.assert_array_equal(got, A.to_fps(fast["different"], 30, A.FEATURE_PARTS))
    assert sorted(os.listdir(out.parent)) == ["x.npy"]  # no temporary file left behind
    sp = _write(tmp_path / "x_st.wav", np.stack([left, right], axis=1), subtype="FLOAT")
    out2 = tmp_path / "x_st.npy"
    got2 = A.features_command(None, None, sp, out2, ["rms", "mfcc"])
    assert np.load(out2).shape == (got.shape[0], 42)
    np.testing.assert_array_equal(got2, np.load(out2))
    with pytest.raises(ValueError):
        A.features_command(lp, rp, sp, out, None)
    with pytest.raises(ValueError):
        A.features_command(lp, None, None, out, None)


def test_beat_pool_max_keeps_every_beat():
    """beat_pool="max": a beat on any of the four 120-fps frames of a 30-fps frame is kept;
    the default (the release) decimates the beats like every other part."""
    parts = ("onset", "beats")
    x = np.zeros((16, A.feature_dims(parts)), np.float32)
    sl = A.part_slices(parts)["beats"]
    x[5, sl[0]] = 1.0  # left-ear beat on 120-fps frame 5 -> 30-fps frame 1
    x[14, sl[1]] = 1.0  # right-ear beat on frame 14 -> 30-fps frame 3
    x[8, sl[1]] = 1.0  # right-ear beat on frame 8, a multiple of 4: kept either way
    x[6, 0] = 7.0  # onset column: plain decimation, frame 6 is dropped
    y = A.to_fps(x, 30, parts, beat_pool="max")
    assert y[:, sl[0]].ravel().tolist() == [0, 1, 0, 0]
    assert y[:, sl[1]].ravel().tolist() == [0, 0, 1, 1]
    assert y[:, 0].tolist() == [0, 0, 0, 0]
    for plain in (A.to_fps(x, 30), A.to_fps(x, 30, parts)):
        np.testing.assert_array_equal(plain, x[::4])
        assert plain[:, sl[1]].ravel().tolist() == [0, 0, 1, 0]
    with pytest.raises(ValueError, match="parts"):
        A.to_fps(x, 30, beat_pool="max")


def test_beat_pool_on_tracked_beats(fast):
    """On the beat tracker's own beats: the default keeps those on a multiple of 4 (so some
    are lost), max keeps them all, and no other column depends on the option."""
    beats = A.part_slices()["beats"]
    other = np.ones(A.feature_dims(), bool)
    for ear_cols in beats:
        other[ear_cols] = False
    for name in ("clicks", "different"):
        at120 = fast[name]
        plain = A.extract_features(*SIGNALS[name])
        pooled = A.extract_features(*SIGNALS[name], beat_pool="max")
        np.testing.assert_array_equal(plain, at120[::4])
        np.testing.assert_array_equal(pooled, A.to_fps(at120, 30, A.FEATURE_PARTS, "max"))
        np.testing.assert_array_equal(plain[:, other], pooled[:, other])
        for ear_cols in beats:
            assert int(pooled[:, ear_cols].sum()) == int(at120[:, ear_cols].sum()) > 0
    # the click train's beats all fall on 120-fps frames 4k + 1: the release loses every one
    clicks = A.extract_features(*SIGNALS["clicks"])
    assert not any(clicks[:, cols].any() for cols in beats)


def test_unknown_recipe_options_are_rejected():
    tone = SIGNALS["tone"]
    with pytest.raises(ValueError, match="symmetric"):
        A.extract_features(*tone, window="hamming")
    with pytest.raises(ValueError, match="decimate"):
        A.extract_features(*tone, beat_pool="mean")
    with pytest.raises(ValueError, match="periodic"):
        A.reference_ear_features(tone[0], window="hann")


def test_recipe_options_from_the_config():
    from omegaconf import OmegaConf

    from mospa.config.schema import DataConfig

    cfg = OmegaConf.structured(DataConfig)
    assert A.recipe_options(cfg) == {"window": "symmetric", "beat_pool": "decimate"}
    assert A.recipe_options(None) == A.recipe_options(cfg)
    cfg.features.window, cfg.features.beat_pool = "periodic", "max"
    assert A.recipe_options(cfg) == {"window": "periodic", "beat_pool": "max"}
    cfg.features.beat_pool = "sum"
    with pytest.raises(ValueError, match="beat_pool"):
        A.recipe_options(cfg)


def test_cache_key_changes_with_the_options(tmp_path):
    from mospa.data.cache import cache_key
    from mospa.data.layout import SequenceFiles

    left, right = SIGNALS["noise"]
    seq = SequenceFiles(
        id="s", split="train", left=_write(tmp_path / "s_l.wav", left, subtype="FLOAT"),
        right=_write(tmp_path / "s_r.wav", right, subtype="FLOAT"), motion=tmp_path / "s.npz",
        audio_id="s", genre=0,
    )
    parts = list(A.FEATURE_PARTS)
    keys = {
        (w, b): cache_key(seq, parts, 30, window=w, beat_pool=b)
        for w in A.WINDOWS for b in A.BEAT_POOLS
    }
    assert len(set(keys.values())) == 4
    assert cache_key(seq, parts, 30) == keys[("symmetric", "decimate")]
    with pytest.raises(ValueError):
        cache_key(seq, parts, 30, window="rect")


def test_evaluator_records_the_options():
    """The evaluator's recorded recipe holds the options, and an evaluator made under other
    options is refused with the key to set."""
    from types import SimpleNamespace

    from omegaconf import OmegaConf

    from mospa.config.schema import DataConfig
    from mospa.evaluation.evaluator.model import EvaluatorError, check_compatible, data_meta

    cfg = OmegaConf.structured(DataConfig)
    dm = SimpleNamespace(data_cfg=cfg, audio_dim=2272, fingerprint="f", root="r")
    meta = data_meta(dm)
    assert (meta["feature_window"], meta["beat_pool"]) == ("symmetric", "decimate")
    assert meta["recipe_version"] == A.RECIPE_VERSION
    assert check_compatible(dict(meta), dm) == meta
    cfg.features.window = "periodic"
    with pytest.raises(EvaluatorError, match=r"data\.features\.window"):
        check_compatible(dict(meta), dm)
    cfg.features.window, cfg.features.beat_pool = "symmetric", "max"
    with pytest.raises(EvaluatorError, match=r"data\.features\.beat_pool"):
        check_compatible(dict(meta), dm)


# --------------------------------------------------------------------------------------------
# the causal variant (causal=True)
# --------------------------------------------------------------------------------------------


def _bursts(seed: int, tones: tuple[float, float]) -> np.ndarray:
    """Noise bursts of random onsets, lengths and levels over two tones that start and stop
    mid-clip, and a faint noise floor: something changes in every part all the time."""
    rng = np.random.default_rng(seed)
    n = int(DURATION * SR)
    t = np.arange(n) / SR
    y = 0.2 * np.sin(2 * np.pi * tones[0] * t) * (t > 0.4)
    y += 0.1 * np.sin(2 * np.pi * tones[1] * t) * (t < 1.7)
    for start in rng.integers(0, n - 3000, 8):
        length = int(rng.integers(500, 3000))
        y[start : start + length] += rng.uniform(0.2, 0.8) * rng.standard_normal(length)
    y += 0.005 * rng.standard_normal(n)
    return y.astype(np.float32)


BURSTS = (_bursts(11, (261.6, 880.0)), _bursts(12, (392.0, 1500.0)))
#: Prefix lengths (samples), none on a frame boundary (a multiple of HOP).
PREFIXES = (int(0.9 * SR) + 77, int(1.6 * SR) + 131, int(2.2 * SR) + 201)
#: Look-ahead allowed past the end of a frame (half an STFT window, 33 ms).
LOOKAHEAD = A.N_FFT // 2


def _settled_frames(n: int) -> int:
    """Frames of a prefix y[:n] whose end (t * HOP + N_FFT // 2) lies LOOKAHEAD or more
    samples before n: the frames a causal recipe must already give as in the whole signal."""
    return (n - A.N_FFT // 2 - LOOKAHEAD) // A.HOP + 1


def _prefix_mismatches(causal: bool, parts=None) -> dict[str, float]:
    """part -> worst relative |prefix - whole| over PREFIXES and both ears, for the parts whose
    settled prefix frames are not those of the whole signal (tolerance 1e-5 of the part's
    largest value; exact for the one-hot and threshold parts)."""
    whole = A.extract_features(*BURSTS, fps=120, parts=parts, causal=causal)
    bad: dict[str, float] = {}
    for n in PREFIXES:
        prefix = A.extract_features(*(y[:n] for y in BURSTS), fps=120, parts=parts, causal=causal)
        k = _settled_frames(n)
        assert 0 < k < len(prefix) <= len(whole)
        for part, cols in A.part_slices(parts).items():
            for c in cols:
                got, want = prefix[:k, c].astype(np.float64), whole[:k, c]
                scale = max(float(np.abs(want).max()), 1e-12)
                err = float(np.abs(got - want).max()) / scale
                limit = 0.0 if part in ("beats", "active") else 1e-5
                if err > limit:
                    bad[part] = max(bad.get(part, 0.0), err)
    return bad


def test_causal_prefix_gives_the_first_frames():
    """The defining property: with causal=True the features of y[:n] are the first frames of
    the features of y, for every frame that ends at least 1024 samples before n, in every part
    (at three prefix lengths, none a multiple of the hop)."""
    assert _prefix_mismatches(causal=True) == {}


def test_default_recipe_fails_the_prefix_property():
    """The check above has teeth: the default recipe's clip-wide dB reference (mfcc), centred
    HPSS and top_db clip (onset) and centred window (tempogram) change the settled frames of a
    prefix far beyond the tolerance."""
    parts = ("mfcc", "onset", "tempogram")
    bad = _prefix_mismatches(causal=False, parts=parts)
    assert set(bad) == set(parts), bad
    assert min(bad.values()) > 1e-3, bad


@pytest.fixture(scope="module")
def causal():
    """name -> extract_features(causal=True) at 120 fps, for two of the test signals."""
    names = ("different", "clicks")
    return {n: A.extract_features(*SIGNALS[n], fps=120, causal=True) for n in names}


def test_causal_shapes_match_the_default(causal, fast):
    """Same frames, parts and dims per part as the default, at 120 and 30 fps and for a part
    selection; rms and active are the default's (per-frame already), bit for bit; the other
    parts are not a copy of the default's."""
    slices = A.part_slices()
    for name, got in causal.items():
        want = fast[name]
        assert got.shape == want.shape == (int(DURATION * SR) // A.HOP + 1, 2272)
        assert got.dtype == np.float32 and np.isfinite(got).all()
        for part, cols in slices.items():
            for c in cols:
                assert got[:, c].shape == want[:, c].shape, part
                if part in ("rms", "active"):
                    np.testing.assert_array_equal(got[:, c], want[:, c])
    for part in ("mfcc", "chroma_cqt", "chroma_stft", "onset", "tempogram"):
        assert not np.allclose(causal["different"][:, slices[part][0]],
                               fast["different"][:, slices[part][0]], atol=1e-3), part
    beats = causal["clicks"][:, slices["beats"][0]][:, 0]
    # the 2-Hz clicks at samples 15360 k: a beat on the first frame whose window holds each
    # (frame 60 k - 3, 4 frames before librosa's delayed onset envelope peaks)
    assert np.flatnonzero(beats).tolist() == [57, 117, 177, 237]
    parts = ("mfcc_delta", "chroma_cqt", "beats")
    sub = A.extract_features(*SIGNALS["different"], parts=parts, causal=True)
    assert sub.shape == (len(causal["different"][::4]), A.feature_dims(parts))
    full_slices = A.part_slices()
    for part, cols in A.part_slices(parts).items():
        for ear, c in enumerate(cols):
            want = causal["different"][::4, full_slices[part][ear]]
            np.testing.assert_array_equal(sub[:, c], want)


def test_causal_option_in_the_config_and_refused_values():
    """data.features.causal reaches recipe_options (and so the cache key and extract_features);
    at its default it is left out, so the default recipe's options are unchanged; a value that
    is not a bool is refused, naming the option."""
    from types import SimpleNamespace

    from omegaconf import OmegaConf

    from mospa.config.schema import DataConfig

    cfg = OmegaConf.structured(DataConfig)
    assert cfg.features.causal is False
    default = A.recipe_options(cfg)
    assert default == {"window": "symmetric", "beat_pool": "decimate"}
    cfg.features.causal = True
    on = A.recipe_options(cfg)
    assert on == {"window": "symmetric", "beat_pool": "decimate", "causal": True} != default
    tone = [y[: SR // 2] for y in SIGNALS["different"]]
    np.testing.assert_array_equal(A.extract_features(*tone, **on),
                                  A.extract_features(*tone, causal=True))
    for bad in ("false", 1):  # a string or number is refused, not read as its truth value
        features = SimpleNamespace(window="symmetric", beat_pool="decimate", causal=bad)
        with pytest.raises(ValueError, match="causal must be true or false"):
            A.recipe_options(SimpleNamespace(features=features))
    with pytest.raises(ValueError, match="causal must be true or false"):
        A.extract_features(*tone, causal="yes")


def test_causal_helpers_match_what_they_stand_for():
    """The causal steps against independent oracles: the trailing median / maximum against a
    loop over the windows, the causal tempogram against librosa's ``center=False`` tempogram
    (whose window starts at the frame) of the envelope delayed by a window, and the causal CQT
    against librosa's CQT on a steady tone (the same filters, applied as trailing windows)."""
    rng = np.random.default_rng(3)
    x = rng.random((2, 5, 80), dtype=np.float32)
    med, top = A._trailing_median(x, 31), A._trailing_max(x, 31)
    zeros = np.concatenate([np.zeros((2, 5, 30), np.float32), x], axis=-1)
    for t in (0, 7, 30, 79):
        np.testing.assert_array_equal(med[..., t], np.median(zeros[..., t : t + 31], axis=-1))
        np.testing.assert_array_equal(top[..., t], x[..., max(0, t - 30) : t + 1].max(axis=-1))
    onset = rng.random((2, 300), dtype=np.float32)
    win = A.TEMPOGRAM_WIN
    np.testing.assert_allclose(
        A._tempogram(onset, win, causal=True),
        librosa.feature.tempogram(
            onset_envelope=np.pad(onset, [(0, 0), (win - 1, 0)]), sr=SR, hop_length=A.HOP,
            win_length=win, center=False,
        ),
        rtol=0, atol=1e-12,
    )
    for freq in (65.0, 440.0, 3000.0):  # octaves decimated 5, 3 and 0 times
        y = _tone(freq)
        n_frames = len(y) // A.HOP + 1
        got = A._causal_cqt_magnitude(y, SR, n_frames)
        want = np.abs(librosa.cqt(y, sr=SR, hop_length=A.HOP, n_bins=252, bins_per_octave=36,
                                  tuning=0.0))
        # after the longest filter (1.6 s) has filled: frame 250 ends at 2.08 s; librosa's
        # steady frame 150 (1.25 s, clear of both ends)
        # (within 1 % of the peak: librosa's soxr octaves come out 0.7 % louder than the FIR's)
        assert got.shape == want.shape
        assert np.abs(got[:, 250] - want[:, 150]).max() <= 0.01 * want[:, 150].max(), freq
        assert np.argmax(got[:, 250]) == np.argmax(want[:, 150])
        assert not got[:, 0].any()  # frame 0 sees only the silence before the clip
