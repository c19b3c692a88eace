"""Sources placed in the world: generation with closed-loop SSL.

The model's SSL input is the source in the listener's local frame at every frame,
``s_local(t) = R_root(t)^T (s_world(t) - p_root(t))`` (REFERENCE.md sections 1 and 11). That
track depends on the motion being generated: when the body turns toward a phone on its left,
the phone's local position swings to the front. Holding the local position fixed (``mospa sample
--source``) tells the model the source turns with the body.

Here the source is given in the world (the coordinates of the output motion, the space of
``trans``) and generation runs in **hops**. Each hop generates ``hop`` new frames in a window of
the model's length whose first frames are the last ``context`` frames already generated,
pinned by inpainting (the long-clip path's scheme). The local SSL of the pinned frames is
computed from their generated root pose; the frames to generate get the source seen from the
last generated pose (``hold``), or, with ``refresh``, from the root pose of the denoiser's
current x0 estimate, recomputed after every sampling step.

Before the first hop there is no generated pose: one preliminary pass, fed the source as seen
from the identity pose at the origin, gives the pose of frame 0, and the first hop holds that.

Defaults (``sample.hop`` / ``sample.context`` / ``sample.refresh``): a hop of 30 frames (1 s at
30 fps) and the rest of the window as context (210 frames at the 240-frame window). One second
is short next to the reactions (a turn takes 0.5-2 s) and long next to a 4-step pass (about 0.1
s at demo size on 2 cores), and a live view lags by at most one hop; the longest context keeps
the model's window full of motion it has already committed to.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from mospa.body.rotations import sixd_to_matrix
from mospa.data.motion import ROOT_POS, ROOT_ROT, ssl_to_world, world_to_local_ssl
from mospa.diffusion.samplers import Inpaint
from mospa.utils.progress import track


class WorldSourceError(ValueError):
    """A world-anchored source or hop setting that cannot be used, phrased for the user."""


def local_track(source_world: Tensor, motion: Tensor) -> Tensor:
    """(..., T, 3) world source and (..., T, 300) motion in metres -> the (..., T, 3) local track."""
    rot = sixd_to_matrix(motion[..., ROOT_ROT].to(source_world.dtype))
    return world_to_local_ssl(source_world, rot, motion[..., ROOT_POS].to(source_world.dtype))


def held_track(source_world: Tensor, rot: Tensor, pos: Tensor) -> Tensor:
    """(B, N, 3) world source seen from one pose per clip (rot (B, 3, 3), pos (B, 3))."""
    n = source_world.shape[1]
    return world_to_local_ssl(source_world, rot[:, None].expand(-1, n, -1, -1), pos[:, None].expand(-1, n, -1))


@dataclass
class Hops:
    """How a clip is generated hop by hop (``sample.hop``, ``sample.context``, ``sample.refresh``)."""

    hop: int = 30
    context: int | None = None
    refresh: bool = False

    def resolved(self, window: int) -> tuple[int, int]:
        """(hop, context) for a model window of ``window`` frames, checked."""
        hop = int(self.hop)
        if not 1 <= hop <= window:
            raise WorldSourceError(f"sample.hop={hop}: choose 1..{window} frames (the model's window)")
        context = window - hop if self.context is None else int(self.context)
        if not 0 <= context <= window - hop:
            raise WorldSourceError(
                f"sample.context={context}: with sample.hop={hop} it must be 0..{window - hop} "
                f"(context + hop <= the model's {window}-frame window)"
            )
        return hop, context

    @classmethod
    def from_cfg(cls, cfg) -> "Hops":
        s = cfg.get("sample") if hasattr(cfg, "get") else None
        if s is None:
            return cls()
        return cls(hop=int(s.hop), context=None if s.context is None else int(s.context), refresh=bool(s.refresh))


def _padded(x: Tensor, frames: int) -> Tensor:
    """(B, T, C) -> (B, frames, C), past the end the last frame repeated."""
    if x.shape[1] >= frames:
        return x[:, :frames]
    return torch.cat([x, x[:, -1:].expand(-1, frames - x.shape[1], -1)], dim=1)


class ClosedLoop:
    """The closed loop for a batch of clips, one hop at a time (``generate_world`` runs it over
    whole clips; ``mospa live`` feeds it audio as it arrives).

    ``step(audio, source_world)`` generates the next ``hop`` frames. ``audio`` (B, n, F) holds the
    features of frames 0..n-1 known so far (at least up to the end of the hop for the result to
    hear all of it; a window reaching past frame n repeats the last known frame, as the long-clip
    path pads past a clip's end), ``source_world`` (B, 3) the source now, or (B, n_s, 3) world
    positions per frame from frame 0 (the last one repeated past its end). Returns (new motion
    (B, h, 300) in metres, the local track fed for those frames (B, h, 3)); ``motion`` and
    ``fed`` hold everything so far.
    """

    def __init__(self, module, genre: Tensor, *, hops: Hops | None = None, steps: int | None = None,
                 guidance: float | None = None, sampler: str | None = None,
                 generator: torch.Generator | None = None) -> None:
        if getattr(module, "SUPPORTS_LONG", True) is False:
            raise WorldSourceError(
                f"model.name={module.cfg.model.name} generates one window in one pass; a world-anchored source "
                f"needs a model that continues by inpainting (mospa, edge, popdg)"
            )
        self.module = module
        self.dev = module.device
        self.window = module.seq_len
        self.hops = hops or Hops()
        self.hop, self.context = self.hops.resolved(self.window)
        self.genre = genre.to(self.dev)
        self.b = self.genre.shape[0]
        self.kwargs = dict(generator=generator, steps=steps, guidance=guidance, sampler=sampler)
        self.generator = generator
        self.motion = torch.zeros(self.b, 0, 300, device=self.dev)
        self.fed = torch.zeros(self.b, 0, 3, device=self.dev)
        self.pose: tuple[Tensor, Tensor] | None = None  # (rot (B, 3, 3), pos (B, 3)) of the last frame

    @property
    def done(self) -> int:
        return self.motion.shape[1]

    def _sources(self, source_world: Tensor, start: int) -> Tensor:
        sw = torch.as_tensor(source_world).to(self.dev).double()
        if sw.dim() == 2:
            sw = sw[:, None]
        if sw.dim() != 3 or sw.shape[0] != self.b or sw.shape[-1] != 3:
            raise WorldSourceError(
                f"source_world: expected ({self.b}, 3) or ({self.b}, frames, 3), got {tuple(source_world.shape)}")
        if sw.shape[1] == 1:
            return sw.expand(-1, self.window, -1)
        return _padded(sw, start + self.window)[:, start:start + self.window]

    def _pass(self, audio: Tensor, s_win: Tensor, start: int, rot: Tensor, pos: Tensor) -> tuple[Tensor, Tensor]:
        module, b, window = self.module, self.b, self.window
        k = self.done - start
        ssl = torch.empty(b, window, 3, dtype=torch.float32, device=self.dev)
        pinned = self.motion[:, start:]
        if k:
            ssl[:, :k] = local_track(s_win[:, :k], pinned.double()).float()
        ssl[:, k:] = held_track(s_win[:, k:], rot, pos).float()
        a = torch.as_tensor(audio).to(self.dev).float()
        cond = {"audio": _padded(a, start + window)[:, start:start + window] if a.shape[1] > start
                else a[:, -1:].expand(-1, window, -1), "ssl": ssl, "genre": self.genre}
        cb = None
        if k:
            known = torch.zeros(b, window, 300, device=self.dev)
            known[:, :k] = pinned
            mask = torch.zeros(1, window, 1, dtype=torch.bool, device=self.dev)
            mask[:, :k] = True
            cb = Inpaint(module.diffusion, mask, module.to_model_space(known), generator=self.generator)

        def refresh(pred_x0: Tensor, i: int) -> None:
            if i > 0:  # the last estimate is the result: nothing reads a refresh after it
                est = module.from_model_space(pred_x0)
                ssl[:, k:] = local_track(s_win[:, k:], est[:, k:].double()).float()

        out = module.generate(cond, step_callback=cb, x0_callback=refresh if self.hops.refresh else None,
                              **self.kwargs)
        return out.float(), ssl

    @torch.no_grad()
    def step(self, audio: Tensor, source_world: Tensor, frames: int | None = None) -> tuple[Tensor, Tensor]:
        if self.pose is None:
            # the pose of frame 0: one preliminary pass, seen from the identity pose at the origin
            eye = torch.eye(3, dtype=torch.float64, device=self.dev).expand(self.b, 3, 3)
            first, _ = self._pass(audio, self._sources(source_world, 0), 0, eye,
                                  torch.zeros(self.b, 3, dtype=torch.float64, device=self.dev))
            self.pose = (sixd_to_matrix(first[:, 0, ROOT_ROT].double()), first[:, 0, ROOT_POS].double())
        done = self.done
        start = max(0, done - self.context)
        seg, ssl = self._pass(audio, self._sources(source_world, start), start, *self.pose)
        k = done - start
        n = self.hop if frames is None else max(1, min(self.hop, int(frames)))
        new, new_fed = seg[:, k:k + n], ssl[:, k:k + n]
        self.motion = torch.cat([self.motion, new], dim=1)
        self.fed = torch.cat([self.fed, new_fed], dim=1)
        self.pose = (sixd_to_matrix(self.motion[:, -1, ROOT_ROT].double()), self.motion[:, -1, ROOT_POS].double())
        return new, new_fed


def generate_world(module, audio: Tensor, source_world: Tensor, genre: Tensor, frames: int | None = None, *,
                   hops: Hops | None = None, steps: int | None = None, guidance: float | None = None,
                   sampler: str | None = None, generator: torch.Generator | None = None,
                   progress: bool = False) -> tuple[Tensor, Tensor]:
    """Motion for clips whose source is placed in the world, closing the SSL loop.

    audio (B, T, F) features; source_world (B, T, 3) (or (B, 3) for a static source) in the
    output motion's coordinates; genre (B,). -> (motion (B, frames, 300) in metres, fed (B,
    frames, 3)): ``fed[:, t]`` is the local source the model was given for frame t in the hop
    that generated it (from the pose held at the hop's start, or the refreshed x0 estimate).
    """
    loop = ClosedLoop(module, genre, hops=hops, steps=steps, guidance=guidance, sampler=sampler, generator=generator)
    frames = int(audio.shape[1] if frames is None else frames)
    if torch.as_tensor(source_world).dim() == 3 and source_world.shape[1] < frames:
        source_world = _padded(torch.as_tensor(source_world), frames)
    starts = range(0, frames, loop.hop)
    if progress:
        starts = track(starts, description=f"closed-loop hops of {loop.hop} frames")
    for done in starts:
        loop.step(audio, source_world, frames=frames - done)
    return loop.motion, loop.fed


def world_sources(ssl_local: Tensor, motion: Tensor, static_tolerance: float = 0.05) -> tuple[Tensor, Tensor]:
    """The ground truth's sources placed in the world, for ``eval.ssl=world``.

    ssl_local (N, T, 3) and motion (N, T, 300) in metres -> (source_world (N, T, 3), moving (N,)
    bool): a clip whose world path strays at most ``static_tolerance`` metres from its first
    frame's position gets that position at every frame (a static source); the others keep
    their world path (a moving source)."""
    path = ssl_to_world(ssl_local.double(), motion.double())
    first = path[:, :1]
    moving = (path - first).norm(dim=-1).amax(dim=1) > float(static_tolerance)
    return torch.where(moving[:, None, None], path, first.expand_as(path)), moving


def generate_world_batched(module, test: dict, source_world: Tensor, *, hops: Hops | None = None,
                           steps: int | None = None, guidance: float | None = None, sampler: str | None = None,
                           generator: torch.Generator | None = None, batch_size: int = 16) -> Tensor:
    """(N, T, 300) closed-loop samples in metres for a stacked split (``audio``, ``genre``), in
    batches, one generator over them in order."""
    n = test["audio"].shape[0]
    outs = []
    for a in range(0, n, batch_size):
        m, _ = generate_world(module, test["audio"][a:a + batch_size], source_world[a:a + batch_size],
                              test["genre"][a:a + batch_size], hops=hops, steps=steps, guidance=guidance,
                              sampler=sampler, generator=generator)
        outs.append(m.float().cpu())
    return torch.cat(outs)
