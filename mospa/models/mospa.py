"""The MOSPA denoiser: a Transformer encoder over condition and motion tokens (REFERENCE 5).

Token sequence, for T frames (the release: T = 240, every part on):

    [audio x T] [SSL x T] [genre x 1] [timestep x 1] [noisy motion x T]

    num_tokens(T) = T * (2 + use_ssl) + use_genre + 1      (3T + 2 = 722 for T = 240)

use_ssl=False drops the T SSL tokens, use_genre=False drops the genre token; the order of
what is left stays the same. condition_tokens=False (not the release) keeps only the T motion
tokens: every condition then reaches the network through `add_to_motion` alone (which must
name time, audio, and ssl / genre where used), and attention runs over T tokens, not 3T + 2.
condition_stride=k > 1 (not the release) keeps the condition tokens but pools the audio and
SSL streams over runs of k frames (the mean of each run's token embeddings, the last run
shorter where k does not divide T): ceil(T / k) tokens each, so T + ceil(T / k) * (1 + use_ssl)
+ use_genre + 1 in all; what add_to_motion adds stays per frame.

A sinusoidal positional encoding runs over the whole sequence; the prediction (x0 in the
release) is read from the last T tokens through Linear(latent -> motion_dim).

Embedders: audio Linear(audio_dim -> audio_hidden), ReLU, Linear(audio_hidden -> latent);
SSL Linear(3 -> latent) per frame; motion Linear(motion_dim -> latent); genre a learned table
of num_genres + 1 rows (the last one is the "null genre"); timestep
sinusoid -> Linear, SiLU, Linear (`mospa.models.embeddings`).

Condition dropout (`drop`, for training-time masking and classifier-free guidance), per
sample b where drop[name][b] is True:
- "audio": the audio features of b are replaced by zeros before the audio embedder (the
  release zeroes the audio, p = 0.1 per sample in training);
- "ssl": the (normalised) SSL of b is replaced by zeros before the SSL embedder;
- "genre": b gets the learned null-genre row (index num_genres) instead of its genre.
A drop for a condition the model does not use is accepted and changes nothing.

SSL normalisation (`ssl_norm`), applied to the raw local SSL in metres before embedding:
- "per_frame": unit vector per frame (the paper's intent; a direction, scale-free);
- "none": raw metres;
- "release_time": L2-normalise each coordinate over the time axis (the release's known
  defect, kept only as a named compatibility option).

The encoder (`impl`): "fused" (the default) is `mospa.models.transformer.Encoder`, the same
function, parameter names and initialisation as `nn.TransformerEncoder` with batch_first=True,
with attention through the fused CPU kernel where it applies and a chunked dropout attention
where not (see that module); "torch" is `nn.TransformerEncoder` itself (the reference the
fused one is tested and benchmarked against). Either loads the other's state dict. With
norm_first=True (pre-norm) a final LayerNorm follows the last layer; post-norm (the release)
has none.

Dropout: `dropout` on the positional encoding, the residual branches and the feed-forward;
`attn_dropout` on the attention weights (None: the same as `dropout`, as in the release and
nn.TransformerEncoderLayer). attn_dropout=0 lets training use the fused attention kernel
(much faster on CPU) at the cost of that regularisation.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from mospa.data.motion import MOTION_DIM
from mospa.models.conditions import CONDITIONS, ConditionedDenoiser
from mospa.models.embeddings import SinusoidalPositionalEncoding, TimestepEmbedding
from mospa.models.lowpass import gaussian_frames
from mospa.models.transformer import Encoder, EncoderLayer

SSL_NORMS: tuple[str, ...] = ("per_frame", "none", "release_time")
ACTIVATIONS: tuple[str, ...] = ("gelu", "relu")
IMPLS: tuple[str, ...] = ("fused", "torch")
SSL_EPS = 1e-8
# pos_encoding: "sequence" (the release: one sinusoid over all 3T + 2 tokens) or "frame".
POS_ENCODINGS: tuple[str, ...] = ("sequence", "frame")
#: "linear": the release's Linear(3, d) of frame i's (normalised) SSL; "relative": an MLP of
#: frame i's SSL and the window's first frame's, so the turn since the start (a function of
#: both directions) is one small network away instead of an attention lookup of frame 0.
SSL_EMBEDS: tuple[str, ...] = ("linear", "relative")
# add_to_motion: condition tokens whose embedding is also added to every motion token.
# "audio_mean": the window's mean audio embedding (over its frames) on every motion token, a
# clip-level summary of what is heard (the sound's class) that no attention has to gather.
ADDABLE: tuple[str, ...] = ("time", "genre", "ssl", "audio", "audio_mean")


def pool_frames(x: Tensor, k: int) -> Tensor:
    """(B, T, d) -> (B, ceil(T / k), d): the mean over each run of k frames (the last run the
    frames left)."""
    return torch.nn.functional.avg_pool1d(x.transpose(1, 2), k, k, ceil_mode=True).transpose(1, 2)


def normalize_ssl(ssl: Tensor, mode: str, eps: float = SSL_EPS) -> Tensor:
    """(B, T, 3) local SSL -> the network's SSL input, for mode in `SSL_NORMS`.

    per_frame: s / max(|s|, eps) over the 3 coordinates of each frame;
    none: unchanged;
    release_time: s / max(||s[:, :, c]||_2 over T, eps) for each coordinate c.
    """
    if mode == "per_frame":
        return ssl / ssl.norm(dim=-1, keepdim=True).clamp_min(eps)
    if mode == "none":
        return ssl
    if mode == "release_time":
        return ssl / ssl.norm(dim=-2, keepdim=True).clamp_min(eps)
    raise ValueError(f"ssl_norm: expected one of {SSL_NORMS}, got {mode!r}")


class MOSPADenoiser(ConditionedDenoiser):
    """The MOSPA Transformer denoiser (see the module docstring for tokens and masking).

    forward(x_t (B, T, motion_dim), t (B,), audio (B, T, audio_dim), ssl (B, T, 3),
    genre (B,) long, drop=None) -> (B, T, motion_dim), T <= max_len; ssl may be None when
    use_ssl=False, genre None when use_genre=False (a given one is checked all the same).
    """

    max_frames_name = "max_len"
    checks_unused = True

    def __init__(
        self,
        audio_dim: int,
        motion_dim: int = MOTION_DIM,
        seq_len: int = 240,
        latent_dim: int = 512,
        num_layers: int = 4,
        num_heads: int = 8,
        ff_dim: int = 1024,
        dropout: float = 0.2,
        activation: str = "gelu",
        norm_first: bool = False,
        audio_hidden: int = 1024,
        num_genres: int = 3,
        use_genre: bool = True,
        use_ssl: bool = True,
        ssl_norm: str = "per_frame",
        max_len: int | None = None,
        attn_dropout: float | None = None,
        impl: str = "fused",
        pos_encoding: str = "sequence",
        add_to_motion: tuple[str, ...] | list[str] = (),
        ssl_embed: str = "linear",
        output_lowpass: float = 0.0,
        condition_tokens: bool = True,
        condition_stride: int = 1,
    ) -> None:
        """max_len: the most frames a forward accepts (None: seq_len); sizes the PE table.
        attn_dropout: dropout on the attention weights (None: `dropout`); impl: see the
        module docstring. output_lowpass: a fixed Gaussian low-pass over frames (sigma in
        frames, 0 = off) on the output, part of the network (trained through): a predicted x0
        with no frame-to-frame jitter. condition_tokens=False: the sequence is the motion tokens
        alone; condition_stride: audio and SSL tokens pooled over runs of that many frames (see
        the module docstring)."""
        super().__init__()
        for name, value in (
            ("audio_dim", audio_dim), ("motion_dim", motion_dim), ("seq_len", seq_len),
            ("latent_dim", latent_dim), ("num_layers", num_layers), ("num_heads", num_heads),
            ("ff_dim", ff_dim), ("audio_hidden", audio_hidden), ("num_genres", num_genres),
            ("condition_stride", condition_stride),
        ):
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"MOSPADenoiser: {name} must be a positive integer, got {value!r}")
        if latent_dim % num_heads:
            raise ValueError(
                f"MOSPADenoiser: latent_dim ({latent_dim}) must be divisible by num_heads "
                f"({num_heads})"
            )
        if activation not in ACTIVATIONS:
            raise ValueError(
                f"MOSPADenoiser: activation must be one of {ACTIVATIONS}, got {activation!r}"
            )
        if ssl_norm not in SSL_NORMS:
            raise ValueError(
                f"MOSPADenoiser: ssl_norm must be one of {SSL_NORMS}, got {ssl_norm!r}"
            )
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"MOSPADenoiser: dropout must be in [0, 1), got {dropout}")
        attn_dropout = float(dropout) if attn_dropout is None else float(attn_dropout)
        if not 0.0 <= attn_dropout < 1.0:
            raise ValueError(f"MOSPADenoiser: attn_dropout must be in [0, 1), got {attn_dropout}")
        if impl not in IMPLS:
            raise ValueError(f"MOSPADenoiser: impl must be one of {IMPLS}, got {impl!r}")
        if impl == "torch" and attn_dropout != dropout:
            raise ValueError(
                "MOSPADenoiser: impl='torch' (nn.TransformerEncoder) has one dropout; "
                f"attn_dropout={attn_dropout} != dropout={dropout} needs impl='fused'"
            )
        max_len = seq_len if max_len is None else int(max_len)
        if max_len < seq_len:
            raise ValueError(f"MOSPADenoiser: max_len ({max_len}) < seq_len ({seq_len})")

        self.audio_dim = int(audio_dim)
        self.motion_dim = int(motion_dim)
        self.seq_len = int(seq_len)
        self.max_len = max_len
        self.latent_dim = int(latent_dim)
        self.num_layers = int(num_layers)
        self.num_heads = int(num_heads)
        self.ff_dim = int(ff_dim)
        self.num_genres = int(num_genres)
        self.use_genre = bool(use_genre)
        self.use_ssl = bool(use_ssl)
        self.ssl_norm = ssl_norm
        self.norm_first = bool(norm_first)
        self.attn_dropout = attn_dropout
        self.impl = impl
        if pos_encoding not in POS_ENCODINGS:
            raise ValueError(
                f"MOSPADenoiser: pos_encoding must be one of {POS_ENCODINGS}, got {pos_encoding!r}"
            )
        add_to_motion = tuple(add_to_motion or ())
        bad = [c for c in add_to_motion if c not in ADDABLE or (c == "genre" and not use_genre)
               or (c == "ssl" and not use_ssl)]
        if bad:
            raise ValueError(
                f"MOSPADenoiser: add_to_motion takes {ADDABLE} (genre only with use_genre, ssl only "
                f"with use_ssl); got {bad}"
            )
        if not condition_tokens:
            needed = ("time", "audio") + (("ssl",) if use_ssl else ()) + (("genre",) if use_genre else ())
            missing = [c for c in needed if c not in add_to_motion]
            if missing:
                raise ValueError(
                    f"MOSPADenoiser: condition_tokens=False keeps only the motion tokens, so every condition "
                    f"must be added to them: add_to_motion={list(add_to_motion)} lacks {missing} (add them, "
                    f"or keep condition_tokens=True)"
                )
        self.condition_tokens = bool(condition_tokens)
        self.condition_stride = int(condition_stride)
        if ssl_embed not in SSL_EMBEDS:
            raise ValueError(f"MOSPADenoiser: ssl_embed must be one of {SSL_EMBEDS}, got {ssl_embed!r}")
        output_lowpass = float(output_lowpass)
        if not (output_lowpass >= 0.0 and output_lowpass < float("inf")):
            raise ValueError(
                f"MOSPADenoiser: output_lowpass must be a finite sigma >= 0 in frames, got {output_lowpass!r}"
            )
        self.output_lowpass = output_lowpass
        self.ssl_embed_kind = ssl_embed
        self.pos_encoding_kind = pos_encoding
        self.add_to_motion = add_to_motion

        d = self.latent_dim
        self.audio_embed = nn.Sequential(
            nn.Linear(self.audio_dim, audio_hidden), nn.ReLU(), nn.Linear(audio_hidden, d)
        )
        if not self.use_ssl:
            self.ssl_embed = None
        elif ssl_embed == "linear":
            self.ssl_embed = nn.Linear(3, d)
        else:
            self.ssl_embed = nn.Sequential(nn.Linear(6, d), nn.SiLU(), nn.Linear(d, d))
        # Row num_genres is the learned "null genre" used where drop["genre"] is True.
        self.genre_embed = nn.Embedding(self.num_genres + 1, d) if self.use_genre else None
        self.time_embed = TimestepEmbedding(d)
        self.motion_embed = nn.Linear(self.motion_dim, d)
        self.pos_encoding = SinusoidalPositionalEncoding(d, self.num_tokens(max_len), dropout)
        if pos_encoding == "frame":
            # One learned vector per stream (audio, SSL, genre, timestep, motion); the frame
            # sinusoid is the first max_len rows of the same table.
            self.type_embed = nn.Parameter(torch.zeros(5, d))
            nn.init.normal_(self.type_embed, std=0.02)
        layer_kw = dict(d_model=d, nhead=self.num_heads, dim_feedforward=self.ff_dim,
                        dropout=dropout, activation=activation, norm_first=self.norm_first)
        if impl == "fused":
            self.encoder = Encoder(
                EncoderLayer(**layer_kw, attn_dropout=attn_dropout),
                num_layers=self.num_layers,
                norm=nn.LayerNorm(d) if self.norm_first else None,
            )
        else:
            self.encoder = nn.TransformerEncoder(
                nn.TransformerEncoderLayer(**layer_kw, batch_first=True),
                num_layers=self.num_layers,
                norm=nn.LayerNorm(d) if self.norm_first else None,
                enable_nested_tensor=False,
            )
        self.output = nn.Linear(d, self.motion_dim)

    @property
    def max_frames(self) -> int:
        return self.max_len

    # ------------------------------------------------------------------ sizes
    def num_tokens(self, num_frames: int) -> int:
        """Sequence length for T frames: T * (2 + use_ssl) + use_genre + 1 (T without condition
        tokens; ceil(T / k) audio and SSL tokens at condition_stride k)."""
        if not self.condition_tokens:
            return num_frames
        pooled = -(-num_frames // self.condition_stride)
        return num_frames + pooled * (1 + int(self.use_ssl)) + int(self.use_genre) + 1

    # ------------------------------------------------------------------ forward
    def denoise(self, x_t: Tensor, t: Tensor, audio: Tensor, ssl: Tensor | None, genre: Tensor | None,
                drop: dict[str, Tensor]) -> Tensor:
        """(B, T, motion_dim) noisy motion + conditions (checked by `forward`) -> (B, T,
        motion_dim) prediction."""
        n = x_t.shape[1]
        dtype = x_t.dtype

        audio = audio.to(dtype)
        if "audio" in drop:
            audio = audio.masked_fill(drop["audio"].to(audio.device)[:, None, None], 0.0)
        tokens = [self.audio_embed(audio)]
        if self.use_ssl:
            s = normalize_ssl(ssl.to(dtype), self.ssl_norm)
            if "ssl" in drop:
                s = s.masked_fill(drop["ssl"].to(s.device)[:, None, None], 0.0)
            if self.ssl_embed_kind == "relative":  # [frame i's SSL, the first frame's]
                s = torch.cat((s, s[:, :1, :].expand_as(s)), dim=-1)
            tokens.append(self.ssl_embed(s))
        genre_tok = None
        if self.use_genre:
            g = genre.long()
            if "genre" in drop:
                g = g.masked_fill(drop["genre"].to(g.device), self.num_genres)
            genre_tok = self.genre_embed(g)[:, None, :]
            tokens.append(genre_tok)
        time_tok = self.time_embed(t)[:, None, :]
        tokens.append(time_tok)
        motion = self.motion_embed(x_t)
        if "time" in self.add_to_motion:
            motion = motion + time_tok
        if "genre" in self.add_to_motion:
            motion = motion + genre_tok
        if "audio" in self.add_to_motion:  # frame i's audio embedding on motion token i
            motion = motion + tokens[0]
        if "ssl" in self.add_to_motion:
            motion = motion + tokens[1]
        if "audio_mean" in self.add_to_motion:  # the window's mean audio embedding on every one
            motion = motion + tokens[0].mean(dim=1, keepdim=True)
        # without condition tokens the conditions are in the motion tokens (add_to_motion) only
        tokens = tokens + [motion] if self.condition_tokens else [motion]
        if self.pos_encoding_kind == "frame":
            tokens = self._frame_positions(tokens, n)
        if self.condition_tokens and self.condition_stride > 1:  # the audio (and SSL) streams come first
            streams = 1 + int(self.use_ssl)
            tokens = [pool_frames(tok, self.condition_stride) for tok in tokens[:streams]] + tokens[streams:]
        h = torch.cat(tokens, dim=1)
        h = self.pos_encoding(h) if self.pos_encoding_kind == "sequence" else self.pos_encoding.dropout(h)
        if self.impl == "fused":  # the last layer computes the motion tokens only
            out = self.output(self.encoder(h, last=n))
        else:
            out = self.output(self.encoder(h)[:, -n:, :])
        return gaussian_frames(out, self.output_lowpass, key="model.output_lowpass") if self.output_lowpass else out

    def _frame_positions(self, tokens: list[Tensor], n: int) -> list[Tensor]:
        """pos_encoding="frame": audio, SSL and motion tokens of frame i all get the sinusoid of
        i (so a motion token finds its own frame's conditions by matching codes, with no
        offset to learn), and every stream its learned type vector."""
        pe = self.pos_encoding.table[:n].to(tokens[0].dtype)
        kinds = ["audio"] + (["ssl"] if self.use_ssl else []) + (["genre"] if self.use_genre else []) + ["time", "motion"]
        kinds = kinds if self.condition_tokens else ["motion"]
        order = ("audio", "ssl", "genre", "time", "motion")
        out = []
        for kind, tok in zip(kinds, tokens):
            tok = tok + self.type_embed[order.index(kind)].to(tok.dtype)
            out.append(tok + pe if tok.shape[1] == n and kind in ("audio", "ssl", "motion") else tok)
        return out

    def extra_repr(self) -> str:
        return (
            (f"tokens=T*{2 + int(self.use_ssl)}+{int(self.use_genre) + 1}, " if self.condition_tokens
             else "tokens=T (motion only), ")
            + (f"condition_stride={self.condition_stride}, " if self.condition_stride > 1 else "")
            + f"use_ssl={self.use_ssl}, use_genre={self.use_genre}, ssl_norm={self.ssl_norm!r}, "
            f"attn_dropout={self.attn_dropout}, impl={self.impl!r}"
            + (f", output_lowpass={self.output_lowpass}" if self.output_lowpass else "")
        )


__all__ = [
    "ACTIVATIONS",
    "CONDITIONS",
    "IMPLS",
    "SSL_NORMS",
    "SSL_EMBEDS",
    "MOSPADenoiser",
    "normalize_ssl",
]
