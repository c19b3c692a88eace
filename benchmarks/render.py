"""Rendering speed: ``mospa render``'s draw-once approach against re-creating the figure per frame.

    python benchmarks/render.py [--frames 240] [--naive-frames 30] [--size 640x480] [--cores 1]

Makes a seeded 8-s walking motion (240 frames at 30 fps, built-in skeleton) with a sound
source and times, in this process:

- naive: a new matplotlib Figure with a 3-D (mplot3d) axis every frame, the skeleton drawn
  with ``mospa.media.preview.draw_skeleton`` plus the root path and the source, full ``canvas.draw()``,
  RGB buffer read. It is slow, so only ``--naive-frames`` frames are timed and the seconds
  for all frames are EXTRAPOLATED (said so in the table);
- draw-once, full redraw: ``FrameDrawer(blit=False)``, one figure, artists updated, the whole
  canvas redrawn each frame;
- draw-once, blit: ``FrameDrawer(blit=True)`` (what ``render_clip`` uses), the static layer
  kept as a bitmap and only the moving artists drawn;
- render_clip to MP4 (and with a stereo AAC track): everything ``mospa render`` does after
  loading, including H.264 encoding by the bundled ffmpeg (a child process; its CPU time is
  reported separately).

By default the process (and so ffmpeg) is pinned to one CPU core (``--cores 1``); ``--cores 0``
leaves the affinity alone. Outputs go to a temporary folder that is removed afterwards.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path


def _parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=240, help="frames of motion (default 240 = 8 s at 30 fps)")
    p.add_argument("--naive-frames", type=int, default=30, help="frames timed for the naive baseline (default 30)")
    p.add_argument("--size", default="640x480", help="panel size WIDTHxHEIGHT (default 640x480)")
    p.add_argument("--cores", type=int, default=1, help="pin to this many CPU cores (default 1; 0 = no pinning)")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args()


ARGS = _parse() if __name__ == "__main__" else None
if ARGS is not None:
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

FPS = 30


def make_motion(frames: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Joints (T, 25, 3) of a body walking a curve while swinging legs and arms, and a source."""
    import torch

    from mospa.body.skeleton import Skeleton

    rng = np.random.default_rng(seed)
    t = np.arange(frames) / FPS
    poses = 0.03 * rng.standard_normal((frames, 25, 3))
    poses[:, 0, 1] += 0.8 * np.sin(0.4 * t)
    swing = np.sin(2 * np.pi * 0.9 * t)
    poses[:, 1, 0] += 0.5 * swing
    poses[:, 2, 0] -= 0.5 * swing
    poses[:, 4, 0] += 0.6 * np.maximum(swing, 0)
    poses[:, 5, 0] += 0.6 * np.maximum(-swing, 0)
    poses[:, 16, 2] -= 1.2
    poses[:, 17, 2] += 1.2
    trans = np.stack([0.6 * np.sin(0.4 * t), np.full(frames, 1.25), 0.7 * t], axis=1)
    joints = Skeleton.default().fk(torch.from_numpy(poses), torch.from_numpy(trans)).numpy()
    source = np.array([1.5, 1.6, 3.0])
    return joints, source


