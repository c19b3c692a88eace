# EDGE (CVPR 2023) adapted to spatial audio: FiLM'd pre-norm transformer decoder (8 layers,
# 512 wide, 8 heads, ff 1024), cross-attention to encoded audio + SSL + genre tokens, rotary
# positions, learned null conditions. Output: 4 contacts + root + 25 x 6D, min-max normalised.
defaults:
  - loss: edge
  - diffusion: edge
  - optim: edge
name: edge
latent_dim: 512
num_layers: 8
num_heads: 8
ff_dim: 1024
dropout: 0.1
activation: gelu
norm_first: true
use_genre: true
use_ssl: true
edge:
  cond_layers: 2
  rotary_theta: 10000.0
  contact_speed: 0.01
  contact_threshold: 0.95
