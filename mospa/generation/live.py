"""``mospa live``: a character that reacts to binaural audio as it arrives.

Audio comes in at real time: a file played at its own pace (read in chunks, sleeping to the
wall clock; ``--fast`` feeds it as fast as it can, for tests and benchmarks) or raw PCM from
stdin as it arrives. Every time the audio of the next ``hop`` frames has arrived, one step of
the closed SSL loop (:class:`mospa.generation.world.ClosedLoop`) generates those frames, with the world
source as it is now, and the frames go to the browser view.

Frames and samples. The motion runs at ``data.fps`` = 30 fps on audio at 30720 Hz: frame f
covers samples ``f * 1024 .. (f + 1) * 1024`` (:data:`SAMPLES_PER_FRAME`). Feature frame f is
the STFT frame centred on sample ``f * 1024``; it reaches 1024 samples past that (to the end
of frame f), and with ``chroma_cqt`` the causal recipe reaches 768 more
(:func:`feature_lookahead`). So the frames ``e - hop .. e - 1`` of a hop are computed once the
samples up to ``e * 1024 + lookahead`` have arrived.

Features. Each hop computes the recipe (``recipe_options(cfg.data)``, whatever the checkpoint
was trained with) on a trailing buffer of :attr:`LiveSession.buffer_frames` frames (default:
the hop plus 1.5 s, :func:`default_buffer_frames`) ending at that sample: the buffer
starts on a frame boundary, ``b = max(0, e - buffer_frames)`` (the clip's start while the
clip is shorter), so buffer frame j is clip frame ``b + j`` and the hop's new frames are the
buffer's last ones. Each frame's features are kept as first computed (the per-frame
history the loop reads). What a hop computes depends only on the samples up to its end, never
on how they were chunked, so a stream gives the same motion as the whole clip fed at once.
With the causal recipe (``data.features.causal``) the buffered features are the clip's own
(to float32 rounding) when the buffer reaches back as far as the recipe remembers, which the
default buffer does (the hop plus 1.5 s for the demo's parts, plus 10.5 s with the tempogram:
:data:`CAUSAL_REACH_S`); with the default recipe they are the features of that buffer (the
release's recipe looks ahead and uses clip-wide statistics, which a live stream does not have).

At the end of the stream the last, partial hop is generated from the audio padded with
silence, so a clip gives ``ceil(samples / 1024)`` frames, as ``mospa sample`` does.

Timing, per hop (:class:`HopRecord`): the wall time the hop's last needed sample arrived, the
time its frames were emitted, and the compute time (features, sampling). The latency of a hop
is emitted - arrived (the compute plus any backlog); a sound's onset waits in addition for the
rest of its hop (up to ``hop`` frames) before any frame that hears it is generated.

The view (:class:`LiveView`, viser; ``pip install 'mospa[live]'``): the character's joints and
bones played at 30 fps as frames are emitted, the source as a sphere under a transform gizmo
(dragging it moves the world source from the next hop on), the sphere's size and colour
pulsing with the RMS level of the audio arriving now, and a readout of the time, the last
hop's compute time, the real-time factor and the source position.

Speed (``benchmarks/live.py``): the features are recomputed on the whole trailing buffer every
hop, so the buffer sets most of a hop's cost: with the release's recipe and its 10-s buffer
about 0.8 s of a 0.95-s hop at demo size on 2 CPU cores; the causal recipe's 1.5-s reach keeps
it short. ``--buffer`` trades context for speed, ``--threads 1`` keeps torch from spinning
against other jobs on a busy machine.

Heard mode (``--mono S.wav``, or ``--stdin --mono``: raw s16le MONO PCM; issue 23,
:mod:`mospa.generation.heard`): the sound is one MONO signal placed in the world (the view's draggable
source, ``--source-world`` or a ``--source-path``) and the two ears are rendered every hop from
the GENERATED head before the features: for the hop making frames ``done .. e - 1`` the ears of
the trailing buffer (samples ``b * 1024 .. e * 1024 + lookahead``, as above) are rendered from
the mono received so far with :func:`mospa.generation.heard.render_hop` and the render pose track of
:func:`mospa.generation.heard.hop_track` (a frame before ``done``: its own generated head pose; from
``done`` on: the head of frame ``done - 1``, the HELD pose; before the first hop
:func:`mospa.generation.heard.initial_pose`). The world source of that track: a frame before ``done`` the
source it was generated with, from ``done`` on the source set when the hop starts (the dragged
one; a ``--source-path`` gives its own future rows). So a record replays with
:func:`mospa.generation.heard.rerender_ears` (exactly, unless a drag moved the source: the hop before a drag
rendered its last frame's interpolation toward the source it knew). ``--renderer`` picks the
renderer (spherical, or the KEMAR HRTF of ``mospa[hrtf]``). The output npz adds what was heard:
``ears`` (2, T * 1024), ``ear_pos`` / ``ear_rot`` (the pose each frame's ears were rendered
from), ``hop_starts``, ``buffer_frames``, ``lookahead``, ``renderer`` and ``hop_render_s``
(the render's seconds per hop, with the head's FK), as ``mospa sample --mono`` writes them. In
both modes the npz's ``sound_source`` is the world source seen from the output's OWN body
(:func:`mospa.generation.sample.write_motion_npz` with ``source_world``) and ``ssl_fed`` what was fed.
"""

from __future__ import annotations

import math
import queue
import sys
import threading
import time
from bisect import bisect_right
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Callable, Iterable, Iterator

import numpy as np
import torch

from mospa.generation.sample import SamplingError
from mospa.data.streaming import (  # noqa: F401  (re-exported: mospa.generation.live's own names)
    CAUSAL_REACH_S, CAUSAL_REACH_TEMPOGRAM_S, FPS, MIN_SAMPLES, SAMPLE_RATE, SAMPLES_PER_FRAME,
    default_buffer_frames, feature_lookahead,
)

#: Samples of a file fed per read when it is played at real time (1/60 s).
FILE_CHUNK = 512
#: Bytes read from stdin per read (at most; whatever is there is taken).
STDIN_READ = 8192
VISER_MISSING = ("the live browser view needs viser, an optional extra: pip install 'mospa[live]' "
                 "(or run with --no-view)")



