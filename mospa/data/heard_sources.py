"""What heard mode plays to a character: a MONO source placed in the WORLD.

Heard mode (issue 23) renders a sound through the character's own generated head instead of
feeding the recorded ears and the ground-truth local track. It needs, per sequence, the dry mono
sound and where the source is in the world; this module reads them.

- The built-in synthetic set writes both in its side folder ``heard/`` (see
  :mod:`mospa.synth.generate` and docs/heard.md): ``{id}_mono.wav`` (the placed source, the
  ears' level) and ``{id}_source.npy`` (world path (frames, 3) at the motion npz's rate, in the
  world of the npz's ``trans``). :func:`heard_source` returns them with ``approximate=False``.
- A dataset without the side folder (real SAM: it has no dry sources) gets an approximation,
  ``approximate=True``: mono = the mean of the two recorded ears, and the world path = the npz
  ``sound_source`` (local to the root) taken to the world with the sequence's own root pose,
  ``s_world(t) = R_root(t) s_local(t) + p_root(t)`` (:func:`mospa.evaluation.metrics.spatial.ssl_to_world`,
  the inverse of :func:`mospa.data.motion.world_to_local_ssl`).

:func:`heard_window` cuts one model window out of that: the mono samples of frames
``start .. start + length`` at the model rate (30 fps x 1024 = 30720 Hz; frame ``f`` covers samples
``[1024 f, 1024 (f + 1))``, the samples the feature recipe centres that frame's STFT on) and the
world path at those frames (every ``src_fps / fps``-th motion frame, as the data module keeps),
in the coordinates of that window's motion AS SERVED: the data module cuts windows out of the
whole sequence's vectors without re-anchoring them, and with ``data.canonicalize`` the whole
sequence (so also the source) is moved by the sequence's canonical map ``x' = R_y x + offset``.
So for an un-augmented served window (no mirror, no SSL hold), with its motion vectors ``m``:
``R_root(t)^T (path(t) - p_root(t)) == ssl(t)`` (root = pelvis, ``m[:, 75:81]`` and ``m[:, 0:3]``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import soundfile as sf
from scipy.signal import resample_poly

from mospa.data.audio import SAMPLE_RATE
from mospa.data.layout import DatasetError, load_motion
from mospa.data.motion import canonicalize, sam_to_vector, ssl_to_world

HEARD_DIR = "heard"  # the same name as mospa.synth.generate.HEARD_DIR (kept import-free here)
SAM_LABEL = "mono = mean of the recorded ears (SAM has no dry sources); source = SAM sound_source taken to the world by the root pose"


@dataclass
class HeardSource:
    """One sequence's source: ``mono`` (n,) float32 at ``sample_rate``; ``source_world``
    (frames, 3) float32 at ``fps`` (the motion npz's rate) in the npz's world (that of ``trans``)."""

    id: str
    mono: np.ndarray
    sample_rate: int
    source_world: np.ndarray
    fps: float
    approximate: bool
    label: str


@dataclass
class HeardWindow:
    """One model window: ``mono`` (length * sample_rate / fps,) float32 at ``sample_rate``;
    ``source_world`` (length, 3) float32 at ``fps``, in the coordinates of the served window's
    motion (canonicalized when ``canonicalized``)."""

    id: str
    start: int
    length: int
    fps: float
    mono: np.ndarray
    sample_rate: int
    source_world: np.ndarray
    canonicalized: bool
    approximate: bool
    label: str


def has_side_folder(root: str | Path) -> bool:
    return (Path(root) / HEARD_DIR).is_dir()


def _heard_files(root: Path, seq_id: str) -> tuple[Path, Path]:
    d = root / HEARD_DIR
    return d / f"{seq_id}_mono.wav", d / f"{seq_id}_source.npy"


def _manifest(root: Path) -> dict:
    path = root / HEARD_DIR / "heard.json"
    if not path.is_file():
        return {}
    try:
        meta = json.loads(path.read_text())
    except ValueError as e:
        raise DatasetError(f"{path}: unreadable ({e}); regenerate the set with 'mospa data synth'") from None
    return meta if isinstance(meta, dict) else {}


def _read_mono(path: Path) -> tuple[np.ndarray, int]:
    try:
        y, sr = sf.read(str(path), dtype="float32", always_2d=True)
    except Exception as e:
        raise DatasetError(f"{path}: cannot read audio ({e}); replace it or regenerate the set") from None
    if y.shape[1] != 1:
        raise DatasetError(f"{path}: has {y.shape[1]} channels; a heard/ mono file must be mono")
    return np.ascontiguousarray(y[:, 0]), int(sr)


def _from_side_folder(root: Path, seq_id: str, src_fps: float | None) -> HeardSource:
    mono_path, source_path = _heard_files(root, seq_id)
    for p in (mono_path, source_path):
        if not p.is_file():
            raise DatasetError(
                f"{p}: missing from the heard/ side folder; regenerate the set ('mospa data synth', or let "
                f"ensure_synthetic complete it) or remove {root / HEARD_DIR} to use the SAM approximation"
            )
    meta = _manifest(root)
    fps = float(meta.get("motion_fps", src_fps if src_fps is not None else 120))
    if src_fps is not None and abs(fps - float(src_fps)) > 1e-9:
        raise DatasetError(f"{root / HEARD_DIR / 'heard.json'}: motion_fps {fps:g} differs from data.src_fps="
                           f"{src_fps}; set data.src_fps={fps:g}")
    mono, sr = _read_mono(mono_path)
    try:
        path = np.load(source_path, allow_pickle=False)
    except Exception as e:
        raise DatasetError(f"{source_path}: cannot read ({e}); regenerate the set with 'mospa data synth'") from None
    if path.ndim != 2 or path.shape[1] != 3 or not np.all(np.isfinite(path)):
        raise DatasetError(f"{source_path}: expected a finite (frames, 3) array, got shape {path.shape}; "
                           f"regenerate the set with 'mospa data synth'")
    renderer = meta.get("renderer", "spherical")
    return HeardSource(seq_id, mono, sr, path.astype(np.float32), fps, False,
                       f"dry mono source and world path from heard/ (synthetic set, {renderer} ears)")


def _sam_fallback(root: Path, seq_id: str, src_fps: float, skeleton) -> HeardSource:
    ears = []
    rates = []
    for ear in ("l", "r"):
        p = root / "audio" / f"{seq_id}_{ear}.wav"
        if not p.is_file():
            raise DatasetError(f"{p}: ear audio file is missing (the SAM fallback averages both ears)")
        y, sr = _read_mono(p)
        ears.append(y)
        rates.append(sr)
    if rates[0] != rates[1]:
        raise DatasetError(f"{root / 'audio' / f'{seq_id}_r.wav'}: sample rate {rates[1]} Hz differs from the "
                           f"left ear's {rates[0]} Hz")
    n = min(len(ears[0]), len(ears[1]))
    mono = (0.5 * (ears[0][:n].astype(np.float64) + ears[1][:n])).astype(np.float32)
    m = load_motion(root / "motion" / f"{seq_id}.npz")
    if "sound_source" not in m:
        raise DatasetError(f"{root / 'motion' / f'{seq_id}.npz'}: no 'sound_source' key; heard mode needs the "
                           f"source position (local frame) per frame")
    vec = sam_to_vector(m["poses"].astype(np.float64), m["trans"].astype(np.float64), skeleton,
                        src_fps=src_fps, fps=src_fps)  # every frame, original (npz) world
    world = ssl_to_world(m["sound_source"].astype(np.float64), vec).numpy().astype(np.float32)
    return HeardSource(seq_id, mono, rates[0], world, float(src_fps), True, SAM_LABEL)


def _skeleton(skeleton):
    if skeleton is not None:
        return skeleton
    from mospa.data.datamodule import _default_skeleton  # lazy: cycle, datamodule -> held_ears -> here

    return _default_skeleton()


def heard_source(root: str | Path, seq_id: str, *, src_fps: float | None = None, skeleton=None,
                 fallback: bool = True) -> HeardSource:
    """The mono source and world path of sequence ``seq_id`` of the dataset at ``root``.

    From ``heard/`` when the folder exists (exact); else, with ``fallback`` (the default), the
    SAM approximation (``approximate=True``). ``src_fps``: the motion npz's rate (data.src_fps;
    default 120, or the side folder's own). ``skeleton``: the body whose rest pelvis places the
    root (the data module's: ``Skeleton.default()`` unless body.smplx_model); only the fallback
    uses it.
    """
    root = Path(root)
    if has_side_folder(root):
        return _from_side_folder(root, seq_id, src_fps)
    if not fallback:
        raise DatasetError(f"{root / HEARD_DIR}: no heard/ side folder (only the synthetic set has one: "
                           f"'mospa data synth'); pass fallback=True for the SAM approximation")
    return _sam_fallback(root, seq_id, 120.0 if src_fps is None else float(src_fps), _skeleton(skeleton))


def _ratio(src_fps: float, fps: float) -> int:
    ratio = src_fps / fps
    if fps <= 0 or src_fps <= 0 or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ValueError(f"heard_window: src_fps / fps must be a positive integer; got src_fps={src_fps:g}, fps={fps:g}")
    return int(round(ratio))


def _resample(x: np.ndarray, sr_from: int, sr_to: int) -> np.ndarray:
    if sr_from == sr_to:
        return x
    g = math.gcd(int(sr_from), int(sr_to))
    return resample_poly(x.astype(np.float64), sr_to // g, sr_from // g).astype(np.float32)


def canonical_map(root: str | Path, seq_id: str, skeleton=None) -> tuple[np.ndarray, np.ndarray]:
    """``(R_y (3, 3), offset (3,))``: the map ``x' = R_y x + offset`` data.canonicalize applies to
    the whole sequence (from its frame-0 pose, :func:`mospa.data.motion.canonicalize`)."""
    m = load_motion(Path(root) / "motion" / f"{seq_id}.npz")
    c = canonicalize(m["poses"][:1].astype(np.float64), m["trans"][:1].astype(np.float64), _skeleton(skeleton))
    return np.asarray(c.rotation, np.float64), np.asarray(c.offset, np.float64)


def heard_window(root: str | Path, seq_id: str, start: int, length: int = 240, *, fps: float = 30,
                 src_fps: float | None = None, canonicalize: bool = False, skeleton=None,
                 sample_rate: int = SAMPLE_RATE, source: HeardSource | None = None,
                 fallback: bool = True) -> HeardWindow:
    """The window ``start .. start + length`` (frames at the model rate ``fps``) of a sequence's
    heard source: mono at ``sample_rate`` (resampled when the file's rate differs; zero-padded
    past its end) and the world path at those frames in the served window's coordinates
    (``canonicalize``: data.canonicalize; ``skeleton``: the data module's body). ``source``: an
    already loaded :func:`heard_source` result, to read the files once per sequence."""
    root = Path(root)
    start, length = int(start), int(length)
    if start < 0 or length < 1:
        raise ValueError(f"heard_window: start={start} and length={length} must be >= 0 and >= 1")
    src = source if source is not None else heard_source(root, seq_id, src_fps=src_fps, skeleton=skeleton,
                                                         fallback=fallback)
    ratio = _ratio(src.fps, fps)
    path = src.source_world[::ratio].astype(np.float64)
    if start + length > len(path):
        raise DatasetError(f"{root}: sequence {seq_id} has {len(path)} frames at {fps:g} fps; the window "
                           f"{start}..{start + length} runs past its end (choose start <= {len(path) - length})")
    path = path[start:start + length]
    if canonicalize:
        rot, offset = canonical_map(root, seq_id, skeleton)
        path = path @ rot.T + offset
    spf = sample_rate / fps
    if abs(spf - round(spf)) > 1e-9:
        raise ValueError(f"heard_window: sample_rate / fps must be an integer; got {sample_rate} / {fps:g}")
    spf = int(round(spf))
    mono = _resample(src.mono, src.sample_rate, int(sample_rate))
    out = np.zeros(length * spf, dtype=np.float32)
    seg = mono[start * spf:(start + length) * spf]
    out[:len(seg)] = seg
    return HeardWindow(seq_id, start, length, float(fps), out, int(sample_rate), path.astype(np.float32),
                       bool(canonicalize), src.approximate, src.label)


def heard_window_for(data_cfg, body_cfg, seq_id: str, start: int, length: int | None = None,
                     source: HeardSource | None = None) -> HeardWindow:
    """:func:`heard_window` with the data module's settings: root (data.root or the synthetic
    set), data.fps, data.src_fps, data.canonicalize, data.window, and its skeleton."""
    from mospa.data.datamodule import build_skeleton, dataset_root  # lazy: cycle, datamodule -> held_ears -> here

    root = dataset_root(data_cfg)
    skeleton = None
    if body_cfg is not None and body_cfg.smplx_model:
        betas = load_motion(root / "motion" / f"{seq_id}.npz")["betas"]
        skeleton = build_skeleton(body_cfg, betas)
    return heard_window(root, seq_id, start, int(data_cfg.window if length is None else length),
                        fps=data_cfg.fps, src_fps=data_cfg.src_fps, canonicalize=bool(data_cfg.canonicalize),
                        skeleton=skeleton, source=source)


__all__ = ["HeardSource", "HeardWindow", "SAM_LABEL", "canonical_map", "has_side_folder", "heard_source",
           "heard_window", "heard_window_for"]
