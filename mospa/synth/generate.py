"""``mospa data synth``: a SAM-like dataset, written in exactly the released layout.

Structure, as in SAM: audio clips (one procedural sound each, classes cycled so every class
has several clips), each played from the 16 source positions of :data:`SOURCE_POSITIONS` and
performed in the 3 genres: up to 48 sequences per clip. A sequence is 10 s; motion at 120 fps.

Ids: ``{audio:03d}{location:02d}{genre}``: the first three digits are the audio id, the last
the genre digit (0 dull, 1 neutral, 2 sensitive, matching the default ``data.genre_map``).

Per sequence: the dry clip gets its own onset shift and loudness; the character reacts
(:mod:`mospa.synth.choreography`); the source is rendered binaurally in the frame of the moving,
turning head (:mod:`mospa.synth.binaural`), so what the ears get is what that body would hear;
``sound_source`` is the source in the character's (root) local frame every frame.

Every sequence draws from its own seed ``(seed, sequence index)``, so the output does not
depend on the number of worker processes.

Beside the SAM layout (which never looks at it) the side folder ``heard/`` holds, per sequence,
the dry mono source as placed in the scene (``{id}_mono.wav``) and the source's world path
(``{id}_source.npy``), what "heard mode" renders through a generated head; see
:data:`HEARD_README` and docs/heard.md. ``renderer`` picks the ears' renderer: ``spherical``
(:func:`mospa.synth.binaural.render_binaural`) or ``kemar``
(:func:`mospa.synth.binaural.render_binaural_hrtf`, needs ``mospa[hrtf]``).
"""

from __future__ import annotations

import copy
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import soundfile as sf

from mospa.config import save_config
from mospa.data.audio import SAMPLE_RATE
from mospa.data.cache import _one_blas_thread
from mospa.synth import binaural, choreography, sounds
from mospa.utils.io import atomic_path, save_npy_atomic, write_text_atomic
from mospa.utils.progress import track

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
# Version of what a synthetic set holds (synthetic.json "version"; sets without it are 1).
# 2: the heard/ side folder and the renderer in the set's identity. A set of an older version
# is completed (heard/ written beside the unchanged SAM files) by ensure_synthetic_set.
SYNTH_VERSION = 2
RENDERERS = ("spherical", "kemar")
HEARD_DIR = "heard"
HEARD_MANIFEST = "heard.json"
MONO_SUBTYPE = "FLOAT"  # 32-bit float WAV: the placed source exactly, never clipped (see README)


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


def plan_dataset(sequences: int, seed: int, test_sequences: int | None = None) -> tuple[list[SeqSpec], dict[int, str]]:
    """Which clip, location and genre each sequence gets, and the 8:1:1 split (``test_sequences``
    test sequences instead of a tenth when given; val keeps its tenth, train the rest)."""
    if sequences < 3:
        raise ValueError("--sequences must be at least 3 (one per split)")
    n_val = max(1, round(sequences * 0.1))
    n_test = max(1, round(sequences * 0.1)) if test_sequences is None else int(test_sequences)
    if not 1 <= n_test <= sequences - n_val - 1:
        raise ValueError(f"data.synth.test_sequences={test_sequences}: give 1 .. {sequences - n_val - 1} for "
                         f"{sequences} sequences ({n_val} go to val and at least one to train), or null for a tenth")
    per_clip = 48 if sequences >= 48 * len(sounds.CLASS_NAMES) else max(3, min(48, 3 * math.ceil(sequences / (3 * 2 * len(sounds.CLASS_NAMES)))))
    n_clips = math.ceil(sequences / per_clip)
    if n_clips > 999:
        raise ValueError("at most 999 audio clips (three-digit audio ids)")
    rng = np.random.default_rng([seed, 7])
    class_order = list(sounds.CLASS_NAMES)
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
    return sounds.make_clip(class_name, np.random.default_rng([seed, 1, audio_id]), SAMPLE_RATE, SECONDS)


