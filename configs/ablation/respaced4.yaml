# Not a paper row: the full model (1000 training steps) sampled on 4 respaced steps; see
# respaced100.yaml (the full checkpoint with diffusion.sample_steps=4 gives the same).
diffusion:
  sample_steps: 4
