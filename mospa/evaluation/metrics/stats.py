"""Confidence intervals over repeated evaluations, and a flat summary of metric results.

method="t" (the MOSPA release): half width t_{(1 + level) / 2, n - 1} * std(ddof=1) / sqrt(n).
method="guo" (Guo et al. 2022): z * std(ddof=0) / sqrt(n), with z = 1.96 at level 0.95 (Guo's
constant) and the normal quantile at other levels.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np
import torch
from scipy import stats as _stats

CI_METHODS = ("t", "guo")


def mean_ci(values: Any, level: float = 0.95, method: str = "t") -> tuple[float, float]:
    """(mean, half width) of the `level` confidence interval of the mean of `values` (1-d).

    With a single value the half width is nan for "t" (no spread estimate) and 0 for "guo".
    """
    if method not in CI_METHODS:
        raise ValueError(f"method: expected one of {CI_METHODS}, got {method!r}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    if torch.is_tensor(values):
        values = values.detach().cpu().double().numpy()
    x = np.asarray(values, dtype=np.float64).reshape(-1)
    n = x.size
    if n == 0:
        raise ValueError("mean_ci: no values")
    mean = float(x.mean())
    if method == "t":
        if n < 2:
            return mean, math.nan
        q = float(_stats.t.ppf((1.0 + level) / 2.0, n - 1))
        return mean, q * float(x.std(ddof=1)) / math.sqrt(n)
    z = 1.96 if level == 0.95 else float(_stats.norm.ppf((1.0 + level) / 2.0))
    return mean, z * float(x.std(ddof=0)) / math.sqrt(n)


def summarize(
    results: Mapping[str, Any], level: float = 0.95, method: str = "t"
) -> dict[str, float]:
    """Flatten metric results into floats for logging or a table.

    Scalars are kept as floats; each per-repeat entry ``"<key>_all"`` becomes ``"<key>"`` (its
    mean) and ``"<key>_ci"`` (the half width of `mean_ci`); other non-scalar entries (e.g. a
    confusion matrix) are left out.
    """
    out: dict[str, float] = {}
    for key, value in results.items():
        t = value if torch.is_tensor(value) else torch.as_tensor(value)
        if key.endswith("_all") and t.dim() == 1:
            base = key[: -len("_all")]
            out[base], out[base + "_ci"] = mean_ci(t, level, method)
        elif t.numel() == 1 and t.dim() == 0 and key not in out:
            out[key] = float(t)
    return out


__all__ = ["CI_METHODS", "mean_ci", "summarize"]