def check_renderer(renderer: str) -> str:
    """``renderer`` if it is usable here; a one-line error naming the key and the fix otherwise."""
    if renderer not in RENDERERS:
        raise ValueError(f"data.synth.renderer={renderer!r}: expected one of {', '.join(RENDERERS)}")
    if renderer == "kemar":
        try:
            binaural._kemar_table(SAMPLE_RATE)
        except ImportError as err:
            raise ImportError(f"data.synth.renderer=kemar (mospa/synth/binaural.py): {err}") from err
    return renderer


def _render_ears(renderer: str, mono: np.ndarray, at_head: np.ndarray) -> np.ndarray:
    if renderer == "spherical":
        return binaural.render_binaural(mono, SAMPLE_RATE, at_head, fps=MOTION_FPS)
    if renderer == "kemar":
        return binaural.render_binaural_hrtf(mono, SAMPLE_RATE, at_head, fps=MOTION_FPS)
    raise ValueError(f"data.synth.renderer={renderer!r}: expected one of {', '.join(RENDERERS)}")


def _placed_sound(spec: SeqSpec, seed: int) -> tuple[np.random.Generator, np.ndarray, dict, np.ndarray]:
    """The sequence's random stream after its sound is placed, the placed dry mono (onset shift
    and loudness applied), the sound's info at that placement and the source's world path."""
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
    info["envelope"] = sounds.envelope(mono, SAMPLE_RATE, MOTION_FPS)[:frames]
    return rng, mono, info, _source_trajectory(spec, info, frames)


def _react(spec: SeqSpec, info: dict, source: np.ndarray, rng: np.random.Generator,
           mirror: bool = False) -> tuple[str, dict]:
    """The reaction drawn from the table for this sound and place, and its motion, from ``rng``;
    ``mirror``: the source's world path and azimuth mirrored left/right (x -> -x)."""
    az, _el, r = SOURCE_POSITIONS[spec.location]
    if mirror:
        source = source * np.array([-1.0, 1.0, 1.0])
        az = -az
    reaction = choreography.choose_reaction(sounds.SOUND_CLASSES[spec.class_name], r, info["gain"], rng,
                                            azimuth_deg=az)
    return reaction, choreography.generate_motion(rng, reaction, source, info, spec.genre)


def redraw_motion(spec: SeqSpec, seed: int, draws: Sequence[int | None], *,
                  mirror: bool = False) -> list[tuple[str, np.ndarray]]:
    """A sequence's reaction drawn again from the reaction table, once per entry of ``draws``:
    the same sound, place and genre, the reaction and its motion from another random stream
    (an int >= 0: a stream of its own; ``None``: the set's own stream, which reproduces the
    written motion). ``mirror`` redraws the mirrored situation (the source's path and azimuth
    x -> -x). Returns (reaction, joints (frames, 25, 3) at 120 fps) per draw: what a model that
    samples the synthetic rules exactly would generate (:mod:`mospa.evaluation.rules`)."""
    own, _mono, info, source = _placed_sound(spec, seed)
    out = []
    for d in draws:
        rng = copy.deepcopy(own) if d is None else np.random.default_rng([seed, 3, spec.index, int(mirror), int(d)])
        reaction, motion = _react(spec, info, source, rng, mirror)
        out.append((reaction, motion["joints"]))
    return out


