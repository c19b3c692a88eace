"""The sound source seen from a body: the one home of the source-frame maths.

A body frame is a rotation ``R`` (``(..., 3, 3)``, local -> world: its columns are the body's
local axes in world coordinates) and an origin ``p`` (``(..., 3)``, world). The conventions of
REFERENCE.md sections 1 and 11 (X left, Y up, Z forward in the local frame):

- world -> body:  ``s_local = R^T (s_world - p)``          (:func:`to_body`)
- body -> world:  ``s_world = R s_local + p``               (:func:`to_world`)
- azimuth:        ``atan2(x, z)``: 0 ahead, positive to the left, +-pi behind (:func:`azimuth`)
- mirror:         ``x -> -x``, left and right swapped       (:func:`mirror_source`)

Used for the SSL track (the root's frame: :func:`mospa.data.motion.world_to_local_ssl`), the
ears (the head's frame: :func:`mospa.synth.binaural.to_local`), the closed loops of
generation, the reaction metrics and the pictures. Every function takes numpy arrays or torch
tensors (not mixed) and returns the same kind, broadcasting over leading dimensions.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch


def _is_torch(*xs: Any) -> bool:
    return any(torch.is_tensor(x) for x in xs)


def to_body(source_world: Any, rotation: Any, origin: Any) -> Any:
    """``R^T (s - p)``: world positions ``(..., 3)`` into the body frame ``(R, p)``."""
    if _is_torch(source_world, rotation, origin):
        rel = (source_world - origin).unsqueeze(-2)
        return (rel @ rotation).squeeze(-2)
    d = np.asarray(source_world, dtype=np.float64) - np.asarray(origin, dtype=np.float64)
    return np.einsum("...ji,...j->...i", np.asarray(rotation, dtype=np.float64), d)


def to_world(source_local: Any, rotation: Any, origin: Any = None) -> Any:
    """``R s + p``: body-frame positions ``(..., 3)`` back into the world (the inverse of
    :func:`to_body`); with ``origin`` None a direction is turned (``R s``)."""
    if _is_torch(source_local, rotation, origin):
        out = (rotation @ source_local.unsqueeze(-1)).squeeze(-1)
    else:
        out = np.einsum("...ij,...j->...i", np.asarray(rotation, dtype=np.float64),
                        np.asarray(source_local, dtype=np.float64))
    return out if origin is None else out + origin


def azimuth(source_local: Any) -> Any:
    """Azimuth ``atan2(x, z)`` of body-frame positions ``(..., 3)`` in radians, positive to the left."""
    if _is_torch(source_local):
        return torch.atan2(source_local[..., 0], source_local[..., 2])
    s = np.asarray(source_local, dtype=np.float64)
    return np.arctan2(s[..., 0], s[..., 2])


def azimuth_deg(source_local: Any) -> Any:
    """:func:`azimuth` in degrees."""
    a = azimuth(source_local)
    return torch.rad2deg(a) if torch.is_tensor(a) else a * (180.0 / math.pi)


def mirror_source(source: Any) -> Any:
    """Left and right swapped: ``x -> -x`` on positions ``(..., 3)`` (the dtype kept)."""
    if source.shape[-1] != 3:
        raise ValueError(f"source: expected shape (..., 3), got {tuple(source.shape)}")
    sign = [-1.0, 1.0, 1.0]
    if torch.is_tensor(source):
        return source * source.new_tensor(sign)
    a = np.asarray(source)
    return a * np.asarray(sign, dtype=a.dtype if np.issubdtype(a.dtype, np.floating) else None)


__all__ = ["azimuth", "azimuth_deg", "mirror_source", "to_body", "to_world"]
