"""``SAMDataModule``: the SAM layout (real or built-in synthetic) as Lightning batches.

- ``prepare_data`` (one process): generates the built-in synthetic set if it is the data and is
  missing, validates the folder, and fills the feature cache in parallel worker processes.
- ``setup`` (every process): indexes the splits, reads the cached features (memory-mapped),
  converts the motion to 300-d vectors at 30 fps and cuts windows: 240 frames with stride 120
  for training (full windows only), the first 240 frames of each sequence for val and test.

A batch is a dict: ``audio`` (B, 240, D), ``ssl`` (B, 240, 3) source position in the
character's local frame (metres), ``genre`` (B,) long, ``motion`` (B, 240, 300), ``id`` (list
of str) and ``start`` (B,) the window's first frame at 30 fps.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from mospa.body.rotations import sixd_to_matrix
from mospa.body.skeleton import Skeleton
from mospa.data.audio import feature_dims, recipe_options
from mospa.data.cache import build_feature_cache, cache_key, cache_path, load_entry, load_held
from mospa.data.held_ears import build_held_cache, held_entry, hold_frames, require_sources
from mospa.data.layout import SPLITS, DatasetError, SequenceFiles, check_dataset, fingerprint, index_dataset, load_motion
from mospa.data.mirror import mirror_audio_features, mirror_ssl
from mospa.data.motion import ROOT_POS, ROOT_ROT, MotionStats, mirror_vector, sam_to_vector
from mospa.synth.generate import ensure_synthetic_set
from mospa.utils.io import write_text_atomic


def dataset_root(data_cfg) -> Path:
    """``data.root``, or the built-in synthetic set's folder when it is not set."""
    return Path(data_cfg.root) if data_cfg.root else Path(data_cfg.synth.dir)


def cache_dir(data_cfg) -> Path:
    return Path(data_cfg.cache_dir) if data_cfg.cache_dir else dataset_root(data_cfg) / "cache"


def build_skeleton(body_cfg, betas: np.ndarray | None = None):
    """The body for FK: a real SMPL-X model file if configured, else the built-in default."""
    if body_cfg.smplx_model:
        path = Path(body_cfg.smplx_model)
        if not path.is_file():
            raise DatasetError(
                f"body.smplx_model={path} does not exist. Download the SMPL-X model (licensed, "
                f"https://smpl-x.is.tue.mpg.de) and point body.smplx_model at SMPLX_NEUTRAL.npz, "
                f"or unset it to use the built-in skeleton"
            )
        return Skeleton.from_smplx(path, betas=betas if body_cfg.per_sequence_betas else None)
    return Skeleton.default()


def ensure_synthetic(data_cfg) -> Path:
    """Generate the built-in synthetic set if ``data.root`` is unset and it is not there yet, or
    is not complete: of an older version (no ``heard/`` side folder: only that is written) or
    made with another ``data.synth.renderer`` (regenerated); see
    :func:`mospa.synth.generate.ensure_synthetic_set`."""
    root = dataset_root(data_cfg)
    if data_cfg.root:
        return root
    return ensure_synthetic_set(root, data_cfg.synth)


@dataclass
class Sequence:
    id: str
    genre: int
    audio: np.ndarray  # (T, D) 30 fps, possibly memory-mapped
    ssl: np.ndarray  # (T, 3)
    motion: np.ndarray  # (T, 300)