def naive_frames(joints: np.ndarray, source: np.ndarray, frames: int, size: tuple[int, int]) -> None:
    """The figure re-created per frame: mplot3d axis, skeleton, path, source, full draw."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from mospa.media.preview import draw_skeleton

    pts = np.concatenate([joints.reshape(-1, 3), source[None]])
    lo, hi = pts.min(0), pts.max(0)
    centre, half = (lo + hi) / 2, float((hi - lo).max()) / 2
    for f in range(frames):
        fig = Figure(figsize=(size[0] / 100, size[1] / 100), dpi=100)
        canvas = FigureCanvasAgg(fig)
        ax = fig.add_subplot(projection="3d")
        draw_skeleton(ax, joints[f])
        a = max(0, f - 2 * FPS)
        ax.plot(joints[a:f + 1, 0, 0], joints[a:f + 1, 0, 2], np.zeros(f + 1 - a), color="0.6")
        ax.scatter([source[0]], [source[2]], [source[1]], marker="*", s=180, color="gold")
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[2] - half, centre[2] + half)
        ax.set_zlim(0, 2 * half)
        ax.view_init(elev=20, azim=-60)
        fig.suptitle(f"t = {f / FPS:.2f} s")
        canvas.draw()
        np.asarray(canvas.buffer_rgba())[..., :3].copy()


def drawer_frames(joints, source, loudness, size, blit: bool) -> None:
    from mospa.media.render import FrameDrawer

    d = FrameDrawer([joints], source_world=source, loudness=loudness, caption="neutral · siren · 0012301",
                    size=size, blit=blit)
    for t in range(d.frames):
        d.frame(t)
    d.close()


def timed(fn, *args, **kwargs) -> tuple[float, float, float]:
    """(wall s, CPU s of this process, CPU s of finished children) of fn(*args, **kwargs)."""
    ch0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall, cpu = time.perf_counter(), time.process_time()
    fn(*args, **kwargs)
    ch1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    child = (ch1.ru_utime + ch1.ru_stime) - (ch0.ru_utime + ch0.ru_stime)
    return time.perf_counter() - wall, time.process_time() - cpu, child


def main(args: argparse.Namespace) -> None:
    from mospa.media.render import _parse_size, loudness_from_audio, render_clip

    pinned = "not pinned"
    if args.cores > 0 and hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))[: args.cores]
        os.sched_setaffinity(0, set(cores))
        pinned = f"pinned to core(s) {','.join(map(str, cores))}"
    size = _parse_size(args.size)
    n = args.frames
    joints, source = make_motion(n, args.seed)
    sr = 30720
    t = np.arange(int(n / FPS * sr)) / sr
    tone = 0.3 * np.sin(2 * np.pi * 440 * t) * (0.5 + 0.5 * np.sin(2 * np.pi * 0.5 * t))
    audio = np.stack([tone, 0.5 * tone])
    loud = loudness_from_audio(audio, sr, n, FPS)

    # warm-up: imports, font cache, first figure
    naive_frames(joints, source, 2, size)
    drawer_frames(joints[:5], source, loud[:5], size, True)

    print(f"render benchmark: {n} frames ({n / FPS:g} s at {FPS} fps), panel {size[0]}x{size[1]}, "
          f"{pinned}, {os.cpu_count()} CPUs visible")
    rows = []
    k = min(args.naive_frames, n)
    w, c, _ = timed(naive_frames, joints, source, k, size)
    rows.append((f"naive: new mplot3d figure per frame ({k} frames timed, EXTRAPOLATED to {n})",
                 w * n / k, c * n / k, 0.0))
    w, c, _ = timed(drawer_frames, joints, source, loud, size, False)
    rows.append(("draw-once, full canvas.draw() per frame", w, c, 0.0))
    w, c, _ = timed(drawer_frames, joints, source, loud, size, True)
    rows.append(("draw-once, blit (render_clip's drawing)", w, c, 0.0))
    with tempfile.TemporaryDirectory(prefix="mospa-bench-render-") as tmp:
        w, c, ch = timed(render_clip, joints, Path(tmp) / "a.mp4", source_world=source, loudness=loud,
                         caption="neutral · siren · 0012301", size=size)
        rows.append(("render_clip -> MP4 (draw + H.264 in ffmpeg)", w, c, ch))
        w, c, ch = timed(render_clip, joints, Path(tmp) / "b.mp4", source_world=source, audio=audio,
                         sample_rate=sr, caption="neutral · siren · 0012301", size=size)
        rows.append(("render_clip -> MP4 + stereo AAC", w, c, ch))

    base_wall, base_cpu = rows[0][1], rows[0][2]
    head = ("what", f"wall s / {n} fr", "frames/s", "CPU s", "ffmpeg CPU s", "wall vs naive", "CPU vs naive")
    width = max(len(r[0]) for r in rows)
    print(f"{head[0]:<{width}}  {head[1]:>15}  {head[2]:>8}  {head[3]:>6}  {head[4]:>12}  {head[5]:>13}  "
          f"{head[6]:>12}")
    for name, wall, cpu, child in rows:
        print(f"{name:<{width}}  {wall:>15.2f}  {n / wall:>8.1f}  {cpu:>6.2f}  {child:>12.2f}  "
              f"{base_wall / wall:>12.1f}x  {base_cpu / (cpu + child):>11.1f}x")
    print(f"8 s of motion ({n} frames) to MP4 with audio: {rows[-1][1]:.2f} s wall, "
          f"{rows[-1][2] + rows[-1][3]:.2f} s CPU (this process + ffmpeg)")
    print("CPU s = process CPU time, a fairer figure than wall time on a busy machine")


if __name__ == "__main__":
    main(ARGS)
