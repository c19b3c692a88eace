"""Small SAM-layout folders written by the tests themselves (random but valid content)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import soundfile as sf


def write_sequence(root: Path, seq_id: str, seconds: float, sr: int, rng: np.random.Generator, fps: int = 120,
                   flat_poses: bool = False) -> None:
    n_audio = int(seconds * sr)
    t = np.arange(n_audio) / sr
    tone = 0.2 * np.sin(2 * np.pi * rng.uniform(200, 800) * t)
    clicks = np.zeros(n_audio)
    clicks[:: sr // 2] = 0.8
    left = (tone + clicks + 0.01 * rng.standard_normal(n_audio)).astype(np.float32)
    right = (0.5 * tone + clicks + 0.01 * rng.standard_normal(n_audio)).astype(np.float32)
    (root / "audio").mkdir(parents=True, exist_ok=True)
    (root / "motion").mkdir(parents=True, exist_ok=True)
    sf.write(root / "audio" / f"{seq_id}_l.wav", left, sr)
    sf.write(root / "audio" / f"{seq_id}_r.wav", right, sr)
    n = int(seconds * fps)
    poses = 0.1 * rng.standard_normal((n, 55, 3)).astype(np.float32)
    poses = np.cumsum(poses * 0.05, axis=0)
    trans = np.cumsum(0.002 * rng.standard_normal((n, 3)), axis=0).astype(np.float32)
    trans[:, 1] += 0.9
    ss = np.tile(rng.uniform(-2, 2, 3), (n, 1)).astype(np.float32)
    np.savez(
        root / "motion" / f"{seq_id}.npz",
        betas=np.zeros(300, np.float32),
        poses=poses.reshape(n, 165) if flat_poses else poses,
        trans=trans,
        sound_source=ss,
    )


def write_fake_sam(root: Path, n_train: int = 4, n_val: int = 1, n_test: int = 1, seconds: float = 8.5,
                   sr: int = 30720, seed: int = 0) -> dict[str, list[str]]:
    root = Path(root)
    rng = np.random.default_rng(seed)
    splits: dict[str, list[str]] = {}
    k = 0
    for split, n in (("train", n_train), ("val", n_val), ("test", n_test)):
        ids = []
        for _ in range(n):
            seq_id = f"{k // 3 + 1:03d}{k % 3}"
            write_sequence(root, seq_id, seconds, sr, rng, flat_poses=(k % 2 == 1))
            ids.append(seq_id)
            k += 1
        splits[split] = ids
    (root / "splits").mkdir(parents=True, exist_ok=True)
    for split, ids in splits.items():
        (root / "splits" / f"crossmodal_{split}.txt").write_text("\n".join(ids) + "\n")
    (root / "audio.txt").write_text("".join(f"{i:03d} class{i}\n" for i in range(1, k // 3 + 2)))
    np.save(root / "ssl.npy", np.zeros((16, 3), np.float32))
    (root / "subject_ids.txt").write_text("s01\n")
    return splits
