"""``mospa data synth``: a SAM-like dataset, written in exactly the released layout.

Structure, as in SAM: audio clips (one procedural sound each, classes cycled so every class
has several clips), each played from the 16 source positions of :data:`SOURCE_POSITIONS` and
performed in the 3 genres: up to 48 sequences per clip. A sequence is 10 s; motion at 120 fps.

Ids: ``{audio:03d}{location:02d}{genre}``: the first three digits are the audio id, the last
the genre digit (0 dull, 1 neutral, 2 sensitive, matching the default ``data.genre_map``).

Per sequence: the dry clip gets its own onset shift and loudness; the character reacts
(:mod:`mospa.synth.reactions`); the source is rendered binaurally in the frame of the moving,
turning head (:mod:`mospa.synth.binaural`), so what the ears get is what that body would hear;
``sound_source`` is the source in the character's (root) local frame every frame.

Every sequence draws from its own seed ``(seed, sequence index)``, so the output does not
depend on the number of worker processes.
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mospa.data.audio import SAMPLE_RATE

SECONDS = 10.0
MOTION_FPS = 120
GENRE_DIGITS = {0: "0", 1: "1", 2: "2"}  # genre index -> id digit (default data.genre_map)
# 8 azimuths (every 45 deg, positive to the left, 0 ahead, 180 behind) x near / far, with
# small elevation changes. Positions are relative to the head at the start, in metres.
_AZ = [0, 45, 90, 135, 180, -135, -90, -45]
SOURCE_POSITIONS: tuple[tuple[float, float, float], ...] = tuple(
    (az, el, r) for r, els in ((1.5, (0, 10, -5, 5, 0, -10, 5, 10)), (4.0, (5, 0, 10, -5, 0, 5, -10, 0)))
    for az, el in zip(_AZ, els)
)
HEAD_HEIGHT = 1.61  # standing head-joint height of the default skeleton on the ground, metres


def source_offset(location: int) -> np.ndarray:
    """(x, y, z) of a location relative to the head, in the character's initial frame."""
    az, el, r = SOURCE_POSITIONS[location]
    a, e = math.radians(az), math.radians(el)
    return np.array([r * math.cos(e) * math.sin(a), r * math.sin(e), r * math.cos(e) * math.cos(a)])


@dataclass(frozen=True)
class SeqSpec:
    index: int
    id: str
    audio_id: int
    class_name: str
    location: int
    genre: int
    split: str
    subject: int


