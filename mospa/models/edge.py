"""The EDGE denoiser (Tseng et al., CVPR 2023; REFERENCE 10), adapted to spatial audio.

EDGE predicts x0 with a FiLM-conditioned Transformer *decoder* whose cross-attention memory
holds encoded condition tokens and two time tokens. For T frames (T <= seq_len):

Timestep path (shared with POPDG):

    h_t   = Mish(Linear_{d -> 4d}(sinusoid(t, d)))                       (B, 4d)
    c_t   = Linear_{4d -> d}(h_t)                                        (B, d)
    tok_t = Linear_{4d -> 2d}(h_t) viewed as 2 tokens                    (B, 2, d)

Condition tokens (mospa's adaptation; EDGE had only the music):

    audio_i = Linear_{audio_dim -> d}(audio_i)                           i = 0 .. T-1
    ssl_i   = Linear_{3 -> d}(s_i / |s_i|) + e_ssl                       (use_ssl)
    genre   = Embedding_{num_genres}(g)                                  (use_genre)
    C       = CondEncoder([audio_0..T-1; ssl_0..T-1; genre])             (B, T (+T) (+1), d)

The condition encoder is `cond_layers` pre-norm self-attention layers (GELU). Like EDGE's, it
has no absolute positional encoding: rotary position embedding (below) on its queries and
keys, with the token positions

    audio_i -> i,   ssl_i -> i (the same frame index; e_ssl tells the two apart),
    genre   -> T    (the first position after the frames).

Pooled condition and FiLM vector (EDGE's non_attn_cond_projection):

    p = MLP(mean over all tokens of C),   MLP = LayerNorm, Linear, SiLU, Linear
    f = c_t + p                                                          (B, d)

Memory for cross-attention: M = LayerNorm([C; tok_t; extra_memory]).

Decoder (num_layers pre-norm layers over z = Linear_{motion_dim -> d}(x_t), no absolute PE):

    z = z + FiLM_1(SelfAttn(LN_1(z)), f)
    z = z + FiLM_2(CrossAttn(LN_2(z), M), f)
    z = z + FiLM_3(FF(LN_3(z)), f),          FF = Linear, GELU, Dropout, Linear
    FiLM_k(h, f) = (scale + 1) * h + shift,  (scale, shift) = split(Linear_{d -> 2d}(Mish(f)))

Output: Linear_{d -> out_dim}(z) (out_dim defaults to motion_dim; EDGE predicts x0).

Rotary position embedding (theta = `rotary_theta`, 10000 in EDGE), applied per head to the
*projected* queries and keys: the pair (q_{2k}, q_{2k+1}) of a head vector at position p is
read as the complex number q_{2k} + i q_{2k+1} and multiplied by exp(i p w_k),
w_k = theta^(-2k / head_dim). Then <R_m q, R_n k> depends on m - n only (a relative
position code), and no table is needed, so any T works. Used on the decoder self-attention,
the condition encoder and (as in EDGE's code) the decoder cross-attention, where the memory
positions are audio_i, ssl_i -> i, then genre, the two time tokens and the extra tokens get
T, T + 1, ... in order; so motion frame i meets audio frame i at relative position 0.

Condition dropout / classifier-free guidance, EDGE style (`drop[name][b]` True = drop):
- "audio": after the encoder, the T audio tokens of b become the learned null tokens
  null_audio[:, :T] (EDGE's null_cond_embed, a (1, seq_len, d) parameter) and its pooled
  vector p becomes the learned null pooled vector (EDGE's null_cond_hidden);
- "ssl": the SSL tokens of b become null_ssl[:, :T] (a (1, seq_len, d) parameter);
- "genre": the genre token of b becomes the learned null genre token.
So that a dropped condition leaves no trace in the others, the condition encoder masks
attention per sample: a query may not attend to a key of a dropped condition unless both
belong to that same condition (the dropped tokens are replaced afterwards anyway). The
pooled vector is taken after the replacement, so it never sees a dropped condition either.
A drop for a condition the model does not use (use_ssl / use_genre False) is accepted and
changes nothing; an unknown name raises ValueError.

`extra_memory` (B, extra_memory_tokens, d): extra cross-attention tokens (LODGE's style
token), given iff extra_memory_tokens > 0.

Differences from EDGE's code (all deliberate): rotary acts on the per-head projected queries
and keys (EDGE rotates the 512-d input before nn.MultiheadAttention's projections, which
breaks the relative property); SSL and genre tokens are mospa's addition.
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mospa.models.conditions import ConditionedDenoiser, check_condition_inputs, shape_of
from mospa.models.embeddings import sinusoid
from mospa.models.mospa import normalize_ssl

ROTARY_THETA = 10000.0


def _positive_ints(owner: str, **values: int) -> None:
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{owner}: {name} must be a positive integer, got {value!r}")


def _non_negative_ints(owner: str, **values: int) -> None:
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"{owner}: {name} must be an integer >= 0, got {value!r}")


# ---------------------------------------------------------------------- rotary embedding
def rotary_frequencies(head_dim: int, theta: float = ROTARY_THETA) -> Tensor:
    """(head_dim / 2,) float64 angular frequencies w_k = theta ** (-2k / head_dim)."""
    if head_dim < 2 or head_dim % 2:
        raise ValueError(f"rotary: head_dim must be even and >= 2, got {head_dim}")
    k = torch.arange(head_dim // 2, dtype=torch.float64)
    return theta ** (-2.0 * k / head_dim)


def apply_rotary(x: Tensor, positions: Tensor, theta: float = ROTARY_THETA) -> Tensor:
    """Rotate x (..., N, D) (D even) at positions (N,) (integer or float).

    Pair k of token n, (x_{2k}, x_{2k+1}), is rotated by the angle p_n * w_k:

        y_{2k}   = x_{2k} cos(p w_k) - x_{2k+1} sin(p w_k)
        y_{2k+1} = x_{2k} sin(p w_k) + x_{2k+1} cos(p w_k)

    i.e. (x_{2k} + i x_{2k+1}) * exp(i p w_k). Angles are computed in float64 (exact for
    integer positions), then cast to x's dtype.
    """
    d = x.shape[-1]
    n = x.shape[-2]
    if positions.shape != (n,):
        raise ValueError(f"rotary: positions must be ({n},), got {tuple(positions.shape)}")
    freqs = rotary_frequencies(d, theta).to(x.device)
    angles = positions.to(device=x.device, dtype=torch.float64)[:, None] * freqs  # (N, D/2)
    cos = torch.cos(angles).to(x.dtype)
    sin = torch.sin(angles).to(x.dtype)
    pairs = x.unflatten(-1, (d // 2, 2))
    a, b = pairs[..., 0], pairs[..., 1]
    out = torch.stack((a * cos - b * sin, a * sin + b * cos), dim=-1)
    return out.flatten(-2)


# ---------------------------------------------------------------------- attention
class MultiHeadAttention(nn.Module):
    """Multi-head attention with optional rotary queries/keys and a boolean mask.

    forward(x (B, N, dim), memory (B, M, dim) or None (self-attention), q_pos (N,),
    k_pos (M,), mask (B or 1, 1, N, M) bool, True = may attend) -> (B, N, dim).
    softmax(Q K^T / sqrt(head_dim)) V per head, with Q, K rotated at q_pos / k_pos when
    `rotary_theta` is set (both positions are then required).
    """

    def __init__(self, dim: int, num_heads: int, dropout: float = 0.0,
                 rotary_theta: float | None = None) -> None:
        super().__init__()
        _positive_ints("MultiHeadAttention", dim=dim, num_heads=num_heads)
        if dim % num_heads:
            raise ValueError(f"MultiHeadAttention: dim ({dim}) must be divisible by num_heads ({num_heads})")
        self.dim = dim
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        if rotary_theta is not None and self.head_dim % 2:
            raise ValueError(
                f"MultiHeadAttention: rotary needs an even head size; dim / num_heads = {self.head_dim}"
            )
        self.rotary_theta = rotary_theta
        self.dropout = float(dropout)
        self.q_proj = nn.Linear(dim, dim)
        self.k_proj = nn.Linear(dim, dim)
        self.v_proj = nn.Linear(dim, dim)
        self.out_proj = nn.Linear(dim, dim)

    def _heads(self, x: Tensor) -> Tensor:
        return x.unflatten(-1, (self.num_heads, self.head_dim)).transpose(1, 2)  # (B, H, N, hd)

    def forward(self, x: Tensor, memory: Tensor | None = None, q_pos: Tensor | None = None,
                k_pos: Tensor | None = None, mask: Tensor | None = None) -> Tensor:
        mem = x if memory is None else memory
        q, k, v = self._heads(self.q_proj(x)), self._heads(self.k_proj(mem)), self._heads(self.v_proj(mem))
        if self.rotary_theta is not None:
            if q_pos is None:
                raise ValueError("MultiHeadAttention: rotary attention needs q_pos")
            if k_pos is None:
                k_pos = q_pos if memory is None else None
            if k_pos is None:
                raise ValueError("MultiHeadAttention: rotary cross-attention needs k_pos")
            q = apply_rotary(q, q_pos, self.rotary_theta)
            k = apply_rotary(k, k_pos, self.rotary_theta)
        out = F.scaled_dot_product_attention(
            q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0
        )
        return self.out_proj(out.transpose(1, 2).flatten(-2))

    def extra_repr(self) -> str:
        return f"dim={self.dim}, heads={self.num_heads}, rotary_theta={self.rotary_theta}"


class FeedForward(nn.Module):
    """Linear(dim -> ff_dim), GELU, Dropout, Linear(ff_dim -> dim)."""

    def __init__(self, dim: int, ff_dim: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(dim, ff_dim), nn.GELU(), nn.Dropout(dropout), nn.Linear(ff_dim, dim)
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


# ---------------------------------------------------------------------- FiLM
def film(h: Tensor, scale: Tensor, shift: Tensor) -> Tensor:
    """Feature-wise affine modulation (scale + 1) * h + shift (scale, shift broadcast)."""
    return (scale + 1.0) * h + shift


class FiLM(nn.Module):
    """EDGE's DenseFiLM: (h (B, N, dim), c (B, dim)) -> (scale + 1) * h + shift with
    (scale, shift) = split(Linear_{dim -> 2 dim}(Mish(c))), broadcast over the N tokens."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim
        self.block = nn.Sequential(nn.Mish(), nn.Linear(dim, 2 * dim))

    def scale_shift(self, c: Tensor) -> tuple[Tensor, Tensor]:
        scale, shift = self.block(c)[:, None, :].chunk(2, dim=-1)
        return scale, shift

    def forward(self, h: Tensor, c: Tensor) -> Tensor:
        scale, shift = self.scale_shift(c)
        return film(h, scale, shift)


