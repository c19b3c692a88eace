# metrics.csv only.
wandb:
  enabled: false
csv:
  enabled: true
