# Ablation row "latent256": transformer width 256 instead of 512 (paper: FID 9.226).
model:
  latent_dim: 256