class TimestepPath(nn.Module):
    """EDGE's timestep path: t (B,) -> (FiLM vector (B, dim), 2 time tokens (B, 2, dim)).

    h = Mish(Linear_{dim -> 4 dim}(sinusoid(t, dim))); vector = Linear_{4 dim -> dim}(h);
    tokens = Linear_{4 dim -> 2 dim}(h) viewed as (2, dim).
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim
        self.mlp = nn.Sequential(nn.Linear(dim, 4 * dim), nn.Mish())
        self.to_vector = nn.Linear(4 * dim, dim)
        self.to_tokens = nn.Linear(4 * dim, 2 * dim)

    def forward(self, t: Tensor) -> tuple[Tensor, Tensor]:
        emb = sinusoid(t, self.dim).to(self.to_vector.weight.dtype)
        h = self.mlp(emb)
        return self.to_vector(h), self.to_tokens(h).unflatten(-1, (2, self.dim))


def pooled_mlp(dim: int) -> nn.Sequential:
    """EDGE's non_attn_cond_projection: LayerNorm, Linear, SiLU, Linear."""
    return nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, dim))


class EncoderLayer(nn.Module):
    """Pre-norm self-attention (rotary) + feed-forward: x += SA(LN x); x += FF(LN x)."""

    def __init__(self, dim: int, num_heads: int, ff_dim: int, dropout: float, rotary_theta: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = MultiHeadAttention(dim, num_heads, dropout, rotary_theta)
        self.norm2 = nn.LayerNorm(dim)
        self.ff = FeedForward(dim, ff_dim, dropout)
        self.drop1 = nn.Dropout(dropout)
        self.drop2 = nn.Dropout(dropout)

    def forward(self, x: Tensor, pos: Tensor, mask: Tensor | None = None) -> Tensor:
        x = x + self.drop1(self.attn(self.norm1(x), q_pos=pos, mask=mask))
        return x + self.drop2(self.ff(self.norm2(x)))


class EDGEDecoderLayer(nn.Module):
    """One FiLM Transformer decoder layer (see the module docstring)."""

    def __init__(self, dim: int, num_heads: int, ff_dim: int, dropout: float, rotary_theta: float) -> None:
        super().__init__()
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(dim), nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.self_attn = MultiHeadAttention(dim, num_heads, dropout, rotary_theta)
        self.cross_attn = MultiHeadAttention(dim, num_heads, dropout, rotary_theta)
        self.ff = FeedForward(dim, ff_dim, dropout)
        self.film1, self.film2, self.film3 = FiLM(dim), FiLM(dim), FiLM(dim)
        self.drop1, self.drop2, self.drop3 = nn.Dropout(dropout), nn.Dropout(dropout), nn.Dropout(dropout)

    def forward(self, z: Tensor, memory: Tensor, f: Tensor, pos: Tensor, mem_pos: Tensor) -> Tensor:
        h = self.drop1(self.self_attn(self.norm1(z), q_pos=pos))
        z = z + self.film1(h, f)
        h = self.drop2(self.cross_attn(self.norm2(z), memory, q_pos=pos, k_pos=mem_pos))
        z = z + self.film2(h, f)
        h = self.drop3(self.ff(self.norm3(z)))
        return z + self.film3(h, f)


def replace_dropped(tokens: Tensor, null: Tensor, mask: Tensor | None) -> Tensor:
    """tokens (B, N, d) with the samples where mask (B,) is True replaced by null (1, N, d)."""
    if mask is None:
        return tokens
    return torch.where(mask.to(tokens.device)[:, None, None], null.to(tokens.dtype), tokens)


def group_attention_mask(groups: Tensor, dropped: Tensor) -> Tensor:
    """Boolean attention mask (B, 1, N, N) that hides dropped condition groups.

    groups (N,) long: the condition group of each token; dropped (B, G) bool: group g is
    dropped for sample b. allowed[b, q, k] = not dropped[b, groups[k]] or groups[q] == groups[k]:
    no token outside a dropped group sees it, and every query keeps its own group, so no
    row is empty.
    """
    key_dropped = dropped[:, groups]                                  # (B, N)
    same = groups[:, None] == groups[None, :]                         # (N, N)
    allowed = (~key_dropped)[:, None, :] | same[None, :, :]           # (B, N, N)
    return allowed[:, None, :, :]


# ---------------------------------------------------------------------- the network
# The sizes EDGE's and POPDG's denoisers share, with their defaults (EDGE's paper sizes, which
# POPDG keeps); each network takes them as keywords beside its own.
TRUNK_DEFAULTS: dict[str, Any] = dict(seq_len=240, latent_dim=512, ff_dim=1024, num_layers=8, num_heads=8,
                                      dropout=0.1, use_ssl=True, use_genre=True, num_genres=3)


class NullTokenDenoiser(ConditionedDenoiser):
    """What EDGE and POPDG share around their different cores: the checks of their common
    sizes, the SSL and genre embedders with their learned null tokens, the pooled vector (with
    its null, for a dropped audio), the memory norm and the motion input projection."""

    def _setup_common(self, motion_dim: int, audio_dim: int, trunk: Mapping[str, Any], **more_sizes: int) -> None:
        """Check the shared sizes (`trunk`: any of TRUNK_DEFAULTS' keys, the rest from it; and
        `more_sizes`, the network's own, all positive integers), keep them as attributes, and
        build the timestep path and the audio projection (the first modules of both networks)."""
        owner = self.error_owner
        unknown = sorted(set(trunk) - set(TRUNK_DEFAULTS))
        if unknown:
            raise TypeError(
                f"{owner}: unexpected argument(s) {unknown}; besides its own, it takes "
                f"motion_dim, audio_dim and {sorted(TRUNK_DEFAULTS)}"
            )
        sizes = {**TRUNK_DEFAULTS, **trunk}
        _positive_ints(owner, motion_dim=motion_dim, audio_dim=audio_dim, **more_sizes,
                       **{k: sizes[k] for k in ("seq_len", "latent_dim", "ff_dim", "num_layers", "num_heads",
                                                "num_genres")})
        latent_dim, num_heads, dropout = sizes["latent_dim"], sizes["num_heads"], sizes["dropout"]
        if latent_dim % num_heads or (latent_dim // num_heads) % 2:
            raise ValueError(
                f"{owner}: latent_dim ({latent_dim}) must be divisible by num_heads ({num_heads}) "
                f"with an even head size (rotary pairs)"
            )
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"{owner}: dropout must be in [0, 1), got {dropout}")
        self.motion_dim = motion_dim
        self.audio_dim = audio_dim
        for name in ("seq_len", "latent_dim", "ff_dim", "num_layers", "num_heads", "num_genres"):
            setattr(self, name, int(sizes[name]))
        self.dropout_p = float(dropout)
        self.use_ssl = bool(sizes["use_ssl"])
        self.use_genre = bool(sizes["use_genre"])
        self.time = TimestepPath(latent_dim)
        self.audio_proj = nn.Linear(audio_dim, latent_dim)

    def _add_ssl_genre(self, d: int) -> None:
        """ssl_proj, ssl_type, null_ssl (use_ssl) and genre_embed, null_genre (use_genre)."""
        if self.use_ssl:
            self.ssl_proj = nn.Linear(3, d)
            self.ssl_type = nn.Parameter(torch.randn(1, 1, d) * 0.02)
            self.null_ssl = nn.Parameter(torch.randn(1, self.seq_len, d))
        if self.use_genre:
            self.genre_embed = nn.Embedding(self.num_genres, d)
            self.null_genre = nn.Parameter(torch.randn(1, 1, d))

    def _add_pooling_and_input(self, d: int) -> None:
        """null_pooled, pooled_proj, memory_norm and input_proj."""
        self.null_pooled = nn.Parameter(torch.randn(1, d))
        self.pooled_proj = pooled_mlp(d)
        self.memory_norm = nn.LayerNorm(d)
        self.input_proj = nn.Linear(self.motion_dim, d)

    def ssl_tokens(self, ssl: Tensor, dtype: torch.dtype) -> Tensor:
        """(B, T, 3) SSL -> (B, T, d): Linear(s / |s|) + the SSL type embedding."""
        return self.ssl_proj(normalize_ssl(ssl.to(dtype), "per_frame")) + self.ssl_type

    def genre_token(self, genre: Tensor) -> Tensor:
        """(B,) genre -> (B, 1, d)."""
        return self.genre_embed(genre.long())[:, None, :]

    def pooled(self, cond: Tensor, audio_dropped: Tensor | None) -> Tensor:
        """MLP of the mean condition token (B, d); the null pooled vector where audio is dropped."""
        pooled = self.pooled_proj(cond.mean(dim=1))
        if audio_dropped is None:
            return pooled
        return torch.where(audio_dropped.to(pooled.device)[:, None], self.null_pooled.to(pooled.dtype), pooled)


class EDGEDenoiser(NullTokenDenoiser):
    """EDGE's FiLM Transformer decoder with spatial-audio, SSL and genre conditions.

    forward(x_t (B, T, motion_dim), t (B,) long, audio (B, T, audio_dim), ssl (B, T, 3),
    genre (B,) long, drop=None, extra_memory=None) -> (B, T, out_dim or motion_dim), T <=
    seq_len. See the module docstring for the maths, the token layout and the dropping.
    """

    error_owner = "EDGEDenoiser"

    def __init__(
        self,
        motion_dim: int,
        audio_dim: int,
        *,
        cond_layers: int = 2,
        rotary_theta: float = 10000.0,
        out_dim: int | None = None,
        extra_memory_tokens: int = 0,
        **trunk: Any,
    ) -> None:
        """trunk: the sizes EDGE and POPDG share (seq_len, latent_dim, ff_dim, num_layers,
        num_heads, dropout, use_ssl, use_genre, num_genres), defaults TRUNK_DEFAULTS."""
        super().__init__()
        owner = self.error_owner
        self._setup_common(motion_dim, audio_dim, trunk, **({} if out_dim is None else {"out_dim": out_dim}))
        _non_negative_ints(owner, cond_layers=cond_layers, extra_memory_tokens=extra_memory_tokens)
        if not rotary_theta > 0:
            raise ValueError(f"{owner}: rotary_theta must be > 0, got {rotary_theta}")
        self.rotary_theta = float(rotary_theta)
        self.out_dim = motion_dim if out_dim is None else out_dim
        self.extra_memory_tokens = extra_memory_tokens
        seq_len, num_layers, num_heads, ff_dim, dropout = (
            self.seq_len, self.num_layers, self.num_heads, self.ff_dim, self.dropout_p)

        d = self.latent_dim
        self._add_ssl_genre(d)
        self.cond_encoder = nn.ModuleList(
            EncoderLayer(d, num_heads, ff_dim, dropout, self.rotary_theta) for _ in range(cond_layers)
        )
        # EDGE's null_cond_embed / null_cond_hidden
        self.null_audio = nn.Parameter(torch.randn(1, seq_len, d))
        self._add_pooling_and_input(d)
        self.layers = nn.ModuleList(
            EDGEDecoderLayer(d, num_heads, ff_dim, dropout, self.rotary_theta) for _ in range(num_layers)
        )
        self.output = nn.Linear(d, self.out_dim)

    # ------------------------------------------------------------------ pieces
    def encode_conditions(self, audio: Tensor, ssl: Tensor | None, genre: Tensor | None,
                          drop: Mapping[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        """-> (condition tokens (B, N_c, d) after null replacement, their rotary positions
        (N_c,), pooled vector p (B, d) after null replacement)."""
        b, n = audio.shape[:2]
        dev = audio.device
        frames = torch.arange(n, device=dev)
        parts = [self.audio_proj(audio)]
        pos = [frames]
        groups = [torch.zeros(n, dtype=torch.long, device=dev)]
        names = ["audio"]
        if self.use_ssl:
            parts.append(self.ssl_tokens(ssl, audio.dtype))
            pos.append(frames)
            groups.append(torch.full((n,), len(names), dtype=torch.long, device=dev))
            names.append("ssl")
        if self.use_genre:
            parts.append(self.genre_token(genre))
            pos.append(torch.full((1,), n, device=dev))
            groups.append(torch.full((1,), len(names), dtype=torch.long, device=dev))
            names.append("genre")
        tokens = torch.cat(parts, dim=1)
        pos_all = torch.cat(pos)
        masks = [drop.get(name) for name in names]
        attn_mask = None
        if len(names) > 1 and any(m is not None for m in masks):
            dropped = torch.stack(
                [m.to(dev) if m is not None else torch.zeros(b, dtype=torch.bool, device=dev) for m in masks],
                dim=1,
            )
            attn_mask = group_attention_mask(torch.cat(groups), dropped)
        for layer in self.cond_encoder:
            tokens = layer(tokens, pos_all, attn_mask)

        out = [replace_dropped(tokens[:, :n], self.null_audio[:, :n], masks[0])]
        i = n
        if self.use_ssl:
            out.append(replace_dropped(tokens[:, i:i + n], self.null_ssl[:, :n], drop.get("ssl")))
            i += n
        if self.use_genre:
            out.append(replace_dropped(tokens[:, i:i + 1], self.null_genre, drop.get("genre")))
        tokens = torch.cat(out, dim=1)
        return tokens, pos_all, self.pooled(tokens, masks[0])

    # ------------------------------------------------------------------ forward
    def denoise(self, x_t: Tensor, t: Tensor, audio: Tensor, ssl: Tensor | None, genre: Tensor | None,
                drop: dict[str, Tensor], extra_memory: Tensor | None = None) -> Tensor:
        """(B, T, motion_dim) noisy motion + conditions (checked by `forward`) -> (B, T,
        out_dim) x0 prediction."""
        b, n = x_t.shape[:2]
        e = self.extra_memory_tokens
        if e == 0 and extra_memory is not None:
            raise ValueError("EDGEDenoiser: extra_memory given but extra_memory_tokens=0")
        if e > 0 and (not torch.is_tensor(extra_memory)
                      or tuple(extra_memory.shape) != (b, e, self.latent_dim)):
            raise ValueError(
                f"EDGEDenoiser: extra_memory: expected (B, {e}, {self.latent_dim}) with B={b}; "
                f"got {shape_of(extra_memory)}"
            )
        dtype = x_t.dtype
        cond, cond_pos, pooled = self.encode_conditions(audio.to(dtype), ssl, genre, drop)
        f, time_tokens = self.time(t)
        f = f + pooled
        mem = [cond, time_tokens.to(cond.dtype)]
        if e:
            mem.append(extra_memory.to(cond.dtype))
        memory = self.memory_norm(torch.cat(mem, dim=1))
        n_global = memory.shape[1] - cond.shape[1] + (1 if self.use_genre else 0)
        # global tokens (genre, time, extra) take positions T, T+1, ... in order
        mem_pos = torch.cat((
            cond_pos[: cond.shape[1] - int(self.use_genre)],
            torch.arange(n, n + n_global, device=x_t.device),
        ))
        pos = torch.arange(n, device=x_t.device)
        z = self.input_proj(x_t)
        for layer in self.layers:
            z = layer(z, memory, f, pos, mem_pos)
        return self.output(z)

    def extra_repr(self) -> str:
        return (
            f"seq_len={self.seq_len}, use_ssl={self.use_ssl}, use_genre={self.use_genre}, "
            f"out_dim={self.out_dim}, extra_memory_tokens={self.extra_memory_tokens}"
        )


__all__ = [
    "ROTARY_THETA",
    "TRUNK_DEFAULTS",
    "EDGEDenoiser",
    "EDGEDecoderLayer",
    "EncoderLayer",
    "FeedForward",
    "FiLM",
    "MultiHeadAttention",
    "NullTokenDenoiser",
    "TimestepPath",
    "apply_rotary",
    "check_condition_inputs",
    "film",
    "group_attention_mask",
    "pooled_mlp",
    "replace_dropped",
    "rotary_frequencies",
]
