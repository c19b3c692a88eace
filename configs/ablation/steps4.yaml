# Ablation row "steps4": a model TRAINED with 4 diffusion steps (paper: FID 8.387), sampled on
# the same fresh 4-step schedule (no respacing); see steps100.yaml. The 1000-step model
# respaced to 4 sampling steps is "respaced4".
diffusion:
  steps: 4
  sample_steps: 4
