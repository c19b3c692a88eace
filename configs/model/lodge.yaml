# LODGE (CVPR 2024) on 8-s clips: a global EDGE-like diffusion generates characteristic
# primitives (8-frame windows at motion beats, plus the first and last 8 frames, with a
# position channel), then a local EDGE-like diffusion generates the clip with them as
# inpainting cues (hard: first/last 4 frames; soft: the primitives and mirrored copies while
# t > 50) and a genre style token in its memory. Paper sizes: 512 wide, 8 layers, 8 heads,
# ff 1024. Output 4 contacts + root + 25 x 6D, min-max normalised. See mospa/baselines/lodge.py.
defaults:
  - loss: lodge
  - diffusion: edge
  - optim: edge
name: lodge
latent_dim: 512
num_layers: 8
num_heads: 8
ff_dim: 1024
dropout: 0.1
activation: gelu
norm_first: true
use_genre: true
use_ssl: true
# LODGE trains both stages with Adan at 4e-4 (optim: edge has EDGE's 2e-4).
stages:
  - {name: global, fraction: 0.5, lr: 4.0e-4}
  - {name: local, fraction: 0.5, lr: 4.0e-4}
edge:
  rotary_theta: 10000.0
lodge:
  primitive_frames: 8
  num_primitives: 4
  beat_jitter: 2
  beat_sigma: 5.0
  beat_margin: 12
  hard_frames: 4
  soft_until: 50
  soft: 1.0
  mirror_cues: true
  style_noise_dim: 256
  discriminator: false
  disc_layers: 2
  cond_layers: 2
  contact_speed: 0.01
  contact_threshold: 0.95
