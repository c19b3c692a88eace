# Not a paper row: the full model (trained with 1000 diffusion steps) SAMPLED on a schedule
# respaced to 100 steps. Training is the full row's (same seed), so the same numbers come from
# scoring the full run's checkpoint with diffusion.sample_steps=100.
diffusion:
  sample_steps: 100
