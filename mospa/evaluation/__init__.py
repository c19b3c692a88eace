"""Evaluation: the evaluator, the metrics, ``mospa eval`` and the reaction summaries.

- :mod:`mospa.evaluation.metrics` -- torchmetrics metrics around pure functions (below
  training: the LightningModules log some of them);
- :mod:`mospa.evaluation.evaluator` -- the contrastive audio/motion evaluator and its trainer;
- :mod:`mospa.evaluation.protocol` -- ``mospa eval`` / ``mospa run``: every metric of a
  checkpoint on the test split, with intervals, in gt, world or heard mode;
- :mod:`mospa.evaluation.behaviour` -- does a model react to where the sound is: the reaction
  numbers of gt, world and heard mode, model beside ground truth;
- :mod:`mospa.evaluation.measured_head` -- heard mode through the measured KEMAR head, on
  sounds no synthetic class contains: does the model still turn toward them?
- :mod:`mospa.evaluation.rules` -- the synthetic reaction table redrawn for every test clip:
  what a model that samples the data's own rules exactly would score (the reaction numbers'
  ceiling for a faithful sampler).

Before the wings, ``mospa.evaluation`` was the module that is now ``protocol``; its names are
still found here, with a DeprecationWarning (CHANGELOG.md, 0.9).
"""

from __future__ import annotations


def __getattr__(name: str):
    if name.startswith("__"):
        raise AttributeError(name)
    import importlib  # lazy: the old module's names are looked up only when asked for
    import warnings  # lazy: warned only when an old name is used

    protocol = importlib.import_module("mospa.evaluation.protocol")
    if not hasattr(protocol, name):
        raise AttributeError(f"module 'mospa.evaluation' has no attribute {name!r}")
    warnings.warn(f"mospa.evaluation.{name} moved to mospa.evaluation.protocol.{name} "
                  "(CHANGELOG.md, 0.9)", DeprecationWarning, stacklevel=2)
    return getattr(protocol, name)
