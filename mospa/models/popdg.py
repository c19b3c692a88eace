"""The POPDG denoiser (Luo et al., CVPR 2024; REFERENCE 10), adapted to spatial audio.

POPDG keeps EDGE's timestep path and x0 prediction and changes three things: a music encoder
with *channel* attention, a per-frame "space augmentation" attention across the body joints,
and alignment modules (FiLM driven by the time vector plus the sublayer's own time-mean)
instead of EDGE's plain FiLM; it also learns the reverse-step variance (iDDPM).

For T = seq_len frames and width d (motion_dim = 3 root + 25 x 6D + 9 contacts = 162 in
mospa's layout; this module does not depend on the layout):

Timestep path (`mospa.models.edge.TimestepPath`): c_t (B, d) and 2 time tokens (B, 2, d).

Music encoder over a_i = Linear_{audio_dim -> d}(audio_i), `music_layers` pre-norm layers:

    X = X + ChannelAttn(LN_1(X)^T)^T     d channel tokens of size T, `channel_heads` heads
    X = X + TemporalAttn(LN_2(X))        T frame tokens of size d, rotary on queries/keys
    X = X + FF(LN_3(X))

Channel attention treats the d latent channels as tokens and the T frames as their
embedding, so its projections are Linear(seq_len -> seq_len): forward needs T == seq_len
exactly, and seq_len must be divisible by channel_heads (240 is by 5).

SSL and genre (mospa's adaptation, the same placement idea as `EDGEDenoiser`): the music
encoder stays a *music* encoder (its channel attention is defined on the T audio frames
only); the SSL tokens Linear_{3 -> d}(s_i / |s_i|) + e_ssl (a learned type embedding) and
the genre token Embedding_{num_genres}(g) join the memory after it. Memory and pooling:

    C = [music_0..T-1; ssl_0..T-1; genre]                  (after null replacement)
    p = MLP(mean over all tokens of C)                     MLP = LayerNorm, Linear, SiLU, Linear
    f = c_t + p                                            the time vector
    M = LayerNorm([C; time tokens])

Rotary positions (as in EDGE/POPDG's code, on the temporal self-attention and on the
cross-attention, per head on the projected queries/keys): motion frame i -> i; memory
music_i, ssl_i -> i, genre -> T, time tokens -> T + 1, T + 2.

Decoder layer (num_layers of them, over z = Linear_{motion_dim -> d}(x_t)):

    z = z + SpaceAttn(LN_1(z))
    z = z + Align_1(TemporalAttn(LN_2(z)), f)
    z = z + Align_2(CrossAttn(LN_3(z), M), f)
    z = z + Align_3(FF(LN_4(z)), f)
    Align(h, f) = (scale + 1) * h + shift,
                  (scale, shift) = split(Linear_{d -> 2d}(Mish(f + mean_T(h))))

Space augmentation attention (per frame, across joints): J = 25 joint features
u = Linear_{d -> 25 joint_dim}(z) viewed as (B T, 25, joint_dim); multi-head attention over
the 25 joints with `space_heads` heads, A = softmax(Q K^T / sqrt(head size)) (B T, heads,
25, 25); then the rows of A of the kinematic-chain joints

    CHAIN = pelvis 0, spine1 3, spine2 6, spine3 9, neck 12, left_collar 13, right_collar 14,
            left_shoulder 16, right_shoulder 17

are each replaced by their average over the chain: A'[i, :] = mean_{j in CHAIN} A[j, :] for
i in CHAIN, A'[i, :] = A[i, :] otherwise (`chain_average`; each row still sums to 1, and
the chain joints all read the same mixture of joint values). Out = Linear_{25 joint_dim ->
d}(Linear_{joint_dim -> joint_dim}(A' V)). POPDG's code instead smooths only the pelvis's
row and column entries pairwise along the chain (running averages A[0, 6] <- (A[0, 6] +
A[0, 3]) / 2, ...) on 24 x 6-d slices of a 156-d head; the row average above is the
documented, symmetric version of "attention weights averaged along the chain".

Output: Linear_{d -> 2 motion_dim}(z) with learned_variance (first motion_dim channels: the
x0 prediction; last motion_dim: v for `GaussianDiffusion(variance="learned_range")`, log
var = frac log beta + (1 - frac) log beta~, frac = (v + 1) / 2), else Linear_{d ->
motion_dim}. As in POPDG's code, v is clamped to [-1, 1] (the variance stays between beta~
and beta).

Condition dropout: as `EDGEDenoiser` (learned null music tokens (1, seq_len, d), null SSL
tokens, a null genre token, and the null pooled vector when "audio" is dropped). Nothing
mixes the conditions before the replacement here, so no encoder mask is needed.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor, nn

from mospa.body.joints import JOINT_NAMES, NUM_JOINTS
from mospa.models.edge import (
    ROTARY_THETA,
    FeedForward,
    MultiHeadAttention,
    NullTokenDenoiser,
    _non_negative_ints,
    _positive_ints,
    film,
    replace_dropped,
)

CHAIN_NAMES: tuple[str, ...] = (
    "pelvis", "spine1", "spine2", "spine3", "neck",
    "left_collar", "right_collar", "left_shoulder", "right_shoulder",
)
CHAIN: tuple[int, ...] = tuple(JOINT_NAMES.index(name) for name in CHAIN_NAMES)


def chain_average(weights: Tensor, chain: tuple[int, ...] = CHAIN) -> Tensor:
    """weights (..., J, J) -> a copy whose rows i in `chain` all equal mean_{j in chain} weights[..., j, :].

    Rows outside the chain are unchanged; averaging stochastic rows keeps them stochastic.
    """
    j = weights.shape[-2]
    if not chain or min(chain) < 0 or max(chain) >= j:
        raise ValueError(f"chain_average: chain indices must lie in [0, {j}), got {chain}")
    idx = torch.as_tensor(chain, device=weights.device)
    mean_row = weights.index_select(-2, idx).mean(dim=-2, keepdim=True)    # (..., 1, J)
    in_chain = torch.zeros(j, dtype=torch.bool, device=weights.device)
    in_chain[idx] = True
    return torch.where(in_chain[:, None], mean_row, weights)


class SpaceAttention(nn.Module):
    """POPDG's space augmentation: attention across the joints of each frame (module docstring)."""

    def __init__(self, dim: int, num_joints: int = NUM_JOINTS, joint_dim: int = 32, num_heads: int = 4,
                 dropout: float = 0.0, chain: tuple[int, ...] = CHAIN) -> None:
        super().__init__()
        _positive_ints("SpaceAttention", dim=dim, num_joints=num_joints, joint_dim=joint_dim,
                       num_heads=num_heads)
        if joint_dim % num_heads:
            raise ValueError(f"SpaceAttention: joint_dim ({joint_dim}) must be divisible by space_heads ({num_heads})")
        self.num_joints, self.joint_dim, self.num_heads = num_joints, joint_dim, num_heads
        self.head_dim = joint_dim // num_heads
        self.chain = tuple(chain)
        self.to_joints = nn.Linear(dim, num_joints * joint_dim)
        self.qkv = nn.Linear(joint_dim, 3 * joint_dim)
        self.out = nn.Linear(joint_dim, joint_dim)
        self.from_joints = nn.Linear(num_joints * joint_dim, dim)
        self.attn_drop = nn.Dropout(dropout)

    def _qkv(self, z: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        u = self.to_joints(z).reshape(-1, self.num_joints, self.joint_dim)          # (BT, J, jd)
        q, k, v = self.qkv(u).chunk(3, dim=-1)
        return tuple(x.unflatten(-1, (self.num_heads, self.head_dim)).transpose(1, 2) for x in (q, k, v))

    def attention(self, z: Tensor) -> Tensor:
        """z (B, T, dim) -> the chain-averaged joint attention A' (B T, heads, J, J)."""
        q, k, _ = self._qkv(z)
        a = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(self.head_dim), dim=-1)
        return chain_average(a, self.chain)

    def forward(self, z: Tensor) -> Tensor:
        b, n, _ = z.shape
        q, k, v = self._qkv(z)
        a = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(self.head_dim), dim=-1)
        a = self.attn_drop(chain_average(a, self.chain))
        o = (a @ v).transpose(1, 2).flatten(-2)                                    # (BT, J, jd)
        return self.from_joints(self.out(o).reshape(b, n, self.num_joints * self.joint_dim))


