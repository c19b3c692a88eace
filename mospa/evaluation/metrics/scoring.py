"""Which motion the metrics judge: FK of the rotations (the release) or the raw channels.

A generated 300-d vector carries the same body twice: positions and velocities (0:75,
225:300) and rotations (75:225) with the root position (0:3). A network is free to make the
two disagree. The release scores the rotations: it runs FK on the predicted 6D rotations with
the predicted root translation, computes every metric on those FK joints, and rebuilds the
evaluator's input the same way. mospa does the same by default:

- ``fk`` (default): the vector rebuilt from its root position and 6D rotations alone
  (`mospa.data.motion.vector_from_rot6d`): FK joint positions, re-orthonormalised 6D, and
  velocities per 30-fps frame (forward difference, last frame zero), the convention of
  `mospa.data.motion`. Every method, MOSPA and the baselines, goes through this one path, and so
  does the ground truth and every reference row (so the last frame's zero velocity, or a
  skeleton's bone lengths, never tell generated motion from real);
- ``raw``: the vector as the network wrote it (positions and velocities of its own channels).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from mospa.body.skeleton import Skeleton
from mospa.data.motion import ROOT_POS, rot6d_from_vector, vector_from_rot6d

SCORINGS: tuple[str, ...] = ("fk", "raw")
DESCRIPTIONS = {
    "fk": "fk (every motion rebuilt by FK of its 6D rotations and root position: positions, 6D, "
          "velocities per 30-fps frame, as the release scores)",
    "raw": "raw (the network's own position and velocity channels, not the release's scoring)",
}


def check_scoring(scoring: str) -> str:
    s = str(scoring)
    if s not in SCORINGS:
        raise ValueError(f"eval.scoring must be one of {SCORINGS}, got {scoring!r}")
    return s


def scored_motion(motion: Tensor, skeleton: Skeleton, scoring: str = "fk") -> Tensor:
    """(..., T, 300) motion in metres -> the (..., T, 300) vector the metrics judge (same dtype).

    ``fk``: FK of ``motion``'s 6D rotations (75:225) and root position (0:3) on ``skeleton``,
    in ``motion``'s dtype (float32: joints within about a micrometre of float64); its position
    and velocity channels are ignored. ``raw``: ``motion`` itself.
    """
    if check_scoring(scoring) == "raw":
        return motion
    return vector_from_rot6d(rot6d_from_vector(motion), motion[..., ROOT_POS], skeleton)


def scoring_of(cfg: Any) -> str:
    """``cfg.eval.scoring`` of a run's config; ``fk`` for a config written before the key existed."""
    ev = cfg.get("eval") if hasattr(cfg, "get") else None
    return check_scoring(ev.get("scoring", "fk") if ev is not None and hasattr(ev, "get") else "fk")


__all__ = ["DESCRIPTIONS", "SCORINGS", "check_scoring", "scored_motion", "scoring_of"]
