"""Render a mono source at a (possibly moving) position to the listener's two ears.

Spherical-head model (REFERENCE section 8):

- interaural time difference: Woodworth, ``(a / c) (theta + sin theta)`` with
  ``theta = arcsin(sin(azimuth) cos(elevation))``; each ear is shifted by half of it (the near
  ear earlier, the far ear later), so the head centre keeps the source's timing;
- head shadow per ear: Brown & Duda's one-pole/one-zero filter
  ``H(s) = (1 + alpha s / (2 w0)) / (1 + s / (2 w0))``, ``w0 = c / a``, with ``alpha`` from the
  angle between the source and that ear's axis (DC gain 1, high-frequency gain ``alpha``:
  2 facing the ear, 0.1 at 150 degrees);
- a rear shelf shared by both ears: the same filter shape with high-frequency gain
  ``10 ** (-rear_db * back / 20)``, ``back = max(0, -cos(angle from the front))``, so a source
  behind sounds darker than its mirror image in front (the head shadow alone cannot tell them
  apart);
- distance gain ``1 / max(r, 0.1)``; optional propagation delay ``r / c`` (Doppler for a moving
  source; off by default so the audio stays aligned with the motion frames).

Coordinates: the listener's local frame, Y up, +x toward the listener's LEFT, facing +z.
Azimuth ``atan2(x, z)`` is positive to the left; the left ear's axis is +x, the right ear's -x.
A turning or walking head is handled by the caller passing per-frame local positions
(:func:`to_local` maps world positions into that frame).

Time-varying rendering is exact and click-free without block switching: both first-order
shelves are written as ``y = g x + (1 - g) LP(x)`` with a fixed low-pass ``LP``, so only the
per-sample mixing weight ``g(t)`` changes (for a constant ``g`` this is exactly the bilinear
filter of :func:`head_shadow_coeffs`). The ITD is a per-sample fractional delay (4x polyphase
upsampling, then 4-point Lagrange interpolation).

``render_binaural_hrtf`` uses the MIT KEMAR HRTF shipped in PyPI ``slab`` (``mospa[hrtf]``).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy import signal as sps

from mospa.body import source_frame

HEAD_RADIUS = 0.0875  # m
SPEED_OF_SOUND = 343.0  # m/s
ALPHA_MIN = 0.1
THETA_MIN = math.radians(150.0)
MIN_DISTANCE = 0.1  # m, distance gain is 1 / max(r, MIN_DISTANCE)
REAR_DB = 10.0  # high-frequency attenuation of the rear shelf straight behind the head
REAR_CORNER_HZ = 1500.0  # corner of the rear shelf's pole
CONTROL_FPS = 120.0  # default rate of per-frame source positions
OVERSAMPLE = 4  # fractional delays interpolate a 4x band-limited upsampled copy


# --------------------------------------------------------------------------------------------
# geometry and the pure formulas
# --------------------------------------------------------------------------------------------


def direction_angles(source_local) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(azimuth, elevation, distance)`` of local positions ``(..., 3)``; radians, metres.

    Azimuth ``atan2(x, z)`` (positive to the left, 0 straight ahead, +-pi behind), elevation
    ``atan2(y, hypot(x, z))``.
    """
    p = np.asarray(source_local, dtype=np.float64)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    return source_frame.azimuth(p), np.arctan2(y, np.hypot(x, z)), np.sqrt(x * x + y * y + z * z)


def local_position(azimuth, elevation=0.0, distance=1.0) -> np.ndarray:
    """Inverse of :func:`direction_angles`: local ``(..., 3)`` positions from angles (radians)."""
    az, el, r = np.broadcast_arrays(np.asarray(azimuth, float), np.asarray(elevation, float),
                                    np.asarray(distance, float))
    return np.stack([r * np.cos(el) * np.sin(az), r * np.sin(el), r * np.cos(el) * np.cos(az)], axis=-1)


def to_local(source_world, head_position, head_rotation) -> np.ndarray:
    """World positions into the head's local frame: ``R^T (p - h)``.

    ``head_rotation`` ``(3, 3)`` or ``(n, 3, 3)`` maps local to world (its columns are the
    head's local axes in world coordinates); ``source_world`` and ``head_position`` are
    ``(3,)`` or ``(n, 3)``.
    """
    return source_frame.to_body(source_world, head_rotation, head_position)


