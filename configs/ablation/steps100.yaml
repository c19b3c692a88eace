# Ablation row "steps100": a model TRAINED with 100 diffusion steps (paper: FID 8.456), as the
# release built it (its --diffusion_steps is a training argument; evaluation builds a fresh
# 100-step cosine schedule and samples every step of it, no respacing). Respacing the full
# 1000-step model to 100 sampling steps is the separate row "respaced100".
diffusion:
  steps: 100
  sample_steps: 100
