"""mospa.synth.sounds and mospa.synth.binaural: the sound side of the synthetic generator."""

from __future__ import annotations

import json
import math
import sys
import time

import numpy as np
import pytest
from scipy import signal as sps

from mospa.synth import binaural as B
from mospa.synth import sounds as S

SR = 30720


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


def _noise(seconds=2.0, seed=0, sr=SR):
    return np.random.default_rng(seed).standard_normal(int(seconds * sr))


def _band_power(x, lo, hi, sr=SR):
    f, p = sps.welch(x, sr, nperseg=2048)
    m = (f >= lo) & (f < hi)
    return float(p[m].sum())


def _ild_db(out, lo=20.0, hi=15000.0, sr=SR):
    """Left minus right level in dB within [lo, hi) Hz."""
    return 10 * math.log10(_band_power(out[0], lo, hi, sr) / _band_power(out[1], lo, hi, sr))


def _lag_seconds(a, b, sr=SR, max_lag=40):
    """How much later ``b`` is than ``a`` (cross-correlation peak, parabolic refinement)."""
    c = sps.correlate(b, a, mode="full", method="fft")
    lags = np.arange(-len(a) + 1, len(a))
    keep = np.abs(lags) <= max_lag
    c, lags = c[keep], lags[keep]
    k = int(np.argmax(c))
    y0, y1, y2 = c[k - 1], c[k], c[k + 1]
    return (lags[k] + 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)) / sr


def _centroid(x, sr=SR):
    f, p = sps.welch(x, sr, nperseg=2048)
    return float((f * p).sum() / p.sum())


def _at(azimuth_deg, distance=1.0, elevation_deg=0.0):
    return B.local_position(math.radians(azimuth_deg), math.radians(elevation_deg), distance)


# --------------------------------------------------------------------------------------------
# the registry and every class
# --------------------------------------------------------------------------------------------


def test_registry_and_tags():
    assert len(S.SOUND_CLASSES) >= 28
    for name, sc in S.SOUND_CLASSES.items():
        assert isinstance(sc, S.SoundClass) and sc.name == name and callable(sc.function)
        assert set(sc.tags) == set(S.TAG_NAMES) and all(isinstance(v, bool) for v in sc.tags.values())
        assert sc.description
    assert set(S.classes_with("rhythmic")) == {"music_beat", "music_melody"}
    assert {"explosion", "gunshot", "glass_break", "door_slam", "thunder"} <= set(S.classes_with("loud_sudden"))
    assert {"siren", "car_alarm", "smoke_alarm"} <= set(S.classes_with("alarming"))
    assert {"music_beat", "music_melody", "birds"} <= set(S.classes_with("pleasant"))
    assert "passing_vehicle" in S.classes_with("moving")
    # tags are a small vocabulary, not one class each: several plain classes carry none
    assert sum(not any(sc.tags.values()) for sc in S.SOUND_CLASSES.values()) >= 8
    with pytest.raises(ValueError):
        S.classes_with("scary")