def itd_seconds(azimuth, elevation=0.0, head_radius: float = HEAD_RADIUS,
                speed_of_sound: float = SPEED_OF_SOUND):
    """Woodworth ITD in seconds, ``(a / c)(theta + sin theta)``,
    ``theta = arcsin(sin(azimuth) cos(elevation))`` (radians).

    Positive for a source on the left (+x): the left ear leads, the right ear lags by this much.
    Zero straight ahead, about 656 us at 90 degrees.
    """
    s = np.clip(np.sin(azimuth) * np.cos(elevation), -1.0, 1.0)
    theta = np.arcsin(s)
    return head_radius / speed_of_sound * (theta + np.sin(theta))


def shadow_alpha(theta, alpha_min: float = ALPHA_MIN, theta_min: float = THETA_MIN):
    """Brown-Duda ``alpha(theta) = (1 + alpha_min/2) + (1 - alpha_min/2) cos(theta/theta_min pi)``;
    ``theta`` is the angle (radians) between the source direction and the ear's axis."""
    theta = np.asarray(theta, dtype=np.float64)
    return (1.0 + alpha_min / 2.0) + (1.0 - alpha_min / 2.0) * np.cos(theta / theta_min * np.pi)


def _shelf_coeffs(gain_hf, corner_rad_s: float, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear transform (K = 2 fs) of ``(1 + g s / wc) / (1 + s / wc)``; ``a[0] == 1``."""
    g = np.asarray(gain_hf, dtype=np.float64)
    k = 2.0 * fs
    norm = corner_rad_s + k
    b = np.stack([corner_rad_s + g * k, corner_rad_s - g * k], axis=-1) / norm
    a = np.array([1.0, (corner_rad_s - k) / norm])
    return b, np.broadcast_to(a, b.shape).copy()


def head_shadow_coeffs(theta, fs: float, head_radius: float = HEAD_RADIUS,
                       speed_of_sound: float = SPEED_OF_SOUND) -> tuple[np.ndarray, np.ndarray]:
    """Digital Brown-Duda head-shadow filter ``(b, a)`` for ear angle ``theta`` (radians).

    ``w0 = c / a``, ``K = 2 fs``, ``b = [2 w0 + alpha K, 2 w0 - alpha K]``,
    ``a = [2 w0 + K, 2 w0 - K]``, both divided by ``2 w0 + K`` so ``a[0] == 1``. DC gain 1,
    gain ``alpha(theta)`` at Nyquist. ``theta`` may be an array: ``b`` and ``a`` are then
    ``theta.shape + (2,)``.
    """
    w0 = speed_of_sound / head_radius
    return _shelf_coeffs(shadow_alpha(theta), 2.0 * w0, fs)


def rear_gain(source_local, rear_db: float = REAR_DB) -> np.ndarray:
    """High-frequency gain of the rear shelf: 1 in front, ``10 ** (-rear_db / 20)`` straight behind."""
    p = np.asarray(source_local, dtype=np.float64)
    r = np.linalg.norm(p, axis=-1)
    back = np.clip(-p[..., 2] / np.maximum(r, 1e-12), 0.0, 1.0)
    return 10.0 ** (-rear_db * back / 20.0)


def rear_shelf_coeffs(gain_hf, fs: float, corner_hz: float = REAR_CORNER_HZ):
    """Digital rear low-pass shelf ``(b, a)``: DC gain 1, high-frequency gain ``gain_hf``."""
    return _shelf_coeffs(gain_hf, 2.0 * np.pi * corner_hz, fs)


def ear_angles(source_local) -> tuple[np.ndarray, np.ndarray]:
    """Angles (radians) between the source direction and the left (+x) / right (-x) ear axes."""
    p = np.asarray(source_local, dtype=np.float64)
    r = np.linalg.norm(p, axis=-1)
    ux = np.where(r > 1e-12, p[..., 0] / np.maximum(r, 1e-12), 0.0)
    ux = np.clip(ux, -1.0, 1.0)
    return np.arccos(ux), np.arccos(-ux)


# --------------------------------------------------------------------------------------------
# rendering
# --------------------------------------------------------------------------------------------


def _lagrange_weights(frac):
    """4-point (cubic) Lagrange weights for taps at -1, 0, 1, 2 and fraction ``frac`` in [0, 1)."""
    f = frac
    return (-f * (f - 1) * (f - 2) / 6.0, (f + 1) * (f - 1) * (f - 2) / 2.0,
            -(f + 1) * f * (f - 2) / 2.0, (f + 1) * f * (f - 1) / 6.0)


def _upsample(x: np.ndarray, factor: int) -> np.ndarray:
    return sps.resample_poly(x, factor, 1) if factor > 1 else x


def _delay_upsampled(xu: np.ndarray, factor: int, n: int, delay) -> np.ndarray:
    """``y[m] = x(m - delay[m])`` for ``m < n`` from ``xu``, ``x`` upsampled by ``factor``."""
    d = np.asarray(delay, dtype=np.float64)
    pad = int(np.ceil(np.max(np.abs(d)) * factor)) + 4
    xp = np.concatenate([np.zeros(pad), xu, np.zeros(pad + factor)])
    pos = (np.arange(n) - d) * factor
    if d.ndim == 0:  # one fraction for all samples: strided slices instead of gathers
        start = np.floor(-float(d) * factor)
        w = _lagrange_weights(-float(d) * factor - start)
        base = pad + int(start)
        stop = base + factor * (n - 1) + 1
        return sum(wk * xp[base + k - 1 : stop + k - 1 : factor] for k, wk in enumerate(w))
    i = np.floor(pos)
    w = _lagrange_weights(pos - i)
    idx = i.astype(np.int64) + pad
    return w[0] * xp[idx - 1] + w[1] * xp[idx] + w[2] * xp[idx + 1] + w[3] * xp[idx + 2]


def fractional_delay(x: np.ndarray, delay, oversample: int = OVERSAMPLE) -> np.ndarray:
    """``y[n] = x(n - delay[n])``; ``delay`` in samples, a scalar or one value per sample, may be
    negative (an advance); zero outside ``x``.

    ``x`` is upsampled ``oversample`` times (polyphase, ``scipy.signal.resample_poly``) and read
    with 4-point Lagrange interpolation: errors stay below about -45 dB up to 0.45 fs, whatever
    the fraction, so a changing delay does not modulate the treble (plain cubic interpolation
    loses ~7 dB at 0.4 fs for a half-sample fraction).
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    return _delay_upsampled(_upsample(x, oversample), oversample, len(x), delay)


def _as_positions(source_local) -> np.ndarray:
    p = np.asarray(source_local, dtype=np.float64)
    if p.ndim == 1:
        p = p[None]
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"source_local must be (3,) or (n_frames, 3), got shape {np.shape(source_local)}")
    if not np.isfinite(p).all():
        raise ValueError("source_local holds non-finite values")
    return p


