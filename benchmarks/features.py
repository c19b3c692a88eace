"""Audio features: the release's per-call librosa recipe against the fast extractor, on the
same clips, in the same run.

    python benchmarks/features.py [--clips N] [--workers W] [--seconds S] [--blas-threads T]
                                  [--window symmetric|periodic] [--beat-pool decimate|max]

Makes N seeded synthetic 10-s binaural clips (a source of tones, clicks and noise bursts,
rendered to two ears with a small delay and level difference, plus independent noise per
ear), warms both extractors up on a separate clip (numba compilation and first-call costs
excluded), then times the reference (``reference_ear_features`` on each ear: one librosa
call per part, as the release's extractor; with the default options it *is* the release's
recipe, symmetric window and every 4th frame of every part) and the fast path
(``extract_features``) clip by clip in this process, checks that their values agree within
the tolerances of ``tests/test_audio_features.py``, and measures clips/s with W worker
processes. The fast path's CQT filter-bank cache is cleared before every timed clip, so the
numbers do not profit from clips seen earlier (a dataset run would).

BLAS runs one thread by default (``--blas-threads``): on a 2-core machine OpenBLAS' second
thread makes the small matrix products of both extractors several times slower.
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def _parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--clips", type=int, default=4, help="number of clips (default 4)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="worker processes for the throughput row (default: CPU count)")
    p.add_argument("--seconds", type=float, default=10.0, help="clip length (default 10)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--blas-threads", type=int, default=1,
                   help="BLAS threads per process (default 1; 0 leaves the library default)")
    p.add_argument("--window", default="symmetric", help="data.features.window (default symmetric)")
    p.add_argument("--beat-pool", default="decimate", help="data.features.beat_pool (default decimate)")
    return p.parse_args()


ARGS = _parse() if __name__ == "__main__" else None
if ARGS is not None and ARGS.blas_threads > 0:  # must be set before numpy loads BLAS
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(ARGS.blas_threads)

import warnings  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from mospa.data import audio as A  # noqa: E402

# max |fast - reference| allowed per part, as in tests/test_audio_features.py
TOLERANCE = {
    "mfcc": 1e-3, "mfcc_delta": 1e-3, "chroma_cqt": 1e-5, "chroma_stft": 1e-5,
    "onset": 1e-4, "tempogram": 1e-5, "beats": 0.0, "rms": 1e-6, "active": 0.0,
}


def make_clip(seed: int, seconds: float, sr: int = A.SAMPLE_RATE) -> np.ndarray:
    """A seeded binaural clip, float32 (2, n): tones + clicks + noise bursts from one source."""
    rng = np.random.default_rng(seed)
    n = int(seconds * sr)
    t = np.arange(n) / sr
    source = np.zeros(n)
    for _ in range(rng.integers(1, 4)):  # a few tones with a slow tremolo
        f = rng.uniform(150, 2000)
        source += rng.uniform(0.05, 0.3) * np.sin(2 * np.pi * f * t) * (
            1 + 0.5 * np.sin(2 * np.pi * rng.uniform(0.2, 2) * t)
        )
    period = int(sr * 60 / rng.uniform(70, 160))  # a click track at some tempo
    source[rng.integers(0, period) :: period] += rng.uniform(0.3, 0.9)
    for start in rng.integers(0, n - sr // 4, size=rng.integers(2, 8)):  # noise bursts
        length = int(rng.uniform(0.02, 0.25) * sr)
        source[start : start + length] += rng.uniform(0.05, 0.3) * rng.standard_normal(length)
    delay = int(rng.integers(0, 20))  # up to ~0.65 ms interaural delay
    gain = rng.uniform(0.3, 1.0)  # the far ear is quieter
    left = source
    right = gain * np.concatenate([np.zeros(delay), source[: n - delay]])
    ears = np.stack([left, right]) + 0.005 * rng.standard_normal((2, n))
    return ears.astype(np.float32)


OPTIONS = {"window": "symmetric", "beat_pool": "decimate"}  # set from the arguments in main


def reference(ears: np.ndarray) -> np.ndarray:
    lf, rf = (A.reference_ear_features(ear, window=OPTIONS["window"]) for ear in ears)
    k = min(len(lf), len(rf))
    both = np.concatenate([lf[:k], rf[:k]], axis=1)
    return A.to_fps(both, 30, A.FEATURE_PARTS, OPTIONS["beat_pool"])


def fast(ears: np.ndarray) -> np.ndarray:
    return A.extract_features(ears[0], ears[1], **OPTIONS)


def _worker_init(options: dict) -> None:
    OPTIONS.update(options)
    warnings.filterwarnings("ignore", message="Trying to estimate tuning")
    A._cqt_filter_bank.cache_clear()  # a forked worker must not inherit the parent's cache


def _warm(kind: str) -> float:
    clip = make_clip(10_000, 3.0)
    (fast if kind == "fast" else reference)(clip)
    time.sleep(0.5)  # hold this worker so that every worker takes one warm-up task
    return 0.0


def _run(args: tuple[str, np.ndarray]) -> float:
    kind, ears = args
    A._cqt_filter_bank.cache_clear()
    (fast if kind == "fast" else reference)(ears)
    return 0.0


def throughput(kind: str, clips: list[np.ndarray], workers: int) -> float:
    with ProcessPoolExecutor(workers, initializer=_worker_init, initargs=(dict(OPTIONS),)) as pool:
        list(pool.map(_warm, [kind] * workers))
        start = time.perf_counter()
        list(pool.map(_run, [(kind, c) for c in clips]))
        return len(clips) / (time.perf_counter() - start)


def _timed(fn, ears: np.ndarray) -> tuple[np.ndarray, float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn(ears)
    return out, time.perf_counter() - wall, time.process_time() - cpu


def main(args: argparse.Namespace) -> None:
    A.check_options(args.window, args.beat_pool)
    OPTIONS.update(window=args.window, beat_pool=args.beat_pool)
    warnings.filterwarnings("ignore", message="Trying to estimate tuning")
    clips = [make_clip(args.seed + i, args.seconds) for i in range(args.clips)]
    warm = make_clip(10_000, 3.0)
    reference(warm)
    fast(warm)

    print(f"audio features: {args.clips} clips of {args.seconds:g} s, recipe {A.RECIPE_VERSION} "
          f"(window={args.window}, beat_pool={args.beat_pool}), "
          f"BLAS threads {args.blas_threads or 'default'}, {os.cpu_count()} CPUs")
    print("reference = the per-call librosa recipe (the release's, with the default options); "
          "ratio = reference time / fast time")
    print("fast = CQT filter cache cleared before the clip; fast2 = the same clip again (cache "
          "warm, as for repeated sources)")
    head = ("clip", "reference s", "fast s", "ratio", "fast2 s", "ratio", "max |diff|", "values")
    print("{:>4}  {:>11}  {:>7}  {:>6}  {:>7}  {:>6}  {:>10}  {}".format(*head))
    rows, all_ok = [], True
    for i, ears in enumerate(clips):
        ref, t_ref, c_ref = _timed(reference, ears)
        A._cqt_filter_bank.cache_clear()
        got, t_fast, c_fast = _timed(fast, ears)
        _, t_warm, c_warm = _timed(fast, ears)
        assert got.shape == ref.shape, (got.shape, ref.shape)
        diff = np.abs(got.astype(np.float64) - ref)
        ok = all(
            diff[:, s].max() <= TOLERANCE[p] for p, sl in A.part_slices().items() for s in sl
        )
        all_ok &= ok
        verdict = "bit-identical" if np.array_equal(got, ref) else "within tol" if ok else "DIFFER"
        rows.append((t_ref, t_fast, t_warm, c_ref, c_fast, c_warm))
        print(f"{i:>4}  {t_ref:>11.3f}  {t_fast:>7.3f}  {t_ref / t_fast:>5.2f}x  {t_warm:>7.3f}"
              f"  {t_ref / t_warm:>5.2f}x  {diff.max():>10.3g}  {verdict}")
    m = np.mean(rows, axis=0)
    print(f"mean  {m[0]:>11.3f}  {m[1]:>7.3f}  {m[0] / m[1]:>5.2f}x  {m[2]:>7.3f}"
          f"  {m[0] / m[2]:>5.2f}x  (wall)")
    print(f"cpu   {m[3]:>11.3f}  {m[4]:>7.3f}  {m[3] / m[4]:>5.2f}x  {m[5]:>7.3f}"
          f"  {m[3] / m[5]:>5.2f}x  (process CPU time)")
    print(f"1 process:   reference {1 / m[0]:.3f} clips/s, fast {1 / m[1]:.3f} clips/s")
    w = max(1, args.workers)
    ref_tp = throughput("reference", clips, w)
    fast_tp = throughput("fast", clips, w)
    print(f"{w} processes: reference {ref_tp:.3f} clips/s, fast {fast_tp:.3f} clips/s "
          f"({fast_tp / ref_tp:.2f}x)")
    if not all_ok:
        raise SystemExit("fast and reference features differ beyond the tolerances")


if __name__ == "__main__":
    main(ARGS)