def render_sequence(spec: SeqSpec, seed: int, renderer: str = "spherical") -> dict:
    """Everything written for one sequence (audio, motion npz contents, heard/ files, info).

    ``mono`` is the placed dry source (shift and loudness applied) times ``ear_gain``, the
    factor the ears were scaled by to stay within full scale (1.0 when they did not clip), so
    rendering ``mono`` at ``source_world`` through the head reproduces ``ears``;
    ``source_world`` (frames, 3) is the source in the motion's world (that of ``trans``).
    """
    rng, mono, info, source = _placed_sound(spec, seed)
    reaction, motion = _react(spec, info, source, rng)
    at_head = binaural.to_local(source, motion["head_pos"], motion["head_rot"])
    ears = _render_ears(renderer, mono, at_head)
    peak = float(np.abs(ears).max())
    ear_gain = 1.0
    if peak > 0.99:  # keep within full scale; loudness order between sequences survives
        ear_gain = 0.99 / peak
        ears *= ear_gain
    return {
        "spec": spec,
        "ears": ears.astype(np.float32),
        "mono": (mono * ear_gain).astype(np.float32),
        "ear_gain": float(ear_gain),
        "source_world": source.astype(np.float32),
        "poses": motion["poses"].astype(np.float32),
        "trans": motion["trans"].astype(np.float32),
        "sound_source": motion["sound_source"].astype(np.float32),
        "reaction": reaction,
        "info": {k: v for k, v in info.items() if k not in ("envelope", "params")},
    }


def heard_paths(root: str | Path, seq_id: str) -> tuple[Path, Path]:
    """``(heard/{id}_mono.wav, heard/{id}_source.npy)`` of a dataset root."""
    d = Path(root) / HEARD_DIR
    return d / f"{seq_id}_mono.wav", d / f"{seq_id}_source.npy"


def _write_heard(root: Path, out: dict) -> dict:
    spec: SeqSpec = out["spec"]
    mono_path, source_path = heard_paths(root, spec.id)
    with atomic_path(mono_path, suffix=".wav") as tmp:
        sf.write(tmp, out["mono"], SAMPLE_RATE, subtype=MONO_SUBTYPE)
    save_npy_atomic(source_path, np.ascontiguousarray(out["source_world"], dtype=np.float32))
    src = out["source_world"]
    return {"ear_gain": out["ear_gain"], "moving": bool(np.any(src != src[0]))}


def _write_sequence(root: Path, out: dict, sam: bool = True) -> dict:
    spec: SeqSpec = out["spec"]
    heard = _write_heard(root, out)
    if not sam:  # completing the side folder of an existing set
        ears = [sf.read(str(root / "audio" / f"{spec.id}_{e}.wav"), dtype="float32")[0] for e in ("l", "r")]
        same = all(len(a) == out["ears"].shape[1] and np.abs(a - out["ears"][c]).max() <= 2.0 / 32768
                   for c, a in enumerate(ears))
        return {"id": spec.id, "heard": heard, "ears_match": bool(same)}
    for ear, ch in (("l", 0), ("r", 1)):
        with atomic_path(root / "audio" / f"{spec.id}_{ear}.wav", suffix=".wav") as tmp:
            sf.write(tmp, out["ears"][ch], SAMPLE_RATE, subtype="PCM_16")
    with atomic_path(root / "motion" / f"{spec.id}.npz", suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, betas=np.zeros(300, np.float32), poses=out["poses"], trans=out["trans"],
                     sound_source=out["sound_source"])
    return {"id": spec.id, "class": spec.class_name, "location": spec.location, "genre": spec.genre,
            "reaction": out["reaction"], "split": spec.split, "onset_s": out["info"]["onset_s"],
            "bpm": out["info"].get("bpm"), "heard": heard}


def _job(args: tuple) -> dict:
    root, spec, seed, renderer, sam = args
    return _write_sequence(Path(root), render_sequence(spec, seed, renderer), sam=sam)


def _run_jobs(jobs: list, workers: int, progress: bool, what: str) -> list[dict]:
    if workers <= 1:
        return [_job(j) for j in (track(jobs, what) if progress else jobs)]
    with ProcessPoolExecutor(max_workers=workers, initializer=_one_blas_thread) as pool:
        it = pool.map(_job, jobs, chunksize=4)
        return list(track(it, what, total=len(jobs)) if progress else it)


