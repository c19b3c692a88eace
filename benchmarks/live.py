"""``mospa live`` speed: real-time factor, hop compute time and onset-to-motion latency.

    python benchmarks/live.py [--size demo,paper] [--hops 15,30] [--steps 4] [--seconds 20]
        [--threads 1] [--ckpt C] [--causal] [--buffer S,...] [--modes binaural,heard] [--out live.json]

For each model size (``demo`` = the ``experiment=demo`` config's model, ``paper`` =
``experiment=paper``; freshly initialised, which times the same as trained weights, or
``--ckpt`` for a trained one, whose own config then sets the size) and hop length, one
:class:`mospa.generation.live.LiveSession` is fed a synthetic 20-s binaural clip (silence, then sounds
with sharp onsets at irregular times, louder on the left; the source 2 m to the left) as fast as
it computes (``--fast``), with 4-step sampling. Reported:

- RTF: seconds of audio per second of compute (features + sampling, summed over hops);
- hop compute, mean / max ms (features + sampling; the first hop runs the loop's preliminary
  pass too), and the mean of each part;
- pipeline latency, mean / max s: from a sound onset's arrival to the emission of the first
  frame at or after it, over an onset at every frame of the clip. Simulated at real pace: hop
  k's audio is complete at its last sample's time (``(k + 1) * hop * 1024 + lookahead``
  samples), it starts when that audio is there and the previous hop is done, and takes its
  measured compute time. So latency = the wait for the rest of the hop + any backlog +
  compute: about hop / 2 / 30 s + compute on average, hop / 30 s + compute at most;
- modes: ``binaural`` feeds the clip's two ears (``mospa live --stereo``); ``heard`` feeds its
  left channel as a MONO sound at the same world source (``mospa live --mono``), each hop
  rendering the ears of its buffer from the generated head before the features (the render
  ms column: the renderer plus the head's FK); one row of each, same run, same machine;
- the machine's torch matmul speed (GFLOP/s of a 1024 x 1024 float32 product on the
  benchmark's torch threads), measured in the same run, in the table's header;
- with ``--ckpt``: reaction latency at the clip's onsets, to the emission of the first frame
  whose root yaw differs by more than 5 degrees from the yaw at the onset (a trained model
  turns toward the source; "-" where it did not within the sound).

The goal, stated in the table's header: at demo size RTF >= 1.5 and latency <= 1 s.

Threads: ``--threads 1`` (default) runs torch single-threaded. On 2 shared, busy cores two
torch threads spin against the other jobs: a tiny model's 4-step pass took 250 ms with 2
threads against 15 ms with 1 (mospa live's ``--threads``).

Measured (2 x86_64 cores, torch CPU, 1 thread; 4 steps; the release's feature recipe; one run
each). The demo-size rows are a trained checkpoint of ``experiment=demo data.ssl_hold=1
data.ssl_hold_start=0.5`` (the recipe that turns in a closed loop, docs/world.md) on a 20-s clip;
the paper-size rows a fresh ``experiment=paper`` model on a 12-s clip:

| size | hop | buffer s | RTF | hop ms mean / max | features / sampling ms | latency s mean / max | yaw > 5 deg after the onset, s (reacted) |
|---|---|---|---|---|---|---|---|
| demo 0.44 M | 15 | 10 | 0.71 | 701 / 1090 | 579 / 122 | 4.22 / 10.66 (backlog) | 6.33 (6/6) |
| demo | 30 | 10 | 1.50 | 665 / 908 | 551 / 114 | 1.18 / 1.91 | 1.59 (6/6) |
| demo | 15 | 4 | 1.34 | 374 / 412 | 264 / 110 | 0.64 / 0.91 | 1.94 (6/6) |
| demo | 30 | 4 | 2.54 | 394 / 427 | 278 / 116 | 0.91 / 1.43 | 1.28 (6/6) |
| demo | 15 (default) | 1.5 (default) | **2.10** | 239 / 269 | 124 / 115 | **0.51 / 0.77** | 1.79 (6/6) |
| demo | 30 | 1.5 | 3.99 | 251 / 325 | 128 / 122 | 0.77 / 1.33 | 1.14 (6/6) |
| paper 12.1 M | 15 | 1.5 | 0.31 | 1619 / 2831 | 197 / 1421 | 15.44 / 27.87 (backlog) | - |
| paper | 30 | 1.5 | 0.62 | 1602 / 2712 | 159 / 1443 | 5.98 / 9.25 (backlog) | - |

The features, recomputed on the whole trailing buffer every hop, are most of a hop's cost at
demo size (about 60 ms + 55 ms per second of buffer); sampling is at paper size (1.4 s a
4-step pass on one thread). The goal is met at demo size with a 1.5-s buffer and hops of 15
frames (RTF 2.1, latency 0.5 s on average and 0.8 s at most); hops of 30 frames meet the RTF
and the mean latency but not the maximum (a whole hop, 1 s, plus compute). A 1.5-s buffer
gives the release's recipe 1.5 s of context (mospa live's default: the hop plus 1.5 s, hops of
15 frames); with the causal recipe (``data.features.causal``) that buffer makes the features
exact. Every onset got a turn of more than 5 degrees, 1.1-1.9 s after it at the
faster settings (the onset's wait for its hop, the compute and the model's own reaction).


Heard mode (``--modes binaural,heard``, one run, fresh demo model, 20-s clip, hop 15, default
1.5-s buffer; 2 x86_64 cores SHARED with other jobs, load average about 2, torch matmul 45
GFLOP/s on 1 thread, measured in the run):

| mode | RTF | hop ms mean / max | render / features / sampling ms | latency s mean / max |
|---|---|---|---|---|
| binaural | 1.48 | 338 / 463 | 0 / 230 / 107 | 0.60 / 0.96 |
| heard | 1.29 | 389 / 669 | 26 / 251 / 113 | 0.68 / 1.22 |

Rendering the buffer's ears (the spherical renderer on about 2 s of audio, plus the head's FK)
is about 26 ms a hop, under a tenth of it; the features are most of it in both modes. On that
loaded machine neither row met the goal (the binaural row made 2.10 on a quiet one, above).

The same command on the machine with nothing else running (``--size demo --hops 15 --modes
binaural,heard``; torch matmul 75.8 GFLOP/s on 1 thread, measured in the run): both rows meet
the goal.

| mode | RTF | hop ms mean / max | render / features / sampling ms | latency s mean / max |
|---|---|---|---|---|
| binaural | 2.60 | 192 / 218 | 0 / 130 / 62 | 0.46 / 0.72 |
| heard | **2.29** | 218 / 269 | 16 / 132 / 70 | **0.48 / 0.77** |
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mospa.generation.live import SAMPLE_RATE, SAMPLES_PER_FRAME, LiveSession, file_chunks  # noqa: E402

GOAL_RTF = 1.5
GOAL_LATENCY_S = 1.0
SOURCE = (2.0, 1.2, 0.3)  # to the character's left (+x), about ear height
YAW_DEG = 5.0


def clip(seconds: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(2, n) binaural-ish test audio at 30720 Hz and its onset sample indices: 2 s of silence,
    then bursts (noise + a tone + clicks) 1.2-2.5 s long with 0.7-1.8 s gaps, louder left."""
    rng = np.random.default_rng(seed)
    n = int(seconds * SAMPLE_RATE)
    y = 0.002 * rng.standard_normal((2, n))
    onsets = []
    t = 2.0 + rng.uniform(0, 0.5)
    while t < seconds - 1.0:
        dur = rng.uniform(1.2, 2.5)
        a, b = int(t * SAMPLE_RATE), min(n, int((t + dur) * SAMPLE_RATE))
        k = np.arange(b - a) / SAMPLE_RATE
        s = 0.15 * rng.standard_normal(b - a) * np.exp(-4 * k) + 0.2 * np.sin(2 * np.pi * rng.uniform(200, 900) * k)
        s[:: SAMPLE_RATE // 4] += 0.8
        y[0, a:b] += s
        y[1, a:b] += 0.35 * s
        onsets.append(a)
        t += dur + rng.uniform(0.7, 1.8)
    return y.astype(np.float32), np.asarray(onsets)


def build(size: str | None, ckpt: str | None, causal: bool):
    if ckpt:
        from mospa.generation.sample import load_checkpoint

        return load_checkpoint(ckpt)
    from mospa.config import compose
    from mospa.data.audio import feature_dims
    from mospa.training.registry import build_module

    over = [f"experiment={size}", "logger.wandb.enabled=false"]
    if causal:
        over.append("data.features.causal=true")
    cfg = compose(over)
    torch.manual_seed(0)
    return build_module(cfg, audio_dim=feature_dims(list(cfg.data.feature_parts))).eval()


def schedule(s: LiveSession) -> np.ndarray:
    """Emission times of each hop at real pace (see the module docstring)."""
    done = 0.0
    out = []
    for r in s.records:
        ready = min(r.end_sample, s.n) / SAMPLE_RATE
        done = max(ready, done) + r.compute_s
        out.append(done)
    return np.asarray(out)


def hop_of_frame(s: LiveSession) -> np.ndarray:
    idx = np.zeros(s.frames, int)
    for r in s.records:
        idx[r.start:r.start + r.frames] = r.index
    return idx


def yaw(motion: np.ndarray) -> np.ndarray:
    from mospa.body.rotations import sixd_to_matrix

    rot = sixd_to_matrix(torch.from_numpy(motion[:, 75:81]).double()).numpy()
    fwd = rot[:, :, 2]  # the body's +z (facing) in the world: world = R local + p
    return np.degrees(np.arctan2(fwd[:, 0], fwd[:, 2]))


def matmul_gflops(n: int = 1024, repeats: int = 20) -> float:
    """GFLOP/s of torch's float32 ``(n, n) @ (n, n)`` on the current threads (best of 3)."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        for _ in range(repeats):
            a @ b
        best = min(best, (time.perf_counter() - t) / repeats)
    return 2 * n ** 3 / best / 1e9


def measure(module, hop: int, steps: int, seconds: float, buffer_s: float | None, reacts: bool,
            mode: str = "binaural") -> dict:
    from mospa.generation.world import Hops

    y, onsets = clip(seconds)
    heard = mode == "heard"
    s = LiveSession(module, SOURCE, hops=Hops(hop=hop), steps=steps, seed=0,
                    buffer_frames=None if buffer_s is None else math.ceil(buffer_s * 30), mono=heard)
    s.warm_up()
    t0 = time.perf_counter()
    s.run(file_chunks(y[:1] if heard else y, realtime=False, chunk=SAMPLES_PER_FRAME))
    wall = time.perf_counter() - t0
    emitted = schedule(s)
    hop_idx = hop_of_frame(s)
    frame_t = np.arange(s.frames) * SAMPLES_PER_FRAME / SAMPLE_RATE
    latency = emitted[hop_idx] - frame_t  # an onset at every frame's first sample
    comp = np.array([r.compute_s for r in s.records])
    row = {
        "mode": mode, "hop": hop, "steps": steps, "frames": s.frames, "hops": len(s.records),
        "buffer_s": s.buffer_frames / 30, "audio_s": s.n / SAMPLE_RATE, "wall_s": wall,
        "rtf": (s.n / SAMPLE_RATE) / comp.sum(),
        "hop_ms_mean": 1000 * comp.mean(), "hop_ms_max": 1000 * comp.max(),
        "render_ms_mean": 1000 * np.mean([r.render_s for r in s.records]),
        "features_ms_mean": 1000 * np.mean([r.features_s for r in s.records]),
        "sampling_ms_mean": 1000 * np.mean([r.sampling_s for r in s.records]),
        "latency_s_mean": float(latency.mean()), "latency_s_max": float(latency.max()),
        "onsets": len(onsets),
    }
    if reacts:
        yw = yaw(s.motion)
        react = []
        for o in onsets:
            f0 = -(-int(o) // SAMPLES_PER_FRAME)
            d = np.abs((yw[f0:] - yw[f0] + 180) % 360 - 180)
            hit = np.nonzero(d > YAW_DEG)[0]
            react.append(float(emitted[hop_idx[f0 + hit[0]]] - o / SAMPLE_RATE) if len(hit) else None)
        got = [r for r in react if r is not None]
        row["react_s"] = react
        row["react_s_mean"] = float(np.mean(got)) if got else None
        row["reacted"] = f"{len(got)}/{len(react)}"
    return row


def goal(r: dict) -> str:
    def ok(good: bool) -> str:
        return "ok" if good else "no"

    return (f"RTF {ok(r['rtf'] >= GOAL_RTF)}, latency mean {ok(r['latency_s_mean'] <= GOAL_LATENCY_S)} "
            f"/ max {ok(r['latency_s_max'] <= GOAL_LATENCY_S)}")


def size_of(module) -> str:
    """demo / paper when the model's width and depth are those configs', else custom."""
    from mospa.config import compose

    m = module.cfg.model
    for size in ("demo", "paper"):
        c = compose([f"experiment={size}"]).model
        if (c.latent_dim, c.num_layers, c.ff_dim) == (m.latent_dim, m.num_layers, m.ff_dim):
            return size
    return "custom"


def table(rows: list[dict], reacts: bool, gflops: float | None = None) -> str:
    speed = f", torch matmul {gflops:.1f} GFLOP/s" if gflops is not None else ""
    head = (f"Goal: at demo size RTF >= {GOAL_RTF} and onset-to-motion latency <= {GOAL_LATENCY_S:.0f} s "
            f"({platform.processor() or platform.machine()}, {os.cpu_count()} cores, {torch.get_num_threads()} "
            f"torch thread(s){speed}, {rows[0]['audio_s']:.0f}-s clip fed with --fast)\n\n")
    cols = ["size", "params", "recipe", "mode", "hop", "steps", "buffer s", "RTF", "hop ms mean / max",
            "render / features / sampling ms", "latency s mean / max", "goal"]
    if reacts:
        cols.insert(-1, "yaw > 5 deg s (reacted)")
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = [r["size"], f"{r['params'] / 1e6:.2f} M", r["recipe"], r["mode"], str(r["hop"]), str(r["steps"]),
                 f"{r['buffer_s']:.1f}", f"{r['rtf']:.2f}", f"{r['hop_ms_mean']:.0f} / {r['hop_ms_max']:.0f}",
                 f"{r['render_ms_mean']:.0f} / {r['features_ms_mean']:.0f} / {r['sampling_ms_mean']:.0f}",
                 f"{r['latency_s_mean']:.2f} / {r['latency_s_max']:.2f}",
                 goal(r) if r["size"].startswith("demo") else "-"]
        if reacts:
            m = r.get("react_s_mean")
            cells.insert(-1, f"{m:.2f} ({r['reacted']})" if m is not None else f"- ({r.get('reacted', '0/0')})")
        lines.append("| " + " | ".join(cells) + " |")
    return head + "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--size", default="demo", help="comma-separated: demo, paper (ignored with --ckpt)")
    p.add_argument("--hops", default="15,30", help="comma-separated hop lengths in frames")
    p.add_argument("--steps", type=int, default=4)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: see the docstring)")
    p.add_argument("--ckpt", help="a trained checkpoint (its config sets the size; adds the yaw reaction)")
    p.add_argument("--causal", action="store_true", help="data.features.causal=true (fresh models only)")
    p.add_argument("--buffer", default="", help="comma-separated feature buffer seconds, a row each (default: "
                   "mospa live's, the hop + 1.5 s)")
    p.add_argument("--modes", default="binaural,heard",
                   help="comma-separated: binaural (the ears fed), heard (a mono rendered from the generated head)")
    p.add_argument("--out", help="write the rows as JSON here")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    modes = [m for m in args.modes.split(",") if m]
    if not modes or set(modes) - {"binaural", "heard"}:
        p.error(f"--modes {args.modes}: choose from binaural, heard")
    gflops = matmul_gflops()
    print(f"torch matmul: {gflops:.1f} GFLOP/s (1024 x 1024 float32, {torch.get_num_threads()} thread(s))",
          file=sys.stderr, flush=True)
    from mospa.data.audio import recipe_options

    rows = []
    sizes = [args.ckpt] if args.ckpt else args.size.split(",")
    for size in sizes:
        module = build(None if args.ckpt else size, args.ckpt, args.causal)
        params = sum(p.numel() for p in getattr(module, "net", module).parameters())
        recipe = "causal" if recipe_options(module.cfg.data).get("causal") else "default"
        buffers = [float(b) for b in args.buffer.split(",") if b] or [None]
        for hop, buf, mode in ((int(h), b, m) for b in buffers for h in args.hops.split(",") for m in modes):
            row = measure(module, hop, args.steps, args.seconds, buf, reacts=bool(args.ckpt), mode=mode)
            label = f"{size_of(module)} ({Path(size).name})" if args.ckpt else size
            row.update(size=label, params=params, recipe=recipe, threads=torch.get_num_threads())
            print(f"{row['size']} {mode} hop {hop}: RTF {row['rtf']:.2f}, hop {row['hop_ms_mean']:.0f} ms, "
                  f"latency {row['latency_s_mean']:.2f} / {row['latency_s_max']:.2f} s ({row['wall_s']:.0f} s)",
                  file=sys.stderr, flush=True)
            rows.append(row)
    print(table(rows, reacts=bool(args.ckpt), gflops=gflops))
    if args.out:
        Path(args.out).write_text(json.dumps({"goal": {"rtf": GOAL_RTF, "latency_s": GOAL_LATENCY_S},
                                              "matmul_gflops": gflops, "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