def _frames_to_samples(p: np.ndarray, fps: float, n: int, sr: int) -> np.ndarray:
    """Linear interpolation of frames ``(m >= 2, 3)`` at ``fps`` to ``n`` samples (ends held)."""
    u = np.clip(np.arange(n) * (fps / sr), 0.0, len(p) - 1.0)
    i = np.minimum(u.astype(np.int64), len(p) - 2)
    w = (u - i)[:, None]
    return p[i] * (1.0 - w) + p[i + 1] * w


def render_binaural_static(mono, sr: int, source_local, *, rear_db: float = REAR_DB,
                           distance_gain: bool = True, propagation_delay: bool = False,
                           head_radius: float = HEAD_RADIUS,
                           speed_of_sound: float = SPEED_OF_SOUND) -> np.ndarray:
    """Fast path for a fixed local position ``(3,)``: one delay and one 2nd-order filter per ear.

    Same output as :func:`render_binaural` with a constant trajectory. Returns ``(2, n)``
    float32 ``[left, right]``.
    """
    p = _as_positions(source_local)[0]
    x = np.asarray(mono, dtype=np.float64).reshape(-1)
    az, el, r = direction_angles(p)
    itd = float(itd_seconds(az, el, head_radius, speed_of_sound)) if r > 1e-12 else 0.0
    base = r / speed_of_sound if propagation_delay else 0.0
    th_l, th_r = ear_angles(p)
    b_rear, a_rear = rear_shelf_coeffs(rear_gain(p, rear_db), sr)
    gain = 1.0 / max(r, MIN_DISTANCE) if distance_gain else 1.0
    xu = _upsample(x, OVERSAMPLE)
    out = np.empty((2, len(x)), dtype=np.float32)
    for ch, (delay, theta) in enumerate(((base - itd / 2, th_l), (base + itd / 2, th_r))):
        b_hs, a_hs = head_shadow_coeffs(theta, sr, head_radius, speed_of_sound)
        b, a = np.convolve(b_hs, b_rear), np.convolve(a_hs, a_rear)
        ear = _delay_upsampled(xu, OVERSAMPLE, len(x), delay * sr)
        out[ch] = gain * sps.lfilter(b, a, ear)
    return out