class AlignmentModule(nn.Module):
    """(h (B, N, dim), f (B, dim)) -> (scale + 1) * h + shift with
    (scale, shift) = split(Linear_{dim -> 2 dim}(Mish(f + mean_N(h))))."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.block = nn.Sequential(nn.Mish(), nn.Linear(dim, 2 * dim))

    def forward(self, h: Tensor, f: Tensor) -> Tensor:
        scale, shift = self.block(f + h.mean(dim=1))[:, None, :].chunk(2, dim=-1)
        return film(h, scale, shift)


class MusicEncoderLayer(nn.Module):
    """Pre-norm channel attention, temporal attention (rotary), feed-forward (module docstring)."""

    def __init__(self, dim: int, seq_len: int, num_heads: int, channel_heads: int, ff_dim: int,
                 dropout: float, rotary_theta: float) -> None:
        super().__init__()
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(dim), nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.channel_attn = MultiHeadAttention(seq_len, channel_heads, dropout)
        self.temporal_attn = MultiHeadAttention(dim, num_heads, dropout, rotary_theta)
        self.ff = FeedForward(dim, ff_dim, dropout)
        self.drop1, self.drop2, self.drop3 = nn.Dropout(dropout), nn.Dropout(dropout), nn.Dropout(dropout)

    def forward(self, x: Tensor, pos: Tensor) -> Tensor:
        x = x + self.drop1(self.channel_attn(self.norm1(x).transpose(1, 2)).transpose(1, 2))
        x = x + self.drop2(self.temporal_attn(self.norm2(x), q_pos=pos))
        return x + self.drop3(self.ff(self.norm3(x)))


class POPDGDecoderLayer(nn.Module):
    """Space attention, then temporal / cross attention and feed-forward with alignment."""

    def __init__(self, dim: int, num_heads: int, ff_dim: int, dropout: float, rotary_theta: float,
                 space_heads: int, joint_dim: int) -> None:
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.norm3, self.norm4 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.space_attn = SpaceAttention(dim, NUM_JOINTS, joint_dim, space_heads, dropout)
        self.self_attn = MultiHeadAttention(dim, num_heads, dropout, rotary_theta)
        self.cross_attn = MultiHeadAttention(dim, num_heads, dropout, rotary_theta)
        self.ff = FeedForward(dim, ff_dim, dropout)
        self.align1, self.align2, self.align3 = AlignmentModule(dim), AlignmentModule(dim), AlignmentModule(dim)
        self.drops = nn.ModuleList(nn.Dropout(dropout) for _ in range(4))

    def forward(self, z: Tensor, memory: Tensor, f: Tensor, pos: Tensor, mem_pos: Tensor) -> Tensor:
        z = z + self.drops[0](self.space_attn(self.norm1(z)))
        z = z + self.align1(self.drops[1](self.self_attn(self.norm2(z), q_pos=pos)), f)
        h = self.drops[2](self.cross_attn(self.norm3(z), memory, q_pos=pos, k_pos=mem_pos))
        z = z + self.align2(h, f)
        return z + self.align3(self.drops[3](self.ff(self.norm4(z))), f)


class POPDGDenoiser(NullTokenDenoiser):
    """POPDG's denoiser with spatial-audio, SSL and genre conditions.

    forward(x_t (B, T, motion_dim), t (B,) long, audio (B, T, audio_dim), ssl (B, T, 3),
    genre (B,) long, drop=None) -> (B, T, 2 motion_dim) with learned_variance (x0 then v),
    else (B, T, motion_dim); T must equal seq_len (the channel attention is sized by it).
    """

    error_owner = "POPDGDenoiser"

    def __init__(
        self,
        motion_dim: int,
        audio_dim: int,
        *,
        music_layers: int = 2,
        channel_heads: int = 5,
        space_heads: int = 4,
        joint_dim: int = 32,
        learned_variance: bool = True,
        **trunk: Any,
    ) -> None:
        """trunk: the sizes EDGE and POPDG share (seq_len, latent_dim, ff_dim, num_layers,
        num_heads, dropout, use_ssl, use_genre, num_genres), defaults TRUNK_DEFAULTS."""
        super().__init__()
        owner = self.error_owner
        self._setup_common(motion_dim, audio_dim, trunk,
                           channel_heads=channel_heads, space_heads=space_heads, joint_dim=joint_dim)
        _non_negative_ints(owner, music_layers=music_layers)
        seq_len, num_layers, num_heads, ff_dim, dropout = (
            self.seq_len, self.num_layers, self.num_heads, self.ff_dim, self.dropout_p)
        if seq_len % channel_heads:
            raise ValueError(
                f"{owner}: seq_len ({seq_len}) must be divisible by channel_heads ({channel_heads}): "
                f"the channel attention uses the T frames as its embedding"
            )
        if joint_dim % space_heads:
            raise ValueError(f"{owner}: joint_dim ({joint_dim}) must be divisible by space_heads ({space_heads})")
        self.learned_variance = bool(learned_variance)
        self.rotary_theta = ROTARY_THETA

        d = self.latent_dim
        self.music_encoder = nn.ModuleList(
            MusicEncoderLayer(d, seq_len, num_heads, channel_heads, ff_dim, dropout, ROTARY_THETA)
            for _ in range(music_layers)
        )
        self.null_audio = nn.Parameter(torch.randn(1, seq_len, d))
        self._add_ssl_genre(d)
        self._add_pooling_and_input(d)
        self.layers = nn.ModuleList(
            POPDGDecoderLayer(d, num_heads, ff_dim, dropout, ROTARY_THETA, space_heads, joint_dim)
            for _ in range(num_layers)
        )
        self.output = nn.Linear(d, motion_dim * (2 if self.learned_variance else 1))

    @property
    def out_dim(self) -> int:
        return self.motion_dim * (2 if self.learned_variance else 1)

    def denoise(self, x_t: Tensor, t: Tensor, audio: Tensor, ssl: Tensor | None, genre: Tensor | None,
                drop: dict[str, Tensor]) -> Tensor:
        """(B, T, motion_dim) noisy motion + conditions (checked by `forward`) -> (B, T,
        out_dim), T == seq_len."""
        n = x_t.shape[1]
        if n != self.seq_len:
            raise ValueError(
                f"POPDGDenoiser: x_t: expected exactly T = seq_len = {self.seq_len} frames (the "
                f"channel attention's projections are sized by seq_len); got T={n}"
            )
        dtype, dev = x_t.dtype, x_t.device
        frames = torch.arange(n, device=dev)

        music = self.audio_proj(audio.to(dtype))
        for layer in self.music_encoder:
            music = layer(music, frames)
        cond = [replace_dropped(music, self.null_audio, drop.get("audio"))]
        pos = [frames]
        if self.use_ssl:
            cond.append(replace_dropped(self.ssl_tokens(ssl, dtype), self.null_ssl[:, :n], drop.get("ssl")))
            pos.append(frames)
        if self.use_genre:
            cond.append(replace_dropped(self.genre_token(genre), self.null_genre, drop.get("genre")))
        cond = torch.cat(cond, dim=1)
        pooled = self.pooled(cond, drop.get("audio"))

        c_t, time_tokens = self.time(t)
        f = c_t + pooled
        memory = self.memory_norm(torch.cat((cond, time_tokens.to(cond.dtype)), dim=1))
        n_global = int(self.use_genre) + 2
        mem_pos = torch.cat(pos + [torch.arange(n, n + n_global, device=dev)])

        z = self.input_proj(x_t)
        for layer in self.layers:
            z = layer(z, memory, f, frames, mem_pos)
        out = self.output(z)
        if self.learned_variance:
            pred, v = out.split(self.motion_dim, dim=-1)
            out = torch.cat((pred, v.clamp(-1.0, 1.0)), dim=-1)
        return out

    def extra_repr(self) -> str:
        return (
            f"seq_len={self.seq_len}, use_ssl={self.use_ssl}, use_genre={self.use_genre}, "
            f"learned_variance={self.learned_variance}"
        )


__all__ = [
    "CHAIN",
    "CHAIN_NAMES",
    "AlignmentModule",
    "MusicEncoderLayer",
    "POPDGDecoderLayer",
    "POPDGDenoiser",
    "SpaceAttention",
    "chain_average",
]
