"""The LightningModule of every ``model.name``: MOSPA's own and the baselines'.

Sits above :mod:`mospa.training.module` (MOSPA) and :mod:`mospa.baselines` (whose modules extend
it), below the commands that build a module from a config: ``mospa train``, ``mospa sample``,
``mospa eval``.
"""

from __future__ import annotations

from typing import Any, Mapping

from omegaconf import DictConfig

from mospa.baselines import module_class
from mospa.training.module import MotionDiffusionModule


def build_module(cfg, audio_dim: int, stats: Mapping[str, Any] | None = None):
    """The training module of ``model.name``: MOSPA's, or a baseline from :mod:`mospa.baselines`."""
    cfg_model = cfg["model"] if not isinstance(cfg, DictConfig) else cfg.model
    name = cfg_model["name"]
    if name == "mospa":
        return MotionDiffusionModule(cfg, audio_dim=audio_dim, stats=stats)
    return module_class(name)(cfg, audio_dim=audio_dim, stats=stats)


__all__ = ["build_module"]
