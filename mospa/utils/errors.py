"""The user-facing errors of the generation and evaluation commands, in one low place.

``mospa sample``, ``mospa live`` and heard mode (:mod:`mospa.generation.heard`) all refuse bad input with a
:class:`SamplingError` (one ``mospa: error:`` line from the CLI). It lives here, below every
wing, so the generation modules can share it without importing each other in a circle;
:mod:`mospa.generation.sample` re-exports it under its old name.
"""

from __future__ import annotations


class SamplingError(ValueError):
    """A problem with sampling inputs, phrased for the user."""


class EvaluationError(ValueError):
    """A problem with what ``mospa eval`` / ``mospa run`` was asked to score (re-exported by
    :mod:`mospa.evaluation.protocol`, where it was first defined)."""


__all__ = ["EvaluationError", "SamplingError"]