class WindowDataset(Dataset):
    """Fixed-length windows over whole sequences."""

    def __init__(self, sequences: list[Sequence], windows: list[tuple[int, int]], length: int, stats=None,
                 mirror: float = 0.0, ssl_hold: float = 0.0, ssl_hold_start: float = 0.0,
                 ears_hold: float = 0.0, held=None, hold_frames=()):
        """mirror: probability that an item is served mirrored left/right (training only): motion
        through `mospa.data.motion.mirror_vector`, the ears swapped, the SSL's x negated.
        ssl_hold: probability that an item's SSL is served held from a random frame k on (see
        :func:`hold_ssl`), what a closed loop (`mospa.generation.world`) feeds for frames not yet made;
        ssl_hold_start: of those, the fraction held from frame 0 (k = 0: the whole window sees the
        source from its first pose, as a loop's first pass), the rest from a uniform k.
        ears_hold: probability that an item is served with HELD EARS (:mod:`mospa.data.held_ears`,
        what heard mode feeds): k drawn uniformly from ``hold_frames``, the audio features
        ``held[i][j]`` ((len(hold_frames), length, D) per window, precomputed: the ears rendered
        from the ground-truth head before frame k and frame k's head from k on) and the SSL
        held from the same k (:func:`hold_ssl`); such an item takes no other SSL hold (ssl_hold
        applies to the other items, with the ground-truth ears). Mirroring comes after holding
        (the held window mirrored: ears swapped, SSL x negated, motion mirrored)."""
        self.sequences = sequences
        self.windows = windows  # (sequence index, start frame)
        self.length = length
        self.stats = stats
        self.mirror = float(mirror)
        self.ssl_hold = float(ssl_hold)
        self.ssl_hold_start = float(ssl_hold_start)
        self.ears_hold = float(ears_hold)
        self.held = held
        self.hold_frames = [int(k) for k in hold_frames]
        if self.ears_hold > 0 and (held is None or len(held) != len(windows) or not self.hold_frames):
            raise ValueError("ears_hold > 0 needs held features for every window and at least one hold frame")

    def __len__(self) -> int:
        return len(self.windows)

    def motion_window(self, i: int) -> np.ndarray:
        """Window i's motion (length, 300) in metres as the data holds it: never mirrored or
        normalised, whatever the augmentation (evaluation's Random training motion row)."""
        si, start = self.windows[i]
        return np.asarray(self.sequences[si].motion[start:start + self.length], dtype=np.float32)

    def __getitem__(self, i: int) -> dict[str, Any]:
        si, start = self.windows[i]
        s = self.sequences[si]
        sl = slice(start, start + self.length)
        motion = np.asarray(s.motion[sl], dtype=np.float32)
        audio = np.array(s.audio[sl], dtype=np.float32)
        ssl = np.array(s.ssl[sl], dtype=np.float32)
        held = False
        if self.ears_hold > 0 and float(torch.rand(())) < self.ears_hold:
            j = int(torch.randint(0, len(self.hold_frames), ()))
            audio = np.array(self.held[i][j], dtype=np.float32)
            ssl = hold_ssl(ssl, motion, self.hold_frames[j])
            held = True
        if self.mirror > 0 and float(torch.rand(())) < self.mirror:
            motion = mirror_vector(motion).astype(np.float32)
            audio = mirror_audio_features(audio)
            ssl = mirror_ssl(ssl)
        if not held and self.ssl_hold > 0 and float(torch.rand(())) < self.ssl_hold:
            from_start = self.ssl_hold_start > 0 and float(torch.rand(())) < self.ssl_hold_start
            ssl = hold_ssl(ssl, motion, 0 if from_start else int(torch.randint(0, self.length, ())))
        if self.stats is not None:
            motion = self.stats.normalize(motion)
        return {
            "audio": torch.from_numpy(audio),
            "ssl": torch.from_numpy(ssl),
            "genre": torch.tensor(s.genre, dtype=torch.long),
            "motion": torch.as_tensor(motion, dtype=torch.float32),
            "id": s.id,
            "start": torch.tensor(start, dtype=torch.long),
        }


def hold_ssl(ssl: np.ndarray, motion: np.ndarray, k: int) -> np.ndarray:
    """The local track (T, 3) with frames k.. seen from frame k's root pose:
    ``R(k)^T (s_world(t) - p(k))``, ``s_world(t) = R(t) s_local(t) + p(t)`` (motion (T, 300) in
    metres). Frames before k keep their own pose's view. This is the track a closed loop feeds
    while frames k.. are being generated (`mospa.generation.world`); trained on it, a model cannot read the
    turn off the future track and must predict it from where the source is."""
    m = torch.as_tensor(np.asarray(motion, np.float64))
    s = torch.as_tensor(np.asarray(ssl, np.float64))
    rot = sixd_to_matrix(m[:, ROOT_ROT])
    world = (rot[k:] @ s[k:, :, None])[..., 0] + m[k:, ROOT_POS]
    out = s.clone()
    out[k:] = (world - m[k, ROOT_POS]) @ rot[k]
    return out.numpy().astype(np.float32)


def train_windows(lengths: list[int], window: int, stride: int) -> list[tuple[int, int]]:
    return [(i, st) for i, n in enumerate(lengths) for st in range(0, n - window + 1, stride)]


def first_windows(lengths: list[int], window: int) -> list[tuple[int, int]]:
    return [(i, 0) for i, n in enumerate(lengths) if n >= window]


def load_sequence(seq: SequenceFiles, features: np.ndarray, data_cfg, body_cfg) -> Sequence:
    """One sequence at 30 fps: cached features, 300-d motion and local SSL, cut to the shorter."""
    vec, ssl30 = sequence_vectors(seq, data_cfg, body_cfg)
    n = min(len(vec), len(features))
    return Sequence(id=seq.id, genre=seq.genre, audio=features[:n], ssl=ssl30[:n], motion=vec[:n])


