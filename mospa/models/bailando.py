"""Bailando (Siyao et al., CVPR 2022) networks, adapted to spatial audio (REFERENCE 10).

Everything here is a plain ``nn.Module`` or a pure torch function; the Lightning module that
trains them in three stages is :mod:`mospa.baselines.bailando_module`.

Motion representation (Bailando's): per frame, root-relative 3D joint positions of the 25
joints, with the root (pelvis) channel holding the root velocity instead (forward
difference, metres per 30-fps frame, last frame zero). The body is cut into two halves,
each with its own VQ-VAE:

- upper: spine1-3, neck, collars, head, shoulders, elbows, wrists, jaw, eyes (16 joints, 48 ch)
- lower: pelvis (= root velocity), hips, knees, ankles, feet (9 joints, 27 ch)

``positions_to_halves`` / ``halves_to_positions`` convert exactly (the root is integrated
from a given first-frame root position).

VQ-VAE per half (Jukebox/Bailando encoder): 3 x [Conv1d k4 s2 + ResNet1D(width, depth 3,
dilations 1, 3, 9)] -> Conv1d k3 to ``code_dim``; the decoder mirrors it (Conv k3, then
3 x [ResNet1D (dilations 9, 3, 1) + nearest upsample x2 + Conv k3], Conv k3 out), so time is
downsampled x8 (240 frames -> 30 tokens). Codebook ``codes x code_dim`` in registered
buffers, updated by EMA (decay 0.99), not by gradients; codes whose EMA count falls below 1
are re-sampled from the current encoder outputs (Jukebox's rule); the straight-through
estimator passes gradients to the encoder; commitment = mean squared distance between the
encoder output and its (detached) code. Bailando's second VQ stage (a root-velocity decoder
on the lower half) is ``BailandoVQVAE.root_head``: a small decoder of the lower half's
quantised latent trained in the same stage with its own term; its output is the root
velocity used at decode.

GPT (Bailando's cross-conditional GPT): three streams of N steps, [music; upper token;
lower token], each step's music = Linear(LayerNorm(audio pooled over the token's 8 frames)
concat unit-SSL direction pooled over them) + genre embedding (mospa's adaptation: Bailando
has music only), plus a learned position per (stream, step). The mask lets a slot of any
stream at step i see all three streams at steps <= i (``block_causal_mask``). ``base_layers``
shared blocks, then ``head_layers`` blocks, then one linear head per half on that half's
stream. Bailando seeds generation with the ground-truth first token; here step 0 of the token
streams is a learned BOS token, so step i holds tokens i-1 with music i and predicts tokens i
(Bailando's "tokens[:-1] with music[1:] predict tokens[1:]", plus a first step predicting
token 0 from BOS and music 0), and generation needs only the conditions. Sampling is greedy
(argmax), as Bailando's.

Actor-critic reward per token (no music-beat ground truth in spatial audio, so defined on
the spatial features), see ``beat_reward`` and ``facing_reward``.
"""

from __future__ import annotations

import math
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mospa.body.joints import JOINT_NAMES, NUM_JOINTS
from mospa.body.rotations import matrix_to_6d, sixd_to_matrix, skew
from mospa.body.skeleton import Skeleton
from mospa.body import source_frame
from mospa.data.motion import facing_direction, joint_velocities

# ---------------------------------------------------------------------- body halves
_IDX = {name: i for i, name in enumerate(JOINT_NAMES)}
UPPER_JOINTS: tuple[int, ...] = tuple(_IDX[n] for n in (
    "spine1", "spine2", "spine3", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "jaw", "left_eye", "right_eye",
))
LOWER_JOINTS: tuple[int, ...] = tuple(_IDX[n] for n in (
    "pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_foot", "right_foot",
))
UPPER_DIM = 3 * len(UPPER_JOINTS)  # 48
LOWER_DIM = 3 * len(LOWER_JOINTS)  # 27
DOWNSAMPLE = 8
assert sorted(UPPER_JOINTS + LOWER_JOINTS) == list(range(NUM_JOINTS))
assert LOWER_JOINTS[0] == 0  # the root-velocity channel is lower[..., 0:3]


def root_velocity(root: Tensor) -> Tensor:
    """(..., T, 3) root positions -> forward difference (..., T, 3), last frame zero."""
    vel = root[..., 1:, :] - root[..., :-1, :]
    return torch.cat((vel, torch.zeros_like(root[..., :1, :])), dim=-2)


def integrate_root(vel: Tensor, root0: Tensor) -> Tensor:
    """Inverse of ``root_velocity``: root[0] = root0, root[t] = root0 + sum_{s<t} vel[s]."""
    steps = torch.cumsum(vel[..., :-1, :], dim=-2)
    return torch.cat((root0.unsqueeze(-2), root0.unsqueeze(-2) + steps), dim=-2)


