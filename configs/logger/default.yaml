# wandb (offline unless mode=online; upload later with `wandb sync`) and metrics.csv together.
wandb:
  enabled: true
  mode: offline
  project: mospa
  entity: null
  group: null
  tags: []
  name: null
csv:
  enabled: true
