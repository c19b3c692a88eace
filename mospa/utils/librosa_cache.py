"""Whether librosa's numba kernels are compiled and cached, found without importing librosa.

The cache and why it matters: :mod:`mospa.data.audio.warm`, which compiles them. Here only the
look, light enough for the test suite's controller process to ask before its workers start.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

# Kernels the recipe compiles (the file-name stems numba gives their cache index files).
KERNELS = ("beat.__beat_track_dp", "beat.__trim_beats", "utils._localmax", "utils.__peak_pick",
           "pitch._pi_wrapper", "audio._zc_wrapper")


def librosa_cache_files() -> list[Path]:
    """The ``.nbi`` cache index files of librosa's compiled kernels, as they are now."""
    spec = importlib.util.find_spec("librosa")
    if spec is None or not spec.submodule_search_locations:
        return []
    return sorted(Path(next(iter(spec.submodule_search_locations))).rglob("*.nbi"))


def kernels_cached() -> bool:
    """Whether every kernel of :data:`KERNELS` has a cache index file."""
    names = [p.name for p in librosa_cache_files()]
    return all(any(n.startswith(k + "-") for n in names) for k in KERNELS)
