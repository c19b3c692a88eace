# Ablation row "heads4": 4 attention heads instead of 8 (paper: FID 9.282).
model:
  num_heads: 4