def render_binaural(mono, sr: int, source_local, fps: float = CONTROL_FPS, *,
                    rear_db: float = REAR_DB, distance_gain: bool = True,
                    propagation_delay: bool = False, head_radius: float = HEAD_RADIUS,
                    speed_of_sound: float = SPEED_OF_SOUND) -> np.ndarray:
    """Render ``mono`` ``(n,)`` at ``source_local`` to ``(2, n)`` float32 ``[left, right]``.

    ``source_local`` is a static ``(3,)`` position or per-frame positions ``(n_frames, 3)`` in
    the listener's local frame at ``fps`` frames a second (frame ``i`` at ``i / fps`` s; held
    before the first and after the last frame). Positions are linearly interpolated to every
    sample; ITD, both ears' head shadow, the rear shelf and the distance gain follow them per
    sample. A constant trajectory takes the static fast path.
    """
    p = _as_positions(source_local)
    kw = dict(rear_db=rear_db, distance_gain=distance_gain, propagation_delay=propagation_delay,
              head_radius=head_radius, speed_of_sound=speed_of_sound)
    if len(p) == 1 or np.all(p == p[0]):
        return render_binaural_static(mono, sr, p[0], **kw)
    x = np.asarray(mono, dtype=np.float64).reshape(-1)
    n = len(x)
    pos = _frames_to_samples(p, fps, n, sr)
    r = np.sqrt(np.einsum("ij,ij->i", pos, pos))
    safe = np.maximum(r, 1e-12)
    ux = np.clip(np.where(r > 1e-12, pos[:, 0] / safe, 0.0), -1.0, 1.0)
    uz = np.where(r > 1e-12, pos[:, 2] / safe, 1.0)
    # Woodworth ITD from the lateral angle: sin(az) cos(el) is exactly ux
    theta = np.arcsin(ux)
    itd = head_radius / speed_of_sound * (theta + ux)
    base = r / speed_of_sound if propagation_delay else 0.0
    beta = 10.0 ** (-rear_db * np.clip(-uz, 0.0, 1.0) / 20.0)
    gain = 1.0 / np.maximum(r, MIN_DISTANCE) if distance_gain else 1.0

    w0 = speed_of_sound / head_radius
    b_lp1, a_lp1 = _shelf_coeffs(0.0, 2.0 * w0, sr)  # gain 0 at HF: the plain low-pass
    b_lp2, a_lp2 = rear_shelf_coeffs(0.0, sr)
    xu = _upsample(x, OVERSAMPLE)
    out = np.empty((2, n), dtype=np.float32)
    for ch, (delay, ear_cos) in enumerate(((base - itd / 2, ux), (base + itd / 2, -ux))):
        ear = _delay_upsampled(xu, OVERSAMPLE, n, delay * sr)
        alpha = shadow_alpha(np.arccos(ear_cos))
        ear = alpha * ear + (1.0 - alpha) * sps.lfilter(b_lp1, a_lp1, ear)
        ear = beta * ear + (1.0 - beta) * sps.lfilter(b_lp2, a_lp2, ear)
        out[ch] = gain * ear
    return out


# --------------------------------------------------------------------------------------------
# optional measured HRTF (KEMAR through PyPI slab)
# --------------------------------------------------------------------------------------------


def _import_slab():
    try:
        import slab  # noqa: PLC0415  # lazy: optional extra (mospa[hrtf]), imported on demand
    except ImportError as err:
        raise ImportError(
            "render_binaural_hrtf needs the optional MIT KEMAR HRTF from the PyPI package 'slab': "
            "pip install 'mospa[hrtf]'. The built-in spherical-head renderer (render_binaural) "
            "needs nothing extra."
        ) from err
    except OSError as err:  # sounddevice raises OSError when the PortAudio library is missing
        raise ImportError(
            "the 'slab' package is installed but failed to import: it imports 'sounddevice', which "
            "needs the PortAudio shared library (Debian/Ubuntu: apt-get install libportaudio2). "
            f"Original error: {err}"
        ) from err
    return slab