HEARD_README = """\
# heard/ -- the sources of the synthetic set, for heard mode

Written by `mospa data synth` (mospa.synth.generate) beside the SAM layout; the SAM reader
(mospa.data.layout, `mospa data check`) never looks in this folder. Read it with
`mospa.data.heard_sources.heard_source` / `heard_window`. See docs/heard.md.

Per sequence `{{id}}` (every id of splits/crossmodal_*.txt):

- `{{id}}_mono.wav`: the dry mono source exactly as placed in the scene before binaural
  rendering (onset shift and per-sequence loudness applied), mono, {sr} Hz (the ears' rate),
  32-bit float WAV: float keeps the array as rendered, with no quantisation and no clipping
  (the dry source may exceed full scale where the ears, after distance gain, do not). It is
  already multiplied by the sequence's `ear_gain` (below), so rendering it at the source path
  through the head gives the written ears: same level, not just the same shape.
- `{{id}}_source.npy`: float32 (frames, 3), the source's WORLD position in metres at the
  motion's frame rate ({fps} fps, the motion npz's rate; frame i at i / {fps} s), in the same
  world coordinates as the motion npz's `trans` (Y up; root = rest pelvis + trans). A static
  source still has one row per frame. The npz `sound_source` is this path in the root
  (pelvis) frame: R_pelvis(t)^T (s_world(t) - p_pelvis(t)); the ears were rendered in the head
  joint's frame (to_local(s_world, head_pos, head_rot)) with the `{renderer}` renderer.

`heard.json`: version, sample rate, motion fps, renderer, and per id `ear_gain` (the factor
0.99 / peak the ears were scaled by when they would have clipped, else 1.0; the source as
placed before that scaling is `mono / ear_gain`) and `moving` (whether the path changes).
"""


def _finish_heard(root: Path, seed: int, sequences: int, renderer: str, heard: dict[str, dict]) -> None:
    write_text_atomic(root / HEARD_DIR / "README.md",
                      HEARD_README.format(sr=SAMPLE_RATE, fps=MOTION_FPS, renderer=renderer))
    write_text_atomic(root / HEARD_DIR / HEARD_MANIFEST, json.dumps(
        {"version": SYNTH_VERSION, "sample_rate": SAMPLE_RATE, "motion_fps": MOTION_FPS, "renderer": renderer,
         "seed": seed, "sequences": sequences, "mono_subtype": MONO_SUBTYPE, "items": heard}, indent=1))


def generate_dataset(out: str | Path, sequences: int = 60, seed: int = 0, workers: int = 2, progress: bool = True,
                     renderer: str = "spherical", test_sequences: int | None = None) -> Path:
    """Write the dataset to ``out``; deterministic for a seed whatever the worker count.

    ``renderer``: ``spherical`` or ``kemar`` (needs ``pip install 'mospa[hrtf]'``). Writes the
    SAM layout, ``synthetic.json`` and the ``heard/`` side folder.
    """
    check_renderer(renderer)
    root = Path(out)
    (root / "audio").mkdir(parents=True, exist_ok=True)
    (root / "motion").mkdir(parents=True, exist_ok=True)
    (root / "splits").mkdir(parents=True, exist_ok=True)
    (root / HEARD_DIR).mkdir(parents=True, exist_ok=True)
    specs, clips = plan_dataset(sequences, seed, test_sequences)
    jobs = [(str(root), s, seed, renderer, True) for s in specs]
    results = _run_jobs(jobs, workers, progress, "synthesising")
    heard = {r["id"]: r.pop("heard") for r in results}
    _finish_heard(root, seed, sequences, renderer, heard)
    for split in ("train", "val", "test"):
        ids = [s.id for s in specs if s.split == split]
        write_text_atomic(root / "splits" / f"crossmodal_{split}.txt", "\n".join(ids) + "\n")
    write_text_atomic(root / "audio.txt", "".join(f"{a:03d} {c}\n" for a, c in sorted(clips.items())))
    write_text_atomic(root / "subject_ids.txt", "".join(f"{s.id} S{s.subject:02d}\n" for s in specs))
    write_text_atomic(root / "ignore_list.txt", "")
    ssl = np.stack([source_offset(i) for i in range(len(SOURCE_POSITIONS))]).astype(np.float32)
    save_npy_atomic(root / "ssl.npy", ssl)
    write_text_atomic(root / "synthetic.json", json.dumps(
        {"generator": "mospa.synth", "version": SYNTH_VERSION, "renderer": renderer, "sequences": sequences,
         "seed": seed, "test_sequences": test_sequences, "sample_rate": SAMPLE_RATE, "motion_fps": MOTION_FPS, "seconds": SECONDS,
         "heard": HEARD_DIR, "items": results}, indent=1))
    return root


