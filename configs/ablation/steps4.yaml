# Ablation row "steps4": 4 diffusion steps (paper: FID 8.387). Sampling steps, respaced from
# the 1000 training steps; see steps100.yaml.
diffusion:
  sample_steps: 4
