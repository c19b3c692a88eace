"""The evaluator's networks and its loss: plain modules and a pure function.

Both encoders map a clip to one vector of ``2 * gru_hidden`` dims (2048 in the release), the
space in which R-precision, FID and Diversity are measured.

- :class:`AudioEncoder` (release): per frame, the audio features (D) go through
  ``Linear(D -> audio_hidden - 4)`` (after a per-dimension standardisation with the training
  pool's mean/std when ``evaluator.normalize_audio``, our default; the release feeds raw
  features, whose MFCC-0 around -500 saturates a small GRU; the statistics are buffers, saved
  with the weights); the per-frame **unit** source direction (3) and the genre
  id (1, as a number 0/1/2) are appended, giving ``audio_hidden`` (1024) inputs to a
  bidirectional GRU (hidden 1024, 4 layers).
- :class:`MotionEncoder` (release): ``Linear(300 -> motion_latent)`` + sinusoidal positional
  encoding -> Transformer encoder (4 layers, 4 heads, ff 1024, dropout 0.1, post-norm) ->
  bidirectional GRU (hidden 1024, 4 layers). Its reconstruction decoder (an autoencoder of the
  front part, trained with an MSE term for the first ``recon_epochs`` epochs) is
  ``evaluator.recon_decoder``: ``transformer``, the release's (:class:`TransformerReconDecoder`:
  a TransformerDecoder whose queries are the time-mean of the latent sequence plus positional
  encoding, attending to the latent sequence, then ``Linear(motion_latent -> 300)``), the
  default of ``protocol=release``; or ``linear``, one ``Linear(motion_latent -> 300)`` per frame,
  the default of ``protocol=mospa`` (and of evaluator files written before the key). The
  motion is the 300-d vector of :mod:`mospa.data.motion` as the data module gives it
  (velocities per 30-fps frame, the one convention of this project), never normalised;
  `mospa eval` feeds it the scored vector (`mospa.evaluation.metrics.scoring`: by default FK of the 6D
  rotations and root).

The embedding of both is the **last GRU layer's** final hidden states, forward then backward,
concatenated (:func:`bigru_embedding`). The GRUs have no inter-layer dropout (the release
gives none). On CPU with gradients they run through :func:`mospa.evaluation.evaluator.gru.gru`, the same
function with a cheaper backward (about 2x at the demo size); elsewhere through ``nn.GRU``.

:func:`contrastive_loss` is the release's margin loss over all B x B pairs of a batch.
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
from torch import Tensor, nn

from mospa.evaluation.evaluator.gru import gru as run_gru
from mospa.models.embeddings import SinusoidalPositionalEncoding

# Extra per-frame inputs of the audio encoder: unit source direction (3) + genre id (1).
AUDIO_EXTRA = 4
MOTION_DIM = 300
# Positional-encoding table length; a non-persistent buffer, so it never enters a checkpoint.
MAX_FRAMES = 4096

# The sizes an evaluator is built from (keys of ``evaluator.*`` in config), with the release's
# values. They are what the evaluator checkpoint records as its encoder config.
_INT_KEYS = ("audio_hidden", "gru_hidden", "gru_layers", "motion_latent", "motion_layers", "motion_heads", "motion_ff")
ENCODER_KEYS = (*_INT_KEYS, "dropout", "normalize_audio")
RECON_DECODERS = ("linear", "transformer")


def recon_decoder_of(cfg: Mapping[str, Any]) -> str:
    """``recon_decoder`` of an evaluator config, its null resolved by ``protocol`` (release ->
    transformer); a saved encoder config without the key (older files) -> linear."""
    kind = cfg.get("recon_decoder")
    if kind is None:
        kind = "transformer" if cfg.get("protocol") == "release" else "linear"
    if kind not in RECON_DECODERS:
        raise ValueError(f"evaluator.recon_decoder must be one of {RECON_DECODERS} or null, got {kind!r}")
    return str(kind)


def encoder_config(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The encoder sizes out of an ``evaluator`` config (or a saved encoder config)."""
    missing = [k for k in ENCODER_KEYS if k not in cfg]
    if missing:
        raise KeyError(f"evaluator config lacks {missing}")
    out: dict[str, Any] = {k: int(cfg[k]) for k in _INT_KEYS}
    out["dropout"] = float(cfg["dropout"])
    out["normalize_audio"] = bool(cfg["normalize_audio"])
    out["recon_decoder"] = recon_decoder_of(cfg)
    return out


def bigru_embedding(h_n: Tensor) -> Tensor:
    """GRU final states (layers * 2, B, H) -> (B, 2H): the last layer's forward and backward."""
    if h_n.shape[0] < 2 or h_n.shape[0] % 2:
        raise ValueError(f"expected the final states of a bidirectional GRU, got {tuple(h_n.shape)}")
    return torch.cat([h_n[-2], h_n[-1]], dim=-1)


def unit_direction(ssl: Tensor, eps: float = 1e-8) -> Tensor:
    """(..., 3) source positions -> unit directions per frame (a zero vector stays zero)."""
    return ssl / ssl.norm(dim=-1, keepdim=True).clamp_min(eps)


