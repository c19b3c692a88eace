"""librosa's compiled kernels, compiled once before anything runs in parallel.

librosa compiles some of its steps with numba (the beat tracker's dynamic programme, peak
picking, the tuning estimate, zero crossings, overlap-add, ...) and caches the machine code
next to its own sources (``librosa/**/__pycache__/*.nbi`` / ``*.nbc``). Two processes that
compile the same kernel for the first time at once write those files together, and a process
that then loads the torn cache crashes (a segmentation fault inside ``beat_track``: seen with
the test suite's two workers on a fresh install). :func:`warm_kernels` runs the whole recipe
once, in one process, on a second of noise, so that every later process only reads the cache
(``make`` does it once after installing; the test suite does it before its workers start
when the cache is missing). :func:`mospa.utils.librosa_cache.kernels_cached` looks without
importing librosa.
(:func:`mospa.data.cache.run_jobs` keeps its own guard: the first clip in the parent.)
"""

from __future__ import annotations

import numpy as np

from mospa.utils.librosa_cache import KERNELS, kernels_cached  # noqa: F401  (re-exported)

def warm_kernels(force: bool = False) -> bool:
    """Compile (and cache) librosa's kernels of the recipe in this process; True when it ran."""
    if kernels_cached() and not force:
        return False
    from mospa.data.audio.fastpath import extract_features  # lazy: librosa and numba (3 s) only to compile
    from mospa.data.audio.recipe import FEATURE_PARTS, SAMPLE_RATE  # lazy: with the line above
    from mospa.data.audio.reference import reference_ear_features  # lazy: with the line above

    rng = np.random.default_rng(0)
    y = (0.1 * rng.standard_normal(SAMPLE_RATE)).astype(np.float32)
    y[SAMPLE_RATE // 2:] += 0.5 * np.sin(np.arange(SAMPLE_RATE - SAMPLE_RATE // 2) * 0.05).astype(np.float32)
    extract_features(y, y[::-1].copy(), parts=list(FEATURE_PARTS))
    extract_features(y, y, parts=list(FEATURE_PARTS), causal=True)
    reference_ear_features(y)
    return True


if __name__ == "__main__":
    print("librosa's kernels compiled and cached" if warm_kernels() else "librosa's kernels already cached")