@pytest.mark.parametrize("name", S.CLASS_NAMES)
def test_class_synthesises_fast_and_deterministic(name):
    sc = S.SOUND_CLASSES[name]
    sc(np.random.default_rng(0), SR, 1.0)  # warm caches
    t0 = time.perf_counter()
    y, info = sc(np.random.default_rng(7), SR, 8.0)
    elapsed = time.perf_counter() - t0
    assert elapsed < 0.25, f"{name} took {elapsed * 1e3:.0f} ms for 8 s"  # ~10-50 ms on one core
    assert y.shape == (8 * SR,) and y.dtype == np.float32
    assert np.isfinite(y).all()
    assert np.abs(y).max() == pytest.approx(1.0, abs=1e-5)
    assert np.sqrt(np.mean(y.astype(np.float64) ** 2)) > 0.01
    assert np.abs(y[: SR // 2]).max() > 0.005, "the first event should start early"
    json.dumps(info)  # plain metadata
    again, info2 = sc(np.random.default_rng(7), SR, 8.0)
    np.testing.assert_array_equal(y, again)
    assert info == info2
    other, _ = sc(np.random.default_rng(8), SR, 8.0)
    assert np.abs(other - y).max() > 0.05
    if sc.rhythmic:
        assert info["bpm"] in S.BPM_CHOICES
        np.testing.assert_allclose(np.diff(info["beat_times"]), 60.0 / info["bpm"], atol=1e-5)
    if name == "passing_vehicle":
        assert info["moving"] is True


def test_odd_lengths_and_low_sample_rate():
    for name, sc in S.SOUND_CLASSES.items():
        y, _ = sc(np.random.default_rng(3), 16000, 0.7)
        assert y.shape == (11200,) and np.isfinite(y).all() and np.abs(y).max() > 0, name


def _mfcc_stats(y, sr):
    import librosa

    m = librosa.feature.mfcc(y=y, sr=sr, n_mfcc=20, n_fft=1024, hop_length=256)
    return np.concatenate([m.mean(axis=1), m.std(axis=1)])


def test_classes_are_distinguishable_by_mfcc_statistics():
    """A nearest-centroid classifier on MFCC mean/std separates the classes (chance ~3 %)."""
    sr, dur, n_train, n_test = 16000, 2.0, 4, 2
    feats, labels = [], []
    for label, (name, sc) in enumerate(S.SOUND_CLASSES.items()):
        for k in range(n_train + n_test):
            y, _ = sc(np.random.default_rng(1000 * label + k), sr, dur)
            feats.append(_mfcc_stats(y, sr))
            labels.append(label)
    feats, labels = np.asarray(feats), np.asarray(labels)
    is_train = np.tile(np.arange(n_train + n_test) < n_train, len(S.SOUND_CLASSES))
    mu, sd = feats[is_train].mean(0), feats[is_train].std(0) + 1e-9
    z = (feats - mu) / sd
    centroids = np.stack([z[is_train & (labels == c)].mean(0) for c in range(len(S.SOUND_CLASSES))])
    dist = ((z[~is_train][:, None, :] - centroids[None]) ** 2).sum(-1)
    accuracy = float((dist.argmin(1) == labels[~is_train]).mean())
    assert accuracy >= 0.7, f"nearest-centroid accuracy {accuracy:.2f}"


@pytest.mark.parametrize("name,seed", [("music_beat", 0), ("music_beat", 1), ("music_beat", 2),
                                       ("music_melody", 0), ("music_melody", 1), ("music_melody", 2)])
def test_rhythmic_bpm_matches_beat_tracker(name, seed):
    import librosa

    sr = 22050
    y, info = S.make_clip(name, np.random.default_rng(seed), sr, total_duration=8.0, onset_s=0.5,
                          duration_s=7.5, peak_dbfs=-6.0)
    bpm = info["bpm"]
    assert info["beat_times"][0] == pytest.approx(0.5)
    assert all(0.5 <= b < 8.0 for b in info["beat_times"])
    tempo = float(np.atleast_1d(librosa.beat.beat_track(y=y, sr=sr)[0])[0])
    ratios = [tempo / (bpm * m) for m in (0.5, 1.0, 2.0)]
    assert any(abs(r - 1) <= 0.05 for r in ratios), f"tracker {tempo:.1f} vs info {bpm}"


# --------------------------------------------------------------------------------------------
# make_clip and envelope
# --------------------------------------------------------------------------------------------


def test_make_clip_places_sound_with_fades_and_absolute_times():
    rng = np.random.default_rng(5)
    y, info = S.make_clip("knocking", rng, SR, total_duration=10.0, onset_s=2.0, duration_s=5.0, peak_dbfs=-12.0)
    assert y.shape == (10 * SR,) and y.dtype == np.float32
    assert info["onset_s"] == 2.0 and info["offset_s"] == pytest.approx(7.0)
    assert info["gain"] == pytest.approx(10 ** (-12 / 20))
    assert np.abs(y[: 2 * SR]).max() == 0.0 and np.abs(y[7 * SR :]).max() == 0.0
    assert info["gain"] * 0.5 < np.abs(y).max() <= info["gain"] * 1.0001
    assert abs(y[2 * SR]) < 1e-6 and abs(y[7 * SR - 1]) < 1e-3 * info["gain"]  # faded ends
    assert info["event_times"] and all(2.0 <= e < 7.0 for e in info["event_times"])
    assert info["tags"] == S.SOUND_CLASSES["knocking"].tags and info["moving"] is False
    json.dumps(info)


def test_make_clip_random_draws_stay_in_range():
    onsets, levels = [], []
    for seed in range(40):
        name = S.CLASS_NAMES[seed % len(S.CLASS_NAMES)]
        y, info = S.make_clip(name, np.random.default_rng(seed), 8000, total_duration=10.0)
        assert y.shape == (80000,)
        assert 0.0 <= info["onset_s"] <= 3.0 and info["onset_s"] < info["offset_s"] <= 10.0
        assert info["offset_s"] - info["onset_s"] >= min(3.0, 10.0 - info["onset_s"]) - 1e-6
        assert -30.0 <= info["peak_dbfs"] <= -3.0
        assert np.abs(y).max() <= info["gain"] * 1.0001
        onsets.append(info["onset_s"])
        levels.append(info["peak_dbfs"])
    assert min(onsets) == 0.0 and max(onsets) > 1.5
    assert np.ptp(levels) > 15
    _, moving = S.make_clip("passing_vehicle", np.random.default_rng(0), 8000, 4.0)
    assert moving["moving"] is True and moving["params"]["moving"] is True
    with pytest.raises(KeyError):
        S.make_clip("unicorn", np.random.default_rng(0), 8000)


def test_envelope_rms_per_frame():
    sr, fps = 30720, 120
    t = np.arange(sr) / sr
    x = 0.5 * np.sin(2 * np.pi * 480 * t)  # whole periods per 256-sample frame
    x[sr // 2 :] = 0.0
    env = S.envelope(x, sr, fps)
    assert env.shape == (120,)
    np.testing.assert_allclose(env[:60], 0.5 / math.sqrt(2), rtol=1e-4)
    np.testing.assert_allclose(env[60:], 0.0, atol=1e-9)
    assert S.envelope(np.stack([x, 2 * x]), sr, fps).shape == (2, 120)
    assert S.envelope(x[:1000], sr, 30).shape == (1,)  # a short last frame is kept
    assert S.envelope(np.ones(sr + 1), sr, 30).shape == (31,)


# --------------------------------------------------------------------------------------------
# binaural: the pure formulas
# --------------------------------------------------------------------------------------------


def test_itd_formula():
    a_c = B.HEAD_RADIUS / B.SPEED_OF_SOUND
    assert B.itd_seconds(0.0) == 0.0
    assert B.itd_seconds(math.pi / 2) == pytest.approx(a_c * (math.pi / 2 + 1))
    assert B.itd_seconds(math.pi / 2) == pytest.approx(656e-6, abs=1e-6)
    assert B.itd_seconds(math.radians(30)) > 0 > B.itd_seconds(math.radians(-30))
    assert B.itd_seconds(math.radians(-50)) == pytest.approx(-B.itd_seconds(math.radians(50)))
    th = math.asin(math.sin(math.radians(70)) * math.cos(math.radians(40)))
    assert B.itd_seconds(math.radians(70), math.radians(40)) == pytest.approx(a_c * (th + math.sin(th)))
    # front/back symmetric (the cone of confusion), as Woodworth is
    assert B.itd_seconds(math.radians(150)) == pytest.approx(B.itd_seconds(math.radians(30)))


def test_head_shadow_filter_matches_analog_formula():
    fs = SR
    w0 = B.SPEED_OF_SOUND / B.HEAD_RADIUS
    assert B.shadow_alpha(0.0) == pytest.approx(2.0)
    assert B.shadow_alpha(B.THETA_MIN) == pytest.approx(B.ALPHA_MIN)
    for theta_deg in (0, 45, 90, 135, 150, 180):
        theta = math.radians(theta_deg)
        alpha = float(B.shadow_alpha(theta))
        b, a = B.head_shadow_coeffs(theta, fs)
        k = 2 * fs
        np.testing.assert_allclose(b * (2 * w0 + k), [2 * w0 + alpha * k, 2 * w0 - alpha * k])
        np.testing.assert_allclose(a * (2 * w0 + k), [2 * w0 + k, 2 * w0 - k])
        assert b.sum() / a.sum() == pytest.approx(1.0)  # DC gain 1
        assert (b[0] - b[1]) / (a[0] - a[1]) == pytest.approx(alpha)  # gain at Nyquist
        freqs = np.array([100.0, 1000.0, 3000.0, 8000.0])
        _, h = sps.freqz(b, a, worN=freqs, fs=fs)

        def analog(omega):
            s = 1j * omega
            return (1 + alpha * s / (2 * w0)) / (1 + s / (2 * w0))

        warped = 2 * fs * np.tan(np.pi * freqs / fs)  # the bilinear map, exact
        np.testing.assert_allclose(h, analog(warped), rtol=1e-9)
        low = freqs <= 3000  # without pre-warping: close below a few kHz
        np.testing.assert_allclose(20 * np.log10(np.abs(h[low])),
                                   20 * np.log10(np.abs(analog(2 * np.pi * freqs[low]))), atol=0.5)
    # vectorised over angles
    b, a = B.head_shadow_coeffs(np.radians([0.0, 90.0, 150.0]), fs)
    assert b.shape == (3, 2) and a.shape == (3, 2)


def test_fractional_delay_is_accurate():
    x = sps.sosfilt(sps.butter(8, 0.4 * SR, fs=SR, output="sos"), _noise(0.5))
    n = len(x)
    f = np.fft.rfftfreq(4 * n)
    for d in (3.3, -2.75, 0.5, 0.0):
        exact = np.fft.irfft(np.fft.rfft(x, 4 * n) * np.exp(-2j * np.pi * f * d), 4 * n)[:n]
        got = B.fractional_delay(x, d)
        inner = slice(200, n - 200)
        err = np.sqrt(np.mean((got - exact)[inner] ** 2) / np.mean(exact[inner] ** 2))
        assert err < 0.01, (d, err)  # up to 0.4 fs, whatever the fraction
        np.testing.assert_allclose(B.fractional_delay(x, np.full(n, d)), got, atol=1e-9)
    # a plain 4-point interpolation (no oversampling) is visibly worse: the test can fail
    coarse = B.fractional_delay(x, 0.5, oversample=1)
    exact = np.fft.irfft(np.fft.rfft(x, 4 * n) * np.exp(-2j * np.pi * f * 0.5), 4 * n)[:n]
    assert np.sqrt(np.mean((coarse - exact)[200:-200] ** 2) / np.mean(exact[200:-200] ** 2)) > 0.03


def test_to_local_for_a_turned_head():
    yaw = math.radians(90)  # head turned to face world +x
    rot = np.array([[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0], [-math.sin(yaw), 0, math.cos(yaw)]])
    np.testing.assert_allclose(B.to_local([5, 1.6, 0], [0, 1.6, 0], rot), [0, 0, 5], atol=1e-12)
    np.testing.assert_allclose(B.to_local([0, 1.6, -2], [0, 1.6, 0], rot), [2, 0, 0], atol=1e-12)
    many = B.to_local(np.tile([5, 1.6, 0], (4, 1)), np.zeros((4, 3)), np.tile(rot, (4, 1, 1)))
    assert many.shape == (4, 3)
    az, el, r = B.direction_angles(_at(40, 3.0, 10))
    assert (math.degrees(az), math.degrees(el), r) == pytest.approx((40, 10, 3.0))


# --------------------------------------------------------------------------------------------
# binaural: rendered cues
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def noise():
    return _noise(2.0)


@pytest.mark.parametrize("az", [30, 60, 90, 120, -30, -60, -90, -120])
def test_louder_ear_matches_source_side(noise, az):
    out = B.render_binaural(noise, SR, _at(az, 2.0))
    assert out.shape == (2, len(noise)) and out.dtype == np.float32
    ild = _ild_db(out, 1000, 10000)
    assert np.sign(ild) == np.sign(az) and abs(ild) > 3.0, ild
    # ITD: the near ear leads
    lag = _lag_seconds(out[0], out[1])
    assert np.sign(lag) == np.sign(az)


def test_cues_at_45_degrees(noise):
    out = B.render_binaural(noise, SR, _at(45))
    assert 6.0 <= _ild_db(out, 2000, 8000) <= 15.0
    assert _ild_db(out, 50, 300) < 1.5  # low frequencies pass around the head
    lag = _lag_seconds(out[0], out[1])  # the right ear lags
    assert 0.3e-3 <= lag <= 0.5e-3
    centre = B.render_binaural(noise, SR, _at(0))
    assert abs(_ild_db(centre)) < 1e-6 and abs(_lag_seconds(centre[0], centre[1])) < 5e-6


def test_click_reaches_the_near_ear_first():
    click = np.zeros(4096)
    click[1000] = 1.0
    for az, first in ((90, 0), (-90, 1)):
        out = B.render_binaural(click, SR, _at(az))
        onset = [int(np.argmax(np.abs(ch) > 0.2 * np.abs(ch).max())) for ch in out]
        assert onset[first] < onset[1 - first]
        expected = B.itd_seconds(math.radians(90)) * SR
        assert abs(onset[1 - first] - onset[first] - expected) <= 3


def test_front_and_back_differ_in_brightness(noise):
    front = B.render_binaural(noise, SR, _at(30))
    back = B.render_binaural(noise, SR, _at(150))
    c_front, c_back = _centroid(front.sum(0)), _centroid(back.sum(0))
    assert c_back < 0.85 * c_front
    # same lateral angle: same low-frequency levels and ITD, only the rear shelf differs
    assert abs(_ild_db(front, 50, 300) - _ild_db(back, 50, 300)) < 0.2
    assert _lag_seconds(front[0], front[1]) == pytest.approx(_lag_seconds(back[0], back[1]), abs=2e-5)


def test_distance_gain(noise):
    near = B.render_binaural(noise, SR, _at(20, 1.0))
    far = B.render_binaural(noise, SR, _at(20, 4.0))
    diff = 10 * math.log10(np.mean(near.astype(float) ** 2) / np.mean(far.astype(float) ** 2))
    assert diff == pytest.approx(20 * math.log10(4), abs=0.1)
    touching = B.render_binaural(noise, SR, _at(20, 0.01))
    assert np.abs(touching).max() == pytest.approx(np.abs(near).max() * 10, rel=1e-3)


def test_moving_source_left_to_right(noise):
    x = np.concatenate([noise, noise])  # 4 s
    frames = int(4 * B.CONTROL_FPS)
    path = np.stack([np.linspace(3, -3, frames), np.zeros(frames), np.ones(frames)], axis=1)
    out = B.render_binaural(x, SR, path)
    quarter = len(x) // 4
    assert _ild_db(out[:, :quarter], 1000, 10000) > 4
    assert _ild_db(out[:, -quarter:], 1000, 10000) < -4
    env = S.envelope(out, SR, 30)
    ild = 20 * np.log10((env[0] + 1e-9) / (env[1] + 1e-9))
    assert np.sign(ild[5]) != np.sign(ild[-5])


def test_dynamic_path_equals_static_for_a_constant_trajectory(noise):
    p = _at(-70, 1.7, 15)
    static = B.render_binaural(noise, SR, p)
    path = np.tile(p, (240, 1))
    path[-1] += 1e-9  # defeats the fast path
    dynamic = B.render_binaural(noise, SR, path)
    np.testing.assert_allclose(dynamic, static, atol=1e-4 * np.abs(static).max())


def test_fast_rotation_is_click_free():
    f = 500.0
    t = np.arange(2 * SR) / SR
    x = np.sin(2 * np.pi * f * t)
    frames = np.arange(int(2 * B.CONTROL_FPS)) / B.CONTROL_FPS
    az = 2 * np.pi * frames  # one full turn a second
    path = np.stack([np.sin(az), np.zeros_like(az), np.cos(az)], axis=1)
    out = B.render_binaural(x, SR, path).astype(np.float64)
    inner = out[:, 200:-200]
    curvature = np.abs(np.diff(inner, 2, axis=1)).max(axis=1)
    bound = (2 * np.pi * f / SR) ** 2 * np.abs(inner).max(axis=1)
    assert (curvature < 1.5 * bound).all(), curvature / bound


def test_bad_positions_are_rejected():
    with pytest.raises(ValueError):
        B.render_binaural(np.zeros(100), SR, np.zeros((4, 2)))
    with pytest.raises(ValueError):
        B.render_binaural(np.zeros(100), SR, [np.nan, 0, 1])
    silent = B.render_binaural(np.ones(100), SR, [0.0, 0.0, 0.0])  # at the head centre: finite
    assert np.isfinite(silent).all()


# --------------------------------------------------------------------------------------------
# binaural: optional KEMAR HRTF
# --------------------------------------------------------------------------------------------


def test_hrtf_without_the_extra_explains_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "slab", None)  # makes `import slab` raise ImportError
    B._kemar_table.cache_clear()
    with pytest.raises(ImportError, match=r"mospa\[hrtf\]"):
        B.render_binaural_hrtf(np.zeros(100), SR, [1.0, 0.0, 1.0])
    B._kemar_table.cache_clear()


def _fake_slab(sr=44100, taps=64):
    """A stand-in for PyPI slab's KEMAR set: 5-degree ring of simple two-tap HRIRs."""
    import types

    az = np.arange(0, 360, 5.0)
    vertical_polar = np.stack([az, np.zeros_like(az), np.full_like(az, 1.4)], axis=1)
    data = []
    for a in np.radians(az):
        ir = np.zeros((taps, 2))
        shift = int(round(B.itd_seconds(a) * sr / 2))
        ir[20 - shift, 0] = 1.0 + 0.8 * math.sin(a)  # azimuth 90 = left, as in SOFA
        ir[20 + shift, 1] = 1.0 - 0.8 * math.sin(a)
        data.append(types.SimpleNamespace(data=ir))
    hrtf = types.SimpleNamespace(sources=types.SimpleNamespace(vertical_polar=vertical_polar), data=data,
                                 samplerate=sr)
    module = types.ModuleType("slab")
    module.HRTF = types.SimpleNamespace(kemar=lambda: hrtf)
    return module


def test_hrtf_block_rendering_with_a_stand_in_set(monkeypatch, noise):
    monkeypatch.setitem(sys.modules, "slab", _fake_slab())
    B._kemar_table.cache_clear()
    try:
        for az in (60, -60):
            out = B.render_binaural_hrtf(noise, SR, _at(az, 2.0))
            assert out.shape == (2, len(noise)) and out.dtype == np.float32
            assert np.sign(_ild_db(out)) == np.sign(az) and np.sign(_lag_seconds(out[0], out[1])) == np.sign(az)
        front = B.render_binaural_hrtf(noise, SR, _at(0, 1.0))  # unit gain straight ahead
        np.testing.assert_allclose(front[:, 2000:-2000].std(axis=1), noise.std(), rtol=0.05)
        frames = int(2 * B.CONTROL_FPS)
        path = np.stack([np.linspace(3, -3, frames), np.zeros(frames), np.ones(frames)], axis=1)
        moving = B.render_binaural_hrtf(noise, SR, path)
        quarter = len(noise) // 4
        assert _ild_db(moving[:, :quarter]) > 3 and _ild_db(moving[:, -quarter:]) < -3
        assert np.isfinite(moving).all()
    finally:
        B._kemar_table.cache_clear()


def test_hrtf_rendering_matches_the_source_side(noise):
    reason = "optional extra: pip install 'mospa[hrtf]' (slab imports sounddevice, which needs PortAudio)"
    try:
        pytest.importorskip("slab", reason=reason)
    except OSError:  # sounddevice without the PortAudio library
        pytest.skip(reason)
    for az in (60, -60):
        out = B.render_binaural_hrtf(noise, SR, _at(az))
        assert out.shape == (2, len(noise)) and np.isfinite(out).all()
        assert np.sign(_ild_db(out, 1000, 10000)) == np.sign(az)
