"""Evaluation metrics, as torchmetrics `Metric`s (DDP-safe) around small pure functions.

- `mospa.evaluation.metrics.distribution`: evaluator-embedding metrics, `FrechetDistance`,
  `RPrecision` (MOSPA and Guo protocols, + matching score), `Diversity`;
- `mospa.evaluation.metrics.scoring`: which vector the metrics judge, `scored_motion` (``fk``: FK of the
  6D rotations and root, the release's scoring and the default; ``raw``: the network's own
  position channels);
- `mospa.evaluation.metrics.joint_metrics`: joint-position metrics, `APD`, `MPJPE` (global, root-relative,
  Procrustes, the release's M-MPJPE, time-mean pose), `FootSkating` (GMD), `PFC` (EDGE),
  `PenetrationFloating`, and `estimate_floor` (the ground height of ground-truth motion);
- `mospa.evaluation.metrics.spatial`: spatial correctness, `FacingError`, `ApproachAgreement`,
  `SwapConsistency`, and the helpers `ssl_to_world`, `mirror_audio_features`,
  `mirror_ssl`, `mirror_joints`;
- `mospa.evaluation.metrics.stats`: `mean_ci` (t or Guo intervals) and `summarize`.

Every `compute()` returns a dict of float64 tensors with unique keys (per-repeat values under
``"<key>_all"``); conventions in `mospa.evaluation.metrics.common`.
"""

from mospa.evaluation.metrics.distribution import Diversity, FrechetDistance, RPrecision
from mospa.evaluation.metrics.joint_metrics import APD, MPJPE, PFC, FootSkating, PenetrationFloating, estimate_floor
from mospa.evaluation.metrics.scoring import SCORINGS, scored_motion
from mospa.evaluation.metrics.spatial import (
    ApproachAgreement,
    FacingError,
    SwapConsistency,
    mirror_audio_features,
    mirror_joints,
    mirror_ssl,
    ssl_to_world,
)
from mospa.evaluation.metrics.stats import mean_ci, summarize

__all__ = [
    "FrechetDistance",
    "RPrecision",
    "Diversity",
    "APD",
    "MPJPE",
    "FootSkating",
    "PFC",
    "PenetrationFloating",
    "estimate_floor",
    "SCORINGS",
    "scored_motion",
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