class AudioEncoder(nn.Module):
    """audio (B, T, D), ssl (B, T, 3) metres, genre (B,) -> (B, 2 * gru_hidden)."""

    def __init__(self, audio_dim: int, audio_hidden: int = 1024, gru_hidden: int = 1024, gru_layers: int = 4):
        super().__init__()
        if audio_hidden <= AUDIO_EXTRA:
            raise ValueError(f"evaluator.audio_hidden must exceed {AUDIO_EXTRA}, got {audio_hidden}")
        self.audio_dim = int(audio_dim)
        # Input standardisation (identity until set_normalization is called).
        self.register_buffer("audio_mean", torch.zeros(audio_dim))
        self.register_buffer("audio_std", torch.ones(audio_dim))
        self.proj = nn.Linear(audio_dim, audio_hidden - AUDIO_EXTRA)
        self.gru = nn.GRU(audio_hidden, gru_hidden, num_layers=gru_layers, batch_first=True, bidirectional=True)

    @property
    def embedding_dim(self) -> int:
        return 2 * self.gru.hidden_size

    @torch.no_grad()
    def set_normalization(self, mean: Tensor, std: Tensor, floor: float = 1e-4) -> None:
        """Standardise inputs as (x - mean) / std; a dimension with std < floor is only centred."""
        std = torch.as_tensor(std, dtype=torch.float32)
        self.audio_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.audio_std.copy_(torch.where(std < floor, torch.ones_like(std), std))

    def gru_input(self, audio: Tensor, ssl: Tensor, genre: Tensor) -> Tensor:
        """The (B, T, audio_hidden) sequence the GRU reads."""
        if audio.dim() != 3 or audio.shape[-1] != self.audio_dim:
            raise ValueError(f"audio encoder: expected audio (B, T, {self.audio_dim}), got {tuple(audio.shape)}")
        if ssl.shape != (*audio.shape[:2], 3):
            raise ValueError(f"audio encoder: expected ssl (B, T, 3) = {(*audio.shape[:2], 3)}, got {tuple(ssl.shape)}")
        x = self.proj((audio - self.audio_mean.to(audio.dtype)) / self.audio_std.to(audio.dtype))
        g = genre.to(x.dtype).reshape(-1, 1, 1).expand(x.shape[0], x.shape[1], 1)
        return torch.cat([x, unit_direction(ssl.to(x.dtype)), g], dim=-1)

    def forward(self, audio: Tensor, ssl: Tensor, genre: Tensor) -> Tensor:
        _, h_n = run_gru(self.gru, self.gru_input(audio, ssl, genre))
        return bigru_embedding(h_n)


class TransformerReconDecoder(nn.Module):
    """The release's reconstruction decoder: latent sequence h (B, T, L) -> (B, T, 300).

    queries = mean_t h + positional encoding (B, T, L); a TransformerDecoder (``layers`` post-norm
    layers, self-attention over the queries, cross-attention to h) then ``Linear(L -> 300)``. The
    memory carries no positions, so the output is blind to the order of h's frames: the frame
    order has to come from the positional encoding of the queries.
    """

    def __init__(self, latent: int, layers: int, heads: int, ff: int, dropout: float):
        super().__init__()
        self.pos = SinusoidalPositionalEncoding(latent, MAX_FRAMES, dropout=dropout)
        layer = nn.TransformerDecoderLayer(latent, heads, dim_feedforward=ff, dropout=dropout, batch_first=True)
        self.decoder = nn.TransformerDecoder(layer, layers)
        self.out = nn.Linear(latent, MOTION_DIM)

    def forward(self, h: Tensor) -> Tensor:
        query = self.pos(h.mean(dim=1, keepdim=True).expand_as(h))
        return self.out(self.decoder(query, h))


