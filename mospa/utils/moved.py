"""Old import paths of modules that moved into the wings, kept working with a warning.

``import mospa.sampling`` (or ``from mospa.sampling import load_checkpoint``) imports
:mod:`mospa.generation.sample` under the old name as well and warns once with the new path.
A finder on ``sys.meta_path`` answers only for the names in :data:`MOVED` (and modules below a
moved package); everything else is left to Python's own finders. To be removed in mospa 1.0.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

# old module or package -> new one (CHANGELOG.md, 0.9: "The house in wings")
MOVED = {
    "mospa.behaviour": "mospa.evaluation.behaviour",
    "mospa.evaluator": "mospa.evaluation.evaluator",
    "mospa.evaluator.module": "mospa.evaluation.evaluator.model",
    "mospa.metrics": "mospa.evaluation.metrics",
    "mospa.metrics.base": "mospa.evaluation.metrics.common",
    "mospa.metrics.motion": "mospa.evaluation.metrics.joint_metrics",
    "mospa.sampling": "mospa.generation.sample",
    "mospa.world": "mospa.generation.world",
    "mospa.heard": "mospa.generation.heard",
    "mospa.live": "mospa.generation.live",
    "mospa.losses": "mospa.training.losses",
    "mospa.optim": "mospa.training.optim",
    "mospa.registry": "mospa.training.registry",
    "mospa.report": "mospa.media.report",
    "mospa.viz": "mospa.media.preview",
    "mospa.sweeps.report": "mospa.sweeps.summary",
    "mospa.diffusion.sampling": "mospa.diffusion.samplers",
    "mospa.synth.reactions": "mospa.synth.choreography",
    "mospa.baselines.edge": "mospa.baselines.edge_module",
    "mospa.baselines.bailando": "mospa.baselines.bailando_module",
}


def new_name(old: str) -> str | None:
    """Where the module ``old`` lives now, or None if it did not move."""
    if old in MOVED:
        return MOVED[old]
    head, _, tail = old.rpartition(".")
    while head:
        if head in MOVED:
            return f"{MOVED[head]}.{old[len(head) + 1:]}"
        head, _, _ = head.rpartition(".")
    return None


class _Alias(importlib.abc.Loader):
    def __init__(self, new: str):
        self.new = new

    def create_module(self, spec):
        warnings.warn(f"{spec.name} moved to {self.new}; import it from there "
                      "(the old name goes in mospa 1.0, see CHANGELOG.md)", DeprecationWarning, stacklevel=2)
        return importlib.import_module(self.new)

    def exec_module(self, module) -> None:
        pass


class MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        new = new_name(fullname) if fullname.startswith("mospa.") else None
        return importlib.util.spec_from_loader(fullname, _Alias(new)) if new else None


def install() -> None:
    if not any(isinstance(f, MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(MovedFinder())
