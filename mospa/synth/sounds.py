"""Procedural sound classes for the synthetic SAM-like dataset.

Every class is a function ``(rng, sr, duration) -> (mono float32 signal, info dict)``: the signal
has exactly ``round(duration * sr)`` samples, is peak-normalised to 1 and its first event starts
within the first ~0.2 s; the parameters (pitch, rate, pattern, timbre) are drawn from ``rng``, so
two draws differ and one seed always gives the same clip. Everything is vectorised numpy plus
low-order scipy filters: about 5-50 ms (mean ~20 ms) for 8 s at 30720 Hz on one core.

``SOUND_CLASSES`` maps each name to a :class:`SoundClass` with the category tags the motion side
reads (``rhythmic``, ``loud_sudden``, ``alarming``, ``pleasant``, ``moving``). How a listener
reacts to those tags is not decided here.

``make_clip`` places one sound in a longer clip (random onset, duration and peak level, fades) and
returns absolute timing (onset, offset, beats, events); ``envelope`` gives its RMS per frame.

Info keys a class may set: ``beat_times`` and ``bpm`` (rhythmic classes), ``event_times``
(onsets of discrete events: bangs, knocks, barks, ...), ``moving`` and the pass-by geometry for
the moving classes; all other keys describe the drawn parameters. Times are seconds from the
start of the sound and all values are plain Python types (JSON-serialisable).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import signal as sps

SynthFn = Callable[[np.random.Generator, int, float], "tuple[np.ndarray, dict]"]

#: Tempi of the rhythmic classes (beats per minute).
BPM_CHOICES = (90, 100, 110, 120, 128, 140)

_TWO_PI = 2.0 * np.pi


# --------------------------------------------------------------------------------------------
# building blocks
# --------------------------------------------------------------------------------------------


def _num(sr: int, duration: float) -> int:
    return max(1, int(round(duration * sr)))


def _cap(freq: float, sr: int, frac: float = 0.45) -> float:
    """Keep a frequency below ``frac`` of the sample rate (no aliasing at low sr)."""
    return float(min(freq, frac * sr))


def _noise(rng: np.random.Generator, n: int) -> np.ndarray:
    """Unit-variance white noise (uniform: faster than Gaussian, equally white)."""
    return (rng.random(n) - 0.5) * 3.4641016151377544


def _biquad(btype: str, freq: float, sr: int, q: float = 0.7071067811865476) -> list[float]:
    """One second-order section (RBJ cookbook; Q = 1/sqrt(2) is the 2nd-order Butterworth)."""
    w0 = _TWO_PI * _cap(freq, sr) / sr
    cw, alpha = np.cos(w0), np.sin(w0) / (2.0 * q)
    if btype == "lowpass":
        b = [(1 - cw) / 2, 1 - cw, (1 - cw) / 2]
    elif btype == "highpass":
        b = [(1 + cw) / 2, -(1 + cw), (1 + cw) / 2]
    else:  # band-pass, 0 dB at the centre
        b = [alpha, 0.0, -alpha]
    a0 = 1 + alpha
    return [b[0] / a0, b[1] / a0, b[2] / a0, 1.0, -2 * cw / a0, (1 - alpha) / a0]


def _first_order(btype: str, freq: float, sr: int) -> list[float]:
    k = np.tan(np.pi * _cap(freq, sr) / sr)
    b = [k, k] if btype == "lowpass" else [1.0, -1.0]
    return [b[0] / (1 + k), b[1] / (1 + k), 0.0, 1.0, (k - 1) / (k + 1), 0.0]


def _sos(btype: str, freq, sr: int, order: int = 2) -> np.ndarray:
    """Second-order sections of a low-, high- (order 1 or 2) or band-pass filter, designed in
    closed form (much cheaper than ``scipy.signal.butter`` for the many short designs here).
    A band-pass (lo, hi) is a high-pass plus a low-pass when wider than an octave, else two
    resonant band-pass sections centred on sqrt(lo * hi)."""
    if btype == "bandpass":
        hi = _cap(freq[1], sr)
        lo = min(float(freq[0]), 0.7 * hi)
        if hi / lo >= 2.0:
            return np.array([_biquad("highpass", lo, sr), _biquad("lowpass", hi, sr)])
        fc = np.sqrt(lo * hi)
        row = _biquad("bandpass", fc, sr, fc / (hi - lo))
        return np.array([row, row])
    if order == 1:
        return np.array([_first_order(btype, freq, sr)])
    return np.array([_biquad(btype, freq, sr)])


def _filt(x: np.ndarray, btype: str, freq, sr: int, order: int = 2) -> np.ndarray:
    return sps.sosfilt(_sos(btype, freq, sr, order), x)


def _smooth(x: np.ndarray, sr: float, tau: float) -> np.ndarray:
    """One-pole low-pass with time constant ``tau`` seconds (gates, envelopes)."""
    a = float(np.exp(-1.0 / (tau * sr)))
    return sps.lfilter([1.0 - a], [1.0, -a], x)


def _cycles(freq, sr: int, n: int | None = None, start: float = 0.0) -> np.ndarray:
    """Running phase in cycles of an oscillator with instantaneous frequency ``freq`` (Hz)."""
    if np.ndim(freq) == 0:
        return start + float(freq) * np.arange(n) / sr
    return start + np.cumsum(freq) / sr


def _sin(cycles: np.ndarray) -> np.ndarray:
    frac = cycles - np.floor(cycles)
    return np.sin((_TWO_PI * frac).astype(np.float32)).astype(np.float64)


def _saw(cycles: np.ndarray) -> np.ndarray:
    return 2.0 * (cycles - np.floor(cycles)) - 1.0


def _soft_clip(x: np.ndarray, drive: float) -> np.ndarray:
    y = drive * x
    return y / (1.0 + np.abs(y))


def _decay(length: int, sr: int, tau: float) -> np.ndarray:
    return np.exp(-np.arange(length) / (tau * sr))


def _place(out: np.ndarray, start: int, event: np.ndarray) -> None:
    """Add ``event`` into ``out`` from sample ``start`` on (clipped at both ends)."""
    n = len(out)
    if start >= n or start + len(event) <= 0:
        return
    lo = max(start, 0)
    hi = min(n, start + len(event))
    out[lo:hi] += event[lo - start : hi - start]


def _impulses(n: int, sr: int, times, amps=None) -> np.ndarray:
    x = np.zeros(n)
    times = np.asarray(times, dtype=float)
    idx = np.round(times * sr).astype(int)
    amps = np.ones(len(idx)) if amps is None else np.broadcast_to(np.asarray(amps, float), idx.shape)
    ok = (idx >= 0) & (idx < n)
    np.add.at(x, idx[ok], amps[ok])
    return x


def _ring(x: np.ndarray, sr: int, freqs, taus, amps) -> np.ndarray:
    """Excite damped resonators (modes) with ``x``: struck bells, wood, metal."""
    y = np.zeros(len(x))
    for f, tau, a in zip(freqs, taus, amps):
        if f >= 0.45 * sr:
            continue
        r = np.exp(-1.0 / (tau * sr))
        th = _TWO_PI * f / sr
        y += sps.lfilter([a * np.sin(th)], [1.0, -2.0 * r * np.cos(th), r * r], x)
    return y


def _burst(x: np.ndarray, sr: int, tau: float, band, rng: np.random.Generator) -> np.ndarray:
    """Band-passed noise whose amplitude jumps at each impulse of ``x`` and decays with ``tau``."""
    a = float(np.exp(-1.0 / (tau * sr)))
    env = sps.lfilter([1.0], [1.0, -a], x)
    return _filt(_noise(rng, len(x)) * env, "bandpass", band, sr)


def _gate(n: int, sr: int, intervals, ramp: float = 0.004) -> np.ndarray:
    g = np.zeros(n)
    for s, e in intervals:
        g[max(0, int(s * sr)) : max(0, int(e * sr))] = 1.0
    return _smooth(g, sr, ramp)


def _formant_sos(formants, bandwidths, sr: int) -> np.ndarray:
    """Cascade of unity-DC-gain two-pole resonators (a Klatt-style serial formant filter)."""
    rows = []
    for f, bw in zip(formants, bandwidths):
        if f >= 0.45 * sr:
            continue
        r = np.exp(-np.pi * bw / sr)
        c = 2.0 * r * np.cos(_TWO_PI * f / sr)
        rows.append([1.0 - c + r * r, 0.0, 0.0, 1.0, -c, r * r])
    if not rows:
        rows.append([1.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    return np.asarray(rows)


def _control(rng: np.random.Generator, n: int, sr: int, rate: float, cutoff: float) -> np.ndarray:
    """A smooth random curve (zero mean, unit std) at audio length from a coarse control rate."""
    m = max(4, int(np.ceil(n / sr * rate)) + 2)
    c = _smooth(rng.standard_normal(m + 50), rate, 1.0 / (_TWO_PI * cutoff))[50:]
    c = (c - c.mean()) / (c.std() + 1e-12)
    return np.interp(np.arange(n) / sr, np.arange(m) / rate, c)


def _times(rng: np.random.Generator, start: float, end: float, gap_lo: float, gap_hi: float):
    """Event times from ``start`` with uniform gaps, below ``end``."""
    out, t = [], start
    while t < end:
        out.append(t)
        t += rng.uniform(gap_lo, gap_hi)
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    """``v`` scaled to a peak of 1 (silence stays silence)."""
    return v / (np.abs(v).max() + 1e-12)


def _mix(first: np.ndarray, *rest: tuple[float, np.ndarray]) -> np.ndarray:
    """Layers each scaled to a peak of 1 (:func:`_unit`), summed in order: ``first`` at weight 1,
    then each ``(weight, layer)`` of ``rest``."""
    y = _unit(first)
    for weight, layer in rest:
        y = y + weight * _unit(layer)
    return y


def _finish(y: np.ndarray) -> np.ndarray:
    y = np.nan_to_num(np.asarray(y, dtype=np.float64))
    peak = float(np.max(np.abs(y))) if y.size else 0.0
    if peak > 0:
        y = y / peak
    return y.astype(np.float32)


def _floats(values) -> list[float]:
    return [round(float(v), 6) for v in values]


# --------------------------------------------------------------------------------------------
# alarms and signals
# --------------------------------------------------------------------------------------------


def siren(rng, sr, duration):
    """Emergency siren: slow wail, fast yelp or two-tone hi-lo through a horn speaker."""
    n = _num(sr, duration)
    t = np.arange(n) / sr
    mode = str(rng.choice(["wail", "yelp", "hilo"]))
    if mode == "hilo":
        f1 = rng.uniform(420, 560)
        f2 = f1 * rng.uniform(1.25, 1.45)
        half = rng.uniform(0.35, 0.7)
        freq = np.where((np.floor(t / half) % 2) == 0, f1, f2)
        lo, hi, period = f1, f2, 2 * half
    else:
        period = rng.uniform(2.5, 6.0) if mode == "wail" else rng.uniform(0.15, 0.35)
        rise = 0.6 if mode == "wail" else 0.8
        lo, hi = rng.uniform(550, 800), rng.uniform(1250, 1700)
        x = t / period + rng.uniform(0.0, 0.3)
        x = x - np.floor(x)
        shape = np.where(x < rise, np.sin(0.5 * np.pi * x / rise),
                         np.cos(0.5 * np.pi * (x - rise) / (1 - rise)))
        freq = lo + (hi - lo) * shape
    drive = rng.uniform(1.5, 4.0)
    y = _soft_clip(_sin(_cycles(freq, sr)), drive)
    y = _filt(y, "bandpass", (300, 5000), sr)
    return _finish(y), {"mode": mode, "f_lo": float(lo), "f_hi": float(hi), "period_s": float(period)}


def car_alarm(rng, sr, duration):
    """Car alarm cycling through piezo patterns: chirps, beeps, warble, whoops."""
    n = _num(sr, duration)
    t = np.arange(n) / sr
    freq = np.zeros(n)
    gate = np.ones(n)
    cursor, kinds = 0.0, []
    while cursor < duration:
        kind = str(rng.choice(["chirp", "beep", "warble", "whoop"]))
        seg = rng.uniform(1.2, 2.8)
        sl = slice(int(cursor * sr), min(n, int((cursor + seg) * sr)))
        ts = t[sl] - cursor
        if kind == "chirp":
            rate = rng.uniform(4, 9)
            frac = ts * rate - np.floor(ts * rate)
            freq[sl] = rng.uniform(800, 1200) + rng.uniform(1200, 2200) * frac
        elif kind == "beep":
            rate = rng.uniform(2.5, 5.0)
            freq[sl] = rng.uniform(2000, 3000)
            gate[sl] = ((ts * rate) % 1.0) < 0.5
        elif kind == "warble":
            f1 = rng.uniform(1100, 1700)
            rate = rng.uniform(6, 12)
            freq[sl] = np.where(((ts * rate) % 1.0) < 0.5, f1, f1 * rng.uniform(1.3, 1.6))
        else:
            rate = rng.uniform(0.8, 2.0)
            frac = ts * rate - np.floor(ts * rate)
            freq[sl] = 600 + rng.uniform(1000, 1800) * frac ** 0.7
        kinds.append(kind)
        cursor += seg
    gate = _smooth(gate, sr, 0.003)
    c = _cycles(freq, sr)
    y = _sin(c)
    if 3 * freq.max() < 0.45 * sr:  # piezo buzz: odd harmonics, band-limited
        y += 0.35 * _sin(3 * c)
    y *= gate
    y = _filt(y, "bandpass", (500, 6000), sr)
    return _finish(y), {"patterns": kinds}


def smoke_alarm(rng, sr, duration):
    """Smoke detector: ~3.2 kHz beeps, temporal-3 pattern or a single periodic beep."""
    n = _num(sr, duration)
    f = _cap(rng.uniform(3000, 3500), sr, 0.42)
    pattern = str(rng.choice(["temporal3", "single"]))
    intervals, t0 = [], rng.uniform(0.0, 0.1)
    if pattern == "temporal3":
        on, off, pause = rng.uniform(0.4, 0.55), rng.uniform(0.4, 0.55), rng.uniform(1.3, 1.7)
        t = t0
        while t < duration:
            for _ in range(3):
                intervals.append((t, t + on))
                t += on + off
            t += pause - off
    else:
        on, period = rng.uniform(0.08, 0.25), rng.uniform(0.6, 1.3)
        intervals = [(s, s + on) for s in _times(rng, t0, duration, period, period)]
    gate = _gate(n, sr, intervals, 0.002)
    c = _cycles(f, sr, n)
    y = _sin(c)
    if 3 * f < 0.45 * sr:
        y = y + 0.2 * _sin(3 * c)
    return _finish(y * gate), {"pattern": pattern, "freq": float(f),
                               "event_times": _floats(s for s, _ in intervals)}


def car_horn(rng, sr, duration):
    """Two-note car horn: one to four honks per group, groups repeated after a pause."""
    n = _num(sr, duration)
    f1 = rng.uniform(330, 460)
    f2 = f1 * rng.uniform(1.18, 1.3)
    intervals, t = [], rng.uniform(0.0, 0.1)
    while t < duration:
        for _ in range(int(rng.integers(1, 5))):
            length = rng.uniform(0.12, 1.1)
            intervals.append((t, t + length))
            t += length + rng.uniform(0.08, 0.3)
        t += rng.uniform(0.8, 2.5)
    gate = _gate(n, sr, intervals, 0.008)
    y = _saw(_cycles(f1, sr, n)) + 0.8 * _saw(_cycles(f2, sr, n, rng.random()))
    y = _filt(_soft_clip(y, 1.5), "bandpass", (250, 4000), sr)
    return _finish(y * gate), {"f1": float(f1), "f2": float(f2),
                               "event_times": _floats(s for s, _ in intervals)}


def phone_ring(rng, sr, duration):
    """Telephone ring: dual-tone cadences, an electronic trill or a mechanical bell."""
    n = _num(sr, duration)
    t = np.arange(n) / sr
    mode = str(rng.choice(["dual", "trill", "bell"]))
    t0 = rng.uniform(0.0, 0.1)
    if mode == "dual":
        f1, f2, cadence, cycle = [(440, 480, [(0, 2.0)], 6.0), (400, 450, [(0, 0.4), (0.6, 1.0)], 3.0),
                                  (425, 425, [(0, 1.0)], 5.0)][int(rng.integers(3))]
        intervals = [(s + a, s + b) for s in np.arange(t0, duration, cycle) for a, b in cadence]
        y = _sin(_cycles(f1, sr, n)) + _sin(_cycles(f2, sr, n, 0.25))
        y = _soft_clip(y, 1.2) * _gate(n, sr, intervals)
    else:
        on, off = rng.uniform(0.8, 1.6), rng.uniform(1.0, 2.2)
        intervals = [(s, s + on) for s in np.arange(t0, duration, on + off)]
        gate = _gate(n, sr, intervals)
        rate = rng.uniform(14, 25)
        if mode == "trill":
            f1 = rng.uniform(900, 1300)
            freq = np.where((t * rate) % 1.0 < 0.5, f1, f1 * rng.uniform(1.2, 1.5))
            y = _soft_clip(_sin(_cycles(freq, sr)), 2.0) * gate
        else:
            f1 = rng.uniform(1800, 2600)
            strikes = np.arange(0, duration, 1.0 / rate)
            x = _impulses(n, sr, strikes) * gate
            y = _ring(x, sr, [f1, 1.58 * f1, 2.31 * f1], [0.25, 0.15, 0.08], [1.0, 0.5, 0.3])
    return _finish(y), {"mode": mode, "event_times": _floats(s for s, _ in intervals)}


def doorbell(rng, sr, duration):
    """Ding-dong chime: two struck bars a third, fourth or fifth apart, repeated."""
    n = _num(sr, duration)
    f_ding = rng.uniform(600, 900)
    f_dong = f_ding / float(rng.choice([1.26, 1.335, 1.5]))
    gap, every = rng.uniform(0.4, 0.8), rng.uniform(2.5, 4.5)
    starts = list(np.arange(rng.uniform(0.0, 0.05), duration, every))
    ding = _impulses(n, sr, starts)
    dong = _impulses(n, sr, [s + gap for s in starts])
    k = rng.uniform(0.7, 1.3)
    taus = [1.2 * k, 0.45 * k, 0.15 * k]
    y = _ring(ding, sr, [f_ding, 2.76 * f_ding, 5.4 * f_ding], taus, [1.0, 0.4, 0.15])
    y += _ring(dong, sr, [f_dong, 2.76 * f_dong, 5.4 * f_dong], taus, [1.0, 0.4, 0.15])
    return _finish(y), {"f_ding": float(f_ding), "f_dong": float(f_dong),
                        "event_times": _floats(sorted(starts + [s + gap for s in starts]))}


def bicycle_bell(rng, sr, duration):
    """Bicycle bell: fast hammer strikes on a small bright bell ("ring-ring")."""
    n = _num(sr, duration)
    f0 = rng.uniform(2800, 4200)
    if f0 > 0.42 * sr:
        f0 = rng.uniform(0.3, 0.42) * sr
    strikes, amps, rings, t = [], [], [], rng.uniform(0.0, 0.05)
    while t < duration:
        for _ in range(int(rng.integers(1, 4))):
            rate, length = rng.uniform(14, 22), rng.uniform(0.25, 0.6)
            rings.append(t)
            s = np.arange(t, t + length, 1.0 / rate)
            strikes.extend(s)
            amps.extend(rng.uniform(0.6, 1.0, len(s)))
            t += length + rng.uniform(0.1, 0.3)
        t += rng.uniform(1.2, 3.0)
    x = _impulses(n, sr, strikes, amps)
    k = rng.uniform(0.8, 1.25)
    y = _ring(x, sr, [f0, 1.52 * f0, 2.13 * f0], [0.35 * k, 0.2 * k, 0.1 * k], [1.0, 0.6, 0.3])
    return _finish(y), {"f0": float(f0), "event_times": _floats(rings)}


def whistle(rng, sr, duration):
    """Referee pea whistle: a trilled ~3 kHz tone with breath noise, in blasts."""
    n = _num(sr, duration)
    t = np.arange(n) / sr
    f = _cap(rng.uniform(2600, 3600), sr, 0.4)
    rate, depth, am = rng.uniform(20, 45), rng.uniform(0.02, 0.06), rng.uniform(0.3, 0.7)
    intervals, t_ = [], rng.uniform(0.0, 0.05)
    while t_ < duration:
        for _ in range(int(rng.integers(1, 4))):
            length = rng.uniform(0.15, 1.2)
            intervals.append((t_, t_ + length))
            t_ += length + rng.uniform(0.1, 0.3)
        t_ += rng.uniform(1.0, 2.5)
    gate = _gate(n, sr, intervals, 0.01)
    trill = _sin(rate * t)
    y = _sin(_cycles(f * (1 + depth * trill), sr)) * (1 - am * (0.5 + 0.5 * trill))
    y += 0.15 * _filt(_noise(rng, n), "bandpass", (0.8 * f, 1.25 * f), sr)
    return _finish(y * gate), {"freq": float(f), "trill_hz": float(rate),
                               "event_times": _floats(s for s, _ in intervals)}


# --------------------------------------------------------------------------------------------
# loud and sudden
# --------------------------------------------------------------------------------------------


def explosion(rng, sr, duration):
    """Explosion: broadband blast, long low rumble and falling debris crackle."""
    n = _num(sr, duration)
    events = [rng.uniform(0.0, 0.05)]
    if duration > 3.0 and rng.random() < 0.4:
        events.append(rng.uniform(1.5, duration - 1.0))
    x = _impulses(n, sr, events, [1.0] + [rng.uniform(0.5, 1.0)] * (len(events) - 1))
    rumble = _burst(x, sr, rng.uniform(0.5, 1.4), (25, rng.uniform(150, 450)), rng)
    blast = _burst(x, sr, rng.uniform(0.02, 0.06), (100, 4000), rng)
    crackle_t = np.concatenate([e + rng.exponential(0.6, int(rng.integers(20, 60))) for e in events])
    crackle = _burst(_impulses(n, sr, crackle_t, rng.uniform(0.05, 0.3, len(crackle_t))),
                     sr, 0.004, (1500, 7000), rng)
    attack = np.minimum(1.0, np.arange(n) / (0.004 * sr))
    y = _soft_clip(rumble / (np.abs(rumble).max() + 1e-12) * 2.5 + 0.8 * blast / (np.abs(blast).max() + 1e-12), 1.5)
    y = y + 0.3 * crackle / (np.abs(crackle).max() + 1e-12)
    return _finish(y * attack), {"event_times": _floats(events)}


def glass_break(rng, sr, duration):
    """Glass breaking: a sharp crack and a shower of bright tinkling shards."""
    n = _num(sr, duration)
    events = [rng.uniform(0.0, 0.05)]
    if duration > 3.0 and rng.random() < 0.3:
        events.append(rng.uniform(2.0, duration - 0.8))
    when, amps = [], []
    for e in events:
        k = int(rng.integers(40, 90))
        w = e + rng.exponential(rng.uniform(0.08, 0.3), k)
        when.append(w)
        amps.append(rng.uniform(0.2, 1.0, k) * np.exp(-(w - e) / 0.6))
    when, amps = np.concatenate(when), np.concatenate(amps)
    bank = rng.integers(0, 3, len(when))
    y = np.zeros(n)
    for b in range(3):  # tinkles: three banks of two bright modes, excited at random times
        xb = _impulses(n, sr, when[bank == b], amps[bank == b])
        y += _ring(xb, sr, rng.uniform(2500, 9000, 2), rng.uniform(0.01, 0.05, 2), [1.0, 0.7])
    shards = _burst(_impulses(n, sr, when, amps), sr, 0.006, (3000, 12000), rng)
    crack = _burst(_impulses(n, sr, events), sr, 0.004, (1500, 12000), rng)

    y = _mix(y, (0.5, shards), (1.2, crack))
    return _finish(y), {"event_times": _floats(events)}


def thunder(rng, sr, duration):
    """Thunder: an optional close crack, then a long rolling low rumble."""
    n = _num(sr, duration)
    t = np.arange(n) / sr
    near = bool(rng.random() < 0.5)
    t0 = rng.uniform(0.0, 0.08)
    attack, tau = rng.uniform(0.05, 0.3), rng.uniform(1.5, 3.5)
    slow = np.clip((t - t0) / attack, 0, 1) * np.exp(-np.maximum(t - t0 - attack, 0) / tau)
    rolls = np.exp(0.8 * _control(rng, n, sr, 60.0, rng.uniform(1.5, 4.0)))
    rumble = _filt(_noise(rng, n), "lowpass", rng.uniform(80, 250), sr, 2)
    rumble = _filt(rumble, "highpass", 20, sr, 1)
    y = rumble * slow * rolls
    y /= np.abs(y).max() + 1e-12
    if near:
        crack = _burst(_impulses(n, sr, [t0]), sr, rng.uniform(0.05, 0.15), (400, 8000), rng)
        y += 0.8 * crack / (np.abs(crack).max() + 1e-12)
    return _finish(y), {"near": near, "event_times": [round(float(t0), 6)]}


def gunshot(rng, sr, duration):
    """Gunshot-like bangs: 1-5 very short broadband impulses with a boom and a room tail."""
    n = _num(sr, duration)
    shots = [rng.uniform(0.0, 0.05)]
    for _ in range(int(rng.integers(0, 5))):
        nxt = shots[-1] + (rng.uniform(0.12, 0.5) if rng.random() < 0.7 else rng.uniform(0.8, 2.5))
        if nxt < duration - 0.1:
            shots.append(nxt)
    x = _impulses(n, sr, shots, rng.uniform(0.7, 1.0, len(shots)))
    blast = _burst(x, sr, rng.uniform(0.004, 0.01), (200, 10000), rng)
    body = _burst(x, sr, rng.uniform(0.03, 0.08), (100, rng.uniform(800, 2000)), rng)
    boom = _ring(x, sr, [rng.uniform(60, 120)], [0.05], [1.0])
    tail = _burst(x, sr, rng.uniform(0.15, 0.4), (150, 1500), rng)

    y = _mix(blast, (0.6, body), (0.5, boom), (0.2, tail))
    return _finish(_soft_clip(y, 2.0)), {"event_times": _floats(shots)}


def door_slam(rng, sr, duration):
    """Door slam: a heavy low thud, latch click, rattle and a short room tail."""
    n = _num(sr, duration)
    slams = [rng.uniform(0.0, 0.05)]
    if duration > 3.5 and rng.random() < 0.3:
        slams.append(rng.uniform(2.0, duration - 1.0))
    x = _impulses(n, sr, slams)
    thud = _ring(x, sr, [rng.uniform(50, 90), rng.uniform(110, 180), rng.uniform(250, 400)],
                 [0.12, 0.08, 0.04], [1.0, 0.7, 0.4])
    clicks_t, clicks_a = [], []
    for s in slams:
        clicks_t.append(s + rng.uniform(0.005, 0.02))
        clicks_a.append(0.6)
        k = int(rng.integers(3, 7))
        clicks_t.extend(s + rng.uniform(0.03, 0.15, k))
        clicks_a.extend(rng.uniform(0.1, 0.3, k))
    click = _burst(_impulses(n, sr, clicks_t, clicks_a), sr, 0.003, (1000, 7000), rng)
    tail = _burst(x, sr, rng.uniform(0.2, 0.5), (80, 2000), rng)
    thump = _burst(x, sr, 0.02, (40, 600), rng)

    y = _mix(thud, (0.7, thump), (0.35, click), (0.15, tail))
    return _finish(_soft_clip(y, 1.3)), {"event_times": _floats(slams)}


# --------------------------------------------------------------------------------------------
# human and household actions
# --------------------------------------------------------------------------------------------


def footsteps(rng, sr, duration):
    """Footsteps on a hard floor, soft carpet or gravel, alternating feet."""
    n = _num(sr, duration)
    interval = rng.uniform(0.42, 0.65)
    surface = str(rng.choice(["hard", "soft", "gravel"]))
    steps = np.arange(rng.uniform(0.0, 0.1), duration, interval)
    steps = np.clip(steps + rng.normal(0, 0.012, len(steps)), 0, None)
    amps = np.where(np.arange(len(steps)) % 2 == 0, 1.0, rng.uniform(0.7, 0.95)) * rng.uniform(0.85, 1.0, len(steps))
    heel = _impulses(n, sr, steps, amps)
    toe = _impulses(n, sr, steps + rng.uniform(0.05, 0.1), amps * 0.5)
    thump = _burst(heel, sr, 0.03, (40, rng.uniform(150, 320)), rng)
    thump /= np.abs(thump).max() + 1e-12
    if surface == "gravel":
        grains_t = np.concatenate([s + rng.uniform(0, 0.12, 12) for s in steps])
        grains = _impulses(n, sr, grains_t, rng.uniform(0.2, 1.0, len(grains_t)))
        crunch = _burst(grains, sr, 0.006, (800, 6000), rng)
        y = 0.5 * thump + crunch / (np.abs(crunch).max() + 1e-12)
    else:
        click = _burst(heel + toe, sr, 0.008 if surface == "hard" else 0.015,
                       (1500, 5000) if surface == "hard" else (400, 1500), rng)
        y = thump + (0.8 if surface == "hard" else 0.25) * click / (np.abs(click).max() + 1e-12)
    return _finish(y), {"surface": surface, "step_interval_s": float(interval),
                        "event_times": _floats(steps)}


def knocking(rng, sr, duration):
    """Knocking on a wooden door: groups of 2-5 knocks."""
    n = _num(sr, duration)
    knocks, t = [], rng.uniform(0.0, 0.05)
    while t < duration:
        gap = rng.uniform(0.12, 0.25)
        for _ in range(int(rng.integers(2, 6))):
            knocks.append(t)
            t += gap * rng.uniform(0.9, 1.1)
        t += rng.uniform(0.8, 2.2)
    x = _impulses(n, sr, knocks, rng.uniform(0.7, 1.0, len(knocks)))
    f1 = rng.uniform(120, 260)
    wood = _ring(x, sr, [f1, f1 * rng.uniform(2.2, 3.2), rng.uniform(900, 1600)],
                 rng.uniform(0.015, 0.04, 3), [1.0, 0.6, 0.3])
    click = _burst(x, sr, 0.003, (800, 4000), rng)
    y = wood / (np.abs(wood).max() + 1e-12) + 0.4 * click / (np.abs(click).max() + 1e-12)
    return _finish(y), {"event_times": _floats(knocks)}


def hammering(rng, sr, duration):
    """Hammering a nail: metallic ping and wooden thud at a working pace, in series."""
    n = _num(sr, duration)
    strikes, t = [], rng.uniform(0.0, 0.05)
    interval = rng.uniform(0.35, 0.8)
    while t < duration:
        for _ in range(int(rng.integers(3, 9))):
            strikes.append(t)
            t += interval * rng.uniform(0.9, 1.1)
        t += rng.uniform(0.8, 2.0)
    x = _impulses(n, sr, strikes, rng.uniform(0.7, 1.0, len(strikes)))
    metal = _ring(x, sr, [rng.uniform(2000, 3500), rng.uniform(4500, 6500)], [0.04, 0.02], [1.0, 0.5])
    wood = _ring(x, sr, [rng.uniform(150, 300), rng.uniform(500, 800)], [0.03, 0.02], [1.0, 0.5])
    click = _burst(x, sr, 0.002, (500, 10000), rng)

    y = _mix(metal, (0.8, wood), (0.4, click))
    return _finish(y), {"interval_s": float(interval), "event_times": _floats(strikes)}


def clapping(rng, sr, duration):
    """One person clapping at a steady-ish rate."""
    n = _num(sr, duration)
    rate = rng.uniform(1.8, 3.6)
    claps = np.arange(rng.uniform(0.0, 0.05), duration, 1.0 / rate)
    claps = np.clip(claps + rng.normal(0, 0.01, len(claps)), 0, None)
    x = _impulses(n, sr, claps, rng.uniform(0.75, 1.0, len(claps)))
    c = rng.uniform(900, 2200)
    y = _burst(x, sr, rng.uniform(0.006, 0.012), (c / 1.7, c * 1.7), rng)
    y += 0.4 * _ring(x, sr, [rng.uniform(300, 700)], [0.01], [1.0]) * np.abs(y).max()
    return _finish(y), {"rate_hz": float(rate), "event_times": _floats(claps)}


def applause(rng, sr, duration):
    """Applause: many overlapping claps from a crowd, swelling and fading."""
    n = _num(sr, duration)
    rate = rng.uniform(25, 90)
    k = int(rng.poisson(rate * duration))
    x = _impulses(n, sr, rng.uniform(0, duration, k), rng.uniform(0.3, 1.0, k))
    t = np.arange(n) / sr
    rise, fade = rng.uniform(0.1, 0.6), rng.uniform(1.0, 4.0)
    swell = np.clip(t / rise, 0, 1) * (0.6 + 0.4 * np.exp(-t / fade))
    a = float(np.exp(-1.0 / (rng.uniform(0.005, 0.01) * sr)))
    env = sps.lfilter([1.0], [1.0, -a], x) * swell
    noise = _noise(rng, n) * env
    y = _filt(noise, "bandpass", (700, 2500), sr) + 0.6 * _filt(noise, "bandpass", (2000, 6000), sr)
    return _finish(y), {"clap_rate_hz": float(rate)}


def typing(rng, sr, duration):
    """Typing on a keyboard: irregular key clicks in words, a deeper space bar."""
    n = _num(sr, duration)
    mean = rng.uniform(0.09, 0.18)
    keys, spaces, t = [], [], rng.uniform(0.0, 0.05)
    while t < duration:
        for _ in range(int(rng.integers(2, 9))):
            keys.append(t)
            t += rng.gamma(4.0, mean / 4.0)
        spaces.append(t)
        t += rng.uniform(0.15, 0.5) + (rng.uniform(0.5, 1.2) if rng.random() < 0.15 else 0.0)
    keys, spaces = np.asarray(keys), np.asarray(spaces)
    release = rng.uniform(0.06, 0.1)
    press = _impulses(n, sr, np.concatenate([keys, keys + release]),
                      np.concatenate([rng.uniform(0.6, 1.0, len(keys)), np.full(len(keys), 0.35)]))
    space = _impulses(n, sr, spaces, 1.0)
    click = _burst(press, sr, 0.004, (2000, 7000), rng)
    thock = _ring(press, sr, [rng.uniform(250, 450), rng.uniform(1000, 1600)], [0.01, 0.006], [1.0, 0.6])
    bar = _ring(space, sr, [rng.uniform(150, 250), rng.uniform(600, 900)], [0.02, 0.01], [1.0, 0.5])
    bar += _burst(space, sr, 0.006, (800, 4000), rng)

    y = _mix(click, (0.6, thock), (0.8, bar))
    return _finish(y), {"mean_interval_s": float(mean), "event_times": _floats(np.sort(np.concatenate([keys, spaces])))}


def clock_tick(rng, sr, duration):
    """Mechanical clock: alternating tick and tock at a fixed period."""
    n = _num(sr, duration)
    period = float(rng.choice([0.5, 1.0, 1.0 / 3.0]))
    ticks = np.arange(rng.uniform(0.0, 0.1), duration, period)
    even = np.arange(len(ticks)) % 2 == 0
    tick = _impulses(n, sr, ticks[even])
    tock = _impulses(n, sr, ticks[~even])
    f1, f2 = rng.uniform(2500, 4000), rng.uniform(5000, 7000)
    tau = rng.uniform(0.003, 0.008)
    y = _ring(tick, sr, [f1, f2], [tau, tau / 2], [1.0, 0.5])
    y += _ring(tock, sr, [0.8 * f1, 0.8 * f2], [tau, tau / 2], [0.9, 0.4])
    body = _ring(tick + tock, sr, [rng.uniform(800, 1200)], [0.02], [1.0])
    y = y / (np.abs(y).max() + 1e-12) + 0.3 * body / (np.abs(body).max() + 1e-12)
    y += 0.3 * _burst(tick + tock, sr, 0.002, (4000, 12000), rng)
    return _finish(y), {"period_s": period, "event_times": _floats(ticks)}


# --------------------------------------------------------------------------------------------
# music
# --------------------------------------------------------------------------------------------


def _kick(rng, sr):
    length = int(0.4 * sr)
    t = np.arange(length) / sr
    f0, f1 = rng.uniform(120, 180), rng.uniform(45, 60)
    freq = f1 + (f0 - f1) * np.exp(-t / 0.03)
    body = np.sin(_TWO_PI * np.cumsum(freq) / sr) * np.exp(-t / rng.uniform(0.12, 0.25))
    click = np.exp(-t / 0.002) * 0.3
    return body + click


def _snare(rng, sr):
    length = int(0.3 * sr)
    t = np.arange(length) / sr
    noise = _filt(_noise(rng, length), "bandpass", (1000, 6000), sr) * np.exp(-t / rng.uniform(0.08, 0.15))
    tone = np.sin(_TWO_PI * rng.uniform(170, 220) * t) * np.exp(-t / 0.05)
    return noise / (np.abs(noise).max() + 1e-12) + 0.5 * tone


def _hat(rng, sr, tau):
    length = int(5 * tau * sr)
    t = np.arange(length) / sr
    h = _filt(_noise(rng, length), "highpass", _cap(7000, sr, 0.35), sr) * np.exp(-t / tau)
    return h / (np.abs(h).max() + 1e-12)


def music_beat(rng, sr, duration):
    """Drum pattern with a clear beat: kick, snare on 2 and 4, hi-hats; optional bass."""
    n = _num(sr, duration)
    bpm = int(rng.choice(BPM_CHOICES))
    beat = 60.0 / bpm
    style = str(rng.choice(["four_on_floor", "rock"]))
    beats = np.arange(0.0, duration, beat)
    kick, snare = _kick(rng, sr), _snare(rng, sr)
    hat, open_hat = _hat(rng, sr, 0.025), _hat(rng, sr, 0.12)
    y = np.zeros(n)
    for i, b in enumerate(beats):
        s = int(round(b * sr))
        pos = i % 4
        if style == "four_on_floor" or pos in (0, 2):
            _place(y, s, kick * (1.0 if pos == 0 else 0.85))
        if pos in (1, 3):
            _place(y, s, 0.7 * snare)
        _place(y, s, 0.2 * hat)
        off = int(round((b + beat / 2) * sr))
        if style == "four_on_floor":
            _place(y, off, 0.25 * open_hat)
        else:
            _place(y, off, 0.2 * hat)
            if pos == 2 and rng.random() < 0.7:
                _place(y, off, 0.6 * kick)
    bass_note = None
    if rng.random() < 0.7:
        bass_note = rng.uniform(45, 90)
        length = int(beat * sr)
        tb = np.arange(length) / sr
        note = np.sin(_TWO_PI * bass_note * tb) * np.exp(-tb / (0.5 * beat)) * np.minimum(1, tb / 0.005)
        for i, b in enumerate(beats):
            _place(y, int(round(b * sr)), 0.35 * note * (1.0 if i % 2 == 0 else 0.8))
    info = {"bpm": bpm, "beat_times": _floats(beats), "style": style,
            "bass_hz": None if bass_note is None else float(bass_note)}
    return _finish(y), info


_SCALES = {"major_pentatonic": [0, 2, 4, 7, 9, 12, 14, 16], "minor_pentatonic": [0, 3, 5, 7, 10, 12, 15, 17],
           "major": [0, 2, 4, 5, 7, 9, 11, 12]}


def _note(sr, freq, length, timbre, rng_phase):
    t = np.arange(length) / sr
    if timbre == "mallet":
        mod = 3.0 * np.exp(-t / 0.15) * np.sin(_TWO_PI * 3.5 * freq * t)
        y = np.sin(_TWO_PI * freq * t + mod + rng_phase)
    else:
        y = np.zeros(length)
        amps = (1.0, 0.5, 0.3, 0.15) if timbre == "pluck" else (1.0, 0.6, 0.4, 0.3)
        for h, a in enumerate(amps, start=1):
            if h * freq < 0.45 * sr:
                y += a * np.sin(_TWO_PI * h * freq * t + rng_phase * h)
    return y


def music_melody(rng, sr, duration):
    """A melody on a pentatonic or major scale with a steady pulse (accented beats, soft bass)."""
    n = _num(sr, duration)
    bpm = int(rng.choice(BPM_CHOICES))
    beat = 60.0 / bpm
    root_midi = int(rng.integers(57, 70))
    scale_name = str(rng.choice(list(_SCALES)))
    scale = _SCALES[scale_name]
    timbre = str(rng.choice(["pluck", "mallet", "organ"]))
    beats = np.arange(0.0, duration, beat)
    kernel_len = int(1.5 * beat * sr)
    cache = {}
    y = np.zeros(n)
    degree = int(rng.integers(0, 4))
    onsets = []
    for i, b in enumerate(beats):
        subdiv = 2 if rng.random() < 0.4 else 1
        for j in range(subdiv):
            start = b + j * beat / subdiv
            if start >= duration:
                break
            degree = int(np.clip(degree + rng.integers(-2, 3), 0, len(scale) - 1))
            if degree not in cache:
                f = 440.0 * 2 ** ((root_midi + scale[degree] - 69) / 12)
                cache[degree] = _note(sr, f, kernel_len, timbre, rng.uniform(0, 1))
            note_len = beat / subdiv
            t = np.arange(kernel_len) / sr
            if timbre == "organ":
                env = np.clip(t / 0.01, 0, 1) * np.clip((note_len * 0.9 - t) / 0.03 + 1, 0, 1)
            else:
                env = np.clip(t / 0.003, 0, 1) * np.exp(-t / (0.35 * beat))
            accent = 1.0 if (i % 4 == 0 and j == 0) else (0.8 if j == 0 else 0.6)
            _place(y, int(round(start * sr)), accent * env * cache[degree])
            onsets.append(start)
    # the pulse: a soft bass pluck on every beat (root / fifth, two octaves down)
    f_bass = 440.0 * 2 ** ((root_midi - 24 - 69) / 12)
    tb = np.arange(int(beat * sr)) / sr
    bass_env = np.clip(tb / 0.004, 0, 1) * np.exp(-tb / (0.3 * beat))
    root = np.sin(_TWO_PI * f_bass * tb) + 0.3 * np.sin(_TWO_PI * 2 * f_bass * tb)
    fifth = np.sin(_TWO_PI * 1.5 * f_bass * tb) + 0.3 * np.sin(_TWO_PI * 3 * f_bass * tb)
    # and a soft broadband tick on every beat (brushed shaker), so the beat has onsets in
    # most frequency bands, not only in those of the melody's partials
    tick_len = int(0.06 * sr)
    tick = _filt(_noise(rng, tick_len), "bandpass", (300, 12000), sr) * _decay(tick_len, sr, 0.012)
    tick /= np.abs(tick).max() + 1e-12
    for i, b in enumerate(beats):
        _place(y, int(round(b * sr)), 0.5 * bass_env * (root if i % 2 == 0 else fifth))
        _place(y, int(round(b * sr)), (0.3 if i % 4 == 0 else 0.2) * tick)
    info = {"bpm": bpm, "beat_times": _floats(beats), "root_midi": root_midi, "scale": scale_name,
            "timbre": timbre, "note_times": _floats(onsets)}
    return _finish(y), info


# --------------------------------------------------------------------------------------------
# animals and voices
# --------------------------------------------------------------------------------------------


def birds(rng, sr, duration):
    """Birdsong: phrases of short frequency-swept (sometimes trilled) chirps, 1-2 birds."""
    n = _num(sr, duration)
    y = np.zeros(n)
    phrases = []
    top = 0.42 * sr
    for bird in range(int(rng.integers(1, 3))):
        fc = min(rng.uniform(2500, 5500), 0.75 * top)
        dur_c, span = rng.uniform(0.03, 0.12), rng.uniform(-0.5, 0.5) * fc
        trill, depth = (rng.uniform(20, 60), rng.uniform(0.03, 0.1) * fc) if rng.random() < 0.5 else (0.0, 0.0)
        t = rng.uniform(0.0, 0.2) if bird == 0 else rng.uniform(0.2, 1.5)
        while t < duration:
            phrases.append(t)
            for _ in range(int(rng.integers(3, 9))):
                d = dur_c * rng.uniform(0.8, 1.2)
                length = int(d * sr)
                tc = np.arange(length) / sr
                f = np.clip(fc - span / 2 + span * tc / d + depth * np.sin(_TWO_PI * trill * tc), 500, top)
                ph = _TWO_PI * np.cumsum(f) / sr
                chirp = (np.sin(ph) + 0.2 * np.sin(2 * ph) * (2 * f.max() < top)) * np.sin(np.pi * tc / d) ** 2
                _place(y, int(t * sr), chirp * rng.uniform(0.6, 1.0))
                t += d + rng.uniform(0.03, 0.12)
            t += rng.uniform(0.3, 1.5)
    return _finish(y), {"event_times": _floats(sorted(phrases))}


def dog_bark(rng, sr, duration):
    """Dog barking: harsh harmonic barks with a rise-fall pitch, in groups of 1-4."""
    n = _num(sr, duration)
    f0 = rng.uniform(180, 550)
    freq = np.zeros(n)
    amp = np.zeros(n)
    barks, t = [], rng.uniform(0.0, 0.05)
    while t < duration:
        for _ in range(int(rng.integers(1, 5))):
            d = rng.uniform(0.08, 0.22)
            s, e = int(t * sr), min(n, int((t + d) * sr))
            if e <= s:
                break
            tau = np.arange(e - s) / (d * sr)
            freq[s:e] = f0 * rng.uniform(0.9, 1.1) * (1.0 + 0.4 * np.sin(np.pi * np.minimum(tau * 1.4, 1.0)) - 0.2 * tau)
            amp[s:e] = np.minimum(1.0, tau * d / 0.008) * np.exp(-3.0 * tau)
            barks.append(t)
            t += d + rng.uniform(0.12, 0.3)
        t += rng.uniform(0.6, 2.0)
    src = _saw(_cycles(np.maximum(freq, 1.0), sr)) + rng.uniform(0.3, 0.6) * _noise(rng, n)
    k = 550.0 / f0
    sos = _formant_sos([rng.uniform(500, 900), rng.uniform(1200, 2000), rng.uniform(2500, 3500)],
                       [200 * k ** 0.3, 250, 300], sr)
    y = _soft_clip(sps.sosfilt(sos, src * amp), 3.0)
    return _finish(y), {"f0": float(f0), "event_times": _floats(barks)}


def cat_meow(rng, sr, duration):
    """Cat meowing: 'mee-ow' with a rise-fall pitch and a moving vowel."""
    n = _num(sr, duration)
    y = np.zeros(n)
    meows, t = [], rng.uniform(0.02, 0.2)
    filters = [_formant_sos(f, [150, 200, 250], sr) for f in
               ([rng.uniform(350, 450), rng.uniform(2200, 2700), 3600],
                [rng.uniform(900, 1100), rng.uniform(1500, 1800), 3200],
                [rng.uniform(550, 700), rng.uniform(1000, 1200), 3000])]
    while t < duration:
        d = rng.uniform(0.5, 1.2)
        length = int(d * sr)
        tau = np.arange(length) / length
        fs_, fp, fe = rng.uniform(450, 600), rng.uniform(700, 1000), rng.uniform(400, 550)
        peak = rng.uniform(0.3, 0.5)
        f = np.where(tau < peak, fs_ + (fp - fs_) * np.sin(0.5 * np.pi * tau / peak),
                     fe + (fp - fe) * np.cos(0.5 * np.pi * (tau - peak) / (1 - peak)))
        f = f * (1 + 0.02 * np.sin(_TWO_PI * 6.0 * tau * d))
        src = _saw(np.cumsum(f) / sr) * np.clip(tau * d / 0.03, 0, 1) * np.clip((1 - tau) * d / 0.1, 0, 1)
        w_i = np.clip(1 - tau / peak, 0, 1)
        w_u = np.clip((tau - peak) / (1 - peak), 0, 1)
        w_a = 1 - w_i - w_u
        meow = sum(w * sps.sosfilt(sos, src) for w, sos in zip((w_i, w_a, w_u), filters))
        _place(y, int(t * sr), meow)
        meows.append(t)
        t += d + rng.uniform(0.8, 2.0)
    return _finish(y), {"event_times": _floats(meows)}


_VOWELS = np.array([[730, 1090, 2440], [530, 1840, 2480], [270, 2290, 3010], [570, 840, 2410],
                    [300, 870, 2240], [660, 1720, 2410], [490, 1350, 1690]], dtype=float)


def speech_babble(rng, sr, duration):
    """Speech-like babble: 1-3 talkers of formant-filtered buzz syllables with intonation."""
    n = _num(sr, duration)
    t_all = np.arange(n) / sr
    y = np.zeros(n)
    talkers = int(rng.choice([1, 1, 2, 3]))
    tail = np.zeros(int(0.03 * sr))
    fric_sos = _sos("bandpass", (3000, 7000), sr)
    for k in range(talkers):
        f0 = rng.uniform(90, 240)
        scale = 1.0 + 0.2 * (f0 - 90) / 150 + rng.uniform(-0.05, 0.05)
        freq = f0 * (1 + 0.12 * _sin(rng.uniform(0.2, 0.5) * t_all + rng.random())
                     - 0.05 * (t_all - 2.0 * np.floor(t_all / 2.0)))
        buzz = _saw(_cycles(freq, sr))
        # each vowel's cascade as one transfer function: cheaper per short syllable than sos
        vowels = [sps.sos2tf(_formant_sos(v * scale, [80, 100, 150], sr)) for v in _VOWELS]
        rate = rng.uniform(3.5, 6.0)
        t = rng.uniform(0.0, 0.1) if k == 0 else rng.uniform(0.0, 1.0)
        amp = rng.uniform(0.5, 1.0) if k else 1.0
        while t < duration:
            d = rng.uniform(0.6, 1.4) / rate
            s, e = int(t * sr), min(n, int((t + d) * sr))
            if e - s > 8:
                env = np.sin(np.linspace(0.0, np.pi, e - s))
                env = env * (2.0 - env)  # fuller than a plain half-sine
                b, a = vowels[int(rng.integers(len(vowels)))]
                _place(y, s, amp * sps.lfilter(b, a, np.concatenate([buzz[s:e] * env, tail])))
                if rng.random() < 0.3:
                    m = int(rng.uniform(0.03, 0.08) * sr)
                    fric = sps.sosfilt(fric_sos, _noise(rng, m)) * np.hanning(m)
                    _place(y, s - m // 2, 0.15 * amp * fric)
            t += d + (rng.uniform(0.1, 0.4) if rng.random() < 0.2 else 0.0)
    return _finish(y), {"talkers": talkers}


def baby_cry(rng, sr, duration):
    """Baby crying: high wailing cries with rise-fall pitch and vibrato, gasps between."""
    n = _num(sr, duration)
    f0 = rng.uniform(380, 520)
    freq = np.full(n, f0)
    amp = np.zeros(n)
    gasp_t, cries, t = [], [], rng.uniform(0.0, 0.05)
    while t < duration:
        d = rng.uniform(0.6, 1.6)
        s, e = int(t * sr), min(n, int((t + d) * sr))
        tau = np.arange(e - s) / (d * sr)
        lift = rng.uniform(0.1, 0.3)
        freq[s:e] = f0 * (1 + lift * np.sin(np.pi * tau)) * (1 + 0.03 * np.sin(_TWO_PI * 6.5 * tau * d))
        amp[s:e] = np.clip(tau * d / 0.04, 0, 1) * np.clip((1 - tau) * d / 0.08, 0, 1)
        cries.append(t)
        t += d
        gap = rng.uniform(0.15, 0.45)
        gasp_t.append(t + 0.02)
        t += gap
    src = _saw(_cycles(freq, sr)) * amp
    sos = _formant_sos([rng.uniform(900, 1200), rng.uniform(1800, 2500), rng.uniform(3200, 4200)],
                       [200, 250, 300], sr)
    y = _soft_clip(sps.sosfilt(sos, src), 1.5)
    gasp = _burst(_impulses(n, sr, gasp_t), sr, 0.12, (1000, 4000), rng)
    y = y / (np.abs(y).max() + 1e-12) + 0.1 * gasp / (np.abs(gasp).max() + 1e-12)
    return _finish(y), {"f0": float(f0), "event_times": _floats(cries)}


# --------------------------------------------------------------------------------------------
# vehicles, machines and weather
# --------------------------------------------------------------------------------------------


def _engine_tone(rng, sr, firing_hz, n):
    """Combustion pulses at ``firing_hz`` (array), per-cycle amplitude jitter, low-passed."""
    c = _cycles(firing_hz, sr)
    frac = c - np.floor(c)
    jitter = 1 + 0.25 * rng.standard_normal(int(c[-1]) + 2)
    pulse = np.exp(-frac * rng.uniform(6, 12)) * jitter[c.astype(int)]
    pulse -= pulse.mean()
    return pulse + 0.3 * _sin(0.5 * c)


def engine(rng, sr, duration):
    """Combustion engine idling, or idling with revs."""
    n = _num(sr, duration)
    mode = str(rng.choice(["idle", "revving"]))
    cyl = int(rng.choice([4, 6, 8]))
    idle = rng.uniform(650, 1000)
    rate = 100.0
    m = int(duration * rate) + 2
    rpm = np.full(m, idle)
    revs = []
    if mode == "revving":
        tc = np.arange(m) / rate
        t = rng.uniform(0.1, 0.8)
        while t < duration:
            peak, up, down = rng.uniform(2500, 5000), rng.uniform(0.2, 0.5), rng.uniform(0.5, 1.2)
            bump = np.where(tc < t, 0.0, np.where(tc < t + up, (tc - t) / up, np.exp(-(tc - t - up) / (down / 3))))
            rpm += (peak - idle) * bump
            revs.append(t)
            t += up + down + rng.uniform(0.5, 2.0)
    rpm_audio = np.interp(np.arange(n) / sr, np.arange(m) / rate, rpm) * (1 + 0.02 * _control(rng, n, sr, 50, 3))
    firing = rpm_audio / 60.0 * cyl / 2.0
    y = _filt(_engine_tone(rng, sr, firing, n), "lowpass", rng.uniform(600, 1500), sr)
    load = np.sqrt(rpm_audio / idle)
    mech = _filt(_noise(rng, n), "bandpass", (1000, 4000), sr)
    y = y / (np.abs(y).max() + 1e-12) * load + 0.05 * mech * load
    return _finish(y), {"mode": mode, "cylinders": cyl, "idle_rpm": float(idle), "event_times": _floats(revs)}


def _pass_by(rng, sr, duration, speeds, closests, speed_of_sound):
    """A source passing on a straight line: ``(n, speed, closest, t_pass, r, doppler)``: the
    sample count, a speed (m/s) and closest distance (m) drawn from the ranges ``speeds`` /
    ``closests``, the time of the pass (30..70 % of the clip), the distance and the Doppler
    factor per sample."""
    n = _num(sr, duration)
    t = np.arange(n) / sr
    speed, closest = rng.uniform(*speeds), rng.uniform(*closests)
    t_pass = rng.uniform(0.3, 0.7) * duration
    x = speed * (t - t_pass)
    r = np.hypot(x, closest)
    doppler = speed_of_sound / (speed_of_sound + speed * x / r)
    return n, speed, closest, t_pass, r, doppler


def _pass_info(rng, speed, closest, t_pass, **extra) -> dict:
    """The info of a pass-by clip (:func:`_pass_by`): its geometry, a drawn direction, ``extra``."""
    return {"moving": True, "speed_mps": float(speed), "closest_m": float(closest), "pass_time_s": float(t_pass),
            "direction": int(rng.choice([-1, 1])), **extra}


def passing_vehicle(rng, sr, duration, speed_of_sound: float = 343.0):
    """A car passing by: engine and tyre noise swelling and fading, with a Doppler pitch drop."""
    n, speed, closest, t_pass, r, doppler = _pass_by(rng, sr, duration, (8, 25), (2.5, 8.0), speed_of_sound)
    rpm = rng.uniform(1800, 3200)
    cyl = int(rng.choice([4, 6]))
    firing = rpm / 60 * cyl / 2 * doppler * (1 + 0.01 * _control(rng, n, sr, 50, 2))
    eng = _filt(_engine_tone(rng, sr, firing, n), "lowpass", rng.uniform(700, 1500), sr)
    tyre = _filt(_noise(rng, n), "bandpass", (200, rng.uniform(1000, 2500)), sr)
    rush = _filt(_noise(rng, n), "highpass", 2000, sr)
    e = eng / (np.abs(eng).max() + 1e-12)
    y = (e + 0.5 * tyre / (np.abs(tyre).max() + 1e-12) + 0.1 * rush / (np.abs(rush).max() + 1e-12)) * closest / r
    return _finish(y), _pass_info(rng, speed, closest, t_pass, rpm=float(rpm))


def helicopter(rng, sr, duration, speed_of_sound: float = 343.0):
    """Helicopter flying over: rotor blade slap, tail rotor buzz, turbine whine, Doppler."""
    n, speed, closest, t_pass, r, doppler = _pass_by(rng, sr, duration, (20, 50), (30, 100), speed_of_sound)
    blade = rng.uniform(12, 22)
    cb = _cycles(blade * doppler, sr)
    frac = cb - np.floor(cb)
    slap = np.exp(-frac * rng.uniform(15, 30))
    slap = _filt(slap - slap.mean(), "bandpass", (60, 1500), sr)
    tail = _filt(_saw(_cycles(rng.uniform(60, 110) * doppler, sr)), "lowpass", 800, sr)
    whine = _sin(_cycles(_cap(rng.uniform(2500, 5000), sr, 0.4) * doppler, sr))
    y = slap / (np.abs(slap).max() + 1e-12) + 0.3 * tail / (np.abs(tail).max() + 1e-12) + 0.05 * whine
    y = y * closest / r
    return _finish(y), _pass_info(rng, speed, closest, t_pass, blade_hz=float(blade))


def wind(rng, sr, duration):
    """Wind: low rushing noise in gusts with a whistling resonance on the strong gusts."""
    n = _num(sr, duration)
    gust = np.exp(rng.uniform(0.4, 0.8) * _control(rng, n, sr, 50, rng.uniform(0.2, 0.8)))
    noise = _noise(rng, n)
    low = _filt(noise, "lowpass", rng.uniform(300, 700), sr)
    fc = rng.uniform(500, 1200)
    whistle_ = _filt(_noise(rng, n), "bandpass", (fc * 0.95, fc * 1.05), sr)
    hiss = _filt(noise, "highpass", 2000, sr)

    y = _unit(low) * gust + rng.uniform(0.2, 0.6) * _unit(whistle_) * gust ** 2 + 0.05 * _unit(hiss) * gust
    return _finish(y), {"whistle_hz": float(fc)}


def rain(rng, sr, duration):
    """Rain: broadband hiss plus many small drop pings; light to heavy."""
    n = _num(sr, duration)
    intensity = rng.uniform(0, 1)
    k = int(rng.poisson((150 + 1500 * intensity) * duration))
    idx = rng.integers(0, n, k)
    amps = rng.random(k) ** 3
    groups = rng.integers(0, 3, k)
    y = np.zeros(n)
    for g in range(3):
        x = np.zeros(n)
        np.add.at(x, idx[groups == g], amps[groups == g])
        y += _ring(x, sr, [rng.uniform(1500, 6000)], [rng.uniform(0.002, 0.008)], [1.0])
    x = np.zeros(n)
    np.add.at(x, idx, amps)
    y = y / (np.abs(y).max() + 1e-12) + 0.5 * _filt(x, "highpass", 3000, sr)
    hiss = _filt(_noise(rng, n), "bandpass", (800, 8000), sr)
    y = y + (0.15 + 0.25 * intensity) * hiss
    return _finish(y), {"intensity": float(intensity)}


def church_bell(rng, sr, duration):
    """A large church bell tolling: hum, prime, tierce, quint and nominal partials, long decay."""
    n = _num(sr, duration)
    f = rng.uniform(250, 500)
    strikes = np.arange(rng.uniform(0.0, 0.05), duration, rng.uniform(1.2, 2.8))
    x = _impulses(n, sr, strikes)
    k = rng.uniform(0.8, 1.2)
    ratios = [0.5, 1.0, 1.19, 1.5, 2.0, 2.52, 3.0]
    taus = [3.5 * k, 2.5 * k, 1.8 * k, 1.2 * k, 1.5 * k, 0.6 * k, 0.4 * k]
    amps = [0.6, 0.8, 0.7, 0.4, 1.0, 0.4, 0.3]
    y = _ring(x, sr, [f * q for q in ratios], taus, amps)
    y += 0.2 * np.abs(y).max() * _burst(x, sr, 0.003, (1000, 6000), rng)
    return _finish(y), {"nominal_hz": float(2 * f), "event_times": _floats(strikes)}


# --------------------------------------------------------------------------------------------
# registry
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SoundClass:
    """One sound class and the category tags the motion side reacts to.

    rhythmic: a steady beat to move to (``info['bpm']`` and ``info['beat_times']`` are set);
    loud_sudden: startling impulsive sounds; alarming: sirens, alarms and warning signals;
    pleasant: music and birdsong; moving: a source that travels (the clip carries its own
    Doppler / pass-by level where ``info['moving']`` is set by the function).
    """

    name: str
    function: SynthFn
    rhythmic: bool = False
    loud_sudden: bool = False
    alarming: bool = False
    pleasant: bool = False
    moving: bool = False
    description: str = ""

    @property
    def tags(self) -> dict[str, bool]:
        return {k: getattr(self, k) for k in TAG_NAMES}

    def __call__(self, rng: np.random.Generator, sr: int, duration: float):
        return self.function(rng, sr, duration)


#: The tag fields of :class:`SoundClass`, in order.
TAG_NAMES = ("rhythmic", "loud_sudden", "alarming", "pleasant", "moving")


def _register(fn: SynthFn, **tags) -> SoundClass:
    doc = (fn.__doc__ or "").strip().splitlines()
    return SoundClass(name=fn.__name__, function=fn, description=doc[0] if doc else "", **tags)


SOUND_CLASSES: dict[str, SoundClass] = {
    sc.name: sc
    for sc in [
        _register(siren, alarming=True),
        _register(car_alarm, alarming=True),
        _register(smoke_alarm, alarming=True),
        _register(car_horn, alarming=True),
        _register(bicycle_bell, alarming=True),
        _register(whistle, alarming=True),
        _register(phone_ring),
        _register(doorbell),
        _register(church_bell),
        _register(explosion, loud_sudden=True),
        _register(glass_break, loud_sudden=True),
        _register(thunder, loud_sudden=True),
        _register(gunshot, loud_sudden=True),
        _register(door_slam, loud_sudden=True),
        _register(footsteps, moving=True),
        _register(knocking),
        _register(hammering),
        _register(clapping),
        _register(applause),
        _register(typing),
        _register(clock_tick),
        _register(music_beat, rhythmic=True, pleasant=True),
        _register(music_melody, rhythmic=True, pleasant=True),
        _register(birds, pleasant=True),
        _register(dog_bark),
        _register(cat_meow),
        _register(speech_babble),
        _register(baby_cry),
        _register(engine),
        _register(passing_vehicle, moving=True),
        _register(helicopter, moving=True),
        _register(wind),
        _register(rain),
    ]
}

#: Class names in registry order (a stable label index).
CLASS_NAMES: tuple[str, ...] = tuple(SOUND_CLASSES)


def classes_with(tag: str) -> list[str]:
    """Names of the classes whose tag ``tag`` is set (one of :data:`TAG_NAMES`)."""
    if tag not in TAG_NAMES:
        raise ValueError(f"unknown tag {tag!r}; tags are {TAG_NAMES}")
    return [name for name, sc in SOUND_CLASSES.items() if getattr(sc, tag)]


# --------------------------------------------------------------------------------------------
# clips and envelopes
# --------------------------------------------------------------------------------------------


def make_clip(
    class_name: str,
    rng: np.random.Generator,
    sr: int,
    total_duration: float = 10.0,
    *,
    onset_s: float | None = None,
    duration_s: float | None = None,
    peak_dbfs: float | None = None,
    fade_in_s: float = 0.005,
    fade_out_s: float = 0.05,
) -> tuple[np.ndarray, dict]:
    """One mono clip of ``total_duration`` seconds holding one sound of ``class_name``.

    Drawn unless given: the onset (0 s with probability 0.3, otherwise uniform in 0..3 s), the
    duration (uniform from a few seconds up to the end of the clip), and the peak level
    (uniform -30..-3 dBFS; ``info['gain']`` is its linear amplitude). Raised-cosine fades avoid
    clicks. Returns the signal ``(n,)`` float32 and an info dict with ``class``, ``onset_s``,
    ``offset_s``, ``gain``, ``peak_dbfs``, the class ``tags``, ``moving``, the drawn ``params``
    and, where the class has them, ``bpm`` and absolute ``beat_times`` / ``event_times``
    (seconds in the clip, only those inside the sound).
    """
    if class_name not in SOUND_CLASSES:
        raise KeyError(f"unknown sound class {class_name!r}; known: {', '.join(CLASS_NAMES)}")
    sc = SOUND_CLASSES[class_name]
    n_total = _num(sr, total_duration)
    if onset_s is None:
        onset_s = 0.0 if rng.random() < 0.3 else rng.uniform(0.0, min(3.0, 0.5 * total_duration))
    onset_s = float(np.clip(onset_s, 0.0, total_duration))
    remaining = total_duration - onset_s
    if duration_s is None:
        duration_s = rng.uniform(min(3.0, remaining), remaining)
    duration_s = float(np.clip(duration_s, 1.0 / sr, remaining))
    if peak_dbfs is None:
        peak_dbfs = rng.uniform(-30.0, -3.0)
    gain = float(10.0 ** (peak_dbfs / 20.0))

    sound, params = sc(rng, sr, duration_s)
    sound = sound.astype(np.float64)
    m = len(sound)
    n_in, n_out = min(int(fade_in_s * sr), m // 2), min(int(fade_out_s * sr), m // 2)
    if n_in > 0:
        sound[:n_in] *= 0.5 - 0.5 * np.cos(np.pi * np.arange(n_in) / n_in)
    if n_out > 0:
        sound[m - n_out :] *= 0.5 + 0.5 * np.cos(np.pi * (np.arange(n_out) + 1) / n_out)
    start = int(round(onset_s * sr))
    out = np.zeros(n_total)
    _place(out, start, gain * sound)
    offset_s = min(total_duration, onset_s + m / sr)

    info = {"class": class_name, "onset_s": round(onset_s, 6), "offset_s": round(offset_s, 6), "gain": gain,
            "peak_dbfs": round(float(peak_dbfs), 4), "tags": sc.tags, "moving": bool(sc.moving or params.get("moving")),
            "params": params}
    if "bpm" in params:
        info["bpm"] = params["bpm"]
    for key in ("beat_times", "event_times"):
        if key in params:
            info[key] = _floats(onset_s + b for b in params[key] if b < duration_s)
    return out.astype(np.float32), info


def envelope(signal: np.ndarray, sr: int, fps: float) -> np.ndarray:
    """RMS per frame at ``fps`` frames a second (non-overlapping frames; frame ``i`` covers
    samples ``round(i * sr / fps)`` up to ``round((i + 1) * sr / fps)``).

    ``signal`` is ``(n,)`` or ``(channels, n)``; returns ``(n_frames,)`` or
    ``(channels, n_frames)`` with ``n_frames = ceil(n * fps / sr)`` (a short last frame is
    averaged over what it holds).
    """
    x = np.asarray(signal, dtype=np.float64)
    if x.ndim == 2:
        return np.stack([envelope(row, sr, fps) for row in x])
    n = len(x)
    n_frames = max(1, int(np.ceil(n * fps / sr - 1e-9)))
    if n == 0:
        return np.zeros(n_frames, dtype=np.float32)
    bounds = np.minimum(np.round(np.arange(n_frames) * sr / fps).astype(int), n)
    counts = np.diff(np.append(bounds, n))
    power = np.add.reduceat(x * x, np.minimum(bounds, n - 1))
    power = np.where(counts > 0, power, 0.0) / np.maximum(counts, 1)
    return np.sqrt(power).astype(np.float32)
