# Ablation row "steps100": 100 diffusion steps (paper: FID 8.456).
# These are SAMPLING steps: the model still trains with diffusion.steps=1000 (the release) and
# is sampled on a schedule respaced to 100 steps (REFERENCE: the paper's 100- and 4-step
# results "need respacing"). Training is identical to "full" (same seed), so this row can also
# be had by evaluating the full run's checkpoint with diffusion.sample_steps=100.
diffusion:
  sample_steps: 100