def plan_dataset(sequences: int, seed: int) -> tuple[list[SeqSpec], dict[int, str]]:
    """Which clip, location and genre each sequence gets, and the 8:1:1 split."""
    from mospa.synth.sounds import CLASS_NAMES

    if sequences < 3:
        raise ValueError("--sequences must be at least 3 (one per split)")
    per_clip = 48 if sequences >= 48 * len(CLASS_NAMES) else max(3, min(48, 3 * math.ceil(sequences / (3 * 2 * len(CLASS_NAMES)))))
    n_clips = math.ceil(sequences / per_clip)
    if n_clips > 999:
        raise ValueError("at most 999 audio clips (three-digit audio ids)")
    rng = np.random.default_rng([seed, 7])
    class_order = list(CLASS_NAMES)
    rng.shuffle(class_order)
    clips = {a + 1: class_order[a % len(class_order)] for a in range(n_clips)}
    specs = []
    for i in range(sequences):
        clip = i % n_clips + 1
        k = i // n_clips  # the k-th sequence of this clip
        genre = k % 3
        location = (k // 3 + 5 * clip) % len(SOURCE_POSITIONS)
        sid = f"{clip:03d}{location:02d}{GENRE_DIGITS[genre]}"
        specs.append(SeqSpec(i, sid, clip, clips[clip], location, genre, "", int(rng.integers(1, 13))))
    order = rng.permutation(sequences)
    n_val = max(1, round(sequences * 0.1))
    n_test = max(1, round(sequences * 0.1))
    split_of = {}
    for rank, i in enumerate(order):
        split_of[int(i)] = "test" if rank < n_test else "val" if rank < n_test + n_val else "train"
    specs = [SeqSpec(s.index, s.id, s.audio_id, s.class_name, s.location, s.genre, split_of[s.index], s.subject) for s in specs]
    return specs, clips


def _source_trajectory(spec: SeqSpec, info: dict, frames: int) -> np.ndarray:
    """World source positions (frames, 3); the character starts at the origin facing +z."""
    head0 = np.array([0.0, HEAD_HEIGHT, 0.0])
    p = head0 + source_offset(spec.location)
    traj = np.repeat(p[None], frames, axis=0)
    if info.get("moving") and "speed_mps" in info:
        # Passes the listener at the location's distance: straight line, tangent to the circle.
        d = p - head0
        d[1] = 0.0
        d /= max(np.linalg.norm(d), 1e-9)
        tangent = np.cross([0.0, 1.0, 0.0], d)
        t = np.arange(frames) / MOTION_FPS
        t_pass = float(info.get("onset_s", 0.0)) + float(info.get("pass_time_s", SECONDS / 2))
        traj = traj + (t - t_pass)[:, None] * float(info["speed_mps"]) * tangent[None]
    return traj


def _clip(audio_id: int, class_name: str, seed: int):
    from mospa.synth.sounds import make_clip

    return make_clip(class_name, np.random.default_rng([seed, 1, audio_id]), SAMPLE_RATE, SECONDS)


def render_sequence(spec: SeqSpec, seed: int) -> dict:
    """Everything written for one sequence (audio, motion npz contents, info)."""
    from mospa.synth.binaural import render_binaural, to_local
    from mospa.synth.reactions import choose_reaction, generate_motion
    from mospa.synth.sounds import SOUND_CLASSES, envelope

    rng = np.random.default_rng([seed, 2, spec.index])
    dry, info = _clip(spec.audio_id, spec.class_name, seed)
    # Per-sequence onset shift (0..1 s, more silence before the sound) and loudness (+-4 dB).
    shift = int(rng.uniform(0.0, 1.0) * SAMPLE_RATE)
    gain_db = float(rng.uniform(-4.0, 4.0))
    mono = np.zeros_like(dry)
    mono[shift:] = dry[: len(dry) - shift]
    mono *= 10 ** (gain_db / 20)
    info = dict(info)
    dt = shift / SAMPLE_RATE
    info["onset_s"] = min(SECONDS, float(info["onset_s"]) + dt)
    info["offset_s"] = min(SECONDS, float(info["offset_s"]) + dt)
    info["gain"] = float(info["gain"]) * 10 ** (gain_db / 20)
    for key in ("beat_times", "event_times"):
        if key in info:
            info[key] = [float(t) + dt for t in info[key] if float(t) + dt < SECONDS]
    frames = int(round(SECONDS * MOTION_FPS))
    info["envelope"] = envelope(mono, SAMPLE_RATE, MOTION_FPS)[:frames]
    source = _source_trajectory(spec, info, frames)
    az, _el, r = SOURCE_POSITIONS[spec.location]
    sc = SOUND_CLASSES[spec.class_name]
    reaction = choose_reaction(sc, r, info["gain"], rng, azimuth_deg=az)
    motion = generate_motion(rng, reaction, source, info, spec.genre)
    at_head = to_local(source, motion["head_pos"], motion["head_rot"])
    ears = render_binaural(mono, SAMPLE_RATE, at_head, fps=MOTION_FPS)
    peak = float(np.abs(ears).max())
    if peak > 0.99:  # keep within full scale; loudness order between sequences survives
        ears *= 0.99 / peak
    return {
        "spec": spec,
        "ears": ears.astype(np.float32),
        "poses": motion["poses"].astype(np.float32),
        "trans": motion["trans"].astype(np.float32),
        "sound_source": motion["sound_source"].astype(np.float32),
        "reaction": reaction,
        "info": {k: v for k, v in info.items() if k not in ("envelope", "params")},
    }


def _write_sequence(root: Path, out: dict) -> dict:
    import soundfile as sf

    from mospa.utils.io import atomic_path

    spec: SeqSpec = out["spec"]
    for ear, ch in (("l", 0), ("r", 1)):
        with atomic_path(root / "audio" / f"{spec.id}_{ear}.wav", suffix=".wav") as tmp:
            sf.write(tmp, out["ears"][ch], SAMPLE_RATE, subtype="PCM_16")
    with atomic_path(root / "motion" / f"{spec.id}.npz", suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, betas=np.zeros(300, np.float32), poses=out["poses"], trans=out["trans"],
                     sound_source=out["sound_source"])
    return {"id": spec.id, "class": spec.class_name, "location": spec.location, "genre": spec.genre,
            "reaction": out["reaction"], "split": spec.split, "onset_s": out["info"]["onset_s"],
            "bpm": out["info"].get("bpm")}


def _job(args: tuple[str, SeqSpec, int]) -> dict:
    root, spec, seed = args
    return _write_sequence(Path(root), render_sequence(spec, seed))


def generate_dataset(out: str | Path, sequences: int = 60, seed: int = 0, workers: int = 2, progress: bool = True) -> Path:
    """Write the dataset to ``out``; deterministic for a seed whatever the worker count."""
    import json

    from mospa.utils.io import write_text_atomic
    from mospa.utils.progress import track

    root = Path(out)
    (root / "audio").mkdir(parents=True, exist_ok=True)
    (root / "motion").mkdir(parents=True, exist_ok=True)
    (root / "splits").mkdir(parents=True, exist_ok=True)
    specs, clips = plan_dataset(sequences, seed)
    jobs = [(str(root), s, seed) for s in specs]
    if workers <= 1:
        results = [_job(j) for j in (track(jobs, "synthesising") if progress else jobs)]
    else:
        from mospa.data.cache import _one_blas_thread

        with ProcessPoolExecutor(max_workers=workers, initializer=_one_blas_thread) as pool:
            it = pool.map(_job, jobs, chunksize=4)
            results = list(track(it, "synthesising", total=len(jobs)) if progress else it)
    for split in ("train", "val", "test"):
        ids = [s.id for s in specs if s.split == split]
        write_text_atomic(root / "splits" / f"crossmodal_{split}.txt", "\n".join(ids) + "\n")
    write_text_atomic(root / "audio.txt", "".join(f"{a:03d} {c}\n" for a, c in sorted(clips.items())))
    write_text_atomic(root / "subject_ids.txt", "".join(f"{s.id} S{s.subject:02d}\n" for s in specs))
    write_text_atomic(root / "ignore_list.txt", "")
    ssl = np.stack([source_offset(i) for i in range(len(SOURCE_POSITIONS))]).astype(np.float32)
    from mospa.utils.io import save_npy_atomic

    save_npy_atomic(root / "ssl.npy", ssl)
    write_text_atomic(root / "synthetic.json", json.dumps(
        {"generator": "mospa.synth", "sequences": sequences, "seed": seed, "sample_rate": SAMPLE_RATE,
         "motion_fps": MOTION_FPS, "seconds": SECONDS, "items": results}, indent=1))
    return root


def synth_command(cfg) -> int:
    import time

    from mospa.config import save_config

    s = cfg.data.synth
    t0 = time.perf_counter()
    root = generate_dataset(s.dir, sequences=s.sequences, seed=s.seed, workers=s.workers)
    save_config(cfg, root / "config.yaml")
    print(f"wrote {s.sequences} synthetic sequences to {root} in {time.perf_counter() - t0:.1f} s")
    return 0