@dataclass
class HopRecord:
    """One hop: frames ``start .. start + frames - 1``; times in seconds of the session's clock
    (``arrived``: when its last needed sample arrived; ``emitted``: when its frames were handed
    on); ``render_s`` (heard mode) + ``features_s`` + ``sampling_s`` = its compute time."""

    index: int
    start: int
    frames: int
    end_sample: int
    arrived: float
    started: float
    features_s: float
    sampling_s: float
    emitted: float
    source: tuple[float, float, float]
    render_s: float = 0.0  # heard mode: rendering the ears of the buffer (and the head's FK)

    @property
    def compute_s(self) -> float:
        return self.render_s + self.features_s + self.sampling_s

    @property
    def latency_s(self) -> float:
        return self.emitted - self.arrived


class LiveSession:
    """Audio in, motion out, one hop at a time (see the module docstring).

    ``feed(samples)`` takes (2, n) float32 samples at 30720 Hz (left, right) and generates
    every hop whose audio is now complete; ``finish()`` generates the rest at the end of the
    stream; ``run(chunks)`` does both over an iterator of ``(samples, arrival time)``. The
    source used for a hop is the one set (``set_source``, thread-safe: the view's drag calls
    it) when the hop starts. ``motion`` / ``fed`` / ``sources`` hold every frame so far.

    ``source_path`` (N, 3): a moving world source, row f for frame f (the last row held past its
    end); a ``set_source`` ends it (the dragged point from the next hop on). ``mono=True``: heard
    mode (module docstring); ``feed`` takes (n,) or (1, n) MONO samples and every hop renders the
    ears of its buffer with ``renderer`` before the features; ``ears`` / ``ear_pos`` /
    ``ear_rot`` / ``hop_starts`` hold what was heard.
    """

    def __init__(self, module, source_world, *, genre: int = 1, hops=None, steps: int | None = None,
                 guidance: float | None = None, sampler: str | None = None, seed: int = 0,
                 buffer_frames: int | None = None, view: "LiveView | None" = None,
                 clock: Callable[[], float] = time.perf_counter, log: Callable[[str], None] | None = None,
                 mono: bool = False, renderer: str = "spherical", source_path=None) -> None:
        from mospa.data.audio import recipe_options
        from mospa.generation.world import ClosedLoop, Hops, WorldSourceError

        cfg = module.cfg
        self.module = module
        self.fps = int(getattr(cfg.data, "fps", FPS))
        if self.fps * SAMPLES_PER_FRAME != SAMPLE_RATE:
            raise SamplingError(f"mospa live runs at {FPS} fps (1024 samples a frame); this checkpoint has "
                                f"data.fps={self.fps}")
        self.parts = list(cfg.data.feature_parts)
        self.recipe = recipe_options(cfg.data)
        self.window = int(module.seq_len)
        self.lookahead = feature_lookahead(self.parts)
        self.hops = hops or Hops.from_cfg(cfg)
        gen = torch.Generator(device=module.device).manual_seed(int(seed))
        try:
            self.loop = ClosedLoop(module, torch.tensor([int(genre)]), hops=self.hops, steps=steps,
                                   guidance=guidance, sampler=sampler, generator=gen)
        except WorldSourceError as e:  # a model that cannot continue by inpainting, a hop past the window
            raise SamplingError(str(e)) from None
        self.hop = self.loop.hop
        self.buffer_frames = int(buffer_frames or default_buffer_frames(
            self.window, self.parts, bool(self.recipe.get("causal")), self.fps, hop=self.hop))
        if self.buffer_frames < max(self.hop, 2):
            raise SamplingError(f"--buffer: the feature buffer must hold at least one hop ({self.hop} frames, "
                                f"{self.hop / self.fps:.2f} s); got {self.buffer_frames} frames")
        self.genre = int(genre)
        self.view = view
        self.clock = clock
        self.log = log
        self.t0 = clock()
        self._lock = threading.Lock()
        self._source = _xyz(source_world)
        self._path = None if source_path is None else _path(source_path)
        self.sources = np.zeros((0, 3), np.float64)  # the world source each frame was generated with
        self.mono = bool(mono)
        self.channels = 1 if self.mono else 2
        if self.mono:
            from mospa.generation.heard import initial_pose, renderer_fn

            self.render = renderer_fn(renderer)
            self.renderer = renderer
            self.skeleton = getattr(module, "skeleton", None)
            self.head_pos = np.zeros((0, 3))  # the generated head of every frame ...
            self.head_rot = np.zeros((0, 3, 3))
            self.ear_pos = np.zeros((0, 3))  # ... and the pose its ears were rendered from
            self.ear_rot = np.zeros((0, 3, 3))
            self._ears: list[np.ndarray] = []  # (2, frames * 1024) per hop: the new frames' ears as fed
            self.hop_starts: list[int] = []
            self.held = initial_pose()
        self.history = np.zeros((0, 0), np.float32)  # (frames, F) features, as first computed
        self.records: list[HopRecord] = []
        # audio: chunks not yet consolidated, the kept samples from absolute index _a0, arrivals
        self._pending: list[np.ndarray] = []
        self._audio = np.zeros((self.channels, 0), np.float32)
        self._a0 = 0
        self.n = 0  # samples received
        self._arr_end: list[int] = []  # cumulative sample count after each chunk ...
        self._arr_time: list[float] = []  # ... and when that chunk arrived
        self.level = 0.0  # RMS of the last frame of audio received (both ears)
        self.finished = False
        if view is not None:
            view.attach(self)

    def warm_up(self) -> float:
        """Run the feature recipe and one model pass once on quiet noise (librosa's and torch's
        first calls cost seconds), so the first hop of a stream is not late; the seeded
        generator is not touched. Returns the seconds it took."""
        from mospa.data.audio import extract_features

        t = self.clock()
        n = self.hop * SAMPLES_PER_FRAME + MIN_SAMPLES
        # quiet noise, not silence: on silence the recipe skips steps (tuning) that compile on first use
        quiet = (0.01 * np.random.default_rng(0).standard_normal((2, n))).astype(np.float32)
        if self.mono:  # the renderer's moving-source path once (its filters, the upsampler)
            from mospa.synth.binaural import to_local

            m = -(-n // SAMPLES_PER_FRAME) + 1
            head = np.repeat(self.held[0][None], m, 0), np.repeat(self.held[1][None], m, 0)
            local = to_local(np.linspace(self._source, self._source + [0.1, 0, 0], m), *head)
            quiet = np.asarray(self.render(quiet[0], SAMPLE_RATE, local, fps=self.fps), np.float32)
        feats = extract_features(quiet[0], quiet[1], SAMPLE_RATE, parts=self.parts, fps=self.fps, **self.recipe)
        dev = self.module.device
        with torch.no_grad():
            self.module.generate({"audio": torch.from_numpy(feats[:1]).to(dev)[None].expand(1, self.window, -1),
                                  "ssl": torch.zeros(1, self.window, 3, device=dev),
                                  "genre": torch.tensor([self.genre], device=dev)},
                                 steps=self.loop.kwargs["steps"], generator=torch.Generator(device=dev).manual_seed(0))
        return self.clock() - t

    # ------------------------------------------------------------------ source
    @property
    def source(self) -> np.ndarray:
        """The world source the next hop starts with (a path's row for that frame)."""
        return self._track(self.frames, 1)[0]

    def set_source(self, xyz) -> None:
        """Move the world source (a path given ends here); the next hop to start uses it."""
        s = _xyz(xyz)
        with self._lock:
            self._source = s
            self._path = None

    def _track(self, start: int, count: int) -> np.ndarray:
        """(count, 3) the world source of frames start.. as it is set now: the path's rows (its
        last one held past its end), else the static source."""
        with self._lock:
            if self._path is None:
                return np.repeat(self._source[None], count, axis=0)
            path = self._path
        return path[np.minimum(np.arange(start, start + count), len(path) - 1)].copy()

    # ------------------------------------------------------------------ results
    @property
    def frames(self) -> int:
        return self.loop.done

    @property
    def motion(self) -> np.ndarray:
        return self.loop.motion[0].float().cpu().numpy()

    @property
    def fed(self) -> np.ndarray:
        return self.loop.fed[0].float().cpu().numpy()

    @property
    def elapsed(self) -> float:
        return self.clock() - self.t0

    # ------------------------------------------------------------------ audio in
    def feed(self, samples, arrival: float | None = None) -> list[HopRecord]:
        """Append (2, n) samples ((n,) or (1, n) mono in heard mode; arrived at ``arrival``,
        default now) and generate every hop whose audio is complete; returns the hops generated."""
        if self.finished:
            raise SamplingError("this live session has finished; start a new one")
        x = np.asarray(samples, np.float32)
        if self.mono:
            if x.ndim == 1:
                x = x[None]
            if x.ndim != 2 or x.shape[0] != 1:
                raise SamplingError(f"live heard audio: expected (n,) or (1, n) MONO samples (the ears are "
                                    f"rendered from the generated head), got shape {x.shape}")
        elif x.ndim != 2 or x.shape[0] != 2:
            raise SamplingError(f"live audio: expected (2, n) samples (left, right), got shape {x.shape}")
        if not np.isfinite(x).all():
            raise SamplingError("live audio: the stream contains NaN or inf samples")
        if x.shape[1] == 0:
            return []
        t = self.clock() if arrival is None else float(arrival)
        self._pending.append(x)
        self.n += x.shape[1]
        self._arr_end.append(self.n)
        self._arr_time.append(t)
        tail = x[:, -SAMPLES_PER_FRAME:]
        self.level = float(np.sqrt(np.mean(np.square(tail, dtype=np.float64))))
        if self.view is not None:
            self.view.set_level(self.level)
        out = []
        while self.n >= (self.frames + self.hop) * SAMPLES_PER_FRAME + self.lookahead:
            out.append(self._step(self.frames + self.hop))
        return out

    def finish(self) -> list[HopRecord]:
        """The end of the stream: generate the frames left (``ceil(samples / 1024)`` in all),
        the audio past the end taken as silence."""
        if self.finished:
            return []
        total = -(-self.n // SAMPLES_PER_FRAME)
        if total == 0:
            raise SamplingError("live audio: no samples arrived; nothing to generate")
        out = []
        while self.frames < total:
            out.append(self._step(min(self.frames + self.hop, total)))
        self.finished = True
        return out

    def run(self, chunks: Iterable[tuple[np.ndarray, float | None]], threaded: bool = False) -> None:
        """Feed every ``(samples, arrival)`` of ``chunks``, then :meth:`finish`. ``threaded``: the
        chunks are pulled in a thread of their own, so they keep arriving (and get their arrival
        times) while a hop computes; otherwise in this one."""
        if not threaded:
            for x, t in chunks:
                self.feed(x, t)
            self.finish()
            return
        q: queue.Queue = queue.Queue()
        stop = threading.Event()

        def pull() -> None:
            try:
                for item in chunks:
                    if stop.is_set():
                        break
                    q.put(item)
            except BaseException as e:  # handed to the consumer, raised there
                q.put(e)
            q.put(None)

        reader = threading.Thread(target=pull, name="mospa-live-audio", daemon=True)
        reader.start()
        try:
            while True:
                item = q.get()
                if item is None:
                    break
                if isinstance(item, BaseException):
                    raise item
                self.feed(*item)
        finally:
            stop.set()
        self.finish()

    # ------------------------------------------------------------------ one hop
    def _consolidate(self) -> None:
        if self._pending:
            self._audio = np.concatenate([self._audio, *self._pending], axis=1)
            self._pending = []

    def _samples(self, start: int, end: int) -> np.ndarray:
        """(channels, end - start) samples start..end-1 (absolute indices); silence outside the stream."""
        self._consolidate()
        out = np.zeros((self.channels, end - start), np.float32)
        lo, hi = max(start, self._a0), min(end, self.n)
        if hi > lo:
            out[:, lo - start:hi - start] = self._audio[:, lo - self._a0:hi - self._a0]
        return out

    def _forget_before(self, sample: int) -> None:
        """Drop the kept audio (and arrival times) before absolute sample ``sample``."""
        cut = min(sample, self.n) - self._a0
        if cut > 0 and not self._pending:
            self._audio = self._audio[:, cut:].copy()
            self._a0 += cut
        k = bisect_right(self._arr_end, sample)
        if k > 1:
            del self._arr_end[:k - 1], self._arr_time[:k - 1]

    def _arrival(self, sample: int) -> float:
        """When absolute sample ``sample`` arrived (the last arrival for samples past the end)."""
        k = bisect_right(self._arr_end, sample)
        return self._arr_time[min(k, len(self._arr_time) - 1)]

    def _step(self, end_frame: int) -> HopRecord:
        from mospa.data.audio import extract_features

        done = self.frames
        n_new = end_frame - done
        end = end_frame * SAMPLES_PER_FRAME + self.lookahead
        first = max(0, end_frame - self.buffer_frames)  # the clip frame the buffer starts on
        arrived = self._arrival(min(end, self.n) - 1)
        t_start = self.clock()
        # (at least one STFT frame long; the silence past the end reaches no frame before end_frame)
        lo, hi = first * SAMPLES_PER_FRAME, max(end, first * SAMPLES_PER_FRAME + MIN_SAMPLES)
        t_render = 0.0
        if self.mono:
            future = self._track(done, -(-hi // SAMPLES_PER_FRAME) + 2 - done)  # the hop's source, set now
            seg = self._render(first, done, lo, hi, future)
            t_render = self.clock() - t_start
            src_new = future[:n_new]
        else:
            seg = self._samples(lo, hi)
            src_new = self._track(done, n_new)
        t_feat0 = self.clock()
        feats = extract_features(seg[0], seg[1], SAMPLE_RATE, parts=self.parts, fps=self.fps, **self.recipe)
        if len(feats) < end_frame - first:  # pragma: no cover - the recipe's frame count is fixed
            raise RuntimeError(f"features of a {end_frame - first}-frame buffer gave {len(feats)} frames")
        new = feats[done - first:end_frame - first]
        if self.mono:
            a, z = (done - first) * SAMPLES_PER_FRAME, (end_frame - first) * SAMPLES_PER_FRAME
            self._ears.append(seg[:, a:z].copy())
            self.ear_pos = np.concatenate([self.ear_pos, np.repeat(self.held[0][None], n_new, 0)])
            self.ear_rot = np.concatenate([self.ear_rot, np.repeat(self.held[1][None], n_new, 0)])
            self.hop_starts.append(done)
        if self.history.shape[1] != new.shape[1]:
            self.history = np.zeros((0, new.shape[1]), np.float32)
        self.history = np.concatenate([self.history, new])
        t_feat = self.clock()
        src = src_new[0]
        path = np.concatenate([self.sources, src_new])
        motion, fed = self.loop.step(torch.from_numpy(self.history)[None], torch.from_numpy(path)[None],
                                     frames=n_new)
        t_sample = self.clock()
        if self.mono:  # the generated head: the next hop's render poses (its FK counts as rendering)
            from mospa.generation.heard import head_pose

            hp, hr = head_pose(motion[0].detach().double().cpu(), self.skeleton)
            self.head_pos = np.concatenate([self.head_pos, hp.numpy()])
            self.head_rot = np.concatenate([self.head_rot, hr.numpy()])
            self.held = (self.head_pos[-1].copy(), self.head_rot[-1].copy())
            t_render += self.clock() - t_sample
        self.sources = np.concatenate([self.sources, src_new])
        self._forget_before(end - self.buffer_frames * SAMPLES_PER_FRAME - self.hop * SAMPLES_PER_FRAME)
        rec_fields = dict(index=len(self.records), start=done, frames=n_new, end_sample=end,
                          arrived=arrived - self.t0, started=t_start - self.t0, features_s=t_feat - t_feat0,
                          sampling_s=t_sample - t_feat, source=tuple(float(v) for v in src), render_s=t_render)
        if self.view is not None:
            from mospa.data.motion import positions_from_vector

            self.view.push(positions_from_vector(motion[0].float().cpu().numpy()))
        rec = HopRecord(emitted=self.clock() - self.t0, **rec_fields)
        self.records.append(rec)
        if self.view is not None:
            self.view.set_stats(seconds=end_frame / self.fps, hop_ms=1000 * rec.compute_s, rtf=self.rtf(),
                                source=src)
        if self.log is not None:
            ears = f"render {1000 * rec.render_s:.0f}, " if self.mono else ""
            self.log(f"hop {rec.index}: frames {done}-{end_frame - 1}, compute {1000 * rec.compute_s:.0f} ms "
                     f"({ears}features {1000 * rec.features_s:.0f}, sampling {1000 * rec.sampling_s:.0f}), "
                     f"latency {rec.latency_s:.2f} s, source {_fmt(src)}")
        return rec

    def _render(self, first: int, done: int, lo: int, hi: int, future: np.ndarray) -> np.ndarray:
        """Heard mode: the (2, hi - lo) ears of samples lo..hi-1 (the buffer from clip frame
        ``first``) rendered from the mono received so far with :func:`mospa.generation.heard.hop_track`'s
        pose track; its world source: the recorded one before ``done``, ``future`` from ``done``."""
        from mospa.generation.heard import hop_track, render_hop

        pos, rot = hop_track(self.head_pos, self.head_rot, self.held[0], self.held[1], first, done, hi)
        m = len(pos)
        past = self.sources[first:done]
        src = np.concatenate([past, future[:m - len(past)]])
        if len(src) < m:  # pragma: no cover - future reaches the track's last frame
            src = np.concatenate([src, np.repeat(src[-1:], m - len(src), 0)])
        self._consolidate()
        # render_hop indexes the mono from sample 0 and the source from clip frame ``first``:
        # here the kept audio starts at absolute sample _a0 and ``src`` at frame ``first``
        return render_hop(self.render, self._audio[0], src, pos, rot, 0, lo - self._a0, hi - self._a0)

    # ------------------------------------------------------------------ summary, output
    def rtf(self) -> float:
        """Real-time factor so far: seconds of motion generated per second of compute."""
        compute = sum(r.compute_s for r in self.records)
        return (self.frames / self.fps) / compute if compute > 0 else float("inf")

    def summary(self) -> dict:
        comp = [r.compute_s for r in self.records]
        lat = [r.latency_s for r in self.records]
        return {
            "frames": self.frames, "hops": len(self.records), "hop": self.hop,
            "audio_s": self.n / SAMPLE_RATE, "compute_s": float(sum(comp)), "rtf": self.rtf(),
            "hop_compute_ms_mean": 1000 * float(np.mean(comp)) if comp else 0.0,
            "hop_compute_ms_max": 1000 * float(np.max(comp)) if comp else 0.0,
            "render_s": float(sum(r.render_s for r in self.records)),
            "latency_s_mean": float(np.mean(lat)) if lat else 0.0,
            "latency_s_max": float(np.max(lat)) if lat else 0.0,
        }

    @property
    def ears(self) -> np.ndarray:
        """Heard mode: (2, frames * 1024) the ears of every hop's new frames, as they were fed."""
        return np.concatenate([np.zeros((2, 0), np.float32), *self._ears], axis=1)

    def write(self, path: str | Path) -> Path:
        """The SAM-style npz of ``mospa sample`` in world mode (``sound_source`` = the world source
        seen from the output's own body, ``ssl_fed`` = the fed local track) plus ``source_world``
        (the world source each frame was generated with), ``hop`` and the per-hop ``hop_frames``
        (start, frames) and ``hop_times`` (arrived, emitted, features_s, sampling_s; seconds). Heard
        mode adds ``ears``, ``ear_pos``, ``ear_rot``, ``hop_starts``, ``buffer_frames``,
        ``lookahead``, ``renderer`` (as ``mospa sample --mono``) and ``hop_render_s``."""
        from mospa.generation.sample import write_motion_npz

        recs = self.records
        extra = {
            "source_world": self.sources.astype(np.float32),
            "hop": np.int64(self.hop),
            "hop_frames": np.asarray([[r.start, r.frames] for r in recs], np.int64).reshape(-1, 2),
            "hop_times": np.asarray([[r.arrived, r.emitted, r.features_s, r.sampling_s] for r in recs],
                                    np.float64).reshape(-1, 4),
        }
        if self.mono:
            extra.update({
                "ears": self.ears.astype(np.float32), "ear_pos": self.ear_pos.astype(np.float32),
                "ear_rot": self.ear_rot.astype(np.float32), "hop_starts": np.asarray(self.hop_starts, np.int64),
                "buffer_frames": np.int64(self.buffer_frames), "lookahead": np.int64(self.lookahead),
                "renderer": np.str_(self.renderer),
                "hop_render_s": np.asarray([r.render_s for r in recs], np.float64),
            })
        return write_motion_npz(path, self.motion, self.fed, self.genre, self.module.skeleton, extra=extra,
                                source_world=self.sources)


def _xyz(v) -> np.ndarray:
    a = np.asarray(v, np.float64).reshape(-1)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise SamplingError(f"a world source is three finite numbers x,y,z, got {v!r}")
    return a


def _path(v) -> np.ndarray:
    a = np.asarray(v, np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0 or not np.isfinite(a).all():
        raise SamplingError(f"a world source path is (N >= 1, 3) finite positions, got shape {a.shape}")
    return a.copy()


def _fmt(v) -> str:
    return ",".join(f"{float(x):.2f}" for x in v)


# ---------------------------------------------------------------------- audio sources
def file_chunks(ears: np.ndarray, *, realtime: bool = True, chunk: int = FILE_CHUNK,
                clock: Callable[[], float] = time.perf_counter,
                sleep: Callable[[float], None] = time.sleep) -> Iterator[tuple[np.ndarray, float | None]]:
    """(2, n) samples at 30720 Hz as ``(chunk, arrival)``: at the file's own pace (each chunk
    when the wall clock reaches its last sample) or, ``realtime=False``, at once (arrival None:
    when fed)."""
    ears = np.asarray(ears, np.float32)
    t0 = clock()
    for a in range(0, ears.shape[1], chunk):
        b = min(a + chunk, ears.shape[1])
        if realtime:
            wait = t0 + b / SAMPLE_RATE - clock()
            if wait > 0:
                sleep(wait)
            yield ears[:, a:b], clock()
        else:
            yield ears[:, a:b], None


def pcm_chunks(stream: BinaryIO, rate: int = SAMPLE_RATE, *, read: int = STDIN_READ,
               clock: Callable[[], float] = time.perf_counter, channels: int = 2) -> Iterator[tuple[np.ndarray, float]]:
    """Raw s16le interleaved PCM of ``channels`` channels (2: stereo, left first; 1: mono) from
    ``stream`` at ``rate`` Hz as ``(chunk (channels, n), arrival)`` at 30720 Hz, each chunk as soon
    as its bytes are there (resampled as a stream when ``rate`` is another)."""
    ch = int(channels)
    width = 2 * ch
    read1 = getattr(stream, "read1", None) or stream.read
    rs = None
    if int(rate) != SAMPLE_RATE:
        import soxr

        rs = soxr.ResampleStream(int(rate), SAMPLE_RATE, ch, dtype="float32", quality="HQ")
    rest = b""
    while True:
        data = read1(read)
        t = clock()
        if not data:
            break
        data = rest + data
        n = len(data) // width * width
        rest = data[n:]
        if not n:
            continue
        x = np.frombuffer(data[:n], "<i2").reshape(-1, ch).astype(np.float32) / 32768.0
        if rs is not None:
            x = rs.resample_chunk(x)
        if len(x):
            yield np.ascontiguousarray(x.T), t
    if rs is not None:
        x = rs.resample_chunk(np.zeros((0, ch), np.float32), last=True)
        if len(x):
            yield np.ascontiguousarray(x.T), clock()


# ---------------------------------------------------------------------- the browser view
def import_viser():
    try:
        import viser
    except ImportError:
        raise SamplingError(VISER_MISSING) from None
    return viser


class LiveView:
    """The browser view (viser): skeleton played at 30 fps, a draggable source, the level.

    ``push(joints)`` queues (n, 25, 3) frames to play; ``set_level(rms)`` the level the source
    pulses with; ``set_stats(...)`` the readout. Dragging the gizmo calls the attached
    session's ``set_source``. ``url`` is the page to open."""

    BONE = (40, 60, 90)
    JOINT = (20, 110, 220)
    QUIET = np.array([110, 110, 130], np.float64)  # the source's colour at silence ...
    LOUD = np.array([255, 120, 0], np.float64)  # ... and at full level

    def __init__(self, source_world, *, host: str = "127.0.0.1", port: int = 8080, fps: int = FPS,
                 title: str = "mospa live") -> None:
        from mospa.body.joints import PARENTS

        viser = import_viser()
        try:
            self.server = viser.ViserServer(host=host, port=int(port), label=title, verbose=False)
        except OSError as e:
            raise SamplingError(f"--host {host} --port {port}: cannot serve the view there ({e})") from None
        self.host = host
        self.fps = int(fps)
        self._parents = np.asarray(PARENTS)
        self._children = np.arange(1, len(PARENTS))
        self._lock = threading.Lock()
        self._frames: deque[np.ndarray] = deque()
        self.played = 0
        self.pushed = 0
        self.level = 0.0
        self._shown_level = -1.0
        self.on_source: Callable[[np.ndarray], None] | None = None
        self.drags = 0
        src = _xyz(source_world)
        scene = self.server.scene
        scene.set_up_direction("+y")
        self.server.initial_camera.position = (src[0] * 0.3 + 2.5, 2.2, src[2] * 0.3 + 4.0)
        self.server.initial_camera.look_at = (0.0, 0.9, 0.0)
        scene.add_grid("/ground", width=10.0, height=10.0, plane="xz")
        rest = np.zeros((len(PARENTS), 3), np.float32)
        rest[:, 1] = np.linspace(0.1, 1.7, len(PARENTS))
        self.joints = scene.add_point_cloud("/character/joints", points=rest, colors=self.JOINT, point_size=0.06,
                                            point_shape="circle")
        self.bones = scene.add_line_segments("/character/bones", points=self._segments(rest), colors=self.BONE,
                                             thickness=0.025)
        self.gizmo = scene.add_transform_controls("/source", scale=0.5, position=tuple(src), disable_rotations=True)
        self.sphere = scene.add_icosphere("/source/sphere", radius=0.12, color=tuple(int(c) for c in self.QUIET))
        self.gizmo.on_update(self._dragged)
        gui = self.server.gui
        gui.add_markdown("**mospa live**: drag the sphere to move the sound source")
        self.t_text = gui.add_text("time", "0.0 s", disabled=True)
        self.hop_text = gui.add_text("hop compute", "-", disabled=True)
        self.rtf_text = gui.add_text("real-time factor", "-", disabled=True)
        self.src_text = gui.add_text("source (world)", _fmt(src), disabled=True)
        self._stop = threading.Event()
        self._player = threading.Thread(target=self._play, name="mospa-live-view", daemon=True)
        self._player.start()

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"http://{host}:{self.port}"

    def attach(self, session: LiveSession) -> None:
        self.on_source = session.set_source

    # ------------------------------------------------------------------ updates
    def push(self, joints: np.ndarray) -> None:
        j = np.asarray(joints, np.float32).reshape(-1, len(self._parents), 3)
        with self._lock:
            self._frames.extend(j)
            self.pushed += len(j)

    def set_level(self, rms: float) -> None:
        self.level = float(rms)

    def set_stats(self, *, seconds: float, hop_ms: float, rtf: float, source) -> None:
        self.t_text.value = f"{seconds:.1f} s"
        self.hop_text.value = f"{hop_ms:.0f} ms"
        self.rtf_text.value = "-" if not math.isfinite(rtf) else f"{rtf:.2f}x"
        self.src_text.value = _fmt(source)

    def _segments(self, joints: np.ndarray) -> np.ndarray:
        return np.stack([joints[self._parents[self._children]], joints[self._children]], axis=1)

    def _dragged(self, event) -> None:
        pos = np.asarray(event.target.position, np.float64)
        self.drags += 1
        self.src_text.value = _fmt(pos)
        if self.on_source is not None:
            self.on_source(pos)

    def drag_source(self, xyz, timeout: float = 5.0) -> None:
        """Move the gizmo as a browser's drag does: the client's update message goes through
        viser's own handler, which fires the ``on_update`` callbacks (for tests and scripts)."""
        import asyncio

        from viser import _messages

        xyz = _xyz(xyz)
        drags = self.drags
        msg = _messages.TransformControlsUpdateMessage(name=self.gizmo.name, wxyz=tuple(map(float, self.gizmo.wxyz)),
                                                       position=tuple(map(float, xyz)))
        handler = self.server.scene._handle_transform_controls_updates
        asyncio.run_coroutine_threadsafe(handler(-1, msg), self.server.get_event_loop()).result(timeout)
        deadline = time.monotonic() + timeout
        while self.drags == drags and time.monotonic() < deadline:  # the callback runs in viser's pool
            time.sleep(0.005)
        if self.drags == drags:
            raise TimeoutError("the source gizmo's on_update callback did not run")

    def _level_style(self) -> tuple[float, tuple[int, int, int]]:
        db = 20 * math.log10(max(self.level, 1e-6))
        x = min(1.0, max(0.0, (db + 60.0) / 60.0))  # -60 dBFS .. 0 dBFS
        color = (1 - x) * self.QUIET + x * self.LOUD
        return 0.6 + 1.6 * x, tuple(int(c) for c in color)

    def _play(self) -> None:
        period = 1.0 / self.fps
        nxt = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                frame = self._frames.popleft() if self._frames else None
            try:
                if frame is not None:
                    with self.server.atomic():
                        self.joints.points = frame
                        self.bones.points = self._segments(frame)
                    self.played += 1
                if abs(self.level - self._shown_level) > 1e-4:
                    self._shown_level = self.level
                    scale, color = self._level_style()
                    self.sphere.scale = scale
                    self.sphere.color = color
            except Exception:  # the server is going away
                if self._stop.is_set():
                    break
                raise
            nxt += period
            wait = nxt - time.monotonic()
            if wait < -0.5:  # fell behind (a busy machine): no burst to catch up
                nxt = time.monotonic()
            self._stop.wait(max(0.0, wait))

    @property
    def queued(self) -> int:
        with self._lock:
            return len(self._frames)

    def drain(self, timeout: float | None = None) -> None:
        """Wait until every pushed frame has been played (at most ``timeout`` s)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.played < self.pushed and (deadline is None or time.monotonic() < deadline):
            time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self._player.join(timeout=2)
        self.server.stop()


# ---------------------------------------------------------------------- the command
def check_live_args(args) -> None:
    """Every flag of ``mospa live`` that can be judged before loading the checkpoint."""
    from mospa.generation.sample import check_device, check_positions_file, genre_index, parse_source
    from mospa.utils.io import output_problem

    if not args.ckpt:
        raise SamplingError("--ckpt is required")
    if not Path(args.ckpt).is_file():
        raise SamplingError(f"--ckpt {args.ckpt}: checkpoint file not found")
    mono = getattr(args, "mono", None)
    ears = [f for f, v in (("--stereo", args.stereo), ("--left", args.left), ("--right", args.right)) if v]
    if mono and ears:
        raise SamplingError(f"--mono gives the sound for heard mode (the ears are rendered from the generated "
                            f"head); leave out {' '.join(ears)} (or leave out --mono to feed the ears as given)")
    files = ears + (["--mono"] if mono and mono != MONO_STDIN else [])
    if args.stdin and files:
        raise SamplingError(f"give either --stdin (raw PCM) or audio files, not both ({' '.join(files)})")
    if mono == MONO_STDIN and not args.stdin:
        raise SamplingError("--mono without a file reads raw s16le MONO PCM from stdin: add --stdin, or give "
                            "--mono S.wav")
    if args.stereo and (args.left or args.right):
        raise SamplingError("give either --left L.wav --right R.wav or --stereo S.wav, not both")
    if not args.stdin:
        if mono:  # the file itself is read (and judged) by live_command, before the checkpoint loads
            if not Path(mono).is_file():
                raise SamplingError(f"--mono {mono}: audio file not found")
        elif not args.stereo and not (args.left and args.right):
            if args.left or args.right:
                raise SamplingError("--left and --right are both needed (one mono file per ear)")
            raise SamplingError("give the audio: --stereo S.wav, --left L.wav --right R.wav, or --stdin "
                                "(raw s16le stereo PCM at --rate Hz); or heard mode: --mono S.wav (--stdin --mono: "
                                "mono PCM)")
        for flag, wav in (("--stereo", args.stereo), ("--left", args.left), ("--right", args.right)):
            if wav and not Path(wav).is_file():
                raise SamplingError(f"{flag} {wav}: audio file not found")
        if args.rate is not None:
            raise SamplingError("--rate sets the sample rate of --stdin's raw PCM; an audio file carries its own")
    elif args.rate is not None and (not PCM_RATES[0] <= args.rate <= PCM_RATES[1] or args.rate != int(args.rate)):
        shown = int(args.rate) if args.rate == int(args.rate) else args.rate
        raise SamplingError(f"--rate {shown}: the PCM's sample rate must be a whole number {PCM_RATES[0]}..{PCM_RATES[1]} Hz "
                            f"(e.g. 16000, 44100, 48000; default {SAMPLE_RATE})")
    source_path = getattr(args, "source_path", None)
    if args.source_world and source_path:
        raise SamplingError("give either --source-world x,y,z or --source-path P.npy, not both")
    if not args.source_world and not source_path:
        raise SamplingError("give the source: --source-world x,y,z (metres, in the world: the output motion's "
                            "coordinates; drag it in the view to move it) or --source-path P.npy")
    if args.source_world:
        first = parse_source(args.source_world, "--source-world")
    else:
        first = check_positions_file(source_path, "--source-path")[0]
    renderer = getattr(args, "renderer", None)
    if mono:
        from mospa.generation.heard import check_heard_source, renderer_fn

        check_heard_source(first, "--source-world" if args.source_world else f"--source-path {source_path}")
        renderer_fn(renderer or "spherical")
    elif renderer is not None:
        raise SamplingError("--renderer sets how heard mode renders the ears; give --mono S.wav (or --stdin --mono)")
    genre_index(args.genre)
    if args.steps is not None and args.steps < 1:
        raise SamplingError(f"--steps must be a whole number >= 1, got {args.steps}; leave it out for the "
                            f"checkpoint's diffusion.sample_steps")
    if args.hop is not None and args.hop < 1:
        raise SamplingError(f"--hop must be a whole number of frames >= 1, got {args.hop}")
    if args.buffer is not None and not (math.isfinite(args.buffer) and args.buffer > 0):
        raise SamplingError(f"--buffer must be a number of seconds > 0, got {args.buffer}")
    if args.threads is not None and args.threads < 1:
        raise SamplingError(f"--threads must be a whole number >= 1, got {args.threads}")
    if not 0 <= args.port <= 65535:
        raise SamplingError(f"--port must be 0..65535 (0: any free port), got {args.port}")
    if args.linger is not None and not (math.isfinite(args.linger) and args.linger >= 0):
        raise SamplingError(f"--linger must be a number of seconds >= 0, got {args.linger}")
    check_device(args.device)
    if args.out:
        problem = output_problem(args.out)
        if problem:
            raise SamplingError(f"--out {args.out} {problem}")
    if not args.no_view:
        import_viser()
        check_host(args.host)


#: ``--mono`` given without a file (``--stdin --mono``: the raw PCM on stdin is mono).
MONO_STDIN = "-"

#: The sample rates ``--stdin --rate`` accepts (Hz): telephone 8 kHz to 384 kHz studio PCM.
PCM_RATES = (8000, 384000)

#: Seconds a host name may take to resolve before ``--host`` is refused.
HOST_RESOLVE_S = 1.0

_HOST_HINT = "use 127.0.0.1 (default) or 0.0.0.0"


def _resolve(host: str, timeout: float = HOST_RESOLVE_S) -> list[tuple]:
    """``getaddrinfo`` of ``host`` for a passive TCP socket; a numeric address at once, a name
    within ``timeout`` seconds (a daemon thread: a hung resolver does not hold the command)."""
    import socket

    flags = socket.AI_PASSIVE
    try:
        return socket.getaddrinfo(host, None, 0, socket.SOCK_STREAM, 0, flags | socket.AI_NUMERICHOST)
    except (socket.gaierror, UnicodeError):
        pass
    if not host or all(c.isdigit() or c in ".:" for c in host):  # a number that is no address: 999.1.1.1
        raise SamplingError(f"--host {host}: not a valid IP address; {_HOST_HINT}")
    box: dict = {}

    def run() -> None:
        try:
            box["infos"] = socket.getaddrinfo(host, None, 0, socket.SOCK_STREAM, 0, flags)
        except (OSError, UnicodeError) as e:
            box["error"] = e

    worker = threading.Thread(target=run, daemon=True, name="mospa-live-resolve")
    worker.start()
    worker.join(timeout)
    if worker.is_alive():
        raise SamplingError(f"--host {host}: the name did not resolve within {timeout:g} s; {_HOST_HINT}")
    if "error" in box or not box.get("infos"):
        raise SamplingError(f"--host {host}: not an address or a known host name; {_HOST_HINT}")
    return box["infos"]


def check_host(host: str) -> None:
    """``--host``: an address this machine can listen on, judged at once (a bind to port 0 on a
    throwaway socket, closed again; nothing is sent), so a wrong address is refused before the
    model loads rather than by the view, which would retry port after port."""
    import errno
    import socket

    if host == "":  # every interface, as 0.0.0.0
        return
    problem = None
    for family, kind, proto, _, addr in _resolve(host):
        sock = None
        try:
            sock = socket.socket(family, kind, proto)
            sock.bind((addr[0], 0) + tuple(addr[2:]))
            return
        except OSError as e:
            if e.errno == errno.EADDRNOTAVAIL:
                problem = problem or "not an address of this machine"
            else:
                problem = problem or (e.strerror or str(e))
        finally:
            if sock is not None:
                sock.close()
    raise SamplingError(f"--host {host}: cannot listen on that address ({problem or 'no address'}): {_HOST_HINT}")


#: Frames per hop of ``mospa live`` unless ``--hop`` says otherwise (0.5 s): the view lags by up
#: to one hop plus its compute, and at 15 frames the demo-size model meets the 1-s latency goal
#: on 2 cores (benchmarks/live.py); ``mospa sample``'s clips keep the checkpoint's sample.hop.
LIVE_HOP = 15


def live_hops(module, hop: int | None):
    """The checkpoint's ``sample.*`` closed loop with ``--hop`` (default :data:`LIVE_HOP`),
    checked against its window."""
    from mospa.generation.world import Hops, WorldSourceError

    base = Hops.from_cfg(module.cfg)
    hops = Hops(hop=hop if hop is not None else min(LIVE_HOP, module.seq_len), context=None,
                refresh=base.refresh)
    try:
        hops.resolved(module.seq_len)
    except WorldSourceError as e:
        raise SamplingError(str(e).replace("sample.hop", "--hop")) from None
    return hops


def live_command(args) -> int:
    from mospa.data.audio import load_ears, load_stereo
    from mospa.generation.sample import (check_positions_file, check_steps, genre_index, load_checkpoint, parse_source,
                                resample_frames)

    check_live_args(args)
    mono = getattr(args, "mono", None)
    heard = bool(mono)
    ears = None
    if heard and mono != MONO_STDIN:  # read (and refused: empty, truncated, unreadable) before the model loads
        from mospa.generation.heard import read_mono

        ears = read_mono(mono, "--mono")[None]
    if args.threads:
        torch.set_num_threads(int(args.threads))
    module = load_checkpoint(args.ckpt, device=args.device, smplx_model=getattr(args, "smplx_model", None))
    check_steps(args.steps, module)
    hops = live_hops(module, args.hop)
    if ears is None and not args.stdin:
        ears = load_stereo(args.stereo) if args.stereo else load_ears(args.left, args.right)
    elif args.stdin and (sys.stdin is None or sys.stdin.isatty()):
        kind, c = ("mono", 1) if heard else ("stereo", 2)
        raise SamplingError(f"--stdin reads raw s16le {kind} PCM from a pipe, e.g. "
                            f"arecord -f S16_LE -c {c} -r 30720 -t raw | mospa live --stdin ...")
    path = None
    if args.source_world:
        source = parse_source(args.source_world, "--source-world")
    else:  # a file's path is resampled to the clip (as mospa sample); --stdin's is per frame at 30 fps
        path = check_positions_file(args.source_path, "--source-path")
        if ears is not None:
            path = resample_frames(path, -(-ears.shape[1] // SAMPLES_PER_FRAME))
        source = path[0]
    view = None
    if not args.no_view:
        view = LiveView(source, host=args.host, port=args.port)
        print(f"mospa live: open {view.url} (drag the sphere to move the source)", flush=True)
    err = sys.stderr
    try:
        session = LiveSession(module, source, genre=genre_index(args.genre), hops=hops, steps=args.steps,
                              seed=args.seed, view=view,
                              buffer_frames=None if args.buffer is None else math.ceil(args.buffer * FPS),
                              log=lambda line: print(line, file=err, flush=True), mono=heard,
                              renderer=getattr(args, "renderer", None) or "spherical", source_path=path)
        session.warm_up()
        session.t0 = session.clock()
        if ears is not None:
            chunks = file_chunks(ears, realtime=not args.fast)
        else:
            chunks = pcm_chunks(sys.stdin.buffer, int(args.rate or SAMPLE_RATE), channels=1 if heard else 2)
        interrupted = False
        try:
            session.run(chunks, threaded=not args.fast or ears is None)
        except KeyboardInterrupt:
            interrupted = True
            print("mospa live: interrupted; keeping what was generated", file=err)
            if session.n and not session.finished:
                session.finish()
        s = session.summary()
        rendered = (f" (rendering the ears {1000 * s['render_s'] / max(1, s['hops']):.0f})"
                    if heard else "")
        print(f"mospa live: {s['frames']} frames ({s['frames'] / FPS:.1f} s) in {s['hops']} hops of {s['hop']}; "
              f"compute {1000 * s['compute_s'] / max(1, s['hops']):.0f} ms a hop{rendered} "
              f"(max {s['hop_compute_ms_max']:.0f}), "
              f"real-time factor {s['rtf']:.2f}, latency {s['latency_s_mean']:.2f} s (max {s['latency_s_max']:.2f})")
        if args.out and session.frames:
            from mospa.config import config_beside, save_config

            session.write(args.out)
            save_config(module.cfg, config_beside(args.out))
            mode = f" (heard mode, {session.renderer} ears)" if heard else ""
            print(f"wrote {args.out}: {session.frames} frames at 30 fps{mode}")
        if view is not None and not interrupted:
            view.drain(timeout=view.queued / view.fps + 5)
            linger = 30.0 if args.linger is None else float(args.linger)
            if linger > 0:
                print(f"mospa live: the audio has ended; the view stays up {linger:.0f} s (--linger; Ctrl-C to quit)",
                      flush=True)
                try:
                    time.sleep(linger)
                except KeyboardInterrupt:
                    pass
    finally:
        if view is not None:
            view.close()
    return 130 if interrupted else 0


__all__ = [
    "FPS", "HopRecord", "LiveSession", "LiveView", "SAMPLES_PER_FRAME", "SAMPLE_RATE", "check_host", "check_live_args",
    "MONO_STDIN", "default_buffer_frames", "feature_lookahead", "file_chunks", "live_command", "live_hops",
    "pcm_chunks",
]