class MotionEncoder(nn.Module):
    """motion (B, T, 300) -> (B, 2 * gru_hidden); ``reconstruct`` gives the decoder's (B, T, 300).

    :meth:`freeze_front` freezes the input projection, Transformer and decoder (after the
    reconstruction epochs): they run in eval mode (no dropout) whatever ``train()`` is later
    called with, and their parameters stop taking gradients; the GRU keeps training.
    """

    def __init__(self, motion_latent: int = 512, motion_layers: int = 4, motion_heads: int = 4,
                 motion_ff: int = 1024, dropout: float = 0.1, gru_hidden: int = 1024, gru_layers: int = 4,
                 recon_decoder: str = "linear"):
        super().__init__()
        if recon_decoder not in RECON_DECODERS:
            raise ValueError(f"evaluator.recon_decoder must be one of {RECON_DECODERS}, got {recon_decoder!r}")
        if motion_latent % motion_heads:
            raise ValueError(
                f"evaluator.motion_latent={motion_latent} must be divisible by evaluator.motion_heads={motion_heads}"
            )
        self.proj = nn.Linear(MOTION_DIM, motion_latent)
        self.pos = SinusoidalPositionalEncoding(motion_latent, MAX_FRAMES, dropout=dropout)
        layer = nn.TransformerEncoderLayer(
            motion_latent, motion_heads, dim_feedforward=motion_ff, dropout=dropout, batch_first=True,
        )
        self.transformer = nn.TransformerEncoder(layer, motion_layers, enable_nested_tensor=False)
        self.decoder = (nn.Linear(motion_latent, MOTION_DIM) if recon_decoder == "linear" else
                        TransformerReconDecoder(motion_latent, motion_layers, motion_heads, motion_ff, dropout))
        self.gru = nn.GRU(motion_latent, gru_hidden, num_layers=gru_layers, batch_first=True, bidirectional=True)
        self.front_frozen = False

    @property
    def embedding_dim(self) -> int:
        return 2 * self.gru.hidden_size

    def front_modules(self) -> list[nn.Module]:
        """What is frozen after the reconstruction epochs."""
        return [self.proj, self.pos, self.transformer, self.decoder]

    def front_parameters(self) -> list[nn.Parameter]:
        return [p for m in self.front_modules() for p in m.parameters()]

    def freeze_front(self, frozen: bool = True, requires_grad: bool = True) -> None:
        """Freeze (or unfreeze) the front part. ``requires_grad=False`` leaves the parameters'
        ``requires_grad`` alone (the training module drops their gradients itself instead, which
        DDP tolerates: its reducer expects a gradient for every parameter it was built with)."""
        self.front_frozen = bool(frozen)
        if requires_grad:
            for m in self.front_modules():
                m.requires_grad_(not frozen)
        self.train(self.training)

    def train(self, mode: bool = True):
        super().train(mode)
        if self.front_frozen:
            for m in self.front_modules():
                m.train(False)
        return self

    def features(self, motion: Tensor) -> Tensor:
        """The Transformer's (B, T, motion_latent) output."""
        if motion.dim() != 3 or motion.shape[-1] != MOTION_DIM:
            raise ValueError(f"motion encoder: expected motion (B, T, {MOTION_DIM}), got {tuple(motion.shape)}")
        return self.transformer(self.pos(self.proj(motion)))

    def embed_features(self, h: Tensor) -> Tensor:
        _, h_n = run_gru(self.gru, h)
        return bigru_embedding(h_n)

    def reconstruct(self, motion: Tensor) -> Tensor:
        return self.decoder(self.features(motion))

    def forward(self, motion: Tensor) -> Tensor:
        return self.embed_features(self.features(motion))


def build_encoders(cfg: Mapping[str, Any], audio_dim: int) -> tuple[AudioEncoder, MotionEncoder]:
    """Both encoders, sized from an ``evaluator`` config (or a saved encoder config)."""
    c = encoder_config(cfg)
    audio = AudioEncoder(audio_dim, c["audio_hidden"], c["gru_hidden"], c["gru_layers"])
    motion = MotionEncoder(
        c["motion_latent"], c["motion_layers"], c["motion_heads"], c["motion_ff"], c["dropout"],
        c["gru_hidden"], c["gru_layers"], c["recon_decoder"],
    )
    return audio, motion


def pairwise_distances(a: Tensor, m: Tensor, eps: float = 1e-12) -> Tensor:
    """(B, E), (B, E) -> (B, B) Euclidean distances d_ij = ||a_i - m_j||.

    Computed from explicit differences (not the |a|^2 + |m|^2 - 2 a.m expansion, which loses
    precision when the embeddings are large and close), with a floor inside the square root so
    the gradient stays finite at zero distance.
    """
    diff = a.unsqueeze(1) - m.unsqueeze(0)
    return diff.pow(2).sum(-1).clamp_min(eps).sqrt()


def contrastive_loss(a: Tensor, m: Tensor, margin: float = 10.0) -> Tensor:
    """The release's loss over a batch of B matched pairs (a_i, m_i):

        [ sum_i d_ii^2 + sum_{i != j} max(0, margin - d_ij)^2 ] / B^2,   d_ij = ||a_i - m_j||.
    """
    if a.shape != m.shape or a.dim() != 2:
        raise ValueError(
            f"contrastive_loss: expected two (B, E) tensors of one shape, got {tuple(a.shape)}, {tuple(m.shape)}"
        )
    b = a.shape[0]
    pos = (a - m).pow(2).sum(-1).sum()  # exact d_ii^2, no square root
    d = pairwise_distances(a, m)
    off = ~torch.eye(b, dtype=torch.bool, device=a.device)
    neg = (margin - d[off]).clamp_min(0).pow(2).sum()
    return (pos + neg) / (b * b)


__all__ = [
    "AUDIO_EXTRA", "ENCODER_KEYS", "MOTION_DIM", "RECON_DECODERS", "AudioEncoder", "MotionEncoder",
    "TransformerReconDecoder", "bigru_embedding", "build_encoders", "contrastive_loss", "encoder_config",
    "pairwise_distances", "recon_decoder_of", "unit_direction",
]
