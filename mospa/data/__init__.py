"""The data wing (tier 1, with :mod:`mospa.synth` and :mod:`mospa.config` in its room): the SAM
layout (``layout``), the audio feature recipe (``audio/``), the 300-d motion vector and the SSL
track (``motion``), mirroring, the feature cache, heard mode's sources and held ears, the
streaming buffer and the ``SAMDataModule``.

May import :mod:`mospa.body` and :mod:`mospa.utils` only (docs/architecture.md).
"""
