"""Heard through a measured head: does a model turn toward sounds it never trained on? (issue 24)

Heard mode (:mod:`mospa.generation.heard`) with the MIT KEMAR HRTF (``renderer="kemar"``,
``pip install 'mospa[hrtf]'``) instead of the spherical head the synthetic set was rendered
with, and sounds that are not any synthetic class: three STAND-INS built from the generators of
the PyPI package ``slab`` (its vowels, harmonic complexes and filters), not from
:mod:`mospa.synth.sounds`. No recording ships with any package here and nothing is downloaded,
so these are not recordings; the row's label says so.

- ``speech``: a run of slab vowels (a e i o u, each 0.12-0.28 s, pitch 80-200 Hz, gaps
  0.04-0.16 s) with a slow level contour: syllables, not babble;
- ``phone``: a melodic ringtone (four slab harmonic complexes, 0.1 s each, repeated every
  1.2 s): not the dual-tone cadences, trill or bell of the synthetic ``phone_ring``;
- ``blast``: a single noise burst through slab's low-pass (1.5-3 kHz) with a 0.35 s exponential
  decay, over a 200 Hz low-passed rumble decaying in 0.6 s (3 s in all).

Each sound starts at ``onset_s`` (1 s) and is scaled to a peak of ``peak_dbfs`` (-20 dBFS),
so at ``distance`` (2 m) it is received at -26 dB: not "loud" and not "quiet" by the synthetic
reaction table (:mod:`mospa.synth.choreography`). It is placed, static, at every azimuth of
``azimuths`` (degrees in the initial body frame: 0 ahead, positive to the left; default
+-60 and +-120) at the initial head's height, for every genre: 3 sounds x 4 azimuths x 3
genres = 36 clips of 8 s (240 frames). Nothing of any ground truth exists or is handed in.

Scored (:func:`score_measured_head`): the turn-toward rate (net yaw change over the clip beyond
``turn_deg`` toward the source's side, :func:`mospa.evaluation.metrics.reaction.turns_toward`),
the turn-away rate, the mean |yaw change|, per sound and per |azimuth|; and beside it, what the
synthetic data's own rules would do in the nearest situation (:func:`data_turn_share`: the
probability of a "turn" reaction in the matching row of the reaction table; a source behind a
listener mostly makes it look around, so the data itself turns on well under 1 of these clips).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch

from mospa.body import source_frame
from mospa.data.layout import GENRES
from mospa.evaluation.behaviour import fk_joints
from mospa.evaluation.metrics.reaction import TURN_DEG, turns_toward, yaw_change_deg
from mospa.generation.heard import SAMPLE_RATE, SAMPLES_PER_FRAME, generate_heard, initial_pose
from mospa.synth import binaural
from mospa.synth.choreography import describe_situation, reaction_rule

#: The stand-in sounds and the synthetic tags of the nearest synthetic situation (for
#: :func:`data_turn_share`): speech and a ringtone are untagged ("anything else"), a blast is loud_sudden.
SOUNDS: dict[str, tuple[str, ...]] = {"speech": (), "phone": (), "blast": ("loud_sudden",)}
AZIMUTHS: tuple[float, ...] = (60.0, -60.0, 120.0, -120.0)
LABEL = "heard, KEMAR head, slab-made stand-ins (speech, phone, blast; not recordings)"


class MeasuredHeadError(RuntimeError):
    """The measured head cannot be used here, phrased for the user."""


def _slab():
    try:
        return binaural._import_slab()
    except ImportError as err:
        raise MeasuredHeadError(f"the measured-head row needs the KEMAR HRTF and slab's sound generators: {err}") \
            from None


def _mono(sound) -> np.ndarray:
    return np.asarray(sound.data, np.float64)[:, 0]


@functools.lru_cache(maxsize=2)
def _vowel_bank(sr: int) -> tuple[np.ndarray, ...]:
    """slab's five vowels at four pitches (80-200 Hz), 0.3 s each (slab takes 0.1 s a vowel)."""
    slab = _slab()
    return tuple(_mono(slab.Sound.vowel(vowel=v, glottal_pulse_time=g, duration=0.3, samplerate=sr))
                 for v in "aeiou" for g in (5.0, 7.0, 9.5, 12.5))