@functools.lru_cache(maxsize=4)
def _kemar_table(sr: int) -> tuple[np.ndarray, np.ndarray]:
    """KEMAR HRIRs resampled to ``sr``: ``(n_dirs, 2, taps)`` and unit directions ``(n_dirs, 3)``
    in mospa's local frame; scaled so the frontal direction has unit mean power gain."""
    slab = _import_slab()
    hrtf = slab.HRTF.kemar()
    sources = getattr(hrtf.sources, "vertical_polar", hrtf.sources)  # slab >= 1.1: named tuple
    vp = np.asarray(sources, dtype=np.float64)
    az, el = np.radians(vp[:, 0]), np.radians(vp[:, 1])  # SOFA: azimuth 90 deg = left
    dirs = np.stack([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)], axis=-1)
    irs = np.stack([np.asarray(f.data, dtype=np.float64).T for f in hrtf.data])  # (n, 2, taps)
    src_sr = int(round(float(np.asarray(hrtf.samplerate))))
    if src_sr != sr:
        g = math.gcd(sr, src_sr)
        irs = sps.resample_poly(irs, sr // g, src_sr // g, axis=-1) * (src_sr / sr)
    front = int(np.argmax(dirs @ np.array([0.0, 0.0, 1.0])))
    spec = np.abs(np.fft.rfft(irs[front], axis=-1)) ** 2
    irs = irs / np.sqrt(spec.mean())
    return irs, dirs


def render_binaural_hrtf(mono, sr: int, source_local, fps: float = CONTROL_FPS, *,
                         block: int = 512, distance_gain: bool = True) -> np.ndarray:
    """Render with the measured MIT KEMAR HRTF (nearest of its 710 directions).

    Needs the optional extra ``pip install 'mospa[hrtf]'`` (PyPI ``slab``, which imports
    ``sounddevice`` and so needs the PortAudio library). The signal is cut into Hann-windowed
    blocks of ``block`` samples with 50 % overlap; each block is convolved with the HRIR
    nearest to the source direction at its centre and overlap-added, so direction changes
    cross-fade. Same arguments and output as :func:`render_binaural`.
    """
    irs, dirs = _kemar_table(int(sr))
    p = _as_positions(source_local)
    x = np.asarray(mono, dtype=np.float64).reshape(-1)
    n = len(x)
    hop = block // 2
    starts = np.arange(-hop, n, hop)
    centres = (starts + hop) / sr
    tf = np.arange(len(p)) / fps
    pos = np.stack([np.interp(centres, tf, p[:, k]) for k in range(3)], axis=-1)
    r = np.linalg.norm(pos, axis=-1)
    u = pos / np.maximum(r, 1e-12)[:, None]
    nearest = np.argmax(u @ dirs.T, axis=1)
    gain = 1.0 / np.maximum(r, MIN_DISTANCE) if distance_gain else np.ones(len(r))
    # per-sample weight of each block: periodic Hann windows at 50 % overlap sum to one
    win = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(block) / block)
    taps = irs.shape[-1]
    out = np.zeros((2, n + 2 * block + taps))
    i = 0
    while i < len(starts):  # runs of blocks sharing one HRIR are convolved in one go
        j = i
        while j + 1 < len(starts) and nearest[j + 1] == nearest[i]:
            j += 1
        lo = starts[i]
        span = starts[j] + block - lo
        w = np.zeros(span)
        for k in range(i, j + 1):
            w[starts[k] - lo : starts[k] - lo + block] += win * gain[k]
        seg = np.zeros(span)
        a, b = max(lo, 0), min(lo + span, n)
        if b > a:
            seg[a - lo : b - lo] = x[a:b]
        seg *= w
        for ch in range(2):
            y = sps.fftconvolve(seg, irs[nearest[i], ch])
            o = lo + hop  # output index shifted by hop so that negative starts fit
            out[ch, o : o + len(y)] += y
        i = j + 1
    return out[:, hop : hop + n].astype(np.float32)
