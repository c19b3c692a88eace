"""The models wing (tier 2): the networks, plain ``nn.Module`` components: the MOSPA denoiser
(``mospa``), the condition names, their dropout groups and the one check of the conditioning
shapes (``conditions``), embeddings, the fused transformer, dropout, the Gaussian low-pass over
frames (``lowpass``), and the baselines' networks (``edge``, ``popdg``, ``bailando``).

May import data, body and utils; training, generation and evaluation import it.
"""

from mospa.models.conditions import CONDITIONS
from mospa.models.embeddings import SinusoidalPositionalEncoding, TimestepEmbedding, sinusoid
from mospa.models.mospa import (
    SSL_NORMS,
    MOSPADenoiser,
    normalize_ssl,
)

__all__ = [
    "CONDITIONS",
    "SSL_NORMS",
    "MOSPADenoiser",
    "SinusoidalPositionalEncoding",
    "TimestepEmbedding",
    "normalize_ssl",
    "sinusoid",
]
