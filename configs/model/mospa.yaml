# The MOSPA denoiser (release sizes). Tokens: [audio x T, SSL x T, genre, timestep, motion x T].
name: mospa
latent_dim: 512
num_layers: 4
num_heads: 8
ff_dim: 1024
dropout: 0.2
# Attention-weight dropout; null = dropout (the release). 0: the fused CPU attention kernel.
attn_dropout: null
impl: fused
activation: gelu
norm_first: false
audio_hidden: 1024
use_genre: true
use_ssl: true
ssl_norm: per_frame
# The release's positions and conditioning (see mospa.config.schema.ModelConfig for the variants).
pos_encoding: sequence
add_to_motion: []
