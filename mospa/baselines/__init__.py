"""The four music-to-dance baselines of the paper's Table 2, adapted to spatial audio.

Each is a ``model.name`` choice trained by the same ``mospa train``, sampled by ``mospa sample``
and judged by ``mospa eval`` (every method's output converted to mospa's 300-d vector):

- ``edge``     EDGE (CVPR 2023): mospa.baselines.edge_module.EDGEModule
- ``popdg``    POPDG (CVPR 2024): mospa.baselines.edge_module.POPDGModule
- ``lodge``    LODGE (CVPR 2024), two stages: mospa.baselines.lodge.LODGEModule
- ``bailando`` Bailando (CVPR 2022), three stages: mospa.baselines.bailando_module.BailandoModule

See docs/baselines.md for what each keeps of its paper and where SSL and genre enter.
"""

from __future__ import annotations

import importlib

MODULES: dict[str, str] = {
    "edge": "mospa.baselines.edge_module:EDGEModule",
    "popdg": "mospa.baselines.edge_module:POPDGModule",
    "lodge": "mospa.baselines.lodge:LODGEModule",
    "bailando": "mospa.baselines.bailando_module:BailandoModule",
}
MODEL_NAMES: tuple[str, ...] = ("mospa",) + tuple(MODULES)


def module_class(name: str):
    """The LightningModule class of baseline ``name``."""
    if name not in MODULES:
        raise ValueError(f"model.name={name!r} is not a known model; known: {', '.join(MODEL_NAMES)}")
    mod, cls = MODULES[name].split(":")
    return getattr(importlib.import_module(mod), cls)


__all__ = ["MODEL_NAMES", "MODULES", "module_class"]