def positions_to_halves(joints: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """World joints (..., T, 25, 3) -> (upper (..., T, 48), lower (..., T, 27), root0 (..., 3)).

    Joints are made root-relative; the root channel (lower[..., :3]) holds the root velocity.
    """
    if joints.dim() < 3 or tuple(joints.shape[-2:]) != (NUM_JOINTS, 3):
        raise ValueError(f"joints: expected (..., T, {NUM_JOINTS}, 3), got {tuple(joints.shape)}")
    root = joints[..., 0, :]
    rel = joints - root.unsqueeze(-2)
    rel = torch.cat((root_velocity(root).unsqueeze(-2), rel[..., 1:, :]), dim=-2)
    upper = rel[..., list(UPPER_JOINTS), :].flatten(-2)
    lower = rel[..., list(LOWER_JOINTS), :].flatten(-2)
    return upper, lower, root[..., 0, :]


def halves_to_positions(upper: Tensor, lower: Tensor, root0: Tensor,
                        root_vel: Tensor | None = None) -> Tensor:
    """Inverse of ``positions_to_halves``: -> world joints (..., T, 25, 3).

    ``root_vel`` (..., T, 3) replaces the lower half's root channel when given (the VQ-VAE's
    root head); ``root0`` (..., 3) is the first frame's root position.
    """
    lead = upper.shape[:-1]
    up = upper.reshape(*lead, len(UPPER_JOINTS), 3)
    low = lower.reshape(*lead, len(LOWER_JOINTS), 3)
    vel = low[..., 0, :] if root_vel is None else root_vel
    root = integrate_root(vel, root0.to(vel.dtype))
    rel = upper.new_zeros(*lead, NUM_JOINTS, 3)
    rel[..., list(UPPER_JOINTS), :] = up
    rel[..., list(LOWER_JOINTS[1:]), :] = low[..., 1:, :]
    return rel + root.unsqueeze(-2)


# ---------------------------------------------------------------------- positions -> 300-d
def _min_rotation(u: Tensor, v: Tensor) -> Tensor:
    """Smallest rotation taking direction u to direction v: (..., 3), (..., 3) -> (..., 3, 3)."""
    u = u / u.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    v = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    c = (u * v).sum(-1)
    axis = torch.linalg.cross(u, v, dim=-1)
    # Antiparallel: turn by pi about any axis perpendicular to u.
    alt = torch.linalg.cross(u, u.new_tensor((1.0, 0.0, 0.0)).expand_as(u), dim=-1)
    alt2 = torch.linalg.cross(u, u.new_tensor((0.0, 1.0, 0.0)).expand_as(u), dim=-1)
    alt = torch.where(alt.norm(dim=-1, keepdim=True) > 1e-3, alt, alt2)
    alt = alt / alt.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    k = skew(axis)
    eye = torch.eye(3, dtype=u.dtype, device=u.device).expand(*u.shape[:-1], 3, 3)
    r = eye + k + (k @ k) / (1.0 + c).clamp_min(1e-9)[..., None, None]
    flip = 2.0 * alt.unsqueeze(-1) * alt.unsqueeze(-2) - eye  # rotation by pi about alt
    return torch.where((c < -1.0 + 1e-6)[..., None, None], flip, r)


def _kabsch(src: Tensor, dst: Tensor, w: Tensor) -> Tensor:
    """Rotation R minimising sum_k w_k |R src_k - dst_k|^2: (..., K, 3) x2, (K,) -> (..., 3, 3)."""
    h = torch.einsum("k,...ki,...kj->...ij", w, dst, src)  # sum w dst src^T
    u, _, vh = torch.linalg.svd(h)
    d = torch.det(u @ vh)
    diag = torch.ones(*d.shape, 3, dtype=h.dtype, device=h.device)
    diag[..., 2] = torch.sign(d) + (d == 0).to(h.dtype)
    return u @ torch.diag_embed(diag) @ vh


def positions_to_rotations(joints: Tensor, skeleton: Skeleton, prior: float = 0.05,
                           descendant_weight: float = 0.3, iters: int = 0,
                           lr: float = 0.01) -> Tensor:
    """Analytic IK: world joints (..., 25, 3) -> local rotation matrices (..., 25, 3, 3).

    In topological order, each joint's global rotation G_j is a Kabsch fit of rest offsets to
    observed ones. A joint with several children (pelvis, spine3, head) fits its children
    (rigid in its frame). A joint with one child fits all its descendants (children weight 1,
    deeper ones ``descendant_weight``) plus virtual correspondences G_parent e_i of weight
    ``prior`` (so an undetermined twist stays near the parent's frame), then is turned by the
    smallest rotation that points its bone exactly at the observed child, so
    on bone lengths of ``skeleton`` the FK positions equal the input (up to round-off); the
    positions decide the rotations only up to the twist about single-child bones. Leaves get
    the identity. ``iters`` > 0 refines the 6D rotations by Adam on the FK position error
    (for positions whose bone lengths differ from the skeleton's).
    """
    dtype = joints.dtype
    x = joints.detach().double()
    rest = skeleton.rest_like(x)
    parents = skeleton.parents
    children: list[list[int]] = [[] for _ in range(NUM_JOINTS)]
    for j in range(1, NUM_JOINTS):
        children[parents[j]].append(j)
    desc: list[list[tuple[int, float]]] = []
    for j in range(NUM_JOINTS):
        out: list[tuple[int, float]] = []
        stack = [(c, 1) for c in children[j]]
        while stack:
            c, depth = stack.pop()
            out.append((c, 1.0 if depth == 1 else descendant_weight))
            stack.extend((g, depth + 1) for g in children[c])
        desc.append(out)
    lead = x.shape[:-2]
    eye = torch.eye(3, dtype=x.dtype, device=x.device).expand(*lead, 3, 3)
    glob: list[Tensor] = [eye] * NUM_JOINTS
    local: list[Tensor] = [eye] * NUM_JOINTS
    for j in range(NUM_JOINTS):
        gp = eye if j == 0 else glob[parents[j]]
        if not desc[j]:
            glob[j] = gp
            continue
        # Several children: they are rigid in j's frame, fit them alone (exact). One child:
        # its bone is fixed below; descendants and the prior choose the twist.
        several = len(children[j]) > 1
        pairs = [(k, 1.0) for k in children[j]] if several else desc[j]
        idx = [k for k, _ in pairs]
        src = (rest[idx] - rest[j]).expand(*lead, len(idx), 3)
        dst = x[..., idx, :] - x[..., j:j + 1, :]
        w = x.new_tensor([wk for _, wk in pairs] + [1e-6 if several else prior] * 3)
        src = torch.cat((src, eye), dim=-2)  # rows e_i
        dst = torch.cat((dst, gp.transpose(-1, -2)), dim=-2)  # rows G_parent e_i
        g = _kabsch(src, dst, w)
        if len(children[j]) == 1:
            c = children[j][0]
            bone = (g @ (rest[c] - rest[j]).unsqueeze(-1)).squeeze(-1)
            g = _min_rotation(bone, x[..., c, :] - x[..., j, :]) @ g
        glob[j] = g
        local[j] = gp.transpose(-1, -2) @ g
    rot = torch.stack(local, dim=-3)
    if iters > 0:
        rot = _refine(rot, x, skeleton, iters, lr)
    return rot.to(dtype)


def _refine(rot: Tensor, joints: Tensor, skeleton: Skeleton, iters: int, lr: float) -> Tensor:
    trans = joints[..., 0, :] - skeleton.rest_like(joints)[0]
    r6 = matrix_to_6d(rot).clone().requires_grad_(True)
    opt = torch.optim.Adam([r6], lr=lr)
    with torch.enable_grad():
        for _ in range(iters):
            opt.zero_grad()
            err = (skeleton.fk_6d(r6, trans) - joints).square().sum(-1).mean()
            err.backward()
            opt.step()
    return sixd_to_matrix(r6.detach())


def positions_to_vector(joints: Tensor, skeleton: Skeleton, **ik) -> Tensor:
    """World joints (..., T, 25, 3) -> mospa 300-d vectors (..., T, 300).

    Positions [0:75] are the input joints and velocities [225:300] their forward difference
    (exactly); rotations [75:225] come from ``positions_to_rotations`` (their FK is the input
    where bone lengths agree with ``skeleton``).
    """
    lead = joints.shape[:-2]
    rot = positions_to_rotations(joints, skeleton, **ik)
    return torch.cat((
        joints.reshape(*lead, NUM_JOINTS * 3),
        matrix_to_6d(rot).reshape(*lead, NUM_JOINTS * 6),
        joint_velocities(joints).reshape(*lead, NUM_JOINTS * 3),
    ), dim=-1)


# ---------------------------------------------------------------------- VQ-VAE
class ResConv1DBlock(nn.Module):
    def __init__(self, width: int, dilation: int):
        super().__init__()
        self.conv1 = nn.Conv1d(width, width, 3, padding=dilation, dilation=dilation)
        self.conv2 = nn.Conv1d(width, width, 1)

    def forward(self, x: Tensor) -> Tensor:
        return x + self.conv2(F.relu(self.conv1(F.relu(x))))


class Resnet1D(nn.Module):
    """``depth`` residual blocks with dilations growth**0, growth**1, ... (1, 3, 9)."""

    def __init__(self, width: int, depth: int = 3, growth: int = 3, reverse: bool = False):
        super().__init__()
        dil = [growth ** i for i in range(depth)]
        if reverse:
            dil = dil[::-1]
        self.blocks = nn.Sequential(*[ResConv1DBlock(width, d) for d in dil])

    def forward(self, x: Tensor) -> Tensor:
        return self.blocks(x)


def _levels(downsample: int) -> int:
    n = int(round(math.log2(downsample)))
    if downsample < 1 or 2 ** n != downsample:
        raise ValueError(f"bailando downsample must be a power of two, got {downsample}")
    return n


class Encoder(nn.Module):
    def __init__(self, in_ch: int, width: int, code_dim: int, downsample: int = DOWNSAMPLE,
                 depth: int = 3, growth: int = 3):
        super().__init__()
        layers: list[nn.Module] = []
        ch = in_ch
        for _ in range(_levels(downsample)):
            layers += [nn.Conv1d(ch, width, 4, stride=2, padding=1), Resnet1D(width, depth, growth)]
            ch = width
        layers.append(nn.Conv1d(ch, code_dim, 3, padding=1))
        self.net = nn.Sequential(*layers)

    def forward(self, x: Tensor) -> Tensor:  # (B, C, T) -> (B, D, T / ds)
        return self.net(x)


class Decoder(nn.Module):
    def __init__(self, code_dim: int, width: int, out_ch: int, downsample: int = DOWNSAMPLE,
                 depth: int = 3, growth: int = 3):
        super().__init__()
        layers: list[nn.Module] = [nn.Conv1d(code_dim, width, 3, padding=1)]
        for _ in range(_levels(downsample)):
            layers += [Resnet1D(width, depth, growth, reverse=True),
                       nn.Upsample(scale_factor=2, mode="nearest"),
                       nn.Conv1d(width, width, 3, padding=1)]
        layers.append(nn.Conv1d(width, out_ch, 3, padding=1))
        self.net = nn.Sequential(*layers)

    def forward(self, z: Tensor) -> Tensor:  # (B, D, N) -> (B, C, N * ds)
        return self.net(z)


def _distributed() -> bool:
    return torch.distributed.is_available() and torch.distributed.is_initialized()


class EMACodebook(nn.Module):
    """Codebook (codes, dim) updated by EMA; all state in buffers (exact resume)."""

    def __init__(self, codes: int, dim: int, decay: float = 0.99, threshold: float = 1.0):
        super().__init__()
        self.codes, self.dim = int(codes), int(dim)
        self.decay, self.threshold = float(decay), float(threshold)
        self.register_buffer("embed", torch.zeros(codes, dim))
        self.register_buffer("ema_sum", torch.zeros(codes, dim))
        self.register_buffer("ema_count", torch.zeros(codes))
        self.register_buffer("ready", torch.zeros((), dtype=torch.bool))

    def nearest(self, x: Tensor) -> Tensor:
        """(M, dim) -> (M,) index of the nearest code (squared Euclidean)."""
        e = self.embed.to(x.dtype)
        d = x.square().sum(-1, keepdim=True) - 2.0 * x @ e.t() + e.square().sum(-1)[None]
        return d.argmin(-1)

    def lookup(self, idx: Tensor) -> Tensor:
        return F.embedding(idx, self.embed)

    def _random_rows(self, x: Tensor, n: int) -> Tensor:
        """n rows drawn from x (tiled with small noise when x has fewer rows, as Jukebox)."""
        if x.shape[0] < n:
            reps = (n + x.shape[0] - 1) // x.shape[0]
            std = 0.01 / math.sqrt(x.shape[1])
            x = x.repeat(reps, 1)
            x = x + torch.randn_like(x) * std
        return x[torch.randperm(x.shape[0], device=x.device)[:n]]

    @torch.no_grad()
    def update(self, x: Tensor, idx: Tensor) -> int:
        """EMA step on encoder outputs x (M, dim) assigned to idx (M,); returns #codes reset."""
        x = x.detach().float()
        if not bool(self.ready):
            init = self._random_rows(x, self.codes)
            if _distributed():
                torch.distributed.broadcast(init, 0)
            self.embed.copy_(init)
            self.ema_sum.copy_(init)
            self.ema_count.fill_(1.0)
            self.ready.fill_(True)
            return 0
        onehot = F.one_hot(idx, self.codes).to(x.dtype)  # (M, K)
        sums, counts = onehot.t() @ x, onehot.sum(0)
        rand = self._random_rows(x, self.codes)
        if _distributed():
            # Every process adds the same statistics and takes rank 0's replacement codes.
            torch.distributed.all_reduce(sums)
            torch.distributed.all_reduce(counts)
            torch.distributed.broadcast(rand, 0)
        self.ema_sum.mul_(self.decay).add_(sums, alpha=1.0 - self.decay)
        self.ema_count.mul_(self.decay).add_(counts, alpha=1.0 - self.decay)
        used = self.ema_count >= self.threshold
        mean = self.ema_sum / self.ema_count.clamp_min(1e-12)[:, None]
        self.embed.copy_(torch.where(used[:, None], mean, rand))
        return int((~used).sum())

    def forward(self, z: Tensor, update: bool = False) -> tuple[Tensor, Tensor, Tensor]:
        """z (B, dim, N) -> (straight-through codes (B, dim, N), idx (B, N), commitment)."""
        b, d, n = z.shape
        flat = z.permute(0, 2, 1).reshape(-1, d)
        if update and not bool(self.ready):
            self.update(flat, torch.zeros(flat.shape[0], dtype=torch.long, device=z.device))
        idx = self.nearest(flat.detach())
        if update:
            self.update(flat, idx)
        q = self.lookup(idx).to(z.dtype)
        commit = (flat - q.detach()).square().mean()
        q_st = flat + (q - flat).detach()
        return q_st.reshape(b, n, d).permute(0, 2, 1), idx.reshape(b, n), commit


class HalfVQVAE(nn.Module):
    """Encoder -> EMA codebook -> decoder of one body half; works on (B, T, C)."""

    def __init__(self, channels: int, width: int, codes: int, code_dim: int,
                 downsample: int = DOWNSAMPLE, depth: int = 3, growth: int = 3,
                 decay: float = 0.99, threshold: float = 1.0):
        super().__init__()
        self.channels = channels
        self.encoder = Encoder(channels, width, code_dim, downsample, depth, growth)
        self.codebook = EMACodebook(codes, code_dim, decay, threshold)
        self.decoder = Decoder(code_dim, width, channels, downsample, depth, growth)

    def encode(self, x: Tensor) -> Tensor:
        """(B, T, C) -> token indices (B, T / ds)."""
        z = self.encoder(x.transpose(1, 2))
        b, d, n = z.shape
        return self.codebook.nearest(z.permute(0, 2, 1).reshape(-1, d)).reshape(b, n)

    def latent(self, idx: Tensor) -> Tensor:
        """(B, N) -> (B, dim, N) code vectors."""
        return self.codebook.lookup(idx).permute(0, 2, 1)

    def decode(self, idx: Tensor) -> Tensor:
        """(B, N) -> (B, N * ds, C)."""
        return self.decoder(self.latent(idx)).transpose(1, 2)

    def forward(self, x: Tensor, update: bool = False) -> dict[str, Tensor]:
        q, idx, commit = self.codebook(self.encoder(x.transpose(1, 2)), update=update)
        return {"rec": self.decoder(q).transpose(1, 2), "idx": idx, "commit": commit, "q": q}


class BailandoVQVAE(nn.Module):
    """Two half VQ-VAEs plus the lower half's root-velocity head, on normalised halves.

    ``upper_mean/std`` and ``lower_mean/std`` (buffers, identity until ``set_stats``)
    standardise the half representations before the encoders; decoders output standardised
    values, ``forward`` returns them in metres.
    """

    def __init__(self, width: int = 512, codes: int = 512, code_dim: int = 512,
                 downsample: int = DOWNSAMPLE, depth: int = 3, growth: int = 3,
                 decay: float = 0.99, root_width: int = 128, threshold: float = 1.0):
        super().__init__()
        self.downsample = downsample
        args = (codes, code_dim, downsample, depth, growth, decay, threshold)
        self.upper = HalfVQVAE(UPPER_DIM, width, *args)
        self.lower = HalfVQVAE(LOWER_DIM, width, *args)
        self.root_head = Decoder(code_dim, root_width, 3, downsample, depth=1, growth=growth)
        for name, dim in (("upper", UPPER_DIM), ("lower", LOWER_DIM)):
            self.register_buffer(f"{name}_mean", torch.zeros(dim))
            self.register_buffer(f"{name}_std", torch.ones(dim))

    @torch.no_grad()
    def set_stats(self, upper: Tensor, lower: Tensor, floor: float = 1e-3) -> None:
        """Fit the normalisers on (..., C) half representations (all frames)."""
        for name, x in (("upper", upper), ("lower", lower)):
            flat = x.reshape(-1, x.shape[-1]).double()
            getattr(self, f"{name}_mean").copy_(flat.mean(0))
            getattr(self, f"{name}_std").copy_(flat.std(0, unbiased=False).clamp_min(floor))

    def _norm(self, name: str, x: Tensor) -> Tensor:
        return (x - getattr(self, f"{name}_mean")) / getattr(self, f"{name}_std")

    def _denorm(self, name: str, x: Tensor) -> Tensor:
        return x * getattr(self, f"{name}_std") + getattr(self, f"{name}_mean")

    def _root(self, q_lower: Tensor) -> Tensor:
        # Root velocity in standardised units of the lower half's root channel.
        return self.root_head(q_lower).transpose(1, 2) * self.lower_std[:3] + self.lower_mean[:3]

    def forward(self, upper: Tensor, lower: Tensor, update: bool = False) -> dict[str, Tensor]:
        """Halves in metres (B, T, C) -> reconstructions in metres, tokens, commitment."""
        up = self.upper(self._norm("upper", upper), update=update)
        low = self.lower(self._norm("lower", lower), update=update)
        return {
            "upper": self._denorm("upper", up["rec"]), "lower": self._denorm("lower", low["rec"]),
            "root_vel": self._root(low["q"]),
            "idx_upper": up["idx"], "idx_lower": low["idx"],
            "commit": 0.5 * (up["commit"] + low["commit"]),
        }

    def encode(self, upper: Tensor, lower: Tensor) -> tuple[Tensor, Tensor]:
        return self.upper.encode(self._norm("upper", upper)), self.lower.encode(self._norm("lower", lower))

    def decode(self, idx_upper: Tensor, idx_lower: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Tokens (B, N) x2 -> (upper, lower, root velocity) in metres, (B, N * ds, C)."""
        up = self._denorm("upper", self.upper.decode(idx_upper))
        low = self._denorm("lower", self.lower.decode(idx_lower))
        return up, low, self._root(self.lower.latent(idx_lower))


def vq_reconstruction_terms(pred: Tensor, target: Tensor) -> dict[str, Tensor]:
    """Bailando's VQ-VAE loss terms on (B, T, C): L1 of values, velocities, accelerations."""
    dp, dt = pred[:, 1:] - pred[:, :-1], target[:, 1:] - target[:, :-1]
    return {
        "rec": F.l1_loss(pred, target),
        "vel": F.l1_loss(dp, dt),
        "acc": F.l1_loss(dp[:, 1:] - dp[:, :-1], dt[:, 1:] - dt[:, :-1]),
    }


# ---------------------------------------------------------------------- GPT
def block_causal_mask(steps: int, streams: int = 3, device=None) -> Tensor:
    """Boolean (S*N, S*N) mask, True = may NOT attend; slot s*N + i sees every s' at <= i."""
    step = torch.arange(streams * steps, device=device) % steps
    return step[None, :] > step[:, None]


def pool_tokens(x: Tensor, size: int = DOWNSAMPLE) -> Tensor:
    """(B, T, C) -> (B, T / size, C) means over each token's frames."""
    b, t, c = x.shape
    if t % size:
        raise ValueError(f"frames ({t}) must be a multiple of the token size ({size})")
    return x.reshape(b, t // size, size, c).mean(2)


class Block(nn.Module):
    """Pre-norm GPT block: masked self-attention and a 4x GELU MLP, dropout on both."""

    def __init__(self, width: int, heads: int, dropout: float):
        super().__init__()
        self.ln1 = nn.LayerNorm(width)
        self.attn = nn.MultiheadAttention(width, heads, dropout=dropout, batch_first=True)
        self.drop = nn.Dropout(dropout)
        self.ln2 = nn.LayerNorm(width)
        self.mlp = nn.Sequential(nn.Linear(width, 4 * width), nn.GELU(), nn.Linear(4 * width, width),
                                 nn.Dropout(dropout))

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        h = self.ln1(x)
        x = x + self.drop(self.attn(h, h, h, attn_mask=mask, need_weights=False)[0])
        return x + self.mlp(self.ln2(x))


class BailandoGPT(nn.Module):
    """Cross-conditional GPT over [music; upper; lower] streams, plus the critic head."""

    def __init__(self, audio_dim: int, codes: int = 512, width: int = 768, heads: int = 12,
                 base_layers: int = 6, head_layers: int = 6, context: int = 30,
                 dropout: float = 0.1, num_genres: int = 3, use_ssl: bool = True,
                 use_genre: bool = True):
        super().__init__()
        self.codes, self.context = int(codes), int(context)
        self.use_ssl, self.use_genre = bool(use_ssl), bool(use_genre)
        self.bos = self.codes  # index of the learned start token in both embeddings
        self.audio_norm = nn.LayerNorm(audio_dim)
        self.music = nn.Linear(audio_dim + 3, width)
        self.genre = nn.Embedding(num_genres, width)
        self.tok_upper = nn.Embedding(codes + 1, width)
        self.tok_lower = nn.Embedding(codes + 1, width)
        self.pos = nn.Parameter(torch.zeros(3, context, width))
        nn.init.normal_(self.pos, std=0.02)
        self.drop = nn.Dropout(dropout)
        self.base = nn.ModuleList(Block(width, heads, dropout) for _ in range(base_layers))
        self.head = nn.ModuleList(Block(width, heads, dropout) for _ in range(head_layers))
        self.ln_f = nn.LayerNorm(width)
        self.out_upper = nn.Linear(width, codes)
        self.out_lower = nn.Linear(width, codes)
        self.critic = nn.Sequential(nn.LayerNorm(2 * width), nn.Linear(2 * width, width), nn.GELU(),
                                    nn.Linear(width, 1))

    def policy_parameters(self) -> list[nn.Parameter]:
        return [p for n, p in self.named_parameters() if not n.startswith("critic.")]

    def music_tokens(self, audio: Tensor, ssl: Tensor, genre: Tensor,
                     size: int = DOWNSAMPLE) -> Tensor:
        """Per-token music stream: (B, T, A), (B, T, 3), (B,) -> (B, T / size, width)."""
        a = pool_tokens(self.audio_norm(audio), size)
        if self.use_ssl:
            unit = ssl / ssl.norm(dim=-1, keepdim=True).clamp_min(1e-6)
            s = pool_tokens(unit, size)
            s = s / s.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        else:
            s = a.new_zeros(*a.shape[:-1], 3)
        m = self.music(torch.cat((a, s.to(a.dtype)), dim=-1))
        if self.use_genre:
            m = m + self.genre(genre.long())[:, None, :]
        return m

    def features(self, inp_upper: Tensor, inp_lower: Tensor, music: Tensor) -> tuple[Tensor, Tensor]:
        """Inputs (B, L) x2 and (B, L, width) -> (head features, base features), (B, 3L, width)."""
        b, n = inp_upper.shape
        if n > self.context:
            raise ValueError(f"{n} steps exceed the GPT context of {self.context}")
        x = torch.cat((music, self.tok_upper(inp_upper), self.tok_lower(inp_lower)), dim=1)
        x = self.drop(x + self.pos[:, :n].reshape(1, 3 * n, -1))
        mask = block_causal_mask(n, device=x.device)
        for blk in self.base:
            x = blk(x, mask)
        base = x
        for blk in self.head:
            x = blk(x, mask)
        return self.ln_f(x), base

    def forward(self, inp_upper: Tensor, inp_lower: Tensor, music: Tensor):
        """-> (logits upper (B, L, K), logits lower (B, L, K), values (B, L))."""
        n = inp_upper.shape[1]
        h, base = self.features(inp_upper, inp_lower, music)
        crit_in = torch.cat((base[:, n:2 * n], base[:, 2 * n:]), dim=-1).detach()
        return (self.out_upper(h[:, n:2 * n]), self.out_lower(h[:, 2 * n:]),
                self.critic(crit_in).squeeze(-1))

    def shift(self, tokens: Tensor) -> Tensor:
        """Teacher-forcing input: [BOS, tokens[:-1]] for targets ``tokens``."""
        bos = tokens.new_full((tokens.shape[0], 1), self.bos)
        return torch.cat((bos, tokens[:, :-1]), dim=1)

    @torch.no_grad()
    def sample(self, music: Tensor, greedy: bool = True,
               generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Autoregressive tokens (B, N) x2 for the music stream (B, N, width), from BOS."""
        b, n, _ = music.shape
        up = music.new_full((b, n), self.bos, dtype=torch.long)
        low = up.clone()
        out_u, out_l = up.clone(), up.clone()
        for i in range(n):
            lu, ll, _ = self(up[:, :i + 1], low[:, :i + 1], music[:, :i + 1])
            lu, ll = lu[:, i], ll[:, i]
            if greedy:
                tu, tl = lu.argmax(-1), ll.argmax(-1)
            else:
                tu = torch.multinomial(lu.softmax(-1).float(), 1, generator=generator).squeeze(-1)
                tl = torch.multinomial(ll.softmax(-1).float(), 1, generator=generator).squeeze(-1)
            out_u[:, i], out_l[:, i] = tu, tl
            if i + 1 < n:
                up[:, i + 1], low[:, i + 1] = tu, tl
        return out_u, out_l


# ---------------------------------------------------------------------- actor-critic reward
def _token_any(x: Tensor, size: int) -> Tensor:
    b, t = x.shape
    return x.reshape(b, t // size, size).amax(-1)


def motion_beats(joints: Tensor, sigma: float = 2.0, tol: float = 1e-5) -> Tensor:
    """Kinematic beats (B, T) bool: local minima of the Gaussian-smoothed mean joint speed.

    Speed in metres per frame; a minimum must lie ``tol`` below the frame before it.
    """
    speed = (joints[:, 1:] - joints[:, :-1]).norm(dim=-1).mean(-1)  # (B, T-1)
    speed = torch.cat((speed, speed[:, -1:]), dim=1)
    if sigma > 0:
        r = max(1, int(math.ceil(3 * sigma)))
        k = torch.exp(-0.5 * (torch.arange(-r, r + 1, dtype=speed.dtype, device=speed.device) / sigma) ** 2)
        k = (k / k.sum()).view(1, 1, -1)
        speed = F.conv1d(F.pad(speed[:, None], (r, r), mode="replicate"), k)[:, 0]
    beat = torch.zeros_like(speed, dtype=torch.bool)
    # a dip of at least `tol` below the previous frame (flat stretches are no beats)
    beat[:, 1:-1] = (speed[:, 1:-1] < speed[:, :-2] - tol) & (speed[:, 1:-1] <= speed[:, 2:])
    return beat


def beat_reward(audio_beats: Tensor, joints: Tensor, size: int = DOWNSAMPLE,
                sigma: float = 2.0) -> Tensor:
    """(music beat x motion beat - 0.5) x 10 per token (Bailando's form), (B, N).

    audio_beats (B, T): frames holding an audio beat/onset; a token has a music beat if any
    of its frames does, and a motion beat if any of its frames is a kinematic beat.
    """
    m = _token_any(audio_beats.float(), size)
    d = _token_any(motion_beats(joints, sigma).float(), size)
    return (m * d - 0.5) * 10.0


def facing_reward(joints: Tensor, source_dir: Tensor, active: Tensor,
                  size: int = DOWNSAMPLE) -> Tensor:
    """5 x mean cosine between body facing and source direction over active frames, (B, N).

    joints (B, T, 25, 3) world; source_dir (B, T, 3) world direction from the body to the
    sound source (only its horizontal part counts); active (B, T) frames where the source
    sounds. A token without active frames gets 0.
    """
    f = facing_direction(joints)
    s = source_dir * source_dir.new_tensor((1.0, 0.0, 1.0))
    s = s / s.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    cos = (f * s).sum(-1) * active.to(f.dtype)
    b, t = cos.shape
    num = cos.reshape(b, t // size, size).sum(-1)
    den = active.to(f.dtype).reshape(b, t // size, size).sum(-1)
    return 5.0 * torch.where(den > 0, num / den.clamp_min(1.0), torch.zeros_like(num))


def source_direction_world(ssl_local: Tensor, root_rotmat: Tensor) -> Tensor:
    """Local SSL (B, T, 3) -> world direction R_root (B, T, 3, 3) @ s_local (see data.motion)."""
    return source_frame.to_world(ssl_local, root_rotmat)


def td_losses(ce: Tensor, values: Tensor, rewards: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Actor-critic on one episode per row: ce, values, rewards (B, N).

    TD error delta_i = r_i + V_{i+1} - V_i (V_N = 0, no discount; V_{i+1} detached, the
    semi-gradient TD(0) target); actor = mean(ce x detached delta), critic = mean(delta^2).
    Returns (actor, critic, delta).
    """
    nxt = torch.cat((values[:, 1:].detach(), torch.zeros_like(values[:, :1])), dim=1)
    delta = rewards + nxt - values
    return (ce * delta.detach()).mean(), delta.square().mean(), delta


__all__ = [
    "UPPER_JOINTS", "LOWER_JOINTS", "UPPER_DIM", "LOWER_DIM", "DOWNSAMPLE",
    "root_velocity", "integrate_root", "positions_to_halves", "halves_to_positions",
    "positions_to_rotations", "positions_to_vector",
    "EMACodebook", "HalfVQVAE", "BailandoVQVAE", "vq_reconstruction_terms",
    "block_causal_mask", "pool_tokens", "BailandoGPT",
    "motion_beats", "beat_reward", "facing_reward", "source_direction_world", "td_losses",
]
