"""The loop of ``mospa live``: audio arrives, a hop's audio completes, its frames are generated.

:class:`LiveSession` owns everything between the samples coming in and the frames going out:
the kept audio and its arrival times, the trailing feature buffer, one step of the closed SSL
loop (:class:`mospa.generation.world.ClosedLoop`) per hop with the world source as it is when
the hop starts, heard mode's ears, the per-hop timing (:class:`HopRecord`) and the npz written
at the end. Where the samples come from is :mod:`mospa.generation.live.chunks`; where the
frames go, :mod:`mospa.generation.live.view`.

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

import queue
import threading
import time
from bisect import bisect_right
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterable

import numpy as np
import torch

from mospa.data.audio import extract_features, recipe_options
from mospa.data.motion import positions_from_vector
from mospa.data.streaming import (
    FPS, MIN_SAMPLES, SAMPLE_RATE, SAMPLES_PER_FRAME, default_buffer_frames, feature_lookahead,
)
from mospa.generation.heard import head_pose, hop_track, initial_pose, render_hop, renderer_fn
from mospa.generation.sample import write_motion_npz
from mospa.generation.world import ClosedLoop, Hops, WorldSourceError
from mospa.synth.binaural import to_local
from mospa.utils.errors import SamplingError

if TYPE_CHECKING:  # the view imports this module; the session only calls the view it is given
    from mospa.generation.live.view import LiveView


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
        t = self.clock()
        n = self.hop * SAMPLES_PER_FRAME + MIN_SAMPLES
        # quiet noise, not silence: on silence the recipe skips steps (tuning) that compile on first use
        quiet = (0.01 * np.random.default_rng(0).standard_normal((2, n))).astype(np.float32)
        if self.mono:  # the renderer's moving-source path once (its filters, the upsampler)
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
