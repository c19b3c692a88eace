# POPDG (CVPR 2024) adapted to spatial audio: EDGE's timestep path, a two-axis music encoder
# (channel then temporal attention), space-augmentation attention across the joints along the
# kinematic chain, alignment modules, learned variance. Output: root + 25 x 6D + 9 contacts.
defaults:
  - loss: popdg
  - diffusion: popdg
  - optim: edge
name: popdg
latent_dim: 512
num_layers: 8
num_heads: 8
ff_dim: 1024
dropout: 0.1
activation: gelu
norm_first: true
use_genre: true
use_ssl: true
popdg:
  music_layers: 2
  channel_heads: 5
  space_heads: 4
  joint_dim: 32
  learned_variance: true
  contact_speed: 0.01
  contact_threshold: 0.95
