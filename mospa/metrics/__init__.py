"""Evaluation metrics, as torchmetrics `Metric`s (DDP-safe) around small pure functions.

- `mospa.metrics.distribution`: evaluator-embedding metrics, `FrechetDistance`,
  `RPrecision` (MOSPA and Guo protocols, + matching score), `Diversity`;
- `mospa.metrics.motion`: joint-position metrics, `APD`, `MPJPE` (global, root-relative,
  Procrustes, mean pose), `FootSkating` (GMD), `PFC` (EDGE), `PenetrationFloating`;
- `mospa.metrics.spatial`: spatial correctness, `FacingError`, `ApproachAgreement`,
  `SwapConsistency`, and the helpers `ssl_to_world`, `mirror_audio_features`,
  `mirror_ssl`, `mirror_joints`;
- `mospa.metrics.stats`: `mean_ci` (t or Guo intervals) and `summarize`.

Every `compute()` returns a dict of float64 tensors with unique keys (per-repeat values under
``"<key>_all"``); conventions in `mospa.metrics.base`.
"""

from mospa.metrics.distribution import Diversity, FrechetDistance, RPrecision
from mospa.metrics.motion import APD, MPJPE, PFC, FootSkating, PenetrationFloating
from mospa.metrics.spatial import (
    ApproachAgreement,
    FacingError,
    SwapConsistency,
    mirror_audio_features,
    mirror_joints,
    mirror_ssl,
    ssl_to_world,
)
from mospa.metrics.stats import mean_ci, summarize

__all__ = [
    "FrechetDistance",
    "RPrecision",
    "Diversity",
    "APD",
    "MPJPE",
    "FootSkating",
    "PFC",
    "PenetrationFloating",
    "FacingError",
    "ApproachAgreement",
    "SwapConsistency",
    "ssl_to_world",
    "mirror_audio_features",
    "mirror_ssl",
    "mirror_joints",
    "mean_ci",
    "summarize",
]
