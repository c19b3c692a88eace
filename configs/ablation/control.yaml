# Ablation row "control" (sweeps/ablation_demo.yaml): the full model with a change that cannot
# matter to what is learned (logging every 7 steps instead of 5; the runner names the run anew
# anyway). A significant difference here is a false positive of the grid.
trainer:
  log_every_n_steps: 7