def sequence_vectors(seq: SequenceFiles, data_cfg, body_cfg) -> tuple[np.ndarray, np.ndarray]:
    """(300-d motion vectors (T, 300), local SSL (T, 3)) float32 of a sequence at data.fps, as served."""
    m = load_motion(seq.motion)
    skeleton = build_skeleton(body_cfg, m["betas"]) if body_cfg.smplx_model else _default_skeleton()
    ssl = m.get("sound_source")
    if ssl is None:
        raise DatasetError(f"{seq.motion}: no 'sound_source' key")
    vec, ssl30 = sam_to_vector(
        m["poses"], m["trans"], skeleton, src_fps=data_cfg.src_fps, fps=data_cfg.fps,
        canonicalize=data_cfg.canonicalize, sound_source=ssl,
    )
    return np.asarray(vec, dtype=np.float32), np.asarray(ssl30, dtype=np.float32)


_SKELETON = None


def _default_skeleton():
    global _SKELETON
    if _SKELETON is None:
        _SKELETON = Skeleton.default()
    return _SKELETON


class SAMDataModule(L.LightningDataModule):
    def __init__(self, data_cfg, body_cfg, validate: bool = True, progress: bool = True):
        super().__init__()
        self.data_cfg = data_cfg
        self.body_cfg = body_cfg
        self.validate = validate
        self.progress = progress
        self.splits: dict[str, list[Sequence]] = {}
        self.datasets: dict[str, WindowDataset] = {}
        self.stats = None
        self._fingerprint: str | None = None

    # ------------------------------------------------------------ properties
    @property
    def root(self) -> Path:
        return dataset_root(self.data_cfg)

    @property
    def audio_dim(self) -> int:
        return feature_dims(list(self.data_cfg.feature_parts))

    @property
    def fingerprint(self) -> str:
        if self._fingerprint is None:
            self._fingerprint = fingerprint(self._index())
        return self._fingerprint

    def _index(self) -> dict[str, list[SequenceFiles]]:
        return index_dataset(self.root, self.data_cfg.genre_map, self.data_cfg.ignore_list)

    # ------------------------------------------------------------ Lightning hooks
    def prepare_data(self) -> None:
        ensure_synthetic(self.data_cfg)
        if self.validate:
            check_dataset(self.root, self.data_cfg, deep=True, progress=self.progress).raise_if_bad()
        index = self._index()
        seqs = [s for split in SPLITS for s in index[split]]
        ears_hold = float(self.data_cfg.get("ears_hold", 0.0))
        if ears_hold > 0:
            require_sources(self.data_cfg)  # before any work: SAM has no dry sources
        build_feature_cache(
            seqs, cache_dir(self.data_cfg), list(self.data_cfg.feature_parts), self.data_cfg.fps,
            workers=self.data_cfg.extract_workers, progress=self.progress,
            **recipe_options(self.data_cfg),
        )
        if ears_hold > 0:  # the held-ear features of the training windows (data.ears_hold)
            build_held_cache(index["train"], self.data_cfg, self.body_cfg, cache_dir(self.data_cfg),
                             workers=self.data_cfg.extract_workers, progress=self.progress)

    def setup(self, stage: str | None = None) -> None:
        if self.splits:
            return
        self._check_batch_size()
        index = self._index()
        parts = list(self.data_cfg.feature_parts)
        dims = self.audio_dim
        options = recipe_options(self.data_cfg)
        for split in SPLITS:
            loaded = []
            for s in index[split]:
                key = cache_key(s, parts, self.data_cfg.fps, **options)
                path = cache_path(cache_dir(self.data_cfg), s, key)
                feats = load_entry(path, dims)
                if feats is None:
                    raise DatasetError(
                        f"{path}: feature cache entry for {s.id} is missing or invalid; run prepare_data "
                        f"(mospa train does) or 'mospa data check {self.root}' first"
                    )
                loaded.append(load_sequence(s, feats, self.data_cfg, self.body_cfg))
            self.splits[split] = loaded
        if not self.splits["train"]:
            raise DatasetError(f"{self.root}: the train split is empty")
        if self.data_cfg.normalize_motion:
            self.stats = self._motion_stats()
        w, st = self.data_cfg.window, self.data_cfg.stride
        for split in SPLITS:
            lengths = [len(s.motion) for s in self.splits[split]]
            windows = train_windows(lengths, w, st) if split == "train" else first_windows(lengths, w)
            short = sum(1 for n in lengths if n < w)
            if short:
                warnings.warn(f"{split}: {short} sequence(s) shorter than {w} frames are left out", stacklevel=2)
            mirror = float(self.data_cfg.get("mirror_augment", 0.0)) if split == "train" else 0.0
            hold = float(self.data_cfg.get("ssl_hold", 0.0)) if split == "train" else 0.0
            ears_hold = float(self.data_cfg.get("ears_hold", 0.0)) if split == "train" else 0.0
            held, frames = self._held(index[split], windows) if ears_hold > 0 else (None, ())
            self.datasets[split] = WindowDataset(
                self.splits[split], windows, w, self.stats, mirror=mirror, ssl_hold=hold,
                ssl_hold_start=float(self.data_cfg.get("ssl_hold_start", 0.0)),
                ears_hold=ears_hold, held=held, hold_frames=frames)

    def _held(self, files: list[SequenceFiles], windows: list[tuple[int, int]]):
        """(per window its (holds, window, D) held-ear features (memory-mapped), the hold frames)."""
        require_sources(self.data_cfg)
        frames = hold_frames(self.data_cfg)
        w = self.data_cfg.window
        count: dict[int, int] = {}
        for si, _ in windows:
            count[si] = count.get(si, 0) + 1
        entries = {}
        for si, n in count.items():
            path = held_entry(files[si], self.data_cfg, self.body_cfg, cache_dir(self.data_cfg))
            arr = load_held(path, self.audio_dim, len(frames), w, windows=n)
            if arr is None:
                raise DatasetError(
                    f"{path}: held-ear cache entry for {files[si].id} is missing or invalid (data.ears_hold); "
                    f"run prepare_data (mospa train does) first")
            entries[si] = arr
        seen: dict[int, int] = {}
        held = []
        for si, _ in windows:  # train_windows: each sequence's windows in order of start
            j = seen.get(si, 0)
            held.append(entries[si][j])
            seen[si] = j + 1
        return held, frames

    def _motion_stats(self):
        kind = self.data_cfg.get("motion_std", "per_dim")
        if kind not in ("per_dim", "per_part"):
            raise DatasetError(f"data.motion_std={kind!r}: expected per_dim or per_part")
        path = cache_dir(self.data_cfg) / f"motion_stats-{self.fingerprint}-{int(self.data_cfg.canonicalize)}.npz"
        stats = None
        if path.is_file():
            try:
                stats = MotionStats.load(path)
            except Exception:
                stats = None
        if stats is None:
            stats = MotionStats.from_vectors(s.motion for s in self.splits["train"])
            stats.save(path)
        return stats.grouped() if kind == "per_part" else stats

    def _world_size(self) -> int:
        trainer = getattr(self, "trainer", None)
        return int(trainer.world_size) if trainer is not None else 1

    def _check_batch_size(self) -> None:
        ws = self._world_size()
        if self.data_cfg.batch_size % ws:
            raise DatasetError(
                f"data.batch_size={self.data_cfg.batch_size} (the global batch) is not divisible by the "
                f"world size {ws}; choose a multiple of {ws}"
            )

    @property
    def per_device_batch_size(self) -> int:
        return self.data_cfg.batch_size // self._world_size()

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        if split not in self.datasets:
            self.setup()
        ds = self.datasets[split]
        if len(ds) == 0:
            raise DatasetError(f"{self.root}: split '{split}' has no window of {self.data_cfg.window} frames")
        return DataLoader(
            ds,
            batch_size=min(self.per_device_batch_size, len(ds)) if not shuffle else self.per_device_batch_size,
            shuffle=shuffle,
            num_workers=self.data_cfg.num_workers,
            drop_last=shuffle and len(ds) >= self.per_device_batch_size,
            persistent_workers=self.data_cfg.num_workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)

    def summary(self) -> dict[str, Any]:
        return {
            "root": str(self.root),
            "fingerprint": self.fingerprint,
            "audio_dim": self.audio_dim,
            "feature_parts": list(self.data_cfg.feature_parts),
            "feature_recipe": recipe_options(self.data_cfg),
            "windows": {k: len(v) for k, v in self.datasets.items()},
            "sequences": {k: len(v) for k, v in self.splits.items()},
        }

    def save_summary(self, path: Path) -> None:
        write_text_atomic(path, json.dumps(self.summary(), indent=2))


def train_motion_windows(dm: SAMDataModule, limit: int = 512) -> torch.Tensor:
    """Up to ``limit`` train windows (N, T, 300) in metres, evenly spread over the split, for
    fitting a baseline's normaliser (min/max over a bounded sample keeps memory flat on SAM)."""
    ds = dm.datasets["train"]
    n = len(ds.windows)
    if n == 0:
        raise DatasetError(f"{dm.root}: no {ds.length}-frame training window to fit the normaliser on")
    pick = np.unique(np.linspace(0, n - 1, num=min(n, limit)).round().astype(int))
    out = []
    for i in pick:
        si, start = ds.windows[int(i)]
        out.append(np.asarray(ds.sequences[si].motion[start:start + ds.length], dtype=np.float32))
    return torch.from_numpy(np.stack(out))
