"""The conditions a motion denoiser is given, named once, and the one check of their shapes.

Every denoiser in mospa takes the same conditions (`CONDITIONS`): "audio" (B, T, audio_dim)
features, "ssl" (B, T, 3) sound-source locations and "genre" (B,) indices. Training drops
them (replaces them by their null) per sample, and classifier-free guidance drops the same
ones in its unconditional pass; `dropout_groups` says which conditions are drawn together
and with what probability, from ``diffusion.cond_drop`` and ``diffusion.cond_drop_together``:

- apart (the default): every condition of cond_drop is its own group, dropped with its own
  probability (the MOSPA release: {"audio": 0.1});
- together: one group of every condition, dropped at cond_drop's `TOGETHER_PROBABILITY_OF`
  entry (the largest entry where that one is missing), as EDGE / POPDG drop their conditions.

This module depends on torch only: the diffusion core, the LightningModules, the baselines,
evaluation and the demo take the names from here.
"""

from __future__ import annotations

from typing import Mapping

import torch
from torch import Tensor

#: The condition names, in the order the denoisers read them.
CONDITIONS: tuple[str, ...] = ("audio", "ssl", "genre")
#: A batch's model inputs: the conditions and the motion they go with.
BATCH_KEYS: tuple[str, ...] = (*CONDITIONS, "motion")
#: With cond_drop_together, every condition is dropped at this one's cond_drop probability.
TOGETHER_PROBABILITY_OF = "audio"


def together_probability(cond_drop: Mapping[str, float]) -> float:
    """The one probability of cond_drop_together: cond_drop["audio"], or its largest entry
    where "audio" is not named (0 for an empty mapping)."""
    probs = {k: float(v) for k, v in cond_drop.items()}
    return probs.get(TOGETHER_PROBABILITY_OF, max(probs.values(), default=0.0))


def dropout_groups(
    cond_drop: Mapping[str, float], together: bool = False, names: tuple[str, ...] = CONDITIONS,
) -> tuple[tuple[tuple[str, ...], float], ...]:
    """The groups condition dropout draws, each (names dropped together, probability).

    together: one group of all ``names`` at `together_probability`; else one group per entry
    of ``cond_drop``, in its order (probability 0 included: never dropped)."""
    if together:
        return ((tuple(names), together_probability(cond_drop)),)
    return tuple(((k,), float(p)) for k, p in cond_drop.items())


class ConditionTypeError(TypeError, ValueError):
    """A denoiser input of the wrong dtype: a TypeError, and a ValueError too (a bad input
    value), so callers that catch either see it."""


def shape_of(x: object) -> str:
    """``x``'s shape as a tuple string, or its type name when it is not a tensor."""
    return str(tuple(x.shape)) if torch.is_tensor(x) else type(x).__name__


