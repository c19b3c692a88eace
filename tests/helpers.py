"""Helpers shared by the tests (imported by name; pytest picks the fixture up)."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
import torch


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny networks on a shared 2-core machine: one intra-op thread is much faster (a second
    one only adds synchronisation, and OpenMP spinning on a busy machine makes it worse)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def denoiser_inputs(b: int, n: int, motion_dim: int, audio_dim: int, seed: int = 1) -> dict:
    """Seeded (x_t, t, audio, ssl, genre) for a denoiser's forward."""
    g = torch.Generator().manual_seed(seed)
    return dict(
        x_t=torch.randn(b, n, motion_dim, generator=g),
        t=torch.randint(0, 1000, (b,), generator=g),
        audio=torch.randn(b, n, audio_dim, generator=g),
        ssl=torch.randn(b, n, 3, generator=g) * 2.0,
        genre=torch.arange(b) % 3,
    )


def other_conditions(x: dict, audio_dim: int, seed: int = 7) -> dict:
    """Different audio, SSL and genre for the same batch (to test what a drop removes)."""
    g = torch.Generator().manual_seed(seed)
    b, n = x["x_t"].shape[:2]
    return dict(
        audio=torch.randn(b, n, audio_dim, generator=g),
        ssl=torch.randn(b, n, 3, generator=g) * 3.0,
        genre=(x["genre"] + 1) % 3,
    )


def numpy_local(source: np.ndarray, rot6: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """R^T (s - p), the 6D -> matrix step done here with Gram-Schmidt in numpy (rows a, b: the
    convention of mospa.body.rotations)."""
    a, b = rot6[..., :3], rot6[..., 3:]
    x = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b - (x * b).sum(-1, keepdims=True) * x
    y = b / np.linalg.norm(b, axis=-1, keepdims=True)
    z = np.cross(x, y)
    rot = np.stack([x, y, z], axis=-2)
    return np.einsum("...ji,...j->...i", rot, source - pos)


def wandb_records(path: Path) -> list:
    """The records of a ``.wandb`` file: a 7-byte header (``:W&B``, magic, version), then the
    LevelDB log format (32 KiB blocks; 7-byte chunk headers crc32/length/type; FULL=1, FIRST=2,
    MIDDLE=3, LAST=4), each record a ``wandb_internal_pb2.Record``."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = path.read_bytes()
    assert data[:4] == b":W&B", data[:8]
    block, pos, pending, raw = 32768, 7, b"", []
    while pos + 7 <= len(data):
        left = block - pos % block
        if left < 7:
            pos += left
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        if kind == 0 and length == 0:  # zero padding up to the end of a block
            pos += left
            continue
        chunk = data[pos + 7:pos + 7 + length]
        pos += 7 + length
        if kind == 1:
            raw.append(chunk)
        elif kind == 2:
            pending = chunk
        elif kind == 3:
            pending += chunk
        elif kind == 4:
            raw.append(pending + chunk)
            pending = b""
    out = []
    for r in raw:
        rec = pb.Record()
        rec.ParseFromString(r)
        out.append(rec)
    return out


def kemar_available() -> bool:
    """Whether the KEMAR HRTF loads here (mospa[hrtf] and the PortAudio library; make test installs both)."""
    from mospa.synth import binaural

    try:
        binaural._kemar_table(30720)
    except ImportError:
        return False
    return True
