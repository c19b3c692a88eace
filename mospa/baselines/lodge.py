"""LODGE (Li et al., CVPR 2024; REFERENCE 10) as a baseline on 8-s spatial-audio clips.

LODGE is two EDGE-like diffusions (`mospa.models.edge.EDGEDenoiser`, x0 prediction) over the
157-d EDGE representation (4 foot contacts + 3 root + 25 x 6D, min-max normalised to [-1, 1];
`mospa.baselines.representation`):

1. **Global stage: characteristic primitives.** A primitive is a window of W = 8 frames
   (`lodge.primitive_frames`). Per clip (T = 240 frames) they are, in time order,

       [first W frames | K windows centred at motion beats | last W frames]

   Motion beats (`motion_beats`) are the strict local minima of the Gaussian-smoothed
   (sigma = `lodge.beat_sigma` = 5) mean joint speed s[i] = mean_j |p_j[i+1] - p_j[i]|, beats
   closer than `lodge.beat_margin` = 12 frames to either end dropped. Inside every window the
   root x and z are made relative to the window's first frame (root y, contacts and rotations
   are kept).

   *Adaptation to 240-frame clips: a fixed number of primitive slots.* LODGE's public code does
   the same on its 1024-frame sequences: it keeps a fixed count of beat windows (evenly
   sub-sampling the beats when there are more, filling the widest gaps with midpoints when
   there are fewer; `select_beats`) and its global diffusion generates their concatenation.
   With K = `lodge.num_primitives` (4 by default: LODGE keeps 8 beat windows per 1024 frames,
   about 2 per 240; 4 gives the local stage a cue every ~1.6 s) the global target is a
   (K + 2) W = 48-frame sequence. A generated slot must also say *where* it goes, so the global
   target carries one extra channel: the window's centre frame c scaled to [-1, 1]
   (2 c / T - 1), constant over the window (the positions LODGE's local stage gets on its
   own timeline, "rescaled" here to the 240-frame clip). The global denoiser sees the clip's
   audio and SSL average-pooled to the same (K + 2) W frames (EDGEDenoiser pairs motion frame
   i with condition frame i), so slot k looks at the part of the clip it usually comes from;
   genre as usual. Training jitters beat windows by up to `lodge.beat_jitter` = 2 frames
   (LODGE's random bias). Why not a downsampled whole clip: an 8-frame primitive at 30 fps
   would be one or two frames of a coarse clip, i.e. the primitives' own motion (what the
   local stage is cued with) would be lost.

2. **Local stage.** A second EDGEDenoiser generates the whole clip; its cross-attention memory
   also holds one style token from `StyleMapping` (noise 256 -> MLP -> one MLP head per genre
   -> latent), through EDGEDenoiser's `extra_memory`. It trains as a plain EDGE denoiser (as in
   LODGE's code); the primitives enter only at sampling, as inpainting cues (`build_cues`):

   - hard cue: the first `lodge.hard_frames` = 4 frames (from the first primitive) and the last
     4 (from the last), replaced at every step and in the result (`Inpaint(t_min=-1)`);
   - soft cues: the K beat primitives at their generated positions (rounded, clamped clear of
     the hard frames, overlapping ones dropped), plus, when `lodge.mirror_cues`, a left/right
     mirrored copy (`mirror_representation`) of a neighbouring primitive centred in every gap
     between cue windows wide enough to hold one with 4 free frames either side; replaced
     while t > `lodge.soft_until` = 50 (`Inpaint(t_min=51)`), blended by `lodge.soft` (1 =
     replaced). Cues cover the contacts, root height and rotations; the root x/z of a
     primitive is relative to its window, so it is not a cue for the clip's absolute path
     (LODGE's code also leaves the root out of its soft mask).

   A transformer discriminator with the hinge loss (`DanceDiscriminator`, LODGE's optional
   adversarial term, weight 0.01 through `loss.weights.local_adv`) is behind
   `lodge.discriminator` (off by default).

Losses (terms of `configs/loss/lodge.yaml`): global_{simple, velocity, fk, foot} and
local_{simple, velocity, fk, foot} from `edge_losses` (local FK on root-relative joints);
global_simple is the MSE over all channels including the position channel. The two stages
train in order (`model.stages`), each with its own optimiser over its own networks.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mospa.body.joints import MIRROR, NUM_JOINTS
from mospa.data.motion import POS
from mospa.diffusion.gaussian import randn_like_with
from mospa.diffusion.samplers import Inpaint, sample, smooth_frames
from mospa.diffusion.schedule import clip_generators
from mospa.models.edge import EDGEDenoiser
from mospa.training.optim import build_optimizer

# sign of each 6D entry (r00 r01 r02 r10 r11 r12) under R -> M R M, M = diag(-1, 1, 1)
_SIXD_MIRROR_SIGN = (1.0, -1.0, -1.0, -1.0, 1.0, 1.0)


# ====================================================================== motion beats
def mean_joint_speed(joints: Tensor) -> Tensor:
    """(..., T, J, 3) joint positions -> (..., T - 1) mean over joints of |p[i + 1] - p[i]|."""
    return (joints[..., 1:, :, :] - joints[..., :-1, :, :]).norm(dim=-1).mean(dim=-1)


def gaussian_smooth(x: Tensor, sigma: float, truncate: float = 4.0) -> Tensor:
    """Gaussian smoothing along the last axis, as scipy.ndimage.gaussian_filter1d (mode
    "reflect": the signal continues mirrored about its edge, edge sample repeated)."""
    if sigma <= 0:
        return x.clone()
    radius = int(truncate * float(sigma) + 0.5)
    offs = torch.arange(-radius, radius + 1, dtype=torch.float64)
    kernel = torch.exp(-0.5 * (offs / float(sigma)) ** 2)
    kernel = (kernel / kernel.sum()).to(device=x.device, dtype=x.dtype if x.is_floating_point() else torch.float64)
    n = x.shape[-1]
    # indices of the half-sample-symmetric extension (period 2n), for any radius
    idx = torch.arange(-radius, n + radius, device=x.device) % (2 * n)
    idx = torch.where(idx >= n, 2 * n - 1 - idx, idx)
    ext = x[..., idx].to(kernel.dtype)                                  # (..., n + 2r)
    windows = ext.unfold(-1, 2 * radius + 1, 1)                          # (..., n, 2r + 1)
    return (windows * kernel).sum(-1)


def motion_beats(speed: Tensor, sigma: float = 5.0, margin: int = 12, length: int | None = None) -> list[int]:
    """Motion beats of one clip: strict local minima of the smoothed speed (N,) (as
    scipy.signal.argrelmin, the two end samples never count), keeping margin <= i <=
    length - margin (length: the clip's frame count, default N + 1 for a speed of N
    frame differences)."""
    if speed.dim() != 1:
        raise ValueError(f"motion_beats: expected a (N,) speed curve, got {tuple(speed.shape)}")
    length = speed.shape[0] + 1 if length is None else int(length)
    s = gaussian_smooth(speed.double(), sigma)
    if s.shape[0] < 3:
        return []
    inner = (s[1:-1] < s[:-2]) & (s[1:-1] < s[2:])
    beats = (torch.nonzero(inner).reshape(-1) + 1).tolist()
    return [int(b) for b in beats if margin <= b <= length - margin]


def select_beats(beats: Sequence[int], k: int, length: int, window: int = 8, min_gap: int = 10) -> list[int]:
    """Exactly k sorted beat frames from `beats` (LODGE's rule): with more than k, every
    (n // k)-th from the first; with fewer, repeatedly add the midpoint of the widest gap
    between consecutive anchors (window, the beats, length - window), gaps under `min_gap`
    never split (and if none is left, the widest one is)."""
    beats = sorted(int(b) for b in beats)
    if k <= 0:
        return []
    if len(beats) >= k:
        step = len(beats) // k
        return [beats[i * step] for i in range(k)]
    anchors = [window] + beats + [length - window]
    while len(anchors) - 2 < k:
        gaps = [anchors[i + 1] - anchors[i] for i in range(len(anchors) - 1)]
        ok = [i for i, g in enumerate(gaps) if g >= min_gap] or list(range(len(gaps)))
        i = max(ok, key=lambda j: gaps[j])
        anchors.insert(i + 1, (anchors[i] + anchors[i + 1]) // 2)
    return anchors[1:-1]


def beat_centres(joints: Tensor, k: int, *, sigma: float = 5.0, margin: int = 12, window: int = 8,
                 jitter: int = 0, generator: torch.Generator | None = None) -> Tensor:
    """(B, T, J, 3) joints -> (B, k) long centre frames of the beat primitives, each clamped
    so its window [c - window // 2, c + window - window // 2) fits in [window, T - window]
    after a uniform jitter in [-jitter, jitter] (training augmentation)."""
    b, n = joints.shape[:2]
    speed = mean_joint_speed(joints.detach().double().cpu())
    out = torch.zeros(b, k, dtype=torch.long)
    half = window // 2
    lo, hi = window + half, n - window - (window - half)
    for i in range(b):
        chosen = select_beats(motion_beats(speed[i], sigma, margin, n), k, n, window)
        c = torch.tensor(chosen, dtype=torch.long)
        if jitter > 0 and k > 0:
            c = c + torch.randint(-jitter, jitter + 1, (k,), generator=generator)
        out[i] = c.clamp(min(lo, hi), max(lo, hi))
    return out.to(joints.device)


# ====================================================================== primitives
def _root_xz(rep) -> list[int]:
    return [rep.root.start, rep.root.start + 2]


def primitive_starts(centres: Tensor, length: int, window: int = 8) -> Tensor:
    """(B, K) centres -> (B, K + 2) window starts: 0, c_k - window // 2, length - window."""
    b = centres.shape[0]
    first = torch.zeros(b, 1, dtype=torch.long, device=centres.device)
    last = torch.full((b, 1), length - window, dtype=torch.long, device=centres.device)
    return torch.cat([first, centres.long() - window // 2, last], dim=1)


def extract_primitives(x: Tensor, starts: Tensor, rep, window: int = 8) -> Tensor:
    """x (B, T, D) in the representation (metres, not normalised), starts (B, P) ->
    (B, P * window, D): the windows in order, root x/z relative to each window's first frame."""
    b, n, d = x.shape
    p = starts.shape[1]
    idx = starts.long()[:, :, None] + torch.arange(window, device=x.device)        # (B, P, W)
    if int(idx.min()) < 0 or int(idx.max()) >= n:
        raise ValueError(f"extract_primitives: a window leaves the clip of {n} frames")
    win = torch.gather(x, 1, idx.reshape(b, p * window, 1).expand(b, p * window, d)).reshape(b, p, window, d)
    xz = _root_xz(rep)
    rel = win.clone()
    rel[..., xz] = win[..., xz] - win[:, :, :1, xz]
    return rel.reshape(b, p * window, d)


def position_channel(starts: Tensor, length: int, window: int = 8) -> Tensor:
    """(B, P) starts -> (B, P * window, 1): each window's centre frame scaled to [-1, 1]."""
    centre = starts.double() + window // 2
    val = (2.0 * centre / length - 1.0).to(torch.float32)
    return val[:, :, None].expand(-1, -1, window).reshape(starts.shape[0], -1, 1)


def read_positions(pos: Tensor, length: int, window: int = 8) -> Tensor:
    """Inverse of `position_channel`: (B, P * window) or (B, P * window, 1) -> (B, P) centre
    frames (mean over each window, rounded)."""
    if pos.dim() == 3:
        pos = pos[..., 0]
    b = pos.shape[0]
    mean = pos.reshape(b, -1, window).mean(-1)
    return torch.round((mean.double() + 1.0) * 0.5 * length).long()


# ====================================================================== mirroring
def _contact_mirror(rep) -> list[int]:
    joints = list(rep.contact_joints)
    return [joints.index(MIRROR[j]) for j in joints]


def mirror_representation(x: Tensor, rep) -> Tensor:
    """Left/right mirror (x -> -x) of (..., D) vectors of the EDGE representation: contacts of
    mirrored joints swapped, root x negated, each joint's 6D rotation moved to its mirror
    joint and conjugated by M = diag(-1, 1, 1) (R -> M R M). Root-relative channels beyond
    rep.dim (e.g. LODGE's position channel) are kept. An involution; for a left/right
    symmetric skeleton FK(mirror(x)) = mirror_joints(FK(x))."""
    out = x.clone()
    c = rep.contacts
    out[..., c] = x[..., c][..., _contact_mirror(rep)]
    out[..., rep.root.start] = -x[..., rep.root.start]
    rot = x[..., rep.rot].unflatten(-1, (NUM_JOINTS, 6))
    sign = torch.tensor(_SIXD_MIRROR_SIGN, dtype=x.dtype, device=x.device)
    out[..., rep.rot] = (rot[..., list(MIRROR), :] * sign).flatten(-2)
    return out


# ====================================================================== cues
def cue_channel_mask(rep, dim: int | None = None) -> Tensor:
    """(D,) bool: the channels a cue pins (everything but the root x and z)."""
    m = torch.ones(rep.dim if dim is None else dim, dtype=torch.bool)
    m[_root_xz(rep)] = False
    return m


def build_cues(prims: Tensor, centres: Tensor, rep, length: int, *, window: int = 8, hard: int = 4,
               mirror: bool = True, free: int = 4) -> tuple[Tensor, Tensor, Tensor]:
    """Lay primitives on the clip's timeline.

    prims (B, (K + 2) * window, D) (normalised representation), centres (B, K) generated
    centre frames of the K beat primitives. Returns (values (B, T, D), hard_mask (B, T, D)
    bool, soft_mask (B, T, D) bool); see the module docstring for the layout.
    """
    b, _, d = prims.shape
    k = centres.shape[1]
    win = prims.reshape(b, k + 2, window, d)
    values = torch.zeros(b, length, d, dtype=prims.dtype, device=prims.device)
    hard_m = torch.zeros(b, length, d, dtype=torch.bool, device=prims.device)
    soft_m = torch.zeros_like(hard_m)
    ch = cue_channel_mask(rep, d).to(prims.device)
    half = window // 2
    mirrored = mirror_representation(win, rep) if mirror else None
    for i in range(b):
        values[i, :hard] = win[i, 0, :hard]
        values[i, length - hard:] = win[i, -1, window - hard:]
        hard_m[i, :hard] = ch
        hard_m[i, length - hard:] = ch
        placed: list[tuple[int, int]] = []          # (start, primitive slot 1..K)
        last_end = hard + free
        for j in sorted(range(k), key=lambda j: int(centres[i, j])):
            s = int(centres[i, j]) - half
            s = min(max(s, hard + free), length - hard - free - window)
            if s < last_end and placed:
                continue                            # overlaps the previous cue: dropped
            placed.append((s, j + 1))
            last_end = s + window
        for s, slot in placed:
            values[i, s:s + window] = win[i, slot]
            soft_m[i, s:s + window] = ch
        if mirrored is not None and placed:
            bounds = [(0, hard)] + [(s, s + window) for s, _ in placed] + [(length - hard, length)]
            for g in range(len(bounds) - 1):
                a, e = bounds[g][1], bounds[g + 1][0]
                if e - a < window + 2 * free:
                    continue
                slot = placed[g - 1][1] if g > 0 else placed[0][1]
                s = (a + e - window) // 2
                values[i, s:s + window] = mirrored[i, slot]
                soft_m[i, s:s + window] = ch
    return values, hard_m, soft_m


class CueCallback:
    """The local stage's step callback: the hard cue (t_min = -1) then the soft cues
    (t_min = soft_until + 1, blended by `soft`), then an optional user callback."""

    def __init__(self, diffusion, values: Tensor, hard_mask: Tensor, soft_mask: Tensor, *,
                 soft: float = 1.0, soft_until: int = 50, generator: torch.Generator | None = None,
                 then=None) -> None:
        self.hard = Inpaint(diffusion, hard_mask, values, t_min=-1, generator=generator)
        soft_mask = soft_mask & ~hard_mask
        mask = soft_mask if float(soft) == 1.0 else soft_mask.to(values.dtype) * float(soft)
        self.soft = Inpaint(diffusion, mask, values, t_min=int(soft_until) + 1, generator=generator)
        self.then = then

    def __call__(self, x: Tensor, i: int, t: Tensor) -> Tensor | None:
        changed = False
        for fn in (self.soft, self.hard, self.then):
            if fn is None:
                continue
            y = fn(x, i, t)
            if y is not None:
                x, changed = y, True
        return x if changed else None


def pool_frames(x: Tensor, frames: int) -> Tensor:
    """(B, T, C) -> (B, frames, C) by average pooling along time."""
    return F.adaptive_avg_pool1d(x.transpose(1, 2).float(), frames).transpose(1, 2).to(x.dtype)


# ====================================================================== networks
class StyleMapping(nn.Module):
    """LODGE's style mapping: noise (B, noise_dim) -> shared MLP -> the head of each sample's
    genre -> (B, 1, latent) style token."""

    def __init__(self, noise_dim: int = 256, latent_dim: int = 512, num_genres: int = 3, hidden: int | None = None) -> None:
        super().__init__()
        h = hidden or latent_dim
        self.noise_dim = int(noise_dim)
        self.shared = nn.Sequential(nn.Linear(noise_dim, h), nn.SiLU(), nn.Linear(h, h), nn.SiLU())
        self.heads = nn.ModuleList(
            nn.Sequential(nn.Linear(h, h), nn.SiLU(), nn.Linear(h, latent_dim)) for _ in range(num_genres)
        )

    def forward(self, noise: Tensor, genre: Tensor) -> Tensor:
        z = self.shared(noise)
        all_heads = torch.stack([head(z) for head in self.heads], dim=1)     # (B, G, latent)
        g = genre.long().reshape(-1, 1, 1).expand(-1, 1, all_heads.shape[-1])
        return torch.gather(all_heads, 1, g)                                 # (B, 1, latent)


class DanceDiscriminator(nn.Module):
    """Transformer discriminator (LODGE's optional adversarial term): motion (B, T, D) and
    audio (B, T, A) -> (B,) realness score (a per-genre output head picked by genre)."""

    def __init__(self, motion_dim: int, audio_dim: int, latent_dim: int = 256, num_layers: int = 2,
                 num_heads: int = 4, num_genres: int = 3, seq_len: int = 240) -> None:
        super().__init__()
        self.motion_proj = nn.Linear(motion_dim, latent_dim)
        self.audio_proj = nn.Linear(audio_dim, latent_dim)
        self.pos = nn.Parameter(torch.randn(1, seq_len, latent_dim) * 0.02)
        layer = nn.TransformerEncoderLayer(latent_dim, num_heads, 2 * latent_dim, dropout=0.0,
                                           batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, num_layers, enable_nested_tensor=False)
        self.head = nn.Linear(latent_dim, num_genres)

    def forward(self, motion: Tensor, audio: Tensor, genre: Tensor) -> Tensor:
        n = motion.shape[1]
        h = self.motion_proj(motion) + self.audio_proj(audio.to(motion.dtype)) + self.pos[:, :n]
        h = self.encoder(h).mean(dim=1)
        return torch.gather(self.head(h), 1, genre.long().reshape(-1, 1))[:, 0]


def hinge_d_loss(real: Tensor, fake: Tensor) -> Tensor:
    """Discriminator hinge loss: mean relu(1 - D(real)) + mean relu(1 + D(fake))."""
    return F.relu(1.0 - real).mean() + F.relu(1.0 + fake).mean()


def hinge_g_loss(fake: Tensor) -> Tensor:
    """Generator hinge loss: -mean D(fake)."""
    return -fake.mean()


# ====================================================================== the module
from mospa.baselines.base import BaselineModule  # noqa: E402
from mospa.baselines.edge_module import NormalizedLayoutMixin  # noqa: E402
from mospa.baselines.representation import EDGE_TERMS, MinMaxNormalizer, Representation, edge_losses  # noqa: E402

STAGE_NAMES = ("global", "local")


def _seeded_normal(batch: Mapping[str, Any], shape: tuple[int, ...], salt: str, device) -> Tensor:
    """(B, *shape) standard normals fixed per clip id and start (validation draws)."""
    gens = clip_generators(batch, len(batch["audio"]), salt)
    return torch.stack([torch.randn(shape, generator=g) for g in gens]).to(device)


class LODGEModule(NormalizedLayoutMixin, BaselineModule):
    """LODGE: the global primitive diffusion, then the local diffusion cued by its primitives
    (see the module docstring)."""

    STAGES = STAGE_NAMES
    TERMS = tuple(f"{s}_{k}" for s in STAGE_NAMES for k in EDGE_TERMS) + ("local_adv",)
    SUPPORTS_LONG = False

    # ------------------------------------------------------------ construction
    def settings(self):
        return self.cfg.model.lodge

    @property
    def window(self) -> int:
        return int(self.settings().primitive_frames)

    @property
    def num_primitives(self) -> int:
        return int(self.settings().num_primitives)

    @property
    def global_frames(self) -> int:
        return (self.num_primitives + 2) * self.window

    def build(self) -> None:
        s, m = self.settings(), self.cfg.model
        if self.seq_len < 2 * self.window + 2 * int(s.hard_frames):
            raise ValueError(f"LODGE: data.window={self.seq_len} is too short for primitives of {self.window} frames")
        self.rep = Representation("edge", float(s.contact_speed))
        self.normalizer = MinMaxNormalizer(self.rep.dim)
        self.diffusion = self.make_diffusion()
        common = dict(audio_dim=self.audio_dim, latent_dim=m.latent_dim, ff_dim=m.ff_dim,
                      num_layers=m.num_layers, num_heads=m.num_heads, dropout=m.dropout,
                      cond_layers=int(s.cond_layers), use_ssl=m.use_ssl, use_genre=m.use_genre,
                      rotary_theta=float(m.edge.rotary_theta))
        self.net["global"] = EDGEDenoiser(motion_dim=self.rep.dim + 1, seq_len=self.global_frames, **common)
        self.net["local"] = EDGEDenoiser(motion_dim=self.rep.dim, seq_len=self.seq_len, extra_memory_tokens=1, **common)
        self.net["style"] = StyleMapping(int(s.style_noise_dim), m.latent_dim, num_genres=3)
        if s.discriminator:
            self.net["disc"] = DanceDiscriminator(self.rep.dim, self.audio_dim, latent_dim=m.latent_dim,
                                                  num_layers=int(s.disc_layers), num_heads=m.num_heads,
                                                  seq_len=self.seq_len)

    def stage_parameters(self, stage: str) -> list[nn.Parameter]:
        names = ("global",) if stage == "global" else ("local", "style")
        return [p for n in names for p in self.net[n].parameters()]

    # ------------------------------------------------------------ data
    def global_target(self, motion: Tensor, jitter: int = 0) -> tuple[Tensor, Tensor]:
        """(B, T, 300) metres -> (normalised primitives + position channel (B, (K + 2) W, 158),
        window starts (B, K + 2))."""
        s = self.settings()
        joints = motion[..., POS].unflatten(-1, (NUM_JOINTS, 3))
        centres = beat_centres(joints, self.num_primitives, sigma=float(s.beat_sigma), margin=int(s.beat_margin),
                               window=self.window, jitter=jitter)
        starts = primitive_starts(centres, motion.shape[1], self.window)
        prims = extract_primitives(self.rep.encode(motion.float()), starts, self.rep, self.window)
        pos = position_channel(starts, motion.shape[1], self.window).to(prims)
        return torch.cat([self.normalizer.normalize(prims), pos], dim=-1), starts

    def global_conditions(self, cond: Mapping[str, Tensor]) -> dict[str, Tensor]:
        n = self.global_frames
        return {"audio": pool_frames(cond["audio"], n), "ssl": pool_frames(cond["ssl"], n), "genre": cond["genre"]}

    def style_token(self, genre: Tensor, noise: Tensor, train: bool) -> Tensor:
        return self.nets_for(train)["style"](noise.to(genre.device), genre)

    # ------------------------------------------------------------ training
    def stage_losses(self, stage: str, batch: Mapping[str, Any], train: bool) -> dict[str, Tensor]:
        s = self.settings()
        motion = self.raw_motion(batch)
        nets = self.nets_for(train)
        b, dev = motion.shape[0], motion.device
        terms = [k[len(stage) + 1:] for k in self.cfg.loss.terms if k.startswith(stage + "_") and k[len(stage) + 1:] in EDGE_TERMS]
        drop = self.drop_masks(b, dev) if train else None
        if stage == "global":
            x0, _ = self.global_target(motion, jitter=int(s.beat_jitter) if train else 0)
            cond = self.global_conditions(batch)
            t, noise = self.draw_t_noise(batch, tuple(x0.shape), self.diffusion.num_steps, train, device=dev)
            xt = self.diffusion.q_sample(x0, t, noise)
            pred = nets["global"](xt, t, cond["audio"], cond["ssl"], cond["genre"], drop=drop).float()
            d = self.rep.dim
            losses = edge_losses(pred[..., :d], x0[..., :d].float(), self.rep, self.normalizer, self.skeleton,
                                 names=[k for k in terms if k != "simple"],
                                 contact_threshold=float(s.contact_threshold))
            if "simple" in terms:
                losses["simple"] = (pred - x0.float()).square().mean()
            return {f"global_{k}": v for k, v in losses.items()}
        if stage != "local":
            raise ValueError(f"LODGE has no stage {stage!r}")
        x0 = self.to_model_space(motion)
        t, noise = self.draw_t_noise(batch, tuple(x0.shape), self.diffusion.num_steps, train, device=dev)
        sn = (torch.randn(b, int(s.style_noise_dim), device=dev) if train
              else _seeded_normal(batch, (int(s.style_noise_dim),), "style", dev))
        style = nets["style"](sn, batch["genre"])
        xt = self.diffusion.q_sample(x0, t, noise)
        pred = nets["local"](xt, t, batch["audio"], batch["ssl"], batch["genre"], drop=drop, extra_memory=style).float()
        losses = edge_losses(pred, x0.float(), self.rep, self.normalizer, self.skeleton, names=terms,
                             contact_threshold=float(s.contact_threshold), fk_root_relative=True)
        out = {f"local_{k}": v for k, v in losses.items()}
        if s.discriminator and "disc" in self.net:
            out["local_adv"] = hinge_g_loss(nets["disc"](pred, batch["audio"], batch["genre"]))
            self._disc_inputs = (pred.detach(), x0.detach().float(), batch["audio"], batch["genre"])
        return out

    # ------------------------------------------------------------ optional discriminator
    def configure_optimizers(self):
        opts, scheds = super().configure_optimizers()
        if "disc" in self.net:
            lr = self._stage_lrs[-1] if self._stage_lrs[-1] is not None else float(self.cfg.optim.lr)
            d_opt = build_optimizer(list(self.net["disc"].parameters()), self.cfg.optim, lr=lr)
            opts.append(d_opt)
            scheds.append(torch.optim.lr_scheduler.LambdaLR(d_opt, _Constant()))
        return opts, scheds

    def training_step(self, batch, batch_idx):
        total = super().training_step(batch, batch_idx)
        inputs = getattr(self, "_disc_inputs", None)
        if inputs is not None and self.current_stage() == "local":
            self._disc_inputs = None
            fake, real, audio, genre = inputs
            disc = self.net["disc"]
            opt = self.optimizers()[-1]
            loss = hinge_d_loss(disc(real, audio, genre), disc(fake, audio, genre))
            opt.zero_grad(set_to_none=True)
            self.manual_backward(loss)
            opt.step()
            self.log("train/disc", loss, on_step=False, on_epoch=True, batch_size=real.shape[0])
        return total

    # ------------------------------------------------------------ sampling
    @torch.no_grad()
    def generate_primitives(self, cond_batch, generator=None, steps=None, guidance=None, sampler=None):
        """The global stage: (normalised primitives (B, (K + 2) W, 157), centre frames of the K
        beat primitives on the clip's timeline (B, K))."""
        audio = cond_batch["audio"]
        cond = self.global_conditions(cond_batch)
        g = sample(self.diffusion, self.cond_model_fn(self.sampling_nets()["global"]),
                   (audio.shape[0], self.global_frames, self.rep.dim + 1), cond=cond,
                   generator=generator, device=audio.device, **self.sample_kwargs(steps, guidance, sampler))
        centres = read_positions(g[..., self.rep.dim], audio.shape[1], self.window)[:, 1:-1]
        return g[..., :self.rep.dim], centres

    @torch.no_grad()
    def generate(self, cond_batch, generator=None, steps=None, guidance=None, sampler=None,
                 step_callback=None, noise=None) -> Tensor:
        s = self.settings()
        audio = cond_batch["audio"]
        b, n = audio.shape[:2]
        prims, centres = self.generate_primitives(cond_batch, generator, steps, guidance, sampler)
        values, hard, soft = build_cues(prims, centres, self.rep, n, window=self.window, hard=int(s.hard_frames),
                                        mirror=bool(s.mirror_cues))
        cb = CueCallback(self.diffusion, values, hard, soft, soft=float(s.soft), soft_until=int(s.soft_until),
                         generator=generator, then=step_callback)
        sn = randn_like_with((b, int(s.style_noise_dim)), generator, audio.device, torch.float32)
        style = self.sampling_nets()["style"](sn, cond_batch["genre"])
        fn = self.cond_model_fn(self.sampling_nets()["local"], extra_memory=style)
        x = sample(self.diffusion, fn, (b, n, self.rep.dim), cond=self.cond_of(cond_batch), generator=generator,
                   noise=noise, step_callback=cb, device=audio.device, **self.sample_kwargs(steps, guidance, sampler))
        return smooth_frames(self.from_model_space(x), self.cfg.diffusion.get("smooth_frames"))


class _Constant:
    """Picklable constant lr lambda."""

    def __call__(self, step: int) -> float:
        return 1.0