def read_meta(root: str | Path) -> dict | None:
    """``synthetic.json`` of a set, or None when it is missing or unreadable."""
    path = Path(root) / "synthetic.json"
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return meta if isinstance(meta, dict) else None


def sound_group(class_name: str) -> str:
    """The reaction group of a sound class, from its tags: ``sudden`` (loud_sudden), ``alarm``,
    ``music`` (rhythmic), ``pleasant`` (birdsong and the like) or ``everyday`` (the rest)."""
    sc = sounds.SOUND_CLASSES[class_name]
    for tag, group in (("loud_sudden", "sudden"), ("alarming", "alarm"), ("rhythmic", "music"), ("pleasant", "pleasant")):
        if getattr(sc, tag):
            return group
    return "everyday"


def situations(root: str | Path, ids) -> dict[str, list[str]]:
    """Per clip id of a synthetic set, the situations the learning benchmark reports apart:
    ``source`` (``static`` / ``moving``: the heard/ manifest's flag, else the class's tag),
    ``genre`` (its name) and ``sound`` (:func:`sound_group`). Raises ValueError naming
    synthetic.json when the set has none or lacks an id (real SAM has no such labels)."""
    meta = read_meta(root)
    path = Path(root) / "synthetic.json"
    if meta is None or not isinstance(meta.get("items"), list):
        raise ValueError(f"{path}: missing or unreadable; situations are labelled only for a built-in synthetic set")
    items = {str(it["id"]): it for it in meta["items"]}
    try:
        heard = json.loads((Path(root) / HEARD_DIR / HEARD_MANIFEST).read_text()).get("items", {})
    except (OSError, ValueError):
        heard = {}
    missing = [i for i in ids if str(i) not in items]
    if missing:
        raise ValueError(f"{path}: no item for clip ids {missing[:5]}{' ...' if len(missing) > 5 else ''}")
    out: dict[str, list[str]] = {"source": [], "genre": [], "sound": []}
    for i in ids:
        it = items[str(i)]
        moving = heard[str(i)].get("moving") if str(i) in heard else sounds.SOUND_CLASSES[it["class"]].moving
        out["source"].append("moving" if moving else "static")
        out["genre"].append(choreography.GENRE_PARAMS[int(it["genre"])].name)
        out["sound"].append(sound_group(it["class"]))
    return out


def heard_complete(root: str | Path, ids) -> bool:
    """Whether ``heard/`` has its README, manifest and both files of every id."""
    d = Path(root) / HEARD_DIR
    if not (d / "README.md").is_file() or not (d / HEARD_MANIFEST).is_file():
        return False
    return all(p.is_file() for i in ids for p in heard_paths(root, i))


