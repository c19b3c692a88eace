"""The feature cache: one ``.npy`` per sequence, keyed by audio content, recipe version, recipe
options (``data.features``: window, beat pooling), parts and frame rate.

A file is written under a temporary name and renamed, so a killed extraction never leaves a
half-written entry under the real name. An entry that cannot be read, has the wrong width or
holds non-finite values is treated as missing and rebuilt.
"""

from __future__ import annotations

import hashlib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from threadpoolctl import threadpool_limits

from mospa.data import audio
from mospa.data.layout import SequenceFiles
from mospa.utils.io import save_npy_atomic
from mospa.utils.progress import track


def _file_digest(path: Path, h) -> None:
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)


def cache_key(
    seq: SequenceFiles,
    parts: Sequence[str],
    fps: int,
    window: str = "symmetric",
    beat_pool: str = "decimate",
    causal: bool = False,
) -> str:
    parts = audio.normalize_parts(parts)
    audio.check_options(window, beat_pool, causal)
    h = hashlib.blake2b(digest_size=12)
    _file_digest(seq.left, h)
    _file_digest(seq.right, h)
    h.update(f"|{audio.RECIPE_VERSION}|{','.join(parts)}|{fps}".encode())
    h.update(f"|window={window}|beat_pool={beat_pool}".encode())
    if causal:  # only when set: the default recipe's keys (and caches) stay what they were
        h.update(b"|causal=True")
    return h.hexdigest()


def cache_path(cache_dir: str | Path, seq: SequenceFiles, key: str) -> Path:
    return Path(cache_dir) / "features" / f"{seq.id}-{key}.npy"


def load_entry(path: Path, dims: int, mmap: bool = True) -> np.ndarray | None:
    """The cached array, or None if it is missing, truncated, corrupt or of the wrong width."""
    if not path.is_file():
        return None
    try:
        arr = np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
    except Exception:
        return None
    if arr.ndim != 2 or arr.shape[1] != dims or arr.shape[0] == 0 or arr.dtype != np.float32:
        return None
    if not np.isfinite(arr[:: max(1, arr.shape[0] // 16)]).all():
        return None
    return arr


def _one_blas_thread() -> None:
    """Worker initializer: one BLAS thread per process (N workers on N cores; the small matrix
    products of the recipe get much slower with oversubscribed OpenBLAS threads)."""
    threadpool_limits(1)


def _extract(job: tuple[str, str, str, tuple[str, ...], int, str, str, bool]) -> str:
    left, right, out, parts, fps, window, beat_pool, causal = job
    options = {"causal": True} if causal else {}
    feats = audio.features_from_files(
        left, right, parts=list(parts), fps=fps, window=window, beat_pool=beat_pool, **options
    )
    save_npy_atomic(out, np.ascontiguousarray(feats, dtype=np.float32))
    return out


def _quiet(items, description="", total=None):
    return items


def run_jobs(fn: Callable, jobs: Sequence, workers: int, progress: bool, description: str,
             mp_context=None) -> None:
    """Run ``fn`` on every job: here, one after the other, with one worker or one job; else the
    first here and the rest in ``workers`` processes (``mp_context``: the default's fork, or a
    ``multiprocessing`` context), one BLAS thread each. A progress bar named ``description``
    unless ``progress`` is false.

    The first job runs in this process because librosa's numba kernels compile (and write their
    on-disk cache) on the first clip: once here, not in every worker at the same time, which can
    leave a corrupt cache behind that crashes every later extraction."""
    show = track if progress else _quiet
    if workers <= 1 or len(jobs) == 1:
        for job in show(jobs, description=description):
            fn(job)
        return
    fn(jobs[0])
    with ProcessPoolExecutor(max_workers=workers, initializer=_one_blas_thread, mp_context=mp_context) as pool:
        for _ in show(pool.map(fn, jobs[1:]), description=description, total=len(jobs) - 1):
            pass


def build_feature_cache(
    sequences: Sequence[SequenceFiles],
    cache_dir: str | Path,
    parts: Sequence[str],
    fps: int,
    workers: int = 1,
    progress: bool = True,
    window: str = "symmetric",
    beat_pool: str = "decimate",
    causal: bool = False,
) -> dict[str, Path]:
    """Make sure every sequence has a valid cache entry; returns id -> path."""
    dims = audio.feature_dims(list(parts))
    paths: dict[str, Path] = {}
    jobs = []
    for seq in sequences:
        path = cache_path(cache_dir, seq, cache_key(seq, parts, fps, window, beat_pool, causal))
        paths[seq.id] = path
        if load_entry(path, dims) is None:
            jobs.append((str(seq.left), str(seq.right), str(path), tuple(parts), int(fps),
                         window, beat_pool, bool(causal)))
    if not jobs:
        return paths
    Path(cache_dir, "features").mkdir(parents=True, exist_ok=True)
    run_jobs(_extract, jobs, workers, progress, "audio features")
    return paths


# ---------------------------------------------------------------------- held-ear features
#: Version of the held-ear entries (data.ears_hold, :mod:`mospa.data.held_ears`): bump it when
#: the render track, the context before the window or the layout of an entry changes.
HELD_EARS_VERSION = "held-ears-v1"


def held_key(seq: SequenceFiles, parts: Sequence[str], fps: int, *, renderer: str, holds: Sequence[int],
             window: int, stride: int, context: int, extra: str = "", mono: Path | None = None,
             source: Path | None = None, recipe: dict | None = None) -> str:
    """Key of one sequence's held-ear entry: the feature key (ears' content, recipe version and
    options, parts, fps) plus the motion npz, the heard/ mono and world path, the renderer, the
    hold frames, the window, stride and context frames, ``extra`` (whatever else shapes the
    render: canonicalize, src_fps, the body) and :data:`HELD_EARS_VERSION`."""
    recipe = dict(recipe or {})
    h = hashlib.blake2b(digest_size=12)
    h.update(cache_key(seq, parts, fps, **recipe).encode())
    for p in (seq.motion, mono, source):
        if p is not None:
            _file_digest(Path(p), h)
    h.update(f"|{HELD_EARS_VERSION}|renderer={renderer}|holds={','.join(str(int(k)) for k in holds)}".encode())
    h.update(f"|window={int(window)}|stride={int(stride)}|context={int(context)}|{extra}".encode())
    return h.hexdigest()


def held_path(cache_dir: str | Path, seq: SequenceFiles, key: str) -> Path:
    return Path(cache_dir) / "held_ears" / f"{seq.id}-{key}.npy"


def load_held(path: Path, dims: int, holds: int, length: int, windows: int | None = None,
              mmap: bool = True) -> np.ndarray | None:
    """A held-ear entry as (windows, holds, length, dims), or None when it is missing, invalid
    (:func:`load_entry`'s checks) or does not hold whole windows (``windows`` of them if given)."""
    arr = load_entry(path, dims, mmap=mmap)
    per = int(holds) * int(length)
    if arr is None or per <= 0 or arr.shape[0] % per:
        return None
    n = arr.shape[0] // per
    if windows is not None and n != int(windows):
        return None
    return arr.reshape(n, int(holds), int(length), dims)