def check_condition_inputs(
    x_t: object, t: object, audio: object, ssl: object, genre: object, drop: object, *,
    motion_dim: int, audio_dim: int, max_frames: int, use_ssl: bool, use_genre: bool,
    num_genres: int, owner: str | None = None, max_frames_name: str = "seq_len",
) -> tuple[int, int]:
    """Check a denoiser's inputs; returns (B, T).

    x_t (B, T, motion_dim) floating with 1 <= T <= max_frames; t (B,) integer or float steps;
    audio (B, T, audio_dim) floating; ssl (B, T, 3) floating when ``use_ssl``; genre (B,)
    integer indices in [0, num_genres) when ``use_genre`` (the values are checked on CPU
    only: elsewhere it would cost a device sync); drop None or {name of `CONDITIONS`: (B,)
    bool}. A wrong shape raises ValueError, a wrong dtype `ConditionTypeError`; each message
    starts with ``owner: `` when an owner is given, and names the frame limit
    ``max_frames_name``."""
    pre = f"{owner}: " if owner else ""
    if not torch.is_tensor(x_t) or x_t.dim() != 3 or x_t.shape[-1] != motion_dim:
        raise ValueError(f"{pre}x_t: expected (B, T, {motion_dim}); got {shape_of(x_t)}")
    if not x_t.is_floating_point():
        raise ConditionTypeError(f"{pre}x_t: expected a floating tensor, got {x_t.dtype}")
    b, n = x_t.shape[:2]
    if not 1 <= n <= max_frames:
        raise ValueError(f"{pre}x_t: expected 1 <= T <= {max_frames_name}={max_frames} frames; got T={n}")
    where = f"with B={b}, T={n}"
    if not torch.is_tensor(t) or tuple(t.shape) != (b,):
        raise ValueError(f"{pre}t: expected (B,) {where}; got {shape_of(t)}")
    if t.is_complex() or t.dtype == torch.bool:
        raise ConditionTypeError(f"{pre}t: expected integer (or float) diffusion steps, got {t.dtype}")
    if not torch.is_tensor(audio) or tuple(audio.shape) != (b, n, audio_dim):
        raise ValueError(f"{pre}audio: expected (B, T, {audio_dim}) {where}; got {shape_of(audio)}")
    if not audio.is_floating_point():
        raise ConditionTypeError(f"{pre}audio: expected a floating tensor, got {audio.dtype}")
    if use_ssl:
        if not torch.is_tensor(ssl) or tuple(ssl.shape) != (b, n, 3):
            raise ValueError(f"{pre}ssl: expected (B, T, 3) {where}; got {shape_of(ssl)}")
        if not ssl.is_floating_point():
            raise ConditionTypeError(f"{pre}ssl: expected a floating tensor, got {ssl.dtype}")
    if use_genre:
        if not torch.is_tensor(genre) or tuple(genre.shape) != (b,):
            raise ValueError(f"{pre}genre: expected (B,) {where}; got {shape_of(genre)}")
        if genre.is_floating_point() or genre.is_complex() or genre.dtype == torch.bool:
            raise ConditionTypeError(f"{pre}genre: expected integer genre indices, got {genre.dtype}")
        if genre.device.type == "cpu" and genre.numel() and (
            int(genre.min()) < 0 or int(genre.max()) >= num_genres
        ):
            raise ValueError(
                f"{pre}genre: expected indices in [0, {num_genres}); got values "
                f"{sorted(set(genre.tolist()))} (use drop['genre'] for the null genre)"
            )
    if drop is not None:
        if not isinstance(drop, Mapping):
            raise ConditionTypeError(f"{pre}drop: expected a dict of (B,) BoolTensors, got {type(drop).__name__}")
        for name, mask in drop.items():
            if name not in CONDITIONS:
                raise ValueError(f"{pre}drop: unknown condition {name!r}; valid: {', '.join(CONDITIONS)}")
            if not torch.is_tensor(mask) or tuple(mask.shape) != (b,):
                raise ValueError(f"{pre}drop[{name!r}]: expected (B,) {where}; got {shape_of(mask)}")
            if mask.dtype != torch.bool:
                raise ConditionTypeError(f"{pre}drop[{name!r}]: expected a bool tensor, got {mask.dtype}")
    return b, n


class ConditionedDenoiser(torch.nn.Module):
    """The denoisers' shared front: ``forward(x_t (B, T, motion_dim), t (B,), audio, ssl,
    genre, drop=None, **extra)`` checks the inputs (`check_condition_inputs`, with the
    subclass's motion_dim, audio_dim, use_ssl, use_genre and num_genres attributes) and hands
    them to the subclass's ``denoise(x_t, t, audio, ssl, genre, drop, **extra)`` with drop a
    dict ({} for None). ssl may be None when use_ssl=False, genre None when use_genre=False.
    """

    #: The prefix of input errors (None: no prefix).
    error_owner: str | None = None
    #: What the frame limit is called in input errors.
    max_frames_name: str = "seq_len"
    #: Check an unused condition (use_ssl / use_genre False) when one is given anyway.
    checks_unused: bool = False

    @property
    def max_frames(self) -> int:
        """The most frames a forward accepts."""
        return self.seq_len

    def check_inputs(self, x_t, t, audio, ssl, genre, drop) -> tuple[int, int]:
        """`check_condition_inputs` for this network; a condition it does not use is checked
        only by a network that says so in `checks_unused`."""
        return check_condition_inputs(
            x_t, t, audio, ssl, genre, drop, motion_dim=self.motion_dim, audio_dim=self.audio_dim,
            max_frames=self.max_frames, use_ssl=self.use_ssl or (self.checks_unused and ssl is not None),
            use_genre=self.use_genre or (self.checks_unused and genre is not None),
            num_genres=self.num_genres, owner=self.error_owner, max_frames_name=self.max_frames_name,
        )

    def forward(self, x_t: Tensor, t: Tensor, audio: Tensor, ssl: Tensor | None, genre: Tensor | None,
                drop: Mapping[str, Tensor] | None = None, **extra) -> Tensor:
        """(B, T, motion_dim) noisy motion + conditions -> the network's prediction."""
        self.check_inputs(x_t, t, audio, ssl, genre, drop)
        return self.denoise(x_t, t, audio, ssl, genre, dict(drop or {}), **extra)

    def denoise(self, x_t: Tensor, t: Tensor, audio: Tensor, ssl: Tensor | None, genre: Tensor | None,
                drop: dict[str, Tensor], **extra) -> Tensor:  # pragma: no cover - abstract
        raise NotImplementedError


__all__ = [
    "BATCH_KEYS",
    "CONDITIONS",
    "TOGETHER_PROBABILITY_OF",
    "ConditionTypeError",
    "ConditionedDenoiser",
    "check_condition_inputs",
    "dropout_groups",
    "shape_of",
    "together_probability",
]