def complete_heard(root: str | Path, workers: int = 2, progress: bool = True) -> bool:
    """Write the ``heard/`` side folder of an existing set (made by an older version) from its
    own synthetic.json (seed, sequences, renderer), leaving the SAM files alone. Every sequence
    is re-rendered and its ears compared with the written ones; returns False (and writes no
    manifest) when any differ: the set came from another generator and must be regenerated."""
    root = Path(root)
    meta = read_meta(root)
    if meta is None:
        return False
    seed, sequences = int(meta["seed"]), int(meta["sequences"])
    renderer = check_renderer(str(meta.get("renderer", "spherical")))
    specs, _ = plan_dataset(sequences, seed, meta.get("test_sequences"))
    (root / HEARD_DIR).mkdir(parents=True, exist_ok=True)
    jobs = [(str(root), s, seed, renderer, False) for s in specs]
    results = _run_jobs(jobs, workers, progress, "writing heard/")
    if not all(r["ears_match"] for r in results):
        return False
    heard = {r["id"]: r["heard"] for r in results}
    _finish_heard(root, seed, sequences, renderer, heard)
    for item in meta.get("items", []):
        if item.get("id") in heard:
            item["heard"] = heard[item["id"]]
    meta.update(version=SYNTH_VERSION, renderer=renderer, heard=HEARD_DIR)
    write_text_atomic(root / "synthetic.json", json.dumps(meta, indent=1))
    return True


def ensure_synthetic_set(root: str | Path, synth_cfg, progress: bool = True) -> Path:
    """The built-in set at ``root``, made or completed as needed (what ``ensure_synthetic`` runs).

    Reused when it is complete and the one asked for: this version, the configured renderer,
    sequences, seed and test_sequences (``data.synth``: the set's identity) and every ``heard/``
    file present. A set of an older version with the same identity gets only its side folder
    written (the SAM files, and so the feature cache, stay valid); any other set is regenerated
    from ``data.synth``, with a line saying which setting differed.
    """
    root = Path(root)
    renderer = str(getattr(synth_cfg, "renderer", "spherical") or "spherical")
    test_sequences = getattr(synth_cfg, "test_sequences", None)
    meta = read_meta(root)
    if (root / "splits" / "crossmodal_test.txt").is_file() and meta is not None:
        asked = {"renderer": renderer, "sequences": int(synth_cfg.sequences), "seed": int(synth_cfg.seed),
                 "test_sequences": None if test_sequences is None else int(test_sequences)}
        held = {"renderer": str(meta.get("renderer", "spherical")), "sequences": meta.get("sequences"),
                "seed": meta.get("seed"), "test_sequences": meta.get("test_sequences")}
        differ = [k for k in asked if held[k] != asked[k]]
        if differ:
            print(f"{root}: holds a synthetic set of {', '.join(f'{k} {held[k]}' for k in differ)}; data.synth asks for "
                  f"{', '.join(f'{k} {asked[k]}' for k in differ)}: regenerating it (set data.synth.dir to keep both)",
                  file=sys.stderr)
        same_renderer = not differ
        ids = [str(it["id"]) for it in meta.get("items", []) if "id" in it]
        if same_renderer and int(meta.get("version", 1)) >= SYNTH_VERSION and heard_complete(root, ids):
            return root
        if same_renderer and "seed" in meta and "sequences" in meta and complete_heard(
                root, workers=int(synth_cfg.workers), progress=progress):
            return root
    generate_dataset(root, sequences=int(synth_cfg.sequences), seed=int(synth_cfg.seed),
                     workers=int(synth_cfg.workers), progress=progress, renderer=renderer, test_sequences=test_sequences)
    return root


def synth_command(cfg) -> int:
    s = cfg.data.synth
    t0 = time.perf_counter()
    root = generate_dataset(s.dir, sequences=s.sequences, seed=s.seed, workers=s.workers,
                            renderer=str(s.get("renderer", "spherical")), test_sequences=s.get("test_sequences"))
    save_config(cfg, root / "config.yaml")
    print(f"wrote {s.sequences} synthetic sequences ({s.get('renderer', 'spherical')} ears, heard/ side folder) "
          f"to {root} in {time.perf_counter() - t0:.1f} s")
    return 0
