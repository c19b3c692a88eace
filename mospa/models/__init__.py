"""Networks (plain nn.Module components): the MOSPA denoiser and shared embeddings."""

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