def _speech(slab, rng: np.random.Generator, sr: int, n: int) -> np.ndarray:
    bank = _vowel_bank(sr)
    out, i = [], 0
    while i < n:
        y = bank[rng.integers(len(bank))][:int(rng.uniform(0.12, 0.28) * sr)].copy()
        ramp = min(int(0.02 * sr), len(y) // 2)
        y[:ramp] *= np.linspace(0.0, 1.0, ramp)
        y[len(y) - ramp:] *= np.linspace(1.0, 0.0, ramp)
        gap = np.zeros(int(rng.uniform(0.04, 0.16) * sr))
        out += [y * rng.uniform(0.4, 1.0), gap]
        i += len(y) + len(gap)
    y = np.concatenate(out)[:n]
    contour = 0.6 + 0.4 * np.sin(2 * np.pi * np.arange(n) / sr / rng.uniform(1.5, 3.0) + rng.uniform(0, 2 * np.pi))
    return y * contour


def _phone(slab, rng: np.random.Generator, sr: int, n: int) -> np.ndarray:
    base = rng.uniform(600.0, 900.0)
    notes = [_mono(slab.Sound.harmoniccomplex(f0=base * r, duration=0.1, samplerate=sr).ramp(duration=0.01))
             for r in (1.0, 1.25, 1.5, 2.0)]
    period = int(1.2 * sr)
    cycle = np.zeros(period)
    cycle[:sum(map(len, notes))] = np.concatenate(notes)
    return np.tile(cycle, -(-n // period))[:n]


def _blast(slab, rng: np.random.Generator, sr: int, n: int) -> np.ndarray:
    # the noise from the clip's generator (slab's own noises draw from numpy's global state),
    # shaped by slab's filters
    m = min(n, int(3.0 * sr))
    t = np.arange(m) / sr

    def lowpassed(cutoff: float) -> np.ndarray:
        return _mono(slab.Sound(rng.standard_normal(m), samplerate=sr).filter(frequency=cutoff, kind="lp"))[:m]

    crack, rumble = lowpassed(float(rng.uniform(1500, 3000))), lowpassed(200.0)
    y = np.zeros(n)
    y[:m] = crack / (np.abs(crack).max() + 1e-12) * np.exp(-t / 0.35) \
        + 0.8 * rumble / (np.abs(rumble).max() + 1e-12) * np.exp(-t / 0.6)
    return y


_MAKERS = {"speech": _speech, "phone": _phone, "blast": _blast}


def stand_in(name: str, rng: np.random.Generator, seconds: float, *, onset_s: float = 1.0,
             peak_dbfs: float = -20.0) -> np.ndarray:
    """(n,) float32 mono at 30720 Hz: silence until ``onset_s``, then the stand-in ``name``
    (one of :data:`SOUNDS`) to the end, peak ``peak_dbfs``."""
    if name not in _MAKERS:
        raise ValueError(f"stand-in sound {name!r}: choose one of {', '.join(_MAKERS)}")
    slab = _slab()
    sr = SAMPLE_RATE
    n = int(round(seconds * sr))
    start = min(n, int(round(onset_s * sr)))
    y = np.zeros(n)
    y[start:] = _MAKERS[name](slab, rng, sr, n - start)
    peak = np.abs(y).max()
    if peak <= 0:
        raise ValueError(f"stand-in {name!r} is silent over {seconds} s from {onset_s} s")
    return (y / peak * 10.0 ** (peak_dbfs / 20.0)).astype(np.float32)


def source_at(azimuth_deg: float, distance: float) -> np.ndarray:
    """(3,) world position ``distance`` m from the initial head at ``azimuth_deg`` (the initial
    body frame: identity rotation, head at (0, 1.61, 0)), at the head's height."""
    head, rot = initial_pose()
    return source_frame.to_world(binaural.local_position(math.radians(float(azimuth_deg)), 0.0, distance), rot, head)


@dataclass
class MeasuredHeadClips:
    """The clips of the row: N monos, their static sources, and what each one is."""

    mono: np.ndarray  # (N, n) float32 at 30720 Hz
    source_world: np.ndarray  # (N, 3)
    genre: np.ndarray  # (N,) int
    sound: list[str]
    azimuth_deg: np.ndarray  # (N,)
    distance: float
    peak_dbfs: float
    frames: int


def measured_head_clips(*, seed: int = 0, seconds: float = 8.0, onset_s: float = 1.0, distance: float = 2.0,
                        peak_dbfs: float = -20.0, azimuths: Sequence[float] = AZIMUTHS,
                        sounds: Sequence[str] = tuple(SOUNDS), genres: Sequence[int] | None = None,
                        num_genres: int = len(GENRES)) -> MeasuredHeadClips:
    """Every (sound, azimuth, genre) once; each sound drawn afresh per clip from ``seed``."""
    rng = np.random.default_rng(seed)
    genres = list(range(num_genres)) if genres is None else [int(g) for g in genres]
    mono, src, gen, snd, az = [], [], [], [], []
    for name in sounds:
        for a in azimuths:
            for g in genres:
                mono.append(stand_in(name, rng, seconds, onset_s=onset_s, peak_dbfs=peak_dbfs))
                src.append(source_at(a, distance))
                gen.append(g)
                snd.append(name)
                az.append(float(a))
    return MeasuredHeadClips(np.stack(mono), np.stack(src), np.array(gen, np.int64), snd, np.array(az),
                             float(distance), float(peak_dbfs), int(round(seconds * SAMPLE_RATE / SAMPLES_PER_FRAME)))


def data_turn_share(sound: str, azimuth_deg: float, distance: float, peak_dbfs: float) -> float:
    """P(a "turn" reaction) in the synthetic reaction table's row for the nearest situation."""
    rule = reaction_rule(describe_situation(SOUNDS[sound], distance, 10.0 ** (peak_dbfs / 20.0), azimuth_deg))
    return float(dict(rule.weights).get("turn", 0.0))


def score_measured_head(joints: torch.Tensor, clips: MeasuredHeadClips, turn_deg: float = TURN_DEG) -> dict[str, Any]:
    """The row's numbers from the generated joints (N, T, 25, 3) of ``clips``."""
    yaw = yaw_change_deg(joints)
    az = torch.as_tensor(clips.azimuth_deg, dtype=torch.float64)
    # the azimuth as the initial body sees it (the same frame the clips were placed in)
    head, rot = initial_pose()
    seen = torch.as_tensor(source_frame.azimuth_deg(source_frame.to_body(clips.source_world, rot, head)))
    wrong = (seen - az).abs() > 1e-6
    if bool(wrong.any()):
        i = int(wrong.nonzero()[0, 0])
        raise ValueError(f"measured-head clip {i}: its source sits at azimuth {float(seen[i]):.1f} degrees from the "
                         f"initial head, not the {float(az[i]):.1f} it is labelled with")
    toward = turns_toward(yaw, az, turn_deg)
    away = turns_toward(-yaw, az, turn_deg)
    share = [data_turn_share(s, a, clips.distance, clips.peak_dbfs) for s, a in zip(clips.sound, clips.azimuth_deg)]

    def summary(sel: np.ndarray) -> dict[str, float]:
        m = torch.as_tensor(sel)
        return {"clips": int(m.sum()), "turn_toward": float(toward[m].double().mean()),
                "turn_away": float(away[m].double().mean()), "mean_abs_yaw_deg": float(yaw[m].abs().mean()),
                "data_turn_share": float(np.mean(np.asarray(share)[sel]))}

    every = np.ones(len(clips.sound), bool)
    out = {"label": LABEL, **summary(every), "yaw_deg": yaw.tolist()}
    out["by_sound"] = {s: summary(np.array([c == s for c in clips.sound])) for s in dict.fromkeys(clips.sound)}
    out["by_azimuth"] = {f"{int(a)}": summary(np.abs(clips.azimuth_deg) == a)
                         for a in sorted(set(np.abs(clips.azimuth_deg).tolist()))}
    return out


def measured_head_row(module, clips: MeasuredHeadClips | None = None, *, steps: int | None = None,
                      guidance: float | None = None, seed: int = 0, batch_size: int = 12) -> dict[str, Any]:
    """Generate every clip in heard mode through the KEMAR head and score it."""
    _slab()
    clips = clips or measured_head_clips(seed=seed, num_genres=len(GENRES))
    gen = torch.Generator().manual_seed(int(seed))
    motion = []
    for a in range(0, len(clips.sound), batch_size):
        res = generate_heard(module, clips.mono[a:a + batch_size], clips.source_world[a:a + batch_size],
                             torch.as_tensor(clips.genre[a:a + batch_size]), clips.frames, steps=steps,
                             guidance=guidance, generator=gen, renderer="kemar")
        motion.append(torch.from_numpy(res.motion).float())
    joints = fk_joints(torch.cat(motion), getattr(module, "skeleton", None))
    return score_measured_head(joints, clips)
